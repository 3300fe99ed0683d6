//! Bindings of control: `PathTracker` (see `crate::tracking`), `Unicycle` and
//! `DifferentialDrive` (see `crate::vehicles`).

use super::convert::{f64_array, pairs_array};
use crate::error::CoreError;
use crate::tracking::{self, PathTracker, TrackerGains};
use crate::vehicles::{DifferentialDrive, Unicycle};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The `waypoints` argument: `[N, 2]` numbers (N >= 1 is the core's check).
fn waypoints_of(obj: &Bound<'_, PyAny>) -> PyResult<Vec<[f64; 2]>> {
    let v = f64_array(obj, "waypoints", [None, Some(2)])?;
    Ok(v.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}

type SimRun<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>, bool);

/// PD path tracker on cross-track and heading error; see `select2plan.PathTracker`.
#[pyclass(name = "PathTracker", module = "select2plan._core")]
pub(crate) struct PyPathTracker {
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
                return Err(CoreError::invalid(
                    "wheel_base",
                    "give both wheel_base and max_wheel_speed, or neither",
                )
                .into())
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
        pairs_array(py, self.inner.waypoints())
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
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let g = self.inner.gains();
        let d = PyDict::new(py);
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
pub(crate) struct PyUnicycle {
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
pub(crate) struct PyDifferentialDrive {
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
