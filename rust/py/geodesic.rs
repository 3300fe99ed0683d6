//! Binding of the geodesic cost-to-go: `geodesic_distance` (see `crate::geodesic`).

use super::convert::{f64_array, mask_bytes, two_floats};
use crate::edt::Mask;
use crate::error::CoreError;
use crate::geodesic::{self, GeodesicParams};
use numpy::{IntoPyArray, PyArray2, PyArrayMethods};
use pyo3::prelude::*;

/// Shortest-path length from every pixel to the goal through passable floor; see
/// `select2plan.geodesic_distance` (the stub `_core.pyi` carries the full docstring).
#[pyfunction]
#[pyo3(signature = (floor_mask, goal_xy, *, clearance=0.0, floor_homography=None))]
pub(crate) fn geodesic_distance<'py>(
    py: Python<'py>,
    floor_mask: &Bound<'py, PyAny>,
    goal_xy: &Bound<'py, PyAny>,
    clearance: f64,
    floor_homography: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (bytes, h, w) = mask_bytes(floor_mask)?;
    let goal = two_floats(goal_xy, "goal_xy")?;
    let floor_homography = match floor_homography {
        None => None,
        Some(m) => {
            let v = f64_array(m, "floor_homography", [Some(3), Some(3)])?;
            let hm = <[f64; 9]>::try_from(v)
                .map_err(|_| CoreError::invalid("floor_homography", "must have shape [3, 3]"))?;
            Some(hm)
        }
    };
    let params = GeodesicParams {
        goal,
        clearance,
        floor_homography,
    };
    let bytes = bytes.bytes();
    let d = py.detach(|| {
        let mask = Mask::new(bytes, h, w)?;
        geodesic::geodesic_distance(&mask, &params)
    })?;
    d.into_pyarray(py).reshape([h, w])
}
