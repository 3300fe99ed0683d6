//! The pyo3 bindings, `select2plan._core` (behind the `python` feature): argument conversion, GIL
//! release and error mapping only; no logic lives here. One file per concern:
//!
//! - `convert`: numpy / argument conversion shared by the others;
//! - `mmr`: `mmr` and `MemoryIndex`;
//! - `geometry`: `concentric_keypoints` and `floor_clearance`;
//! - `geodesic`: `geodesic_distance`;
//! - `tracking`: `PathTracker`, `Unicycle` and `DifferentialDrive`.
//!
//! Every refusal is a [`CoreError`]; the one conversion below makes it
//! `select2plan.errors.InputError` (a `ValueError`) with the message `"<argument>: <what is
//! wrong>"`. The type stubs are `python/select2plan/_core.pyi` (checked by `mypy.stubtest` in
//! `tests/test_package.py`).

mod convert;
mod geodesic;
mod geometry;
mod mmr;
mod tracking;

use crate::error::CoreError;
use pyo3::prelude::*;

// `select2plan.errors.InputError`: a `ValueError` under the package's one exception root.
pyo3::import_exception!(select2plan.errors, InputError);

impl From<CoreError> for PyErr {
    fn from(e: CoreError) -> PyErr {
        InputError::new_err(e.to_string())
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(mmr::mmr, m)?)?;
    m.add_class::<mmr::PyMemoryIndex>()?;
    m.add_function(wrap_pyfunction!(geometry::concentric_keypoints, m)?)?;
    m.add_function(wrap_pyfunction!(geometry::floor_clearance, m)?)?;
    m.add_function(wrap_pyfunction!(geodesic::geodesic_distance, m)?)?;
    m.add_class::<tracking::PyPathTracker>()?;
    m.add_class::<tracking::PyUnicycle>()?;
    m.add_class::<tracking::PyDifferentialDrive>()?;
    Ok(())
}
