//! One error type for the whole core; the bindings map it to Python's `ValueError`.

use std::fmt;

/// Everything the core can refuse. Each variant names the argument at fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CoreError {
    /// An argument is malformed (shape, value range, NaN/inf, ...).
    InvalidArgument { arg: &'static str, message: String },
}

impl CoreError {
    /// Builds an [`CoreError::InvalidArgument`] for `arg`.
    pub fn invalid(arg: &'static str, message: impl Into<String>) -> Self {
        CoreError::InvalidArgument {
            arg,
            message: message.into(),
        }
    }

    /// The name of the offending argument.
    pub fn arg(&self) -> &'static str {
        match self {
            CoreError::InvalidArgument { arg, .. } => arg,
        }
    }
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CoreError::InvalidArgument { arg, message } => write!(f, "{arg}: {message}"),
        }
    }
}

impl std::error::Error for CoreError {}

/// Result alias used across the core.
pub type Result<T> = std::result::Result<T, CoreError>;
