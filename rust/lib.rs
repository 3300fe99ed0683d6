//! select2plan's native core: exact MMR retrieval over large memories, TPV keypoints with an
//! exact distance transform, and the path tracker with its vehicle models.
//!
//! Pure Rust; the pyo3 bindings live in `py/` behind the `python` feature, so `cargo test`
//! needs no Python.

pub mod error;
pub mod index;
pub mod kernels;
pub mod keypoints;
pub mod mmr;
pub mod tracking;

#[cfg(feature = "python")]
mod py;

pub use error::{CoreError, Result};
pub use index::{DType, MemoryIndex};
pub use keypoints::{concentric_keypoints, distance_transform, Keypoints, Mask, RingParams};
pub use mmr::{mmr, mmr_with_stats, Metric, Selection, Stats};
pub use tracking::{simulate, DifferentialDrive, PathTracker, Run, TrackerGains, Unicycle};
