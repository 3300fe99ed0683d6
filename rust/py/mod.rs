//! Thin pyo3 bindings: argument conversion, GIL release, error mapping. No logic lives here.

use crate::error::CoreError;
use crate::index::{DType, MemoryIndex};
use crate::keypoints::{self, Mask, RingParams};
use crate::mmr::{mmr as core_mmr, Metric, Selection};
use crate::tracking::{self, DifferentialDrive, PathTracker, TrackerGains, Unicycle};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray1,
    PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

impl From<CoreError> for PyErr {
    fn from(e: CoreError) -> PyErr {
        PyValueError::new_err(e.to_string())
    }
}

/// A float32 view of a numpy array: borrowed when it already is C-contiguous float32, else an
/// owned converted copy.
enum F32Data<'py> {
    View1(PyReadonlyArray1<'py, f32>),
    View2(PyReadonlyArray2<'py, f32>),
    Owned(Vec<f32>),
}

struct F32Array<'py> {
    data: F32Data<'py>,
    shape: Vec<usize>,
}

impl F32Array<'_> {
    fn as_slice(&self) -> &[f32] {
        match &self.data {
            // C-contiguity was checked on construction.
            F32Data::View1(a) => a.as_slice().expect("contiguous"),
            F32Data::View2(a) => a.as_slice().expect("contiguous"),
            F32Data::Owned(v) => v,
        }
    }
}

/// `np.asarray(obj)` unless it already is an ndarray.
fn as_ndarray<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyUntypedArray>> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return Ok(a.clone());
    }
    let np = obj.py().import("numpy")?;
    let arr = np.call_method1("asarray", (obj,))?;
    Ok(arr.cast_into::<PyUntypedArray>()?)
}

/// Converts `obj` to float32 with `ndim` dimensions; float64 is converted, other dtypes refused.
fn f32_array<'py>(obj: &Bound<'py, PyAny>, name: &str, ndim: usize) -> PyResult<F32Array<'py>> {
    let arr = as_ndarray(obj)
        .map_err(|_| PyValueError::new_err(format!("{name}: must be an array of numbers")))?;
    if arr.ndim() != ndim {
        let want = if ndim == 2 {
            "a 2-D array (rows x dim)"
        } else {
            "a 1-D vector"
        };
        return Err(PyValueError::new_err(format!(
            "{name}: must be {want}, got a {}-D array of shape {:?}",
            arr.ndim(),
            arr.shape()
        )));
    }
    let shape = arr.shape().to_vec();
    let py = obj.py();
    let dtype = arr.dtype();
    let data = if dtype.is_equiv_to(&numpy::dtype::<f32>(py)) {
        if ndim == 1 {
            let ro: PyReadonlyArray1<f32> = arr.extract()?;
            if arr.is_c_contiguous() {
                F32Data::View1(ro)
            } else {
                F32Data::Owned(ro.as_array().iter().copied().collect())
            }
        } else {
            let ro: PyReadonlyArray2<f32> = arr.extract()?;
            // `as_slice` also accepts Fortran order; the core needs row-major.
            if arr.is_c_contiguous() {
                F32Data::View2(ro)
            } else {
                // Non-contiguous (a slice, a transpose): one row-major copy.
                F32Data::Owned(ro.as_array().iter().copied().collect())
            }
        }
    } else if dtype.is_equiv_to(&numpy::dtype::<f64>(py)) {
        // float64 is computed in float32, like every other input.
        let v: Vec<f32> = if ndim == 1 {
            let ro: PyReadonlyArray1<f64> = arr.extract()?;
            ro.as_array().iter().map(|&x| x as f32).collect()
        } else {
            let ro: PyReadonlyArray2<f64> = arr.extract()?;
            ro.as_array().iter().map(|&x| x as f32).collect()
        };
        F32Data::Owned(v)
    } else {
        return Err(PyValueError::new_err(format!(
            "{name}: dtype {} is not supported; pass float32 (float64 is converted to float32)",
            dtype.str()?
        )));
    };
    Ok(F32Array { data, shape })
}

/// Row indices as int64 from an integer array, a list of ints, or a boolean mask of `n` rows.
fn candidate_indices(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<i64>> {
    let arr = as_ndarray(obj).map_err(|_| {
        PyValueError::new_err("candidates: must be a 1-D array of row indices or a boolean mask")
    })?;
    if arr.ndim() != 1 {
        return Err(PyValueError::new_err(format!(
            "candidates: must be 1-D, got shape {:?}",
            arr.shape()
        )));
    }
    let py = obj.py();
    let kind = arr.dtype().kind();
    let np = py.import("numpy")?;
    match kind {
        b'b' => {
            if arr.len() != n {
                return Err(PyValueError::new_err(format!(
                    "candidates: a boolean mask must have one entry per row ({n}), got {}",
                    arr.len()
                )));
            }
            let idx = np.call_method1("flatnonzero", (&arr,))?;
            let idx = idx.call_method1("astype", ("int64",))?;
            let ro: PyReadonlyArray1<i64> = idx.extract()?;
            Ok(ro.as_array().to_vec())
        }
        b'i' | b'u' => {
            let idx = arr.call_method1("astype", ("int64",))?;
            let ro: PyReadonlyArray1<i64> = idx.extract()?;
            Ok(ro.as_array().to_vec())
        }
        // An empty Python list arrives as float64.
        _ if arr.len() == 0 => Ok(Vec::new()),
        _ => Err(PyValueError::new_err(format!(
            "candidates: must hold integer row indices or booleans, got dtype {}",
            arr.dtype().str()?
        ))),
    }
}

fn check_k(k: i64) -> PyResult<usize> {
    if k <= 0 {
        return Err(PyValueError::new_err(format!(
            "k: must be at least 1, got {k}"
        )));
    }
    Ok(k as usize)
}

type Picks<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<f32>>);
type BatchPicks<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f32>>);

fn picks(py: Python<'_>, s: Selection) -> Picks<'_> {
    (s.indices.into_pyarray(py), s.scores.into_pyarray(py))
}

/// Exact greedy MMR; see `select2plan.mmr`.
#[pyfunction]
#[pyo3(signature = (embeddings, query, k, lambda_=0.5, *, candidates=None, metric="cosine"))]
fn mmr<'py>(
    py: Python<'py>,
    embeddings: &Bound<'py, PyAny>,
    query: &Bound<'py, PyAny>,
    k: i64,
    lambda_: f64,
    candidates: Option<&Bound<'py, PyAny>>,
    metric: &str,
) -> PyResult<Picks<'py>> {
    let metric = Metric::parse(metric)?;
    let e = f32_array(embeddings, "embeddings", 2)?;
    let q = f32_array(query, "query", 1)?;
    let k = check_k(k)?;
    let (n, dim) = (e.shape[0], e.shape[1]);
    let cands = candidates.map(|c| candidate_indices(c, n)).transpose()?;
    let (es, qs) = (e.as_slice(), q.as_slice());
    let lambda = lambda_ as f32;
    let sel = py.detach(|| core_mmr(es, n, dim, qs, k, lambda, cands.as_deref(), metric))?;
    Ok(picks(py, sel))
}

/// A prepared copy of a memory for repeated exact MMR and top-k queries.
#[pyclass(name = "MemoryIndex", module = "select2plan._core", frozen)]
struct PyMemoryIndex {
    inner: MemoryIndex,
}

#[pymethods]
impl PyMemoryIndex {
    #[new]
    #[pyo3(signature = (embeddings, *, metric="cosine", dtype="float32"))]
    fn new(
        py: Python<'_>,
        embeddings: &Bound<'_, PyAny>,
        metric: &str,
        dtype: &str,
    ) -> PyResult<Self> {
        let metric = Metric::parse(metric)?;
        let dtype = DType::parse(dtype)?;
        let e = f32_array(embeddings, "embeddings", 2)?;
        let (n, dim) = (e.shape[0], e.shape[1]);
        let es = e.as_slice();
        let inner = py.detach(|| MemoryIndex::new(es, n, dim, metric, dtype))?;
        Ok(PyMemoryIndex { inner })
    }

    /// Exact greedy MMR over the index.
    #[pyo3(signature = (query, k, lambda_=0.5, *, candidates=None))]
    fn mmr<'py>(
        &self,
        py: Python<'py>,
        query: &Bound<'py, PyAny>,
        k: i64,
        lambda_: f64,
        candidates: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Picks<'py>> {
        let q = f32_array(query, "query", 1)?;
        let k = check_k(k)?;
        let cands = candidates
            .map(|c| candidate_indices(c, self.inner.len()))
            .transpose()?;
        let qs = q.as_slice();
        let lambda = lambda_ as f32;
        let sel = py.detach(|| self.inner.mmr(qs, k, lambda, cands.as_deref()))?;
        Ok(picks(py, sel))
    }

    /// Plain top-k by relevance (ties to the lowest index).
    #[pyo3(signature = (query, k, *, candidates=None))]
    fn search<'py>(
        &self,
        py: Python<'py>,
        query: &Bound<'py, PyAny>,
        k: i64,
        candidates: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Picks<'py>> {
        self.mmr(py, query, k, 1.0, candidates)
    }

    /// One MMR per row of `queries` ([B, dim]); returns ([B, k'], [B, k']).
    #[pyo3(signature = (queries, k, lambda_=0.5))]
    fn mmr_batch<'py>(
        &self,
        py: Python<'py>,
        queries: &Bound<'py, PyAny>,
        k: i64,
        lambda_: f64,
    ) -> PyResult<BatchPicks<'py>> {
        let q = f32_array(queries, "queries", 2)?;
        let k = check_k(k)?;
        let b = q.shape[0];
        if q.shape[1] != self.inner.dim() {
            return Err(PyValueError::new_err(format!(
                "queries: rows have dimension {}, the index has {}",
                q.shape[1],
                self.inner.dim()
            )));
        }
        let qs = q.as_slice();
        let lambda = lambda_ as f32;
        let sels = py.detach(|| self.inner.mmr_batch(qs, b, k, lambda))?;
        let kk = k.min(self.inner.len());
        let mut idx = Vec::with_capacity(b * kk);
        let mut sc = Vec::with_capacity(b * kk);
        for s in sels {
            idx.extend(s.indices);
            sc.extend(s.scores);
        }
        let idx = idx.into_pyarray(py).reshape([b, kk])?;
        let sc = sc.into_pyarray(py).reshape([b, kk])?;
        Ok((idx, sc))
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// Row dimension.
    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    /// `"cosine"` or `"dot"`.
    #[getter]
    fn metric(&self) -> &'static str {
        self.inner.metric().name()
    }

    /// `"float32"` or `"float16"`.
    #[getter]
    fn dtype(&self) -> &'static str {
        self.inner.dtype().name()
    }

    /// Bytes held by the index (rows and sketches).
    #[getter]
    fn nbytes(&self) -> usize {
        self.inner.nbytes()
    }

    fn __repr__(&self) -> String {
        format!("{:?}", self.inner)
    }
}

/// A float64 array of exactly `shape` (`None` = any length) from any array-like of numbers.
fn f64_array(obj: &Bound<'_, PyAny>, name: &str, shape: [Option<usize>; 2]) -> PyResult<Vec<f64>> {
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj, "float64"))
        .map_err(|_| PyValueError::new_err(format!("{name}: must be an array of numbers")))?;
    let arr = arr.cast_into::<PyUntypedArray>()?;
    let want = |s: [Option<usize>; 2]| {
        let f = |d: Option<usize>| d.map_or("N".to_string(), |v| v.to_string());
        format!("[{}, {}]", f(s[0]), f(s[1]))
    };
    let ok = arr.ndim() == 2
        && shape
            .iter()
            .zip(arr.shape())
            .all(|(w, &got)| w.is_none_or(|w| w == got));
    if !ok {
        return Err(PyValueError::new_err(format!(
            "{name}: must have shape {}, got {:?}",
            want(shape),
            arr.shape()
        )));
    }
    let ro: PyReadonlyArray2<f64> = arr.extract()?;
    Ok(ro.as_array().iter().copied().collect())
}

/// A floor mask borrowed as bytes (non-zero = floor): uint8 / bool C-contiguous arrays are read
/// in place, anything else is compared with 0 by numpy first.
enum MaskData<'py> {
    U8(PyReadonlyArray2<'py, u8>),
    Bool(PyReadonlyArray2<'py, bool>),
}

impl MaskData<'_> {
    fn bytes(&self) -> &[u8] {
        match self {
            MaskData::U8(a) => a.as_slice().expect("contiguous"),
            MaskData::Bool(a) => {
                let b = a.as_slice().expect("contiguous");
                // SAFETY: numpy booleans are one byte holding 0 or 1, as Rust's `bool`.
                unsafe { std::slice::from_raw_parts(b.as_ptr() as *const u8, b.len()) }
            }
        }
    }
}

fn mask_bytes<'py>(obj: &Bound<'py, PyAny>) -> PyResult<(MaskData<'py>, usize, usize)> {
    let py = obj.py();
    let arr =
        as_ndarray(obj).map_err(|_| PyValueError::new_err("floor_mask: must be a 2-D array"))?;
    if arr.ndim() != 2 {
        return Err(PyValueError::new_err(format!(
            "floor_mask: must be a 2-D array (rows x columns), got shape {:?}",
            arr.shape()
        )));
    }
    let (h, w) = (arr.shape()[0], arr.shape()[1]);
    let dtype = arr.dtype();
    if arr.is_c_contiguous() && dtype.is_equiv_to(&numpy::dtype::<u8>(py)) {
        return Ok((MaskData::U8(arr.extract()?), h, w));
    }
    if arr.is_c_contiguous() && dtype.is_equiv_to(&numpy::dtype::<bool>(py)) {
        return Ok((MaskData::Bool(arr.extract()?), h, w));
    }
    let kind = dtype.kind();
    if !matches!(kind, b'b' | b'i' | b'u' | b'f') {
        return Err(PyValueError::new_err(format!(
            "floor_mask: dtype {} is not supported; pass booleans or numbers (non-zero = floor)",
            dtype.str()?
        )));
    }
    let np = py.import("numpy")?;
    if kind == b'f'
        && np
            .call_method1("isnan", (&arr,))?
            .call_method0("any")?
            .is_truthy()?
    {
        return Err(PyValueError::new_err("floor_mask: contains NaN"));
    }
    let nz = np.call_method1("ascontiguousarray", (arr.call_method1("__ne__", (0,))?,))?;
    Ok((MaskData::Bool(nz.extract()?), h, w))
}

fn two_floats(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; 2]> {
    let bad = || PyValueError::new_err(format!("{name}: must be two numbers (x, y)"));
    let np = obj.py().import("numpy")?;
    let flat = np
        .call_method1("reshape", (obj, (1, -1)))
        .map_err(|_| bad())?;
    let v = f64_array(&flat, name, [Some(1), Some(2)]).map_err(|_| bad())?;
    Ok([v[0], v[1]])
}

type KeypointArrays<'py> = (
    Bound<'py, PyArray1<i32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<i32>>,
    Bound<'py, PyArray1<f32>>,
    Option<Bound<'py, PyArray2<f32>>>,
);

fn xy_array(py: Python<'_>, v: Vec<[f32; 2]>) -> PyResult<Bound<'_, PyArray2<f32>>> {
    let n = v.len();
    let flat: Vec<f32> = v.into_iter().flatten().collect();
    flat.into_pyarray(py).reshape([n, 2])
}

/// Concentric keypoints; see `select2plan.concentric_keypoints`. Returns the raw arrays
/// (labels, xy, ring, angle, floor_xy or None).
#[pyfunction]
#[pyo3(signature = (floor_mask, center, *, ring_spacing, point_spacing=None, max_radius=None,
                    clearance=0.0, start_angle=0.0, floor_homography=None))]
#[allow(clippy::too_many_arguments)]
fn concentric_keypoints<'py>(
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
                .map(|v| <[f64; 9]>::try_from(v).expect("3x3"))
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
    let floor_xy = kp.floor_xy.map(|v| xy_array(py, v)).transpose()?;
    Ok((
        labels.into_pyarray(py),
        xy_array(py, kp.xy)?,
        kp.ring.into_pyarray(py),
        kp.angle.into_pyarray(py),
        floor_xy,
    ))
}

/// Exact Euclidean distance (pixels) from each pixel to the nearest non-floor pixel.
#[pyfunction]
fn floor_clearance<'py>(
    py: Python<'py>,
    floor_mask: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let (bytes, h, w) = mask_bytes(floor_mask)?;
    let bytes = bytes.bytes();
    let d = py.detach(|| Mask::new(bytes, h, w).map(|m| keypoints::distance_transform(&m)))?;
    d.into_pyarray(py).reshape([h, w])
}

fn waypoints_of(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 2]>> {
    let v = f64_array(obj, "waypoints", [None, Some(2)])?;
    Ok(v.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}

type SimRun<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>, bool);

/// PD path tracker on cross-track and heading error; see `select2plan.PathTracker`.
#[pyclass(name = "PathTracker", module = "select2plan._core")]
struct PyPathTracker {
    inner: PathTracker,
}

#[pymethods]
impl PyPathTracker {
    #[new]
    #[pyo3(signature = (waypoints, *, kp=None, kd=None, k_heading=None, v_max=None,
                        omega_max=None, goal_tolerance=None, slow_radius=None, min_speed=None,
                        align_angle=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        waypoints: &Bound<'_, PyAny>,
        kp: Option<f64>,
        kd: Option<f64>,
        k_heading: Option<f64>,
        v_max: Option<f64>,
        omega_max: Option<f64>,
        goal_tolerance: Option<f64>,
        slow_radius: Option<f64>,
        min_speed: Option<f64>,
        align_angle: Option<f64>,
    ) -> PyResult<Self> {
        let d = TrackerGains::default();
        let gains = TrackerGains {
            kp: kp.unwrap_or(d.kp),
            kd: kd.unwrap_or(d.kd),
            k_heading: k_heading.unwrap_or(d.k_heading),
            v_max: v_max.unwrap_or(d.v_max),
            omega_max: omega_max.unwrap_or(d.omega_max),
            goal_tolerance: goal_tolerance.unwrap_or(d.goal_tolerance),
            slow_radius: slow_radius.unwrap_or(d.slow_radius),
            min_speed: min_speed.unwrap_or(d.min_speed),
            align_angle: align_angle.unwrap_or(d.align_angle),
        };
        let wp = waypoints_of(waypoints)?;
        Ok(PyPathTracker {
            inner: PathTracker::new(&wp, gains)?,
        })
    }

    /// One control step from pose (x, y, theta) over dt: returns (v, omega).
    fn step(&mut self, x: f64, y: f64, theta: f64, dt: f64) -> PyResult<(f64, f64)> {
        Ok(self.inner.step(x, y, theta, dt)?)
    }

    /// Replaces the path (a re-plan); the next step starts it from the robot's pose.
    fn reset(&mut self, waypoints: &Bound<'_, PyAny>) -> PyResult<()> {
        let wp = waypoints_of(waypoints)?;
        Ok(self.inner.reset(&wp)?)
    }

    /// Closed loop in Rust: drive a unicycle (or a differential drive given both wheel
    /// arguments) from `start` (x, y, theta) until done or `max_steps`.
    #[pyo3(signature = (start, *, dt, max_steps=10_000, wheel_base=None, max_wheel_speed=None))]
    fn simulate<'py>(
        &mut self,
        py: Python<'py>,
        start: (f64, f64, f64),
        dt: f64,
        max_steps: usize,
        wheel_base: Option<f64>,
        max_wheel_speed: Option<f64>,
    ) -> PyResult<SimRun<'py>> {
        let wheels = match (wheel_base, max_wheel_speed) {
            (Some(b), Some(s)) => Some((b, s)),
            (None, None) => None,
            _ => {
                return Err(PyValueError::new_err(
                    "wheel_base: give both wheel_base and max_wheel_speed, or neither",
                ))
            }
        };
        let inner = &mut self.inner;
        let run = py.detach(|| {
            tracking::simulate(inner, [start.0, start.1, start.2], dt, max_steps, wheels)
        })?;
        let t = run.poses.len();
        let poses: Vec<f64> = run.poses.into_iter().flatten().collect();
        Ok((
            poses.into_pyarray(py).reshape([t, 3])?,
            run.cross_track.into_pyarray(py),
            run.done,
        ))
    }

    /// The waypoints being tracked, float64 [N, 2].
    #[getter]
    fn waypoints<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let wp = self.inner.waypoints();
        let flat: Vec<f64> = wp.iter().flatten().copied().collect();
        flat.into_pyarray(py).reshape([wp.len(), 2])
    }
    #[getter]
    fn cross_track_error(&self) -> f64 {
        self.inner.cross_track_error()
    }
    #[getter]
    fn heading_error(&self) -> f64 {
        self.inner.heading_error()
    }
    #[getter]
    fn waypoints_reached(&self) -> usize {
        self.inner.waypoints_reached()
    }
    #[getter]
    fn done(&self) -> bool {
        self.inner.done()
    }
    #[getter]
    fn segment(&self) -> usize {
        self.inner.segment()
    }
    /// The gains as a dict.
    #[getter]
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let g = self.inner.gains();
        let d = pyo3::types::PyDict::new(py);
        for (k, v) in [
            ("kp", g.kp),
            ("kd", g.kd),
            ("k_heading", g.k_heading),
            ("v_max", g.v_max),
            ("omega_max", g.omega_max),
            ("goal_tolerance", g.goal_tolerance),
            ("slow_radius", g.slow_radius),
            ("min_speed", g.min_speed),
            ("align_angle", g.align_angle),
        ] {
            d.set_item(k, v)?;
        }
        Ok(d)
    }
    fn __repr__(&self) -> String {
        format!(
            "PathTracker({} waypoints, reached {}, done {})",
            self.inner.waypoints().len(),
            self.inner.waypoints_reached(),
            self.inner.done()
        )
    }
}

/// A unicycle (x, y, theta) integrated exactly for constant (v, omega).
#[pyclass(name = "Unicycle", module = "select2plan._core")]
struct PyUnicycle {
    inner: Unicycle,
}

#[pymethods]
impl PyUnicycle {
    #[new]
    #[pyo3(signature = (x=0.0, y=0.0, theta=0.0))]
    fn new(x: f64, y: f64, theta: f64) -> PyResult<Self> {
        Ok(PyUnicycle {
            inner: Unicycle::new(x, y, theta)?,
        })
    }
    /// Advance by dt with constant (v, omega).
    fn step(&mut self, v: f64, omega: f64, dt: f64) -> PyResult<()> {
        Ok(self.inner.step(v, omega, dt)?)
    }
    #[getter]
    fn x(&self) -> f64 {
        self.inner.x
    }
    #[getter]
    fn y(&self) -> f64 {
        self.inner.y
    }
    #[getter]
    fn theta(&self) -> f64 {
        self.inner.theta
    }
    /// (x, y, theta).
    #[getter]
    fn pose(&self) -> (f64, f64, f64) {
        (self.inner.x, self.inner.y, self.inner.theta)
    }
    fn __repr__(&self) -> String {
        format!(
            "Unicycle(x={}, y={}, theta={})",
            self.inner.x, self.inner.y, self.inner.theta
        )
    }
}

/// A differential-drive robot: a unicycle with wheel speed limits (curvature kept).
#[pyclass(name = "DifferentialDrive", module = "select2plan._core")]
struct PyDifferentialDrive {
    inner: DifferentialDrive,
}

#[pymethods]
impl PyDifferentialDrive {
    #[new]
    #[pyo3(signature = (x=0.0, y=0.0, theta=0.0, *, wheel_base, max_wheel_speed))]
    fn new(x: f64, y: f64, theta: f64, wheel_base: f64, max_wheel_speed: f64) -> PyResult<Self> {
        Ok(PyDifferentialDrive {
            inner: DifferentialDrive::new(x, y, theta, wheel_base, max_wheel_speed)?,
        })
    }
    /// Advance by dt with the wheel-limited command.
    fn step(&mut self, v: f64, omega: f64, dt: f64) -> PyResult<()> {
        Ok(self.inner.step(v, omega, dt)?)
    }
    /// The (v, omega) executed for a command after the wheel limits.
    fn limit(&self, v: f64, omega: f64) -> PyResult<(f64, f64)> {
        Ok(self.inner.limit(v, omega)?)
    }
    #[getter]
    fn x(&self) -> f64 {
        self.inner.body.x
    }
    #[getter]
    fn y(&self) -> f64 {
        self.inner.body.y
    }
    #[getter]
    fn theta(&self) -> f64 {
        self.inner.body.theta
    }
    /// (x, y, theta).
    #[getter]
    fn pose(&self) -> (f64, f64, f64) {
        (self.inner.body.x, self.inner.body.y, self.inner.body.theta)
    }
    #[getter]
    fn wheel_base(&self) -> f64 {
        self.inner.wheel_base
    }
    #[getter]
    fn max_wheel_speed(&self) -> f64 {
        self.inner.max_wheel_speed
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(mmr, m)?)?;
    m.add_class::<PyMemoryIndex>()?;
    m.add_function(wrap_pyfunction!(concentric_keypoints, m)?)?;
    m.add_function(wrap_pyfunction!(floor_clearance, m)?)?;
    m.add_class::<PyPathTracker>()?;
    m.add_class::<PyUnicycle>()?;
    m.add_class::<PyDifferentialDrive>()?;
    Ok(())
}
