"""PathTracker in closed loop: reaches every goal, tracks no worse than pure pursuit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from select2plan import DifferentialDrive, PathTracker, Unicycle
from select2plan.envs.tpv.pure_pursuit import (
    PursuitLimits,
    distance_to_polyline,
    random_path,
    run_pure_pursuit,
)

V_MAX, OMEGA_MAX, GOAL_TOL, DT = 0.5, 2.0, 0.05, 0.02
LIMITS = PursuitLimits(V_MAX, OMEGA_MAX, GOAL_TOL, DT)


def test_reaches_every_goal_and_beats_pure_pursuit():
    rng = np.random.default_rng(2026)
    paths = [random_path(rng) for _ in range(60)]
    ours, pp_best = [], None
    for wp, start in paths:
        tr = PathTracker(wp, v_max=V_MAX, omega_max=OMEGA_MAX, goal_tolerance=GOAL_TOL)
        poses, cte, done = tr.simulate(start, dt=DT, max_steps=6000)
        assert done, (wp.tolist(), start)
        assert tr.waypoints_reached == len(wp)
        end = poses[-1]
        assert math.hypot(end[0] - wp[-1, 0], end[1] - wp[-1, 1]) <= GOAL_TOL + V_MAX * DT
        poly = np.vstack([start[:2], wp])
        ours.append(distance_to_polyline(poses[:, :2], poly).mean())
    # The baseline gets its best look-ahead from a grid ("matched" to the paths).
    for lookahead in (0.05, 0.1, 0.2, 0.35):
        errs, all_done = [], True
        for wp, start in paths:
            poly = np.vstack([start[:2], wp])
            poses, done = run_pure_pursuit(poly, start, lookahead, limits=LIMITS)
            all_done &= done
            errs.append(distance_to_polyline(poses[:, :2], poly).mean())
        if all_done and (pp_best is None or np.mean(errs) < pp_best[1]):
            pp_best = (lookahead, float(np.mean(errs)))
    assert pp_best is not None
    assert float(np.mean(ours)) <= pp_best[1], (np.mean(ours), pp_best)


def test_python_loop_equals_rust_simulation():
    rng = np.random.default_rng(5)
    wp, start = random_path(rng)
    a = PathTracker(wp)
    poses_rust, cte_rust, done_rust = a.simulate(start, dt=DT)
    b = PathTracker(wp)
    body = Unicycle(*start)
    poses, cte = [body.pose], []
    for _ in range(10_000):
        v, w = b.step(*body.pose, DT)
        if b.done:
            break
        cte.append(b.cross_track_error)
        body.step(v, w, DT)
        poses.append(body.pose)
    np.testing.assert_allclose(np.array(poses), poses_rust, atol=1e-12)
    np.testing.assert_allclose(cte, cte_rust, atol=1e-12)
    assert b.done and done_rust


def test_errors_signs_and_saturation():
    t = PathTracker([[10.0, 0.0]], omega_max=1.0, v_max=0.7)
    t.step(0.0, 0.0, 0.0, 0.1)
    v, w = t.step(2.0, 0.3, 0.0, 0.1)
    assert t.cross_track_error == pytest.approx(0.3)
    assert w < 0 and abs(w) <= 1.0 and 0 < v <= 0.7
    v, w = t.step(2.0, 0.0, math.pi, 0.1)  # facing backwards: turn in place
    assert v == 0.0 and abs(w) == pytest.approx(1.0)
    assert t.heading_error == pytest.approx(math.pi)  # wrapped to (-pi, pi]
    v, _ = t.step(9.9, 0.0, 0.0, 0.1)  # near the goal: slower
    assert v < 0.7


def test_waypoints_reached_drives_a_replan():
    wp = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    t = PathTracker(wp)
    body = Unicycle(0, 0, 0)
    reached = []
    for _ in range(2000):
        v, w = t.step(*body.pose, DT)
        reached.append(t.waypoints_reached)
        if t.waypoints_reached >= 2:
            break
        body.step(v, w, DT)
    assert reached[-1] == 2 and not t.done
    assert reached == sorted(reached)
    t.reset([[2.5, 1.0]])  # the new plan starts from where the robot is
    assert t.waypoints_reached == 0 and not t.done
    for _ in range(3000):
        v, w = t.step(*body.pose, DT)
        if t.done:
            break
        body.step(v, w, DT)
    assert t.done and math.hypot(body.x - 2.5, body.y - 1.0) <= 0.05 + 1e-9


def test_differential_drive_keeps_curvature_under_limits():
    d = DifferentialDrive(wheel_base=0.4, max_wheel_speed=0.3)
    v, w = d.limit(0.5, 2.0)
    assert max(abs(v - 0.2 * w), abs(v + 0.2 * w)) == pytest.approx(0.3)
    assert w / v == pytest.approx(2.0 / 0.5)
    d.step(0.5, 2.0, 0.1)
    assert d.pose != (0.0, 0.0, 0.0)
    tr = PathTracker([[1.0, 0.0], [1.0, 1.0]])
    _, _, done = tr.simulate((0.0, 0.0, 0.0), dt=DT, wheel_base=0.3, max_wheel_speed=0.4)
    assert done


def test_image_frame_pixels():
    """The same law works in pixels (y down) with scaled limits."""
    tr = PathTracker([[300.0, 200.0], [300.0, 50.0]], v_max=80, goal_tolerance=5,
                     slow_radius=60, kp=0.02, kd=0.004)
    poses, _, done = tr.simulate((100.0, 200.0, 0.5), dt=0.05)
    assert done and math.hypot(poses[-1, 0] - 300, poses[-1, 1] - 50) <= 5 + 80 * 0.05


BAD_TRACKER = [
    (lambda: PathTracker([]), "waypoints"),
    (lambda: PathTracker(np.zeros((0, 2))), "waypoints"),
    (lambda: PathTracker([[1.0, float("nan")]]), "waypoints"),
    (lambda: PathTracker([1.0, 2.0]), "waypoints"),
    (lambda: PathTracker([[1, 2, 3]]), "waypoints"),
    (lambda: PathTracker([[1, 0]], kp=-1), "kp"),
    (lambda: PathTracker([[1, 0]], kd=float("nan")), "kd"),
    (lambda: PathTracker([[1, 0]], k_heading=-0.1), "k_heading"),
    (lambda: PathTracker([[1, 0]], v_max=0), "v_max"),
    (lambda: PathTracker([[1, 0]], omega_max=-1), "omega_max"),
    (lambda: PathTracker([[1, 0]], goal_tolerance=0), "goal_tolerance"),
    (lambda: PathTracker([[1, 0]]).step(0, 0, 0, 0), "dt"),
    (lambda: PathTracker([[1, 0]]).step(0, 0, 0, -0.1), "dt"),
    (lambda: PathTracker([[1, 0]]).step(float("nan"), 0, 0, 0.1), "x"),
    (lambda: PathTracker([[1, 0]]).step(0, float("inf"), 0, 0.1), "y"),
    (lambda: PathTracker([[1, 0]]).step(0, 0, float("nan"), 0.1), "theta"),
    (lambda: PathTracker([[1, 0]]).reset([]), "waypoints"),
    (lambda: PathTracker([[1, 0]]).simulate((0, 0, 0), dt=0), "dt"),
    (lambda: PathTracker([[1, 0]]).simulate((0, 0, 0), dt=0.1, wheel_base=1), "wheel_base"),
    (lambda: Unicycle(float("nan"), 0, 0), "x"),
    (lambda: Unicycle().step(1, 0, 0), "dt"),
    (lambda: Unicycle().step(float("nan"), 0, 0.1), "v"),
    (lambda: DifferentialDrive(wheel_base=0, max_wheel_speed=1), "wheel_base"),
    (lambda: DifferentialDrive(wheel_base=1, max_wheel_speed=-1), "max_wheel_speed"),
    (lambda: DifferentialDrive(wheel_base=1, max_wheel_speed=1).limit(float("nan"), 5), "v"),
    (lambda: DifferentialDrive(wheel_base=1, max_wheel_speed=1).limit(0, float("inf")), "omega"),
]


@pytest.mark.parametrize(("call", "arg"), BAD_TRACKER,
                         ids=[f"{a}-{i}" for i, (_, a) in enumerate(BAD_TRACKER)])
def test_bad_input_names_the_argument(call, arg):
    with pytest.raises(ValueError, match=rf"^{arg}:"):
        call()
