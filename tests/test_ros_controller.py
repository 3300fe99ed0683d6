"""The ``select2plan_tpv`` node's control logic and message conversions, without DDS (the DDS
tests are in test_ros_dds.py): stale frames, lost robot, failed plans and the goal stop the
robot; the planner runs off the control step; bad images are refused with a clear message."""

from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np
import pytest

from select2plan.envs import generate_frames, generate_scene
from select2plan.errors import InputError
from select2plan.keypoints import KeypointParams
from select2plan.planners import GeometricPlanner
from select2plan.planners.base import Plan
from select2plan.ros.controller import ControlSettings, Observation, TPVController
from select2plan.ros.messages import (
    compressed_to_bgr,
    fill_image,
    image_to_bgr,
    quaternion_to_yaw,
    yaw_to_quaternion,
)
from select2plan.ros.sim_node import SimOptions, SimWorld, scene_calibration


class Clock:
    """A settable clock (seconds)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def world() -> tuple:
    frame = list(generate_frames(1, 0, rooms=1, cameras=1))[-1]
    scene = generate_scene(0, 0, 0)
    assert frame.goal is not None
    return scene, frame, scene_calibration(scene)


def _obs(scene, frame, stamp: float, image=None) -> Observation:
    g = frame.goal
    r = frame.robot
    return Observation(stamp=stamp, image=frame.image if image is None else image,
                       robot_px=(r.x, r.y), robot_floor=(r.floor.x, r.floor.y, r.floor.theta),
                       goal_px=(g.x, g.y, g.radius), goal_floor=(g.floor_x, g.floor_y))


class SlowPlanner:
    """Wraps a planner; each plan waits until ``release`` is set (a slow VLM)."""

    name = "slow"

    def __init__(self, inner) -> None:
        self.inner = inner
        self.release = threading.Event()
        self.calls = 0

    def plan(self, inp, keypoints=None) -> Plan:
        self.calls += 1
        assert self.release.wait(20)
        return self.inner.plan(inp, keypoints)


def _wait(pred, limit: float = 30.0) -> None:
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < limit, "timed out"
        time.sleep(0.01)


def _controller(cal, planner, clock, **kw):
    logs: list[str] = []
    ctl = TPVController(cal, planner, ControlSettings(**kw), clock=clock, log=logs.append,
                        keypoints=KeypointParams.default(cal.width, cal.height))
    return ctl, logs


def test_control_step_never_waits_for_a_slow_planner_and_then_tracks(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    slow = SlowPlanner(GeometricPlanner(keypoints=KeypointParams.default(640, 480)))
    ctl, _ = _controller(cal, slow, clock)
    ctl.frame_received(clock.t)
    ctl.observe(_obs(scene, frame, clock.t))
    for _ in range(20):  # the plan is pending the whole time: every step answers, stopped
        cmd = ctl.command()
        assert (cmd.v, cmd.omega, cmd.state) == (0.0, 0.0, "planning")
    assert ctl.planning and slow.calls == 1
    slow.release.set()
    _wait(lambda: not ctl.planning)
    cmd = ctl.command()
    assert cmd.state == "tracking" and (cmd.v, cmd.omega) != (0.0, 0.0)
    assert ctl.plans == 1 and ctl.status_json().count('"tracking"') == 1


def test_stale_image_stops_the_robot_and_says_why(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, logs = _controller(cal, GeometricPlanner(keypoints=KeypointParams.default(640, 480)),
                            clock, image_timeout=1.0)
    ctl.frame_received(clock.t)
    ctl.observe(_obs(scene, frame, clock.t))
    ctl.command()
    _wait(lambda: not ctl.planning)
    moving = ctl.command()
    assert moving.state == "tracking" and (moving.v, moving.omega) != (0.0, 0.0)
    clock.t += 1.5
    for _ in range(3):
        cmd = ctl.command()
        assert (cmd.v, cmd.omega, cmd.state) == (0.0, 0.0, "idle")
        assert cmd.error is not None and "image_timeout" in cmd.error
    assert sum("image_timeout" in m for m in logs) == 1  # logged once


def test_old_pose_stops_the_robot(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, _ = _controller(cal, GeometricPlanner(keypoints=KeypointParams.default(640, 480)),
                         clock, pose_timeout=2.0)
    ctl.observe(_obs(scene, frame, clock.t))
    clock.t += 2.5
    ctl.frame_received(clock.t)  # frames come, but none located the robot since
    cmd = ctl.command()
    assert cmd.v == 0.0 and "pose_timeout" in (cmd.error or "")


def test_robot_not_found_or_goal_off_the_floor_stops_and_logs_once(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, logs = _controller(cal, GeometricPlanner(), clock)
    ctl.frame_received(clock.t)
    empty = scene.render((100.0, 100.0, 0.0), goal_floor=None).image  # robot off the room
    from select2plan.perception import ArucoLocator

    loc = ArucoLocator(camera=cal.camera, marker=cal.marker, floor_mask=cal.floor_mask)
    obs = ctl.perceive(empty, clock.t, loc.locate, lambda im: ((1, 1, 1), (0, 0)))
    assert obs.error is not None and "marker" in obs.error
    ctl.observe(obs)
    for _ in range(3):
        cmd = ctl.command()
        assert (cmd.v, cmd.state) == (0.0, "failed")
    assert logs == [obs.error]
    with pytest.raises(InputError, match="off the floor"):
        ctl.check_goal((1.0, 1.0, 5.0))  # the image corner: the wall, not the floor
    with pytest.raises(InputError, match="off the floor"):
        ctl.check_goal((5000.0, 1.0, 5.0))


def test_wrong_size_frame_is_refused_by_the_calibration(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, _ = _controller(cal, GeometricPlanner(), clock)
    obs = ctl.perceive(np.zeros((10, 12, 3), np.uint8), clock.t, lambda im: None,
                       lambda im: None)
    assert obs.error is not None and "12x10" in obs.error and "640x480" in obs.error


class FailingPlanner:
    name = "failing"

    def __init__(self) -> None:
        self.calls = 0

    def plan(self, inp, keypoints=None) -> Plan:
        self.calls += 1
        raise RuntimeError("service down")


def test_a_failed_plan_stops_and_is_retried_after_retry_after(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    bad = FailingPlanner()
    ctl, logs = _controller(cal, bad, clock, retry_after=1.0, image_timeout=10,
                            pose_timeout=10)
    ctl.frame_received(clock.t)
    ctl.observe(_obs(scene, frame, clock.t))
    ctl.command()
    _wait(lambda: not ctl.planning)
    cmd = ctl.command()
    assert (cmd.v, cmd.state) == (0.0, "failed") and "service down" in (cmd.error or "")
    ctl.command()
    assert bad.calls == 1  # not before retry_after
    clock.t += 1.1
    ctl.command()
    _wait(lambda: not ctl.planning)
    assert bad.calls == 2 and len(logs) == 1


class StuckPlanner:
    """The geometric fallback's answer where no keypoint is nearer the goal: no labels, an
    error (what it returns for a robot that stands just short of the goal)."""

    name = "stuck"

    def __init__(self) -> None:
        self.inner = GeometricPlanner()

    def plan(self, inp, keypoints=None) -> Plan:
        p = self.inner.plan(inp, keypoints)
        return dataclasses.replace(p, labels=[], via_px=[], pixel_path=p.pixel_path[:1],
                                   error="no reachable keypoint is nearer the goal than the robot")


def test_a_plan_without_labels_still_finishes_on_a_goal_within_reach(world) -> None:
    """As in the simulated closed loop: a plan with no labels (here with the fallback's "no
    keypoint nearer" error) from a robot within one ring spacing of the goal, on a straight
    stretch of floor, drives to the goal; from farther away it stops with the plan's error."""
    from select2plan.envs.tpv.camera import apply_homography

    scene, frame, cal = world
    g = frame.goal
    spacing = KeypointParams.default(cal.width, cal.height).ring_spacing
    gf = np.array([g.floor_x, g.floor_y])
    for dist_px, state in ((0.6 * spacing, "tracking"), (3.0 * spacing, "failed")):
        # A robot pixel dist_px from the goal's, on the floor mask along the whole way.
        robot_px = None
        for a in np.linspace(0, 2 * np.pi, 72, endpoint=False):
            q = np.array([g.x + dist_px * np.cos(a), g.y + dist_px * np.sin(a)])
            line = np.linspace([g.x, g.y], q, 60).round().astype(int)
            h, w = cal.floor_mask.shape
            if not ((line >= 0).all() and (line[:, 0] < w).all() and (line[:, 1] < h).all()):
                continue
            if cal.floor_mask[line[:, 1], line[:, 0]].all():
                robot_px = q
                break
        assert robot_px is not None
        rf = apply_homography(cal.homography, robot_px[None])[0]
        assert math.hypot(*(rf - gf)) > ControlSettings().goal_tolerance  # not already there
        heading = math.atan2(gf[1] - rf[1], gf[0] - rf[0])
        clock = Clock()
        stuck = StuckPlanner()
        ctl, logs = _controller(cal, stuck, clock, image_timeout=10, pose_timeout=10)
        ctl.frame_received(clock.t)
        ctl.observe(Observation(stamp=clock.t, image=frame.image,
                                robot_px=(float(robot_px[0]), float(robot_px[1])),
                                robot_floor=(float(rf[0]), float(rf[1]), heading),
                                goal_px=(g.x, g.y, g.radius), goal_floor=(g.floor_x, g.floor_y)))
        ctl.command()
        _wait(lambda c=ctl: not c.planning)
        cmd = ctl.command()
        assert cmd.state == state, (dist_px, cmd, logs)
        if state == "tracking":
            assert cmd.v > 0.0  # heading at the goal: straight ahead
        else:
            assert (cmd.v, cmd.omega) == (0.0, 0.0)
            assert "no reachable keypoint is nearer the goal" in (cmd.error or "")


def test_at_the_goal_the_command_is_zero(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, _ = _controller(cal, GeometricPlanner(), clock)
    g = frame.goal
    ctl.frame_received(clock.t)
    ctl.observe(Observation(stamp=clock.t, image=frame.image, robot_px=(g.x, g.y),
                            robot_floor=(g.floor_x + 0.1, g.floor_y, 0.0),
                            goal_px=(g.x, g.y, g.radius), goal_floor=(g.floor_x, g.floor_y)))
    cmd = ctl.command()
    assert (cmd.v, cmd.omega, cmd.state) == (0.0, 0.0, "reached")
    assert not ctl.planning


def test_pose_is_propagated_by_the_commands_sent_since_the_frame(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, _ = _controller(cal, GeometricPlanner(), clock)
    ctl._sent.append((clock.t, 0.2, 0.0))
    x, y, th = ctl._propagate((1.0, 2.0, 0.0), clock.t, clock.t + 2.0)
    assert (x, y, th) == pytest.approx((1.4, 2.0, 0.0))
    ctl._sent.append((clock.t + 2.0, 0.0, np.pi / 2))
    x, y, th = ctl._propagate((1.0, 2.0, 0.0), clock.t, clock.t + 3.0)
    assert (x, y, th) == pytest.approx((1.4, 2.0, np.pi / 2))


def test_image_conversions_refuse_what_they_cannot_read() -> None:
    bgr = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)

    class Msg:
        pass

    m = fill_image(Msg(), bgr)
    assert (m.encoding, m.step) == ("bgr8", 9)
    np.testing.assert_array_equal(image_to_bgr(m.encoding, m.width, m.height, m.step, m.data),
                                  bgr)
    rgb = bgr[..., ::-1].tobytes()
    np.testing.assert_array_equal(image_to_bgr("rgb8", 3, 2, 9, rgb), bgr)
    padded = b"".join(bgr[r].tobytes() + b"\0\0\0" for r in range(2))  # step > width * 3
    np.testing.assert_array_equal(image_to_bgr("bgr8", 3, 2, 12, padded), bgr)
    with pytest.raises(InputError, match="unknown encoding 'yuv422'"):
        image_to_bgr("yuv422", 3, 2, 6, b"\0" * 12)
    with pytest.raises(InputError, match="bytes of data"):
        image_to_bgr("bgr8", 3, 2, 9, b"\0" * 5)
    with pytest.raises(InputError, match="JPEG or PNG"):
        compressed_to_bgr(b"not an image")
    from select2plan._deps import cv2_module

    png = cv2_module().imencode(".png", bgr)[1].tobytes()
    np.testing.assert_array_equal(compressed_to_bgr(png), bgr)
    gray = np.arange(6, dtype=np.uint8).reshape(2, 3)
    np.testing.assert_array_equal(image_to_bgr("mono8", 3, 2, 3, gray.tobytes()),
                                  np.repeat(gray[..., None], 3, axis=2))
    for yaw in (0.0, 1.0, -2.5, 3.1):
        assert quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(yaw)


def test_sim_world_holds_a_command_for_cmd_timeout_then_stops(world) -> None:
    scene, frame, _ = world
    p = frame.robot.floor
    w = SimWorld(scene, (p.x, p.y, p.theta), (frame.goal.floor_x, frame.goal.floor_y),
                 SimOptions(cmd_timeout=0.5))
    w.command(0.2, 0.0, now=0.0)
    w.step(0.1, now=0.1)
    moved = w.status()["pose"]
    assert moved[:2] != [round(p.x, 4), round(p.y, 4)]
    w.step(0.1, now=1.0)  # the command is 1 s old: the base's watchdog stopped it
    assert w.status()["pose"] == moved
    w.command(float("nan"), 1.0, now=1.0)  # refused as zero
    w.step(0.1, now=1.05)
    assert w.status()["pose"] == moved


def test_cli_passes_ros_args_through_and_builds_the_planner_for_the_calibration(
        world, tmp_path, monkeypatch) -> None:
    import select2plan.ros.tpv_node as tpv_node
    from select2plan.cli import main

    _, _, cal = world
    cal.save(tmp_path / "CAL")
    seen: dict = {}

    def fake_run(options, settings, make_planner, ros_args=None) -> int:
        seen.update(options=options, settings=settings, planner=make_planner(cal, settings),
                    ros_args=ros_args)
        return 0

    monkeypatch.setattr(tpv_node, "run_tpv_node", fake_run)
    code = main(["ros", "tpv", "--calibration", str(tmp_path / "CAL"), "--control-rate", "5",
                 "--replan-after", "1", "--twist-stamped", "--ros-args", "-r", "image:=/cam",
                 "-p", "goal_tolerance:=0.3"])
    assert code == 0
    assert seen["ros_args"] == ["-r", "image:=/cam", "-p", "goal_tolerance:=0.3"]
    assert seen["settings"].control_rate == 5.0 and seen["settings"].replan_after == 1
    assert seen["options"].twist_stamped and seen["options"].robot_source == "image"
    assert seen["planner"].name == "geometric-fallback"
    assert seen["planner"].settings == KeypointParams.default(cal.width, cal.height)


def test_without_rclpy_the_command_names_the_ros_extra(monkeypatch, capsys) -> None:
    import sys

    from select2plan.cli import main

    monkeypatch.setitem(sys.modules, "rclpy", None)  # import rclpy raises ImportError
    assert main(["ros", "sim-tpv"]) == 4
    err = capsys.readouterr().err
    assert 'select2plan[ros]' in err and "setup.bash" in err


def test_goal_hidden_by_the_robot_falls_back_to_the_last_seen_one(world) -> None:
    """The defect the DDS closed loop found: at the goal the robot hides the disc, detection
    fails, and the node stopped 0.44 m short. Now the last goal seen stays the goal."""
    from select2plan.perception import GoalAmbiguous, GoalNotFound, detect_red_goal
    from select2plan.ros.controller import LastSeenGoal

    scene, frame, cal = world
    g = frame.goal

    def detect(image):
        return detect_red_goal(image, floor_mask=cal.floor_mask, homography=cal.homography,
                               radius=cal.goal_radius)

    shown = scene.render(frame.robot.floor, goal_floor=(g.floor_x, g.floor_y)).image
    hidden = scene.render(frame.robot.floor, goal_floor=None).image  # no disc in view
    with pytest.raises(GoalNotFound):
        detect(hidden)
    goal = LastSeenGoal(detect)
    with pytest.raises(GoalNotFound):  # never seen: an error
        goal(hidden)
    first = goal(shown)
    assert first[:2] == pytest.approx((g.x, g.y), abs=2.0)
    assert goal(hidden) == first and goal.fallbacks == 1

    def ambiguous(image):
        raise GoalAmbiguous("two discs", candidates=[(1, 1, 1), (2, 2, 2)])

    goal.detect = ambiguous
    with pytest.raises(GoalAmbiguous):
        goal(shown)


def test_a_goal_off_the_floor_stops_the_robot_and_is_logged_once(world) -> None:
    scene, frame, cal = world
    clock = Clock()
    ctl, logs = _controller(cal, GeometricPlanner(), clock)
    r = frame.robot

    class Det:
        x, y, heading = r.x, r.y, None
        floor_xy, floor_heading = (r.floor.x, r.floor.y), r.floor.theta

    # a goal given on the `goal` topic in pixels, on the wall at the top of the picture
    obs = ctl.perceive(frame.image, clock.t, lambda im: Det(), lambda im: ((3.0, 2.0, 5.0),
                                                                            (9.0, 9.0)))
    assert obs.error is not None and "off the floor" in obs.error
    ctl.frame_received(clock.t)
    ctl.observe(obs)
    for _ in range(5):
        cmd = ctl.command()
        assert (cmd.v, cmd.omega, cmd.state) == (0.0, 0.0, "failed")
    assert logs == [obs.error] and not ctl.planning


def test_goal_topic_in_pixels_and_on_the_floor_agree(world):
    """The ``goal`` topic's PointStamped: a pixel-frame point and the same point in the floor
    frame give the same goal (pixel, floor, radius as seen there); a point off the floor mask
    or not finite is an InputError naming it (the node logs it once and holds the robot)."""
    from select2plan.ros.controller import goal_from_point

    _, frame, cal = world
    g = frame.goal
    px, fl = goal_from_point(cal, g.x, g.y, "pixel")
    assert px[:2] == (g.x, g.y)
    assert fl == pytest.approx((g.floor_x, g.floor_y), abs=0.02)
    px2, fl2 = goal_from_point(cal, g.floor_x, g.floor_y, "floor")
    assert px2[:2] == pytest.approx((g.x, g.y), abs=1.0) and fl2 == (g.floor_x, g.floor_y)
    assert px2[2] == pytest.approx(px[2], rel=0.05) and px[2] > 1.0
    off = np.argwhere(~cal.floor_mask)[0]  # a non-floor pixel (row, col)
    with pytest.raises(InputError, match="off the floor"):
        goal_from_point(cal, float(off[1]), float(off[0]), "pixel")
    with pytest.raises(InputError, match="off the floor"):
        goal_from_point(cal, -5.0, 10.0, "pixel")
    with pytest.raises(InputError, match="not a finite point"):
        goal_from_point(cal, float("nan"), 1.0, "floor")


def test_the_robot_track_bridges_a_few_missed_frames_then_stops(world) -> None:
    """A frame where the locator misses the robot (passing behind furniture) is bridged by the
    track for ``max_missed_frames`` frames, moved by the command being driven; one more and the
    locator's error stops the robot. A robot never found is not invented."""
    from select2plan.perception import ArucoLocator, RobotNotFound

    scene, frame, cal = world
    clock = Clock()
    ctl, _ = _controller(cal, GeometricPlanner(), clock, max_missed_frames=2)
    loc = ArucoLocator(camera=cal.camera, marker=cal.marker, floor_mask=cal.floor_mask)
    g = frame.goal
    goal = lambda im: ((g.x, g.y, g.radius), (g.floor_x, g.floor_y))  # noqa: E731
    hidden = {"on": False}

    def locate(image):
        if hidden["on"]:
            raise RobotNotFound("robot: no marker found")
        return loc.locate(image)

    never = _controller(cal, GeometricPlanner(), Clock(), max_missed_frames=2)[0]
    hidden["on"] = True
    obs = never.perceive(frame.image, clock.t, locate, goal)
    assert obs.error is not None and "no marker found" in obs.error
    hidden["on"] = False
    seen = ctl.perceive(frame.image, clock.t, locate, goal)
    assert seen.error is None
    ctl._sent.append((clock.t, 0.2, 0.0))  # driving straight ahead at 0.2 m/s
    hidden["on"] = True
    x0, y0, th = seen.robot_floor
    for i in (1, 2):
        clock.t += 0.5
        obs = ctl.perceive(frame.image, clock.t, locate, goal)
        assert obs.error is None, obs.error
        x, y, _ = obs.robot_floor
        assert math.hypot(x - x0, y - y0) == pytest.approx(0.1 * i, abs=0.02)
        assert math.atan2(y - y0, x - x0) == pytest.approx(th, abs=0.05)
    clock.t += 0.5
    obs = ctl.perceive(frame.image, clock.t, locate, goal)
    assert obs.error is not None and "3 frame(s) missed" in obs.error
    with pytest.raises(InputError, match="max_missed_frames"):
        ControlSettings(max_missed_frames=-1)


# ---- the heading bootstrap (a locator that gives a position only: a YOLO box) ----------------


def _creep_world(boot_or_ctl_step, start, heading, *, moves=True, noise=0.005, seed=0,
                 steps=400, rate=10.0, camera_every=5):
    """Drive a unicycle with what ``boot_or_ctl_step(now, fix_or_None)`` commands at ``rate``
    Hz; every ``camera_every`` steps a fix (the true position + Gaussian ``noise`` m) is
    given. ``moves=False``: the wheels spin, the robot stays (a blocked base). Returns the
    commands [(t, v, w)] and the true final pose."""
    rng = np.random.default_rng(seed)
    x, y, th = start[0], start[1], heading
    t, cmds = 1000.0, []
    for i in range(steps):
        fix = None
        if i % camera_every == 0:
            fix = (t, (x + rng.normal(0, noise), y + rng.normal(0, noise)))
        v, w = boot_or_ctl_step(t, fix)
        cmds.append((t, v, w))
        if moves:
            x, y, th = x + v / rate * math.cos(th), y + v / rate * math.sin(th), th + w / rate
        t += 1.0 / rate
    return cmds, (x, y, th)


def test_heading_bootstrap_creeps_on_a_free_floor_and_finds_the_heading(world) -> None:
    """Free floor around the robot: it stands for three fixes, creeps straight ahead (linear
    only, creep_speed, at most creep_distance commanded), stops, and the heading is the
    direction it moved: within a few degrees of the truth (detection noise 5 mm)."""
    from select2plan.ros.controller import HeadingBootstrap

    scene, frame, cal = world
    r = frame.robot.floor
    for truth in (r.theta, 0.3, -2.5):
        boot = HeadingBootstrap(cal, creep_distance=0.2, creep_speed=0.05, robot_radius=0.2)
        phases = []

        def step(t, fix, boot=boot, phases=phases):
            if fix is not None:
                boot.add_fix(*fix)
            v = boot.step(t)
            phases.append(boot.phase)
            return v, 0.0

        cmds, _ = _creep_world(step, (r.x, r.y), truth)
        assert boot.done and boot.error is None, (boot.phase, boot.error)
        err = math.atan2(math.sin(boot.heading - truth), math.cos(boot.heading - truth))
        assert abs(math.degrees(err)) < 3.0, math.degrees(err)
        assert [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]] == \
            ["rest", "creep", "settle", "done"]
        moving = [v for _, v, _ in cmds if v != 0.0]
        assert set(moving) == {0.05} and all(w == 0.0 for _, _, w in cmds)
        assert len(moving) * 0.05 / 10.0 <= 0.2 + 1e-9  # never more than creep_distance
        assert boot.creeps == 1


def _toward_a_wall(cal, start, lo: float, hi: float) -> tuple[float, float]:
    """A point on the line from ``start`` toward -x whose nearest non-floor sample (within
    0.4 m) is between ``lo`` and ``hi`` m away."""
    from select2plan.ros.controller import nearest_blocked

    for d in np.arange(0.0, 2.0, 0.01):
        p = (start[0] - d, start[1])
        near = nearest_blocked(cal, p, 0.4)
        if near is not None and lo <= near[0] <= hi:
            return p
    raise AssertionError(f"no point {lo}-{hi} m from a wall toward -x of {start}")


def test_heading_bootstrap_stays_stopped_when_the_floor_around_is_not_free(world) -> None:
    """Next to a wall (the robot fits, but not even the shortest creep in every direction):
    it never moves, the error says where the floor is not free; moved into the open (a person
    carries it), it checks again and creeps."""
    from select2plan.ros.controller import HeadingBootstrap, floor_disc_blocked

    scene, frame, cal = world
    start = (frame.robot.floor.x, frame.robot.floor.y)
    near = _toward_a_wall(cal, start, 0.2, 0.26)  # < robot_radius + 0.02 + MIN_CREEP
    assert floor_disc_blocked(cal, near, 0.18) is None  # the robot itself stands on the floor
    boot = HeadingBootstrap(cal, creep_distance=0.2, creep_speed=0.05, robot_radius=0.2)

    def step(t, fix):
        if fix is not None:
            boot.add_fix(*fix)
        return boot.step(t), 0.0

    cmds, end = _creep_world(step, near, 0.0, steps=100)
    assert all(v == 0.0 for _, v, _ in cmds) and boot.phase == "rest" and boot.creeps == 0
    assert boot.error is not None and "not free in every direction" in boot.error
    assert "creep of 0.05 m" in boot.error and "toward" in boot.error
    assert math.hypot(end[0] - near[0], end[1] - near[1]) == 0.0
    cmds, _ = _creep_world(step, start, 0.0, steps=200)
    assert boot.done and boot.error is None and any(v > 0 for _, v, _ in cmds)


def test_heading_bootstrap_creeps_less_where_an_obstacle_is_near(world) -> None:
    """0.30-0.36 m from a wall (free for the robot, not for the full 0.2 m creep in every
    direction): the creep is shortened to what is free (free radius - robot_radius - one
    sample step), never driven further, and still gives the heading (within 8 deg at 5 mm
    detection noise)."""
    from select2plan.ros.controller import HeadingBootstrap, nearest_blocked

    scene, frame, cal = world
    p = _toward_a_wall(cal, (frame.robot.floor.x, frame.robot.floor.y), 0.3, 0.36)
    free = nearest_blocked(cal, p, 0.4)[0]
    for heading in (0.3, 2.0, -2.5):
        boot = HeadingBootstrap(cal, creep_distance=0.2, creep_speed=0.05, robot_radius=0.2)

        def step(t, fix, boot=boot):
            if fix is not None:
                boot.add_fix(*fix)
            return boot.step(t), 0.0

        cmds, end = _creep_world(step, p, heading, steps=300)
        assert boot.done, (boot.phase, boot.error)
        assert boot.creep == pytest.approx(free - 0.2 - 0.02) and boot.creep < 0.2
        commanded = sum(v for _, v, _ in cmds) / 10.0
        assert commanded <= boot.creep + 1e-9 and math.hypot(end[0] - p[0], end[1] - p[1]) \
            <= free - 0.2
        e = boot.heading - heading
        assert abs(math.degrees(math.atan2(math.sin(e), math.cos(e)))) < 8.0


def test_heading_bootstrap_refuses_a_displacement_that_is_only_noise(world) -> None:
    """The base does not move (or the detector jitters more than the robot moves): the
    displacement after the creep is noise; the heading is not accepted, the robot stays
    stopped for good, the error says why with the numbers."""
    from select2plan.ros.controller import HeadingBootstrap

    scene, frame, cal = world
    r = frame.robot.floor
    for moves, noise in ((False, 0.01), (True, 0.08)):
        boot = HeadingBootstrap(cal, creep_distance=0.2, creep_speed=0.05, robot_radius=0.2)

        def step(t, fix, boot=boot):
            if fix is not None:
                boot.add_fix(*fix)
            return boot.step(t), 0.0

        cmds, _ = _creep_world(step, (r.x, r.y), r.theta, moves=moves, noise=noise, seed=3)
        assert boot.phase == "failed" and boot.heading is None, (moves, noise, boot.phase)
        assert "heading not accepted" in boot.error and "detection noise" in boot.error
        last_creep = max(i for i, (_, v, _) in enumerate(cmds) if v != 0.0)
        assert all(v == 0.0 for _, v, _ in cmds[last_creep + 1:])
        assert boot.creeps == 1  # a failed bootstrap does not creep again


def test_controller_bootstraps_the_heading_of_a_box_locator_before_tracking(world) -> None:
    """Through the controller, with a locator that gives a box (no heading, as YOLO): the
    state is 'bootstrapping' and no command turns until the heading is learned; a frame where
    the robot is not found during the creep stops it and the bootstrap starts over; then the
    plan is tracked from the learned heading (within a few degrees of the truth)."""
    from select2plan.envs.tpv.camera import apply_homography
    from select2plan.perception import RobotDetection, RobotNotFound

    scene, frame, cal = world
    clock = Clock()
    ctl, logs = _controller(cal, GeometricPlanner(), clock, max_missed_frames=0)
    g = frame.goal
    goal = lambda im: ((g.x, g.y, g.radius), (g.floor_x, g.floor_y))  # noqa: E731
    Hinv = np.linalg.inv(cal.homography)
    true = list((frame.robot.floor.x, frame.robot.floor.y, frame.robot.floor.theta))
    rng = np.random.default_rng(1)
    hide = {"at": 14}

    def locate(image):
        hide["at"] -= 1
        if hide["at"] == 0:
            raise RobotNotFound("no detection of class_id=0")
        fx, fy = true[0] + rng.normal(0, 0.004), true[1] + rng.normal(0, 0.004)
        px, py = apply_homography(Hinv, [[fx, fy]])[0]
        return RobotDetection(x=float(px), y=float(py), heading=None, confidence=0.9,
                              source="yolo", method="box_center")

    seen, cmds = [], []
    for i in range(400):
        if i % 5 == 0:
            ctl.frame_received(clock.t)
            ctl.observe(ctl.perceive(frame.image, clock.t, locate, goal))
        cmd = ctl.command()
        seen.append(cmd.state)
        cmds.append((cmd.v, cmd.omega, cmd.state))
        if cmd.state == "tracking":
            break
        if cmd.state == "planning":
            _wait(lambda: not ctl.planning)
        true[0] += cmd.v * 0.1 * math.cos(true[2])
        true[1] += cmd.v * 0.1 * math.sin(true[2])
        true[2] += cmd.omega * 0.1
        clock.t += 0.1
    assert seen[-1] == "tracking", sorted(set(seen))
    first_track = seen.index("planning")
    assert "bootstrapping" in seen[:first_track] and "failed" in seen[:first_track]  # the miss
    assert all(w == 0.0 and v in (0.0, 0.05) for v, w, _ in cmds[:first_track])
    assert ctl.bootstrap.creeps == 2  # the creep interrupted by the miss, then a whole one
    h = ctl.pose[2]
    err = math.atan2(math.sin(h - true[2]), math.cos(h - true[2]))
    assert abs(math.degrees(err)) < 5.0, math.degrees(err)
    assert any("heading bootstrap: heading" in m for m in logs)
    assert '"heading": "known"' in ctl.status_json()


def test_a_box_bottom_is_moved_robot_radius_away_from_the_camera(world) -> None:
    """A YOLO box's bottom-centre is the near rim of the round robot: the controller puts the
    robot's centre robot_radius beyond it (the box of the true robot disc, projected by the
    scene's camera, lands within 3 cm of the true centre; the raw point is ~robot_radius off)."""
    from select2plan.envs.tpv.camera import apply_homography
    from select2plan.perception import pose_from_boxes

    scene, frame, cal = world
    ctl, _ = _controller(cal, GeometricPlanner(), Clock())
    r = frame.robot.floor
    pts = [[r.x + 0.2 * math.cos(a), r.y + 0.2 * math.sin(a), z]
           for a in np.linspace(0, 2 * math.pi, 72, endpoint=False) for z in (0.0, 0.2)]
    uv, _ = scene.camera.project(pts)
    box = [*uv.min(axis=0), *uv.max(axis=0)]
    det = pose_from_boxes([box], [0.9], anchor="bottom")
    raw = apply_homography(cal.homography, [[det.x, det.y]])[0]
    assert math.hypot(raw[0] - r.x, raw[1] - r.y) > 0.15
    on = ctl._on_floor(det)
    fx, fy = on.floor_xy
    assert math.hypot(fx - r.x, fy - r.y) < 0.03
    # its pixel (the planner's robot) is the centre's floor contact: as the scene projects it
    assert on.method == "floor_contact" and on.heading is None
    assert math.hypot(on.x - frame.robot.x, on.y - frame.robot.y) < 3.0
    with pytest.raises(InputError, match="creep_speed"):
        ControlSettings(creep_speed=0.5)
    with pytest.raises(InputError, match="robot_radius"):
        ControlSettings(robot_radius=-0.1)


def test_heading_bootstrap_waits_for_steady_fixes_before_it_creeps(world) -> None:
    """Fixes that jump (the robot carried, or a detector jittering by more than the creep
    could tell apart) do not start a creep: it waits, stopped, and says why."""
    from select2plan.ros.controller import HeadingBootstrap

    scene, frame, cal = world
    r = frame.robot.floor
    boot = HeadingBootstrap(cal, creep_distance=0.2, creep_speed=0.05, robot_radius=0.2)
    for i, dx in enumerate((0.0, 0.1, 0.0, 0.1, 0.0)):
        boot.add_fix(1000.0 + i, (r.x + dx, r.y))
        assert boot.step(1000.0 + i) == 0.0 and boot.phase == "rest"
    assert "spread" in (boot.error or "") and boot.creeps == 0
    for i in range(3):
        boot.add_fix(1010.0 + i, (r.x, r.y))
    assert boot.step(1013.0) == 0.05 and boot.phase == "creep" and boot.error is None


def test_cli_robot_source_yolo_flags_and_early_errors(world, tmp_path, monkeypatch,
                                                      capsys) -> None:
    """``--robot-source yolo``: the flags reach the node's options and settings; what the CLI
    can tell before ROS starts is refused there: no --yolo-weights (usage, exit 2), weights
    that do not exist (bad input, exit 3), ultralytics not installed (exit 4, the extra);
    the node's own check (robot_source given with -p) says the same."""
    import sys

    import select2plan.ros.tpv_node as tpv_node
    from select2plan.cli import main

    _, _, cal = world
    cal.save(tmp_path / "CAL")
    weights = tmp_path / "robot.pt"
    weights.write_bytes(b"weights")
    seen: dict = {}
    monkeypatch.setattr(tpv_node, "run_tpv_node", lambda o, s, mp, ros_args=None: (
        seen.update(options=o, settings=s, make_planner=mp), 0)[1])
    base = ["ros", "tpv", "--calibration", str(tmp_path / "CAL"), "--robot-source", "yolo"]
    assert main(base + ["--yolo-weights", str(weights), "--yolo-class", "robot", "--yolo-conf",
                        "0.5", "--yolo-device", "cpu", "--yolo-imgsz", "320", "--yolo-anchor",
                        "center", "--robot-radius", "0.15", "--creep-distance", "0.25",
                        "--creep-speed", "0.04", "--safety-margin", "0.1"]) == 0
    o, s = seen["options"], seen["settings"]
    # the geometric planner keeps robot_radius + safety_margin, retrying at robot_radius
    planner = seen["make_planner"](cal, s)
    assert planner.clearance_m == pytest.approx(0.25) and s.safety_margin == 0.1
    assert planner.fallback_ratios == pytest.approx((0.6,))
    no_margin = seen["make_planner"](cal, dataclasses.replace(s, safety_margin=0.0))
    assert no_margin.clearance_m == pytest.approx(0.15) and no_margin.fallback_ratios == ()
    with pytest.raises(InputError, match="safety_margin"):
        ControlSettings(safety_margin=-0.01)
    with pytest.raises(InputError, match="creep_distance: .*between 0.05 and 1"):
        ControlSettings(creep_distance=0.03)
    assert (o.robot_source, o.yolo_weights, o.yolo_class, o.yolo_conf, o.yolo_device,
            o.yolo_imgsz, o.yolo_anchor) == ("yolo", str(weights), "robot", 0.5, "cpu", 320,
                                             "center")
    assert (s.robot_radius, s.creep_distance, s.creep_speed) == (0.15, 0.25, 0.04)
    capsys.readouterr()
    assert main(base) == 2
    assert "--yolo-weights: required with --robot-source yolo" in capsys.readouterr().err
    assert main(base + ["--yolo-weights", str(tmp_path / "none.pt")]) == 3
    assert "none.pt' is not an existing file" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "ultralytics", None)
    assert main(base + ["--yolo-weights", str(weights)]) == 4
    assert 'select2plan[yolo]' in capsys.readouterr().err
    # the node's check, for robot_source:=yolo given as a ROS parameter
    with pytest.raises(InputError, match="yolo_weights: required"):
        tpv_node.make_yolo_locator(tpv_node.NodeOptions(robot_source="yolo"))
    with pytest.raises(InputError, match="is not an existing file"):
        tpv_node.make_yolo_locator(tpv_node.NodeOptions(yolo_weights=str(tmp_path / "x.pt")))
    with pytest.raises(InputError, match="yolo_anchor"):
        tpv_node.make_yolo_locator(tpv_node.NodeOptions(yolo_weights=str(weights),
                                                        yolo_anchor="top"))
    with pytest.raises(ImportError, match=r"select2plan\[yolo\]"):
        tpv_node.make_yolo_locator(tpv_node.NodeOptions(yolo_weights=str(weights)))
    monkeypatch.delitem(sys.modules, "ultralytics")
    with pytest.raises(InputError, match="yolo_weights: .*robot.pt"):  # not a torch file
        tpv_node.make_yolo_locator(tpv_node.NodeOptions(yolo_weights=str(weights)))


class ViaPlanner:
    """Wraps a planner; puts a via point halfway to the first label (a bent first edge)."""

    name = "via"

    def __init__(self, inner) -> None:
        self.inner = inner

    def plan(self, inp, keypoints=None) -> Plan:
        plan = self.inner.plan(inp, keypoints)
        first = np.asarray(plan.keypoints.point(plan.labels[0]), dtype=np.float64)
        mid = (first + np.asarray(inp.robot_xy, dtype=np.float64)) / 2
        plan.via_px = [mid[None]] + [np.zeros((0, 2))] * (len(plan.labels) - 1)
        return plan


def test_the_node_tracks_a_plans_via_points_and_replans_by_labels(world) -> None:
    """A plan's via points (the fallback's bent first edge) are driven before their label,
    and ``replan_after`` still counts labels: the first label is the second waypoint."""
    scene, frame, cal = world
    clock = Clock()
    seen: list = []
    ctl = TPVController(cal, ViaPlanner(GeometricPlanner(keypoints=KeypointParams.default(
        640, 480))), ControlSettings(replan_after=1), clock=clock, log=lambda _m: None,
        keypoints=KeypointParams.default(cal.width, cal.height),
        on_plan=lambda plan, wp_floor, wp_img, obs: seen.append((plan, wp_img)))
    ctl.frame_received(clock.t)
    ctl.observe(_obs(scene, frame, clock.t))
    ctl.command()
    _wait(lambda: not ctl.planning)
    assert ctl.command().state == "tracking"
    plan, wp_img = seen[0]
    np.testing.assert_allclose(wp_img[0], plan.via_px[0][0])
    np.testing.assert_allclose(wp_img[1], plan.keypoints.point(plan.labels[0]))
    assert ctl._need == 2
