//! select2plan's native core: exact MMR retrieval over large memories.
//!
//! Pure Rust; the pyo3 bindings live in `py/` behind the `python` feature, so `cargo test`
//! needs no Python.

pub mod error;
pub mod index;
pub mod kernels;
pub mod mmr;

#[cfg(feature = "python")]
mod py;

pub use error::{CoreError, Result};
pub use index::{DType, MemoryIndex};
pub use mmr::{mmr, mmr_with_stats, Metric, Selection, Stats};
