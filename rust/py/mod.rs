//! Thin pyo3 bindings: argument conversion, GIL release, error mapping. No logic lives here.

use crate::error::CoreError;
use crate::index::{DType, MemoryIndex};
use crate::mmr::{mmr as core_mmr, Metric, Selection};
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(mmr, m)?)?;
    m.add_class::<PyMemoryIndex>()?;
    Ok(())
}
