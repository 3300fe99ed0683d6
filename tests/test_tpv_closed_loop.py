"""Closed loop in the synthetic world: the Rust tracker drives the plan, re-plans, collides."""

from __future__ import annotations

import math

import numpy as np
import pytest

from select2plan.envs import (
    ClosedLoopRun,
    draw_closed_loop,
    generate_frames,
    generate_scene,
    oracle_planner,
    run_closed_loop,
)


@pytest.fixture(scope="module")
def world():
    frames = list(generate_frames(3, 0, rooms=1, cameras=1))
    return generate_scene(0, 0, 0), frames


def test_oracle_plans_are_driven_without_collision(world):
    scene, frames = world
    reached = 0
    for f in frames:
        calls = []

        def planner(frame, calls=calls):
            calls.append(frame)
            return oracle_planner(4)(frame)

        run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y), planner)
        assert isinstance(run, ClosedLoopRun)
        assert not run.collided, run.stop_reason
        clear = scene.clearance(run.poses[:, :2])
        assert clear.min() >= scene.robot_radius
        assert len(calls) == len(run.plans) + (0 if run.reached else 1)
        # every plan starts where the robot was when it was made, from a frame rendered there
        for p in run.plans:
            assert p.frame is not None
            assert p.frame.robot.floor.x == pytest.approx(p.pose[0])
            np.testing.assert_allclose(p.waypoints_image,
                                       p.frame.keypoints.path(p.labels, include_robot=False),
                                       atol=1e-3)
        reached += run.reached
        if run.reached:
            end = run.poses[-1]
            assert math.hypot(end[0] - f.goal.floor_x, end[1] - f.goal.floor_y) <= (
                scene.goal_radius + scene.robot_radius)
    assert reached >= 2


def test_replans_after_the_requested_number_of_points(world):
    scene, frames = world
    f = max(frames, key=lambda fr: len(fr.ground_truth.labels))
    assert len(f.ground_truth.labels) >= 5
    goal = (f.goal.floor_x, f.goal.floor_y)
    one = run_closed_loop(scene, f.robot.floor, goal, replan_after=1, keep_frames=False)
    four = run_closed_loop(scene, f.robot.floor, goal, replan_after=4, keep_frames=False)
    assert len(one.plans) > len(four.plans) >= 1
    # with replan_after=1 a new plan starts near the first point of the previous one
    for prev, nxt in zip(one.plans, one.plans[1:], strict=False):
        d = math.hypot(nxt.pose[0] - prev.waypoints_floor[0, 0],
                       nxt.pose[1] - prev.waypoints_floor[0, 1])
        assert d < 0.15


def riskiest_label(scene, frame) -> list[int]:
    """A reckless planner: the keypoint closest to an obstacle or wall, beyond the first ring."""
    kf = scene.to_floor(frame.keypoints.xy.astype(np.float64))
    clear = scene.clearance(kf)
    far = np.hypot(kf[:, 0] - frame.robot.floor.x, kf[:, 1] - frame.robot.floor.y) > 0.5
    return [int(frame.keypoints.labels[np.flatnonzero(far)[np.argmin(clear[far])]])]


def test_a_plan_into_an_obstacle_collides(world):
    scene, frames = world
    f = frames[0]
    kf = scene.to_floor(f.keypoints.xy.astype(np.float64))
    assert scene.clearance(kf).min() < scene.robot_radius  # such keypoints exist
    run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          lambda frame: riskiest_label(scene, frame), max_plans=5)
    assert run.collided and run.stop_reason == "collision"
    hit = run.poses[run.collision_step]
    assert scene.clearance(hit[None, :2])[0] < scene.robot_radius
    assert scene.clearance(run.poses[: run.collision_step, :2]).min() >= scene.robot_radius
    img = draw_closed_loop(scene, run)
    assert img.shape == (scene.height, 2 * scene.width + 6, 3)


def test_picture_of_a_run(world, tmp_path):
    import cv2

    scene, frames = world
    f = frames[0]
    run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y))
    img = draw_closed_loop(scene, run)
    assert img.shape == (scene.height, 2 * scene.width + 6, 3) and img.dtype == np.uint8
    # the driven trajectory is drawn in blue (BGR 230, 120, 20) along its projected pixels
    traj = np.round(scene.to_image(run.poses[:, :2])).astype(int)
    mid = traj[len(traj) // 2]
    patch = img[mid[1] - 2: mid[1] + 3, scene.width + 6 + mid[0] - 2: scene.width + 6 + mid[0] + 3]
    assert (np.abs(patch.astype(int) - [230, 120, 20]).sum(-1) < 60).any()
    out = tmp_path / "run.png"
    assert cv2.imwrite(str(out), img) and out.stat().st_size > 10_000
    js = run.to_json()
    assert js["steps"] == len(run.poses) - 1 and len(js["plans"]) == len(run.plans)


def test_differential_drive_and_tracker_overrides(world):
    scene, frames = world
    f = frames[2]
    run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          wheel_base=0.3, max_wheel_speed=0.3, tracker={"v_max": 0.3},
                          keep_frames=False)
    assert not run.collided
    assert np.hypot(*np.diff(run.poses[:, :2], axis=0).T).max() <= 0.3 * run.dt + 1e-9


def test_bad_arguments(world):
    scene, frames = world
    f = frames[0]
    start, goal = f.robot.floor, (f.goal.floor_x, f.goal.floor_y)
    with pytest.raises(ValueError, match="^replan_after:"):
        run_closed_loop(scene, start, goal, replan_after=0)
    with pytest.raises(ValueError, match="^dt:"):
        run_closed_loop(scene, start, goal, dt=0)
    with pytest.raises(ValueError, match="^goal_floor:"):
        run_closed_loop(scene, start, (math.nan, 0.0))
    with pytest.raises(ValueError, match="^start:"):
        run_closed_loop(scene, (math.nan, 0.0, 0.0), goal)
    ob = scene.obstacles[0].footprint.mean(axis=0)
    with pytest.raises(ValueError, match="^start:.*touches"):
        run_closed_loop(scene, (ob[0], ob[1], 0.0), goal)
    with pytest.raises(ValueError, match="label 9999"):
        run_closed_loop(scene, start, goal, lambda frame: [9999])
    with pytest.raises(ValueError, match="^horizon:"):
        oracle_planner(0)
    with pytest.raises(ValueError, match="^wheel_base:"):
        run_closed_loop(scene, start, goal, wheel_base=0.3)


def test_cli_sim_tpv(tmp_path):
    import json

    from select2plan.cli import main

    assert main(["sim", "tpv", "--out", str(tmp_path), "--seed", "1", "--frame", "1"]) == 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["plans"] and not run["collided"]
    assert (tmp_path / "run.png").stat().st_size > 10_000
    for bad in (["--frame", "-1"], ["--dt", "0"], ["--replan-after", "0"]):
        with pytest.raises(SystemExit) as e:
            main(["sim", "tpv", "--out", str(tmp_path), *bad])
        assert e.value.code == 2
