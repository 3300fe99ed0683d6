//! The vehicle models that close the tracker's loop in simulation: a unicycle integrated exactly
//! for constant commands, and a differential drive (a unicycle with wheel speed limits).
//!
//! Poses are `(x, y, theta)` in any planar frame, `theta = atan2(dy, dx)` in that frame, kept in
//! (-pi, pi].

use crate::error::{CoreError, Result};
use std::f64::consts::PI;

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w - 2.0 * PI
    } else {
        w
    }
}

/// A robot body the tracker can drive: a pose and a step under a constant `(v, omega)` command.
pub trait Vehicle {
    /// The pose `(x, y, theta)`.
    fn pose(&self) -> [f64; 3];
    /// Advances by `dt` under the command `(v, omega)` (as the body executes it).
    fn step(&mut self, v: f64, omega: f64, dt: f64) -> Result<()>;
}

/// A unicycle: pose `(x, y, theta)` driven by forward speed and turn rate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Unicycle {
    /// Position x.
    pub x: f64,
    /// Position y.
    pub y: f64,
    /// Heading, atan2(dy, dx) in the same frame, kept in (-pi, pi].
    pub theta: f64,
}

impl Unicycle {
    /// A unicycle at a finite pose.
    pub fn new(x: f64, y: f64, theta: f64) -> Result<Self> {
        for (name, v) in [("x", x), ("y", y), ("theta", theta)] {
            if !v.is_finite() {
                return Err(CoreError::invalid(name, format!("must be finite, got {v}")));
            }
        }
        Ok(Unicycle {
            x,
            y,
            theta: wrap_angle(theta),
        })
    }

    /// Advances by `dt` with constant `(v, omega)`, integrated exactly (an arc of a circle).
    pub fn step(&mut self, v: f64, omega: f64, dt: f64) -> Result<()> {
        for (name, val) in [("v", v), ("omega", omega)] {
            if !val.is_finite() {
                return Err(CoreError::invalid(
                    name,
                    format!("must be finite, got {val}"),
                ));
            }
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(CoreError::invalid("dt", format!("must be > 0, got {dt}")));
        }
        let th = self.theta;
        let dth = omega * dt;
        if dth.abs() < 1e-9 {
            // Straight-line limit (second-order in dth).
            let mid = th + 0.5 * dth;
            self.x += v * dt * mid.cos();
            self.y += v * dt * mid.sin();
        } else {
            let r = v / omega;
            self.x += r * ((th + dth).sin() - th.sin());
            self.y -= r * ((th + dth).cos() - th.cos());
        }
        self.theta = wrap_angle(th + dth);
        Ok(())
    }
}

/// A differential-drive robot: a unicycle whose wheel speeds are limited; commands beyond the
/// limit are scaled down together, which keeps the commanded curvature.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DifferentialDrive {
    /// The pose.
    pub body: Unicycle,
    /// Distance between the wheels.
    pub wheel_base: f64,
    /// Largest wheel rim speed.
    pub max_wheel_speed: f64,
}

impl DifferentialDrive {
    /// A robot at a finite pose with positive wheel base and wheel speed limit.
    pub fn new(x: f64, y: f64, theta: f64, wheel_base: f64, max_wheel_speed: f64) -> Result<Self> {
        if !(wheel_base.is_finite() && wheel_base > 0.0) {
            return Err(CoreError::invalid(
                "wheel_base",
                format!("must be > 0, got {wheel_base}"),
            ));
        }
        if !(max_wheel_speed.is_finite() && max_wheel_speed > 0.0) {
            return Err(CoreError::invalid(
                "max_wheel_speed",
                format!("must be > 0, got {max_wheel_speed}"),
            ));
        }
        Ok(DifferentialDrive {
            body: Unicycle::new(x, y, theta)?,
            wheel_base,
            max_wheel_speed,
        })
    }

    /// The (v, omega) actually executed for a command, after the wheel limits.
    pub fn limit(&self, v: f64, omega: f64) -> Result<(f64, f64)> {
        for (name, val) in [("v", v), ("omega", omega)] {
            if !val.is_finite() {
                return Err(CoreError::invalid(
                    name,
                    format!("must be finite, got {val}"),
                ));
            }
        }
        let left = v - 0.5 * omega * self.wheel_base;
        let right = v + 0.5 * omega * self.wheel_base;
        let peak = left.abs().max(right.abs());
        let s = if peak > self.max_wheel_speed {
            self.max_wheel_speed / peak
        } else {
            1.0
        };
        Ok((v * s, omega * s))
    }

    /// Advances by `dt` with the wheel-limited command.
    pub fn step(&mut self, v: f64, omega: f64, dt: f64) -> Result<()> {
        let (v, omega) = self.limit(v, omega)?;
        self.body.step(v, omega, dt)
    }
}

impl Vehicle for Unicycle {
    fn pose(&self) -> [f64; 3] {
        [self.x, self.y, self.theta]
    }
    fn step(&mut self, v: f64, omega: f64, dt: f64) -> Result<()> {
        Unicycle::step(self, v, omega, dt)
    }
}

impl Vehicle for DifferentialDrive {
    fn pose(&self) -> [f64; 3] {
        self.body.pose()
    }
    fn step(&mut self, v: f64, omega: f64, dt: f64) -> Result<()> {
        DifferentialDrive::step(self, v, omega, dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_is_half_open() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn unicycle_arc_is_exact() {
        // A full circle of radius 1 returns to the start.
        let mut u = Unicycle::new(0.0, 0.0, 0.0).unwrap();
        for _ in 0..100 {
            u.step(1.0, 1.0, 2.0 * PI / 100.0).unwrap();
        }
        assert!(u.x.abs() < 1e-9 && u.y.abs() < 1e-9, "{u:?}");
    }

    #[test]
    fn wheel_limits_keep_curvature() {
        let d = DifferentialDrive::new(0.0, 0.0, 0.0, 0.5, 1.0).unwrap();
        let (v, w) = d.limit(2.0, 4.0).unwrap();
        assert!((w / v - 2.0).abs() < 1e-12, "curvature changed: {v} {w}");
        let (l, r) = (v - 0.25 * w, v + 0.25 * w);
        assert!((l.abs().max(r.abs()) - 1.0).abs() < 1e-12);
        assert_eq!(d.limit(0.2, 0.4).unwrap(), (0.2, 0.4));
        assert_eq!(d.limit(f64::NAN, 0.0).unwrap_err().arg(), "v");
    }
}
