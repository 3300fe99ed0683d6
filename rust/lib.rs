//! select2plan's native core: exact MMR retrieval over large memories, TPV keypoints with an
//! exact distance transform, and the path tracker with its vehicle models.
//!
//! Pure Rust, one file per concern:
//!
//! - retrieval: [`mmr`](mod@mmr) (exact lazy-greedy MMR), [`index`] (the prepared [`MemoryIndex`]),
//!   [`kernels`] (the SIMD dot products both use);
//! - TPV geometry: [`edt`] (the exact distance transform of a floor [`Mask`]), [`keypoints`]
//!   (concentric keypoints on the floor, at a clearance from obstacles), [`geodesic`] (the
//!   shortest-path cost-to-go to a goal through passable floor);
//! - control: [`tracking`] (the PD tracker law and the closed loop), [`vehicles`] (unicycle and
//!   differential drive);
//! - [`error`]: the one error type, [`CoreError`], every fallible function returns.
//!
//! The pyo3 bindings live in `py/` behind the `python` feature (nothing outside it knows about
//! Python), so `cargo test` needs no interpreter.

pub mod edt;
pub mod error;
pub mod geodesic;
pub mod index;
pub mod kernels;
pub mod keypoints;
pub mod mmr;
pub mod tracking;
pub mod vehicles;

#[cfg(feature = "python")]
mod py;

pub use edt::{distance_transform, Mask};
pub use error::{CoreError, Result};
pub use geodesic::{geodesic_distance, GeodesicParams};
pub use index::{DType, MemoryIndex};
pub use keypoints::{concentric_keypoints, Keypoints, RingParams};
pub use mmr::{mmr, mmr_with_stats, Metric, Selection, Stats};
pub use tracking::{simulate, PathTracker, Run, TrackerGains};
pub use vehicles::{wrap_angle, DifferentialDrive, Unicycle, Vehicle};
