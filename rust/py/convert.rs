//! Argument conversion shared by the bindings: numpy arrays and Python numbers in, core types
//! out. Bad input is refused with a [`CoreError`] naming the argument, like the core's own
//! refusals; only errors raised by Python itself (numpy failing) pass through as they are.

use crate::error::CoreError;
use numpy::{
    IntoPyArray, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// A float32 view of a numpy array: borrowed when it already is C-contiguous float32, else an
/// owned converted copy.
enum F32Data<'py> {
    View1(PyReadonlyArray1<'py, f32>),
    View2(PyReadonlyArray2<'py, f32>),
    Owned(Vec<f32>),
}

/// A float32 array (1-D or 2-D) read in place where possible, with its shape.
pub(crate) struct F32Array<'py> {
    data: F32Data<'py>,
    pub(crate) shape: Vec<usize>,
}

impl F32Array<'_> {
    /// The values in row-major order.
    pub(crate) fn as_slice(&self) -> &[f32] {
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
pub(crate) fn f32_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &'static str,
    ndim: usize,
) -> PyResult<F32Array<'py>> {
    let arr =
        as_ndarray(obj).map_err(|_| CoreError::invalid(name, "must be an array of numbers"))?;
    if arr.ndim() != ndim {
        let want = if ndim == 2 {
            "a 2-D array (rows x dim)"
        } else {
            "a 1-D vector"
        };
        return Err(CoreError::invalid(
            name,
            format!(
                "must be {want}, got a {}-D array of shape {:?}",
                arr.ndim(),
                arr.shape()
            ),
        )
        .into());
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
        return Err(CoreError::invalid(
            name,
            format!(
                "dtype {} is not supported; pass float32 (float64 is converted to float32)",
                dtype.str()?
            ),
        )
        .into());
    };
    Ok(F32Array { data, shape })
}

/// Row indices as int64 from an integer array, a list of ints, or a boolean mask of `n` rows.
pub(crate) fn candidate_indices(obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vec<i64>> {
    let arr = as_ndarray(obj).map_err(|_| {
        CoreError::invalid(
            "candidates",
            "must be a 1-D array of row indices or a boolean mask",
        )
    })?;
    if arr.ndim() != 1 {
        return Err(CoreError::invalid(
            "candidates",
            format!("must be 1-D, got shape {:?}", arr.shape()),
        )
        .into());
    }
    let py = obj.py();
    let kind = arr.dtype().kind();
    let np = py.import("numpy")?;
    match kind {
        b'b' => {
            if arr.len() != n {
                return Err(CoreError::invalid(
                    "candidates",
                    format!(
                        "a boolean mask must have one entry per row ({n}), got {}",
                        arr.len()
                    ),
                )
                .into());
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
        _ => Err(CoreError::invalid(
            "candidates",
            format!(
                "must hold integer row indices or booleans, got dtype {}",
                arr.dtype().str()?
            ),
        )
        .into()),
    }
}

/// `k` from Python's int: at least 1.
pub(crate) fn check_k(k: i64) -> Result<usize, CoreError> {
    if k <= 0 {
        return Err(CoreError::invalid(
            "k",
            format!("must be at least 1, got {k}"),
        ));
    }
    Ok(k as usize)
}

/// A float64 array of exactly `shape` (`None` = any length) from any array-like of numbers.
pub(crate) fn f64_array(
    obj: &Bound<'_, PyAny>,
    name: &'static str,
    shape: [Option<usize>; 2],
) -> PyResult<Vec<f64>> {
    let np = obj.py().import("numpy")?;
    let arr = np
        .call_method1("asarray", (obj, "float64"))
        .map_err(|_| CoreError::invalid(name, "must be an array of numbers"))?;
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
        return Err(CoreError::invalid(
            name,
            format!("must have shape {}, got {:?}", want(shape), arr.shape()),
        )
        .into());
    }
    let ro: PyReadonlyArray2<f64> = arr.extract()?;
    Ok(ro.as_array().iter().copied().collect())
}

/// Two numbers `(x, y)` from any array-like holding exactly two.
pub(crate) fn two_floats(obj: &Bound<'_, PyAny>, name: &'static str) -> PyResult<[f64; 2]> {
    let bad = || CoreError::invalid(name, "must be two numbers (x, y)");
    let np = obj.py().import("numpy")?;
    let flat = np
        .call_method1("reshape", (obj, (1, -1)))
        .map_err(|_| bad())?;
    let v = f64_array(&flat, name, [Some(1), Some(2)]).map_err(|_| bad())?;
    Ok([v[0], v[1]])
}

/// A floor mask borrowed as bytes (non-zero = floor): uint8 / bool C-contiguous arrays are read
/// in place, anything else is compared with 0 by numpy first.
pub(crate) enum MaskData<'py> {
    U8(PyReadonlyArray2<'py, u8>),
    Bool(PyReadonlyArray2<'py, bool>),
}

impl MaskData<'_> {
    /// One byte per pixel, row-major, non-zero = floor.
    pub(crate) fn bytes(&self) -> &[u8] {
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

/// The floor mask argument as bytes with its `(height, width)`.
pub(crate) fn mask_bytes<'py>(obj: &Bound<'py, PyAny>) -> PyResult<(MaskData<'py>, usize, usize)> {
    let py = obj.py();
    let arr =
        as_ndarray(obj).map_err(|_| CoreError::invalid("floor_mask", "must be a 2-D array"))?;
    if arr.ndim() != 2 {
        return Err(CoreError::invalid(
            "floor_mask",
            format!(
                "must be a 2-D array (rows x columns), got shape {:?}",
                arr.shape()
            ),
        )
        .into());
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
        return Err(CoreError::invalid(
            "floor_mask",
            format!(
                "dtype {} is not supported; pass booleans or numbers (non-zero = floor)",
                dtype.str()?
            ),
        )
        .into());
    }
    let np = py.import("numpy")?;
    if kind == b'f'
        && np
            .call_method1("isnan", (&arr,))?
            .call_method0("any")?
            .is_truthy()?
    {
        return Err(CoreError::invalid("floor_mask", "contains NaN").into());
    }
    let nz = np.call_method1("ascontiguousarray", (arr.call_method1("__ne__", (0,))?,))?;
    Ok((MaskData::Bool(nz.extract()?), h, w))
}

/// Row-major pairs as a `[N, 2]` array.
pub(crate) fn pairs_array<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    v: &[[T; 2]],
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let flat: Vec<T> = v.iter().flatten().copied().collect();
    flat.into_pyarray(py).reshape([v.len(), 2])
}
