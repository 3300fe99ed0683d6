//! Piecewise-linear path tracking for the TPV robot: the control law, and the closed loop that
//! drives one of the vehicle models of [`crate::vehicles`] with it.
//!
//! Control law: PD on the signed cross-track error plus a proportional term on the heading
//! error, as in the visual-servoing controller the paper uses (L. Robinson, D. De Martini,
//! M. Gadd, P. Newman, "Visual Servoing on Wheels: Robust Robot Orientation Estimation in
//! Remote Viewpoint Control", IROS 2023; cross-track/heading formulation as in Thrun et al.,
//! "Stanley: The Robot that Won the DARPA Grand Challenge", J. Field Robotics 2006):
//!
//! `omega = k_heading * e_theta - kp * e_ct - kd * d(e_ct)/dt`, saturated to `omega_max`
//! (the derivative term is zero on the first step of each segment), i.e. `k_heading` times the
//! error to the *aim*, the path direction turned toward the path by
//! `(kp * e_ct + kd * d(e_ct)/dt) / k_heading`, that turn limited to [`MAX_INTERCEPT`] (a robot
//! far off the path drives to it at 60 degrees, not beyond);
//! `v = v_max * max(0, 1 - min(|e_theta|, |e_aim|) / align_angle) * approach`, so the robot turns
//! in place when misaligned by more than `align_angle` with both the path and the aim (with the
//! path alone, a robot off the path facing the aim, where the two terms of omega cancel, stood
//! still for good); `approach` ramps down over `slow_radius` before the goal (to `min_speed`)
//! and before a corner (to the speed its turn allows).
//!
//! The default gains were tuned on random piecewise paths (turns up to 120 degrees, start
//! heading errors up to 60) in floor metres; `tests/test_tracking.py` compares them with pure
//! pursuit on such paths.
//!
//! Frame-agnostic: any planar frame (image pixels with y down, or floor metres) works as long as
//! the heading is `atan2(dy, dx)` in the same frame. A positive cross-track error means the
//! robot is on the positive-rotation side of the path direction.

use crate::error::{CoreError, Result};
use crate::vehicles::{wrap_angle, DifferentialDrive, Unicycle, Vehicle};

/// The largest angle (rad) between the path direction and the heading the cross-track term
/// aims the robot at: a robot far off the path drives to it at this angle, not beyond.
pub const MAX_INTERCEPT: f64 = std::f64::consts::FRAC_PI_3;

/// Gains and limits of [`PathTracker`]; the defaults are tuned for floor metres and seconds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerGains {
    /// Cross-track proportional gain (rad/s per unit of error).
    pub kp: f64,
    /// Cross-track derivative gain (rad per unit of error).
    pub kd: f64,
    /// Heading proportional gain (1/s).
    pub k_heading: f64,
    /// Largest forward speed (units/s).
    pub v_max: f64,
    /// Largest turn rate (rad/s).
    pub omega_max: f64,
    /// Distance to the last waypoint at which the path is done (units).
    pub goal_tolerance: f64,
    /// Distance to the last waypoint below which the speed ramps down (units).
    pub slow_radius: f64,
    /// Smallest fraction of `v_max` while aligned and approaching the goal.
    pub min_speed: f64,
    /// Heading error (rad) at which the forward speed reaches zero (turn in place beyond).
    pub align_angle: f64,
}

impl Default for TrackerGains {
    fn default() -> Self {
        TrackerGains {
            kp: 30.0,
            kd: 1.0,
            k_heading: 6.0,
            v_max: 0.5,
            omega_max: 2.0,
            goal_tolerance: 0.05,
            slow_radius: 0.4,
            min_speed: 0.15,
            align_angle: 0.6,
        }
    }
}

impl TrackerGains {
    /// Refuses non-finite or negative gains and non-positive limits, naming the field.
    pub fn validate(&self) -> Result<()> {
        let nonneg = [
            ("kp", self.kp),
            ("kd", self.kd),
            ("k_heading", self.k_heading),
        ];
        for (name, v) in nonneg {
            if !v.is_finite() || v < 0.0 {
                return Err(CoreError::invalid(
                    name,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        let pos = [
            ("v_max", self.v_max),
            ("omega_max", self.omega_max),
            ("goal_tolerance", self.goal_tolerance),
            ("slow_radius", self.slow_radius),
            ("align_angle", self.align_angle),
        ];
        for (name, v) in pos {
            if !v.is_finite() || v <= 0.0 {
                return Err(CoreError::invalid(
                    name,
                    format!("must be finite and > 0, got {v}"),
                ));
            }
        }
        if !(self.min_speed.is_finite() && self.min_speed > 0.0 && self.min_speed <= 1.0) {
            return Err(CoreError::invalid(
                "min_speed",
                format!("must be in (0, 1], got {}", self.min_speed),
            ));
        }
        Ok(())
    }
}

/// Tracks a polyline from the robot's first pose through `waypoints`; see the module docs.
#[derive(Clone, Debug)]
pub struct PathTracker {
    gains: TrackerGains,
    waypoints: Vec<[f64; 2]>,
    /// Start point (the pose at the first step) followed by the waypoints; empty until then.
    path: Vec<[f64; 2]>,
    /// Current segment: `path[seg] -> path[seg + 1]`.
    seg: usize,
    last_cte: Option<f64>,
    cross_track_error: f64,
    heading_error: f64,
    waypoints_reached: usize,
    done: bool,
}

fn check_waypoints(waypoints: &[[f64; 2]]) -> Result<()> {
    if waypoints.is_empty() {
        return Err(CoreError::invalid(
            "waypoints",
            "needs at least one waypoint",
        ));
    }
    if let Some(i) = waypoints
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(CoreError::invalid(
            "waypoints",
            format!("waypoint {i} is not finite: {:?}", waypoints[i]),
        ));
    }
    Ok(())
}

impl PathTracker {
    /// A tracker for `waypoints` (at least one, finite) with `gains`.
    pub fn new(waypoints: &[[f64; 2]], gains: TrackerGains) -> Result<Self> {
        gains.validate()?;
        check_waypoints(waypoints)?;
        Ok(PathTracker {
            gains,
            waypoints: waypoints.to_vec(),
            path: Vec::new(),
            seg: 0,
            last_cte: None,
            cross_track_error: 0.0,
            heading_error: 0.0,
            waypoints_reached: 0,
            done: false,
        })
    }

    /// Replaces the path (a re-plan); the next step starts it from the robot's pose.
    pub fn reset(&mut self, waypoints: &[[f64; 2]]) -> Result<()> {
        check_waypoints(waypoints)?;
        *self = PathTracker::new(waypoints, self.gains)?;
        Ok(())
    }

    /// Gains in use.
    pub fn gains(&self) -> &TrackerGains {
        &self.gains
    }

    /// The waypoints being tracked.
    pub fn waypoints(&self) -> &[[f64; 2]] {
        &self.waypoints
    }

    /// Signed cross-track error after the last step.
    pub fn cross_track_error(&self) -> f64 {
        self.cross_track_error
    }

    /// Heading error (path direction - robot heading) in (-pi, pi] after the last step.
    pub fn heading_error(&self) -> f64 {
        self.heading_error
    }

    /// How many waypoints have been passed so far (the re-plan trigger).
    pub fn waypoints_reached(&self) -> usize {
        self.waypoints_reached
    }

    /// Whether the robot is within `goal_tolerance` of the last waypoint.
    pub fn done(&self) -> bool {
        self.done
    }

    /// Index of the segment being tracked (0 = start -> first waypoint).
    pub fn segment(&self) -> usize {
        self.seg
    }

    /// Speed fraction allowed by what lies ahead: the goal (stop there) or the next corner
    /// (enter it no faster than its turn allows), ramping over `slow_radius`.
    fn approach(&self, x: f64, y: f64, d_goal: f64) -> f64 {
        let g = &self.gains;
        let last = self.path.len() - 1;
        let (end, exit) = if self.seg + 1 >= last {
            (d_goal, 0.0)
        } else {
            let (a, b, c) = (
                self.path[self.seg],
                self.path[self.seg + 1],
                self.path[self.seg + 2],
            );
            let h1 = (b[1] - a[1]).atan2(b[0] - a[0]);
            let h2 = (c[1] - b[1]).atan2(c[0] - b[0]);
            let turn = wrap_angle(h2 - h1).abs();
            let d_end = ((b[0] - x).powi(2) + (b[1] - y).powi(2)).sqrt();
            (d_end, (1.0 - turn / g.align_angle).max(0.0))
        };
        let ramp = (end / g.slow_radius).min(1.0);
        (exit + (1.0 - exit) * ramp).clamp(g.min_speed, 1.0)
    }

    /// One control step from pose `(x, y, theta)` over `dt`: returns `(v, omega)`.
    pub fn step(&mut self, x: f64, y: f64, theta: f64, dt: f64) -> Result<(f64, f64)> {
        for (name, v) in [("x", x), ("y", y), ("theta", theta)] {
            if !v.is_finite() {
                return Err(CoreError::invalid(name, format!("must be finite, got {v}")));
            }
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(CoreError::invalid("dt", format!("must be > 0, got {dt}")));
        }
        if self.path.is_empty() {
            self.path.push([x, y]);
            self.path.extend_from_slice(&self.waypoints);
        }
        let g = self.gains;
        let last = self.path.len() - 1;
        let goal = self.path[last];
        let d_goal = ((goal[0] - x).powi(2) + (goal[1] - y).powi(2)).sqrt();
        if self.done {
            return Ok((0.0, 0.0));
        }

        // Advance past segments whose end the projection has passed, or whose end is within
        // the tolerance (a waypoint counts as reached either way); zero-length ones are skipped.
        let mut switched = false;
        let (mut ct, mut along, mut seg_heading);
        loop {
            let a = self.path[self.seg];
            let b = self.path[self.seg + 1];
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let len = (dx * dx + dy * dy).sqrt();
            let is_last = self.seg + 1 == last;
            if len < 1e-12 {
                if is_last {
                    // Degenerate final segment: aim straight at the goal.
                    ct = 0.0;
                    along = 0.0;
                    seg_heading = (goal[1] - y).atan2(goal[0] - x);
                    break;
                }
                self.seg += 1;
                self.waypoints_reached = self.waypoints_reached.max(self.seg);
                switched = true;
                continue;
            }
            let (ux, uy) = (dx / len, dy / len);
            let (px, py) = (x - a[0], y - a[1]);
            along = px * ux + py * uy;
            ct = ux * py - uy * px;
            seg_heading = uy.atan2(ux);
            let near_end = ((b[0] - x).powi(2) + (b[1] - y).powi(2)).sqrt() <= g.goal_tolerance;
            if !is_last && (along >= len || near_end) {
                self.seg += 1;
                self.waypoints_reached = self.waypoints_reached.max(self.seg);
                switched = true;
                continue;
            }
            if is_last && along >= len {
                // Overshot the goal sideways: steer straight at it.
                ct = 0.0;
                seg_heading = (goal[1] - y).atan2(goal[0] - x);
            }
            break;
        }
        let _ = along;
        // Done only on the last segment: a path that passes near its own end earlier (a loop)
        // is still driven through every waypoint.
        if self.seg + 1 == last && d_goal <= g.goal_tolerance {
            self.done = true;
            self.waypoints_reached = self.waypoints.len();
            self.cross_track_error = 0.0;
            self.heading_error = 0.0;
            return Ok((0.0, 0.0));
        }
        let e_theta = wrap_angle(seg_heading - theta);
        let de = match (self.last_cte, switched) {
            (Some(prev), false) => (ct - prev) / dt,
            _ => 0.0,
        };
        self.last_cte = Some(ct);
        self.cross_track_error = ct;
        self.heading_error = e_theta;

        let steer = g.kp * ct + g.kd * de;
        let (omega, align) = if g.k_heading > 0.0 {
            // The law as a heading to aim at: the path direction turned toward the path by
            // steer / k_heading (at most MAX_INTERCEPT). Unclamped, omega is the law above
            // exactly; clamped, a robot far off the path drives to it at MAX_INTERCEPT instead
            // of beyond. Driving is allowed when aligned with the path or with the aim: where
            // the two terms cancel (omega = 0) the robot faces the aim and so it drives (with
            // the path's alignment alone it could stand still there for good, turned more than
            // align_angle toward the path).
            let intercept = (steer / g.k_heading).clamp(-MAX_INTERCEPT, MAX_INTERCEPT);
            let e_aim = wrap_angle(e_theta - intercept);
            let align = (1.0 - e_theta.abs().min(e_aim.abs()) / g.align_angle).max(0.0);
            (g.k_heading * e_aim, align)
        } else {
            (-steer, (1.0 - e_theta.abs() / g.align_angle).max(0.0))
        };
        let omega = omega.clamp(-g.omega_max, g.omega_max);
        let v = g.v_max * align * self.approach(x, y, d_goal);
        Ok((v, omega))
    }
}

/// The outcome of [`simulate`].
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// Poses (x, y, theta) from the start, one per step taken plus the start.
    pub poses: Vec<[f64; 3]>,
    /// Cross-track error reported by the tracker at each step.
    pub cross_track: Vec<f64>,
    /// Whether the goal was reached within `max_steps`.
    pub done: bool,
    /// Waypoints passed.
    pub waypoints_reached: usize,
}

/// Closes the loop: `tracker` drives a unicycle (or a differential drive when `wheels` is
/// `Some((wheel_base, max_wheel_speed))`) from `start` until done or `max_steps`.
pub fn simulate(
    tracker: &mut PathTracker,
    start: [f64; 3],
    dt: f64,
    max_steps: usize,
    wheels: Option<(f64, f64)>,
) -> Result<Run> {
    let [x, y, theta] = start;
    match wheels {
        Some((b, s)) => {
            let mut body = DifferentialDrive::new(x, y, theta, b, s)?;
            drive(tracker, &mut body, start, dt, max_steps)
        }
        None => drive(
            tracker,
            &mut Unicycle::new(x, y, theta)?,
            start,
            dt,
            max_steps,
        ),
    }
}

/// The loop of [`simulate`] for any [`Vehicle`]; `start` is reported as given (unwrapped).
fn drive<V: Vehicle>(
    tracker: &mut PathTracker,
    body: &mut V,
    start: [f64; 3],
    dt: f64,
    max_steps: usize,
) -> Result<Run> {
    if !(dt.is_finite() && dt > 0.0) {
        return Err(CoreError::invalid("dt", format!("must be > 0, got {dt}")));
    }
    let mut run = Run {
        poses: vec![start],
        cross_track: Vec::new(),
        done: false,
        waypoints_reached: 0,
    };
    for _ in 0..max_steps {
        let [x, y, theta] = body.pose();
        let (v, w) = tracker.step(x, y, theta, dt)?;
        if tracker.done() {
            break;
        }
        run.cross_track.push(tracker.cross_track_error());
        body.step(v, w, dt)?;
        run.poses.push(body.pose());
    }
    run.done = tracker.done();
    run.waypoints_reached = tracker.waypoints_reached();
    Ok(run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_track_sign_and_heading() {
        let mut t = PathTracker::new(&[[10.0, 0.0]], TrackerGains::default()).unwrap();
        t.step(0.0, 0.0, 0.0, 0.1).unwrap();
        let (_, w) = t.step(1.0, 0.5, 0.0, 0.1).unwrap();
        assert!((t.cross_track_error() - 0.5).abs() < 1e-12);
        assert!(w < 0.0, "left of the path must turn right");
        t.step(1.0, 0.0, 0.3, 0.1).unwrap();
        assert!((t.heading_error() + 0.3).abs() < 1e-12);
    }

    #[test]
    fn reaches_the_goal_of_a_zigzag() {
        let wp = [[1.0, 0.0], [1.0, 1.0], [2.0, 1.0], [2.5, 0.2]];
        let mut t = PathTracker::new(&wp, TrackerGains::default()).unwrap();
        let run = simulate(&mut t, [0.0, 0.0, 0.8], 0.02, 5000, Some((0.3, 0.6))).unwrap();
        assert!(run.done);
        assert_eq!(run.waypoints_reached, 4);
        let end = run.poses.last().unwrap();
        assert!(((end[0] - 2.5).powi(2) + (end[1] - 0.2).powi(2)).sqrt() <= 0.05 + 0.02);
    }

    #[test]
    fn a_path_through_its_own_end_visits_every_waypoint() {
        // Starts next to the goal: done only after driving out to (1, 0) and back.
        let mut t = PathTracker::new(&[[1.0, 0.0], [0.0, 0.01]], TrackerGains::default()).unwrap();
        let run = simulate(&mut t, [0.0, 0.0, 0.0], 0.02, 5000, None).unwrap();
        assert!(run.done);
        let far = run.poses.iter().map(|p| p[0]).fold(f64::MIN, f64::max);
        assert!(far > 0.95, "turned back at x = {far}");
        let mut t = PathTracker::new(&[[1.0, 0.0], [0.0, 0.0]], TrackerGains::default()).unwrap();
        let run = simulate(&mut t, [-0.5, 0.0, 0.0], 0.02, 5000, None).unwrap();
        assert!(run.done && run.poses.iter().any(|p| p[0] > 0.95));
    }

    #[test]
    fn off_the_path_facing_the_aim_it_drives() {
        // 0.2 m left of the path, turned 1 rad toward it: k_heading * 1 = kp * 0.2, so omega is
        // zero, and the old gate (|e_theta| > align_angle: v = 0) left it there for good.
        let g = TrackerGains::default();
        let mut t = PathTracker::new(&[[-1.0, 0.0], [4.0, 0.0]], g).unwrap();
        t.step(-1.0, 0.0, 0.0, 0.02).unwrap();
        t.step(1.0, 0.2, -1.0, 0.02).unwrap();
        // the same pose again: the derivative term is zero
        let (v, w) = t.step(1.0, 0.2, -1.0, 0.02).unwrap();
        assert!(v > 0.0 && w.abs() < 1e-9, "v {v}, omega {w}");
        // From every offset up to 1 m and every heading toward the path, it reaches the goal.
        for ct in [0.12, 0.2, 0.35, 0.6, 1.0] {
            for turn in [0.0, 0.5, 1.0, 1.3, 1.57] {
                for side in [1.0, -1.0] {
                    let mut t = PathTracker::new(&[[0.0, 0.0], [6.0, 0.0]], g).unwrap();
                    let start = [0.5, side * ct, -side * turn];
                    let run = simulate(&mut t, start, 0.02, 20000, None).unwrap();
                    assert!(run.done, "stuck from {start:?}: {:?}", run.poses.last());
                }
            }
        }
    }

    #[test]
    fn bad_inputs_name_the_argument() {
        let g = TrackerGains::default();
        assert_eq!(PathTracker::new(&[], g).unwrap_err().arg(), "waypoints");
        assert_eq!(
            PathTracker::new(&[[f64::NAN, 0.0]], g).unwrap_err().arg(),
            "waypoints"
        );
        let bad = TrackerGains { kp: -1.0, ..g };
        assert_eq!(
            PathTracker::new(&[[1.0, 0.0]], bad).unwrap_err().arg(),
            "kp"
        );
        let mut t = PathTracker::new(&[[1.0, 0.0]], g).unwrap();
        assert_eq!(t.step(0.0, 0.0, 0.0, 0.0).unwrap_err().arg(), "dt");
        assert_eq!(t.step(f64::NAN, 0.0, 0.0, 0.1).unwrap_err().arg(), "x");
        assert_eq!(
            t.step(0.0, 0.0, f64::INFINITY, 0.1).unwrap_err().arg(),
            "theta"
        );
    }
}
