//! Bindings of the TPV geometry: `concentric_keypoints` and `floor_clearance` (see
//! `crate::keypoints`, `crate::edt`).

use super::convert::{f64_array, mask_bytes, pairs_array, two_floats};
use crate::edt::{self, Mask};
use crate::keypoints::{self, RingParams};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;

type KeypointArrays<'py> = (
    Bound<'py, PyArray1<i32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<i32>>,
    Bound<'py, PyArray1<f32>>,
    Option<Bound<'py, PyArray2<f32>>>,
);

/// Concentric keypoints; see `select2plan.concentric_keypoints`. Returns the raw arrays
/// (labels, xy, ring, angle, floor_xy or None).
#[pyfunction]
#[pyo3(signature = (floor_mask, center, *, ring_spacing, point_spacing=None, max_radius=None,
                    clearance=0.0, start_angle=0.0, floor_homography=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn concentric_keypoints<'py>(
    py: Python<'py>,
    floor_mask: &Bound<'py, PyAny>,
    center: &Bound<'py, PyAny>,
    ring_spacing: f64,
    point_spacing: Option<f64>,
    max_radius: Option<f64>,
    clearance: f64,
    start_angle: f64,
    floor_homography: Option<&Bound<'py, PyAny>>,
) -> PyResult<KeypointArrays<'py>> {
    let (bytes, h, w) = mask_bytes(floor_mask)?;
    let center = two_floats(center, "center")?;
    let floor_homography = floor_homography
        .map(|m| {
            f64_array(m, "floor_homography", [Some(3), Some(3)])
                .map(|v| <[f64; 9]>::try_from(v).expect("checked 3x3"))
        })
        .transpose()?;
    let params = RingParams {
        center,
        ring_spacing,
        point_spacing,
        max_radius,
        clearance,
        start_angle,
        floor_homography,
    };
    let bytes = bytes.bytes();
    let kp = py.detach(|| {
        let mask = Mask::new(bytes, h, w)?;
        keypoints::concentric_keypoints(&mask, &params)
    })?;
    let n = kp.xy.len();
    let labels: Vec<i32> = (1..=n as i32).collect();
    let floor_xy = kp.floor_xy.map(|v| pairs_array(py, &v)).transpose()?;
    Ok((
        labels.into_pyarray(py),
        pairs_array(py, &kp.xy)?,
        kp.ring.into_pyarray(py),
        kp.angle.into_pyarray(py),
        floor_xy,
    ))
}

/// Exact Euclidean distance (pixels) from each pixel to the nearest non-floor pixel.
#[pyfunction]
pub(crate) fn floor_clearance<'py>(
    py: Python<'py>,
    floor_mask: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (bytes, h, w) = mask_bytes(floor_mask)?;
    let bytes = bytes.bytes();
    let d = py.detach(|| Mask::new(bytes, h, w).map(|m| edt::distance_transform(&m)))?;
    d.into_pyarray(py).reshape([h, w])
}
