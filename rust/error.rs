//! One error type for the whole core: every fallible function returns [`Result`], and the bindings
//! (`py/`, one `From<CoreError> for PyErr`) map it to `select2plan.errors.InputError` (a Python
//! `ValueError`) with the message `"<argument>: <what is wrong>"`. Argument conversion in the
//! bindings refuses bad input through it too, so the core and the bindings word their refusals
//! alike.

use std::fmt;

/// Everything the core can refuse. Each variant names the argument at fault.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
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
