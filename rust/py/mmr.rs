//! Bindings of retrieval: `mmr` and `MemoryIndex` (see `crate::mmr`, `crate::index`).

use super::convert::{candidate_indices, check_k, f32_array};
use crate::error::CoreError;
use crate::index::{DType, MemoryIndex};
use crate::mmr::{mmr as core_mmr, Metric, Selection};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;

type Picks<'py> = (Bound<'py, PyArray1<i64>>, Bound<'py, PyArray1<f32>>);
type BatchPicks<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f32>>);

fn picks(py: Python<'_>, s: Selection) -> Picks<'_> {
    (s.indices.into_pyarray(py), s.scores.into_pyarray(py))
}

/// Exact greedy MMR; see `select2plan.mmr`.
#[pyfunction]
#[pyo3(signature = (embeddings, query, k, lambda_=0.5, *, candidates=None, metric="cosine"))]
pub(crate) fn mmr<'py>(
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
pub(crate) struct PyMemoryIndex {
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
            return Err(CoreError::invalid(
                "queries",
                format!(
                    "rows have dimension {}, the index has {}",
                    q.shape[1],
                    self.inner.dim()
                ),
            )
            .into());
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
