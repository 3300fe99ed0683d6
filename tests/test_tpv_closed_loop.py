"""Closed loop in the synthetic world: the Rust tracker drives the plan, re-plans, collides."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import corridor_scene
from select2plan.envs import (
    ClosedLoopRun,
    draw_closed_loop,
    generate_scene,
    oracle_planner,
    run_closed_loop,
)
from select2plan.envs.tpv.geometry import points_in_polygon
from select2plan.keypoints import Keypoints
from select2plan.planners import (
    GeometricPlanner,
    OracleTPVPlanner,
    Plan,
    TPVInput,
    TPVPlannerProtocol,
)


class LabelPlanner:
    """A test planner: labels from a function of (input, keypoints), calls recorded."""

    name = "test"

    def __init__(self, choose):
        self.choose = choose
        self.calls: list[TPVInput] = []

    def plan(self, inp: TPVInput, keypoints: Keypoints | None = None) -> Plan:
        self.calls.append(inp)
        labels = [int(v) for v in self.choose(inp, keypoints)]
        return Plan(labels=labels, pixel_path=np.zeros((0, 2), np.float32), dangerous=[],
                    explanation="", planner=self.name, keypoints=keypoints)


@pytest.fixture(scope="module")
def world(synthetic_frames):
    """Room 0 of seed 0 and its first three frames (the session's, read-only)."""
    frames = list(synthetic_frames[:3])
    assert {f.room for f in frames} == {"synth0-room00"}
    return generate_scene(0, 0, 0), frames


def test_oracle_plans_are_driven_without_collision(world):
    scene, frames = world
    reached = 0
    for f in frames:
        oracle = OracleTPVPlanner(scene, horizon=4)
        calls = []

        def plan(inp, keypoints, oracle=oracle, calls=calls):
            calls.append(inp)
            return oracle.plan(inp, keypoints).labels

        run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                              LabelPlanner(plan))
        assert isinstance(run, ClosedLoopRun)
        assert not run.collided, run.stop_reason
        clear = scene.clearance(run.poses[:, :2])
        assert clear.min() >= scene.robot_radius
        assert len(calls) == len(run.plans) + (0 if run.reached else 1)
        # the planner saw the frame rendered where each plan starts
        for inp, p in zip(calls, run.plans, strict=False):
            assert inp.robot_xy == (p.frame.robot.x, p.frame.robot.y)
            assert (inp.image == p.frame.image).all()
        # every plan starts where the robot was when it was made, from a frame rendered there
        for p in run.plans:
            assert p.frame is not None
            assert p.frame.robot.floor.x == pytest.approx(p.pose[0])
            wp = p.frame.keypoints.path(p.labels, include_robot=False)
            if p.goal_appended:  # the finish: the goal itself after the labels
                wp = np.vstack([wp, [[p.frame.goal.x, p.frame.goal.y]]])
            np.testing.assert_allclose(p.waypoints_image, wp, atol=1e-3)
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


def riskiest_label(scene, inp, keypoints) -> list[int]:
    """A reckless planner: the keypoint closest to an obstacle or wall, beyond the first ring."""
    kf = scene.to_floor(keypoints.xy.astype(np.float64))
    robot = scene.to_floor(np.asarray([inp.robot_xy]))[0]
    clear = scene.clearance(kf)
    far = np.hypot(kf[:, 0] - robot[0], kf[:, 1] - robot[1]) > 0.5
    return [int(keypoints.labels[np.flatnonzero(far)[np.argmin(clear[far])]])]


def test_a_plan_into_an_obstacle_collides(world):
    scene, frames = world
    f = frames[0]
    kf = scene.to_floor(f.keypoints.xy.astype(np.float64))
    assert scene.clearance(kf).min() < scene.robot_radius  # such keypoints exist
    run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          LabelPlanner(lambda inp, kp: riskiest_label(scene, inp, kp)),
                          max_plans=5)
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
        run_closed_loop(scene, start, goal, LabelPlanner(lambda inp, kp: [9999]))
    with pytest.raises(TypeError, match="^planner:"):
        run_closed_loop(scene, start, goal, lambda frame: [1])  # a label callable is refused
    with pytest.raises(ValueError, match="^horizon:"):
        OracleTPVPlanner(scene, horizon=0)
    with pytest.raises(ValueError, match="^horizon:"), pytest.warns(DeprecationWarning):
        oracle_planner(0)
    with pytest.raises(ValueError, match="^wheel_base:"):
        run_closed_loop(scene, start, goal, wheel_base=0.3)


def test_any_tpv_planner_drives_the_loop(world):
    """The loop takes the protocol: the geometric fallback drives it too; the oracle is the
    default and matches the frames' own ground truth."""
    scene, frames = world
    f = frames[1]
    assert isinstance(GeometricPlanner(), TPVPlannerProtocol)
    assert isinstance(OracleTPVPlanner(scene), TPVPlannerProtocol)
    goal = (f.goal.floor_x, f.goal.floor_y)
    run = run_closed_loop(scene, f.robot.floor, goal, GeometricPlanner(), max_plans=3,
                          keep_frames=False)
    assert run.plans and all(len(p.labels) <= 4 for p in run.plans)
    default = run_closed_loop(scene, f.robot.floor, goal, max_plans=1)
    inp = TPVInput(image=f.image, robot_xy=(f.robot.x, f.robot.y),
                   goal=(f.goal.x, f.goal.y, f.goal.radius), floor_mask=f.floor_mask)
    plan = OracleTPVPlanner(scene).plan(inp, keypoints=f.keypoints)
    assert plan.ok and plan.labels == list(f.ground_truth.labels[:4])
    assert plan.dangerous == list(f.ground_truth.dangerous)
    assert list(default.plans[0].labels) == list(
        default.plans[0].frame.ground_truth.labels[:4])
    with pytest.warns(DeprecationWarning):
        legacy = oracle_planner(4)
    assert list(legacy(f)) == plan.labels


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


# ---- reaching the goal (issue "Reaching the goal") ----------------------------------------------


def test_a_goal_behind_an_obstacle_is_reached():
    """The goal is straight behind a long box: the oracle drives around it (the cost-to-go),
    finishes on the goal and never touches the box. (The fallback, which sees only the mask,
    is tested on the seeded pairs below: the box hides the floor behind it from the camera.)"""
    from select2plan.keypoints import KeypointParams

    sc = corridor_scene()
    params = KeypointParams.default(sc.width, sc.height)
    run = run_closed_loop(sc, (1.0, 1.0, 0.0), (5.0, 1.0), OracleTPVPlanner(sc), params=params,
                          keep_frames=False)
    assert run.reached and not run.collided, run.stop_reason
    assert run.poses[:, 1].max() > 2.6 + sc.robot_radius  # over the top of the box
    assert run.plans[-1].goal_appended
    assert np.allclose(run.plans[-1].waypoints_floor[-1], (5.0, 1.0))
    assert run.to_json()["plans"][-1]["goal_appended"] is True


# seeded start/goal pairs with the goal behind furniture (blocked), from benches/closed_loop.py
BLOCKED_PAIRS = [(1, 0), (4, 1), (7, 3)]


@pytest.mark.parametrize("seed, index", BLOCKED_PAIRS)
def test_seeded_goals_behind_furniture_are_reached(seed, index):
    from select2plan.envs import generate_frames

    f = list(generate_frames(index + 1, seed))[index]
    assert f.ground_truth.blocked
    sc = generate_scene(seed, 0, 0)
    for p in (OracleTPVPlanner(sc, params=f.keypoint_params),
              GeometricPlanner(keypoints=f.keypoint_params)):
        run = run_closed_loop(sc, f.robot.floor, (f.goal.floor_x, f.goal.floor_y), p,
                              params=f.keypoint_params, keep_frames=False)
        assert run.reached and not run.collided, (p.name, run.stop_reason)


def test_every_planner_finishes_on_the_goal(world):
    """A planner that only ever names the keypoint nearest the goal (then nothing) still
    arrives: the goal is appended once a plan ends within one ring spacing of it with a clear
    segment, and an empty plan next to the goal drives straight onto it."""
    scene, frames = world
    f = frames[0]
    goal_px = np.array([f.goal.x, f.goal.y])

    def nearest(inp, kp):
        d = np.hypot(*(kp.xy - goal_px).T)
        robot_d = math.hypot(inp.robot_xy[0] - goal_px[0], inp.robot_xy[1] - goal_px[1])
        return [int(kp.labels[np.argmin(d)])] if d.min() < robot_d - 1 else []

    run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          LabelPlanner(nearest), keep_frames=False)
    assert run.reached and not run.collided, run.stop_reason
    assert any(p.goal_appended for p in run.plans)
    far = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          LabelPlanner(lambda inp, kp: []), keep_frames=False)
    assert not far.reached and far.stop_reason == "the planner returned no labels"


def test_cli_sim_tpv_with_the_geometric_fallback(tmp_path, capsys):
    import json

    from select2plan.cli import main

    code = main(["sim", "tpv", "--planner", "geometric", "--out", str(tmp_path), "--seed", "1",
                 "--frame", "0"])  # a goal behind furniture
    out, err = capsys.readouterr()
    doc = json.loads(out)  # one JSON document on stdout: run.json's content
    assert doc == json.loads((tmp_path / "run.json").read_text())
    assert doc["planner"] == "geometric-fallback" and "geometric fallback" in err
    assert {"reached", "collided", "stop_reason"} <= set(doc)
    assert code == (0 if doc["reached"] else 1)
    assert doc["reached"] and not doc["collided"]
    with pytest.raises(SystemExit) as e:
        main(["sim", "tpv", "--planner", "nonsense", "--out", str(tmp_path)])
    assert e.value.code == 2


def _seeded_pair(seed: int, index: int):
    """Frame ``index`` of ``seed`` (room 0, camera 0) and its scene, as benches/closed_loop.py
    draws them (a redrawn scene variant when the generator replaced it)."""
    from select2plan.envs import generate_frames

    redraws: list[dict] = []
    f = list(generate_frames(index + 1, seed, redraws=redraws))[index]
    variant = max((int(r["variant"]) for r in redraws if "variant" in r), default=0)
    return f, generate_scene(seed, 0, 0, variant=variant)


def test_oracle_threads_a_passage_at_the_robot_radius():
    """Seed 6, pair 1: past the first plans the only way on is a passage that keeps more than
    the robot's radius but less than radius + margin along the straight keypoint edges; the
    oracle tries again at radius + half the margin instead of stopping there."""
    f, sc = _seeded_pair(6, 1)
    run = run_closed_loop(sc, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          OracleTPVPlanner(sc, params=f.keypoint_params),
                          params=f.keypoint_params, keep_frames=False)
    assert run.reached and not run.collided, run.stop_reason


def test_fallback_does_not_drive_a_robot_along_furniture():
    """Seed 17, pair 2: the mask puts the robot right beside a chair; the fallback's edges from
    the robot keep at least the robot's body clearance past the exempt start (they kept only
    the mask's clearance at the robot, a few centimetres, and the robot hit the chair)."""
    f, sc = _seeded_pair(17, 2)
    run = run_closed_loop(sc, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          GeometricPlanner(keypoints=f.keypoint_params),
                          params=f.keypoint_params, keep_frames=False)
    assert not run.collided, run.stop_reason


def test_a_run_without_any_plan_is_drawn_and_says_why(tmp_path):
    """Seed 3, pair 0: the mask-only fallback finds no safe keypoint from the start; the run
    keeps the frame it refused and the planner's reason, and its picture shows them (it
    raised)."""
    f, sc = _seeded_pair(3, 0)
    run = run_closed_loop(sc, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          GeometricPlanner(keypoints=f.keypoint_params, furniture_band=None),
                          params=f.keypoint_params)
    assert not run.plans and run.stop_reason == "the planner returned no labels"
    assert run.final_frame is not None and run.planner_error
    assert run.to_json()["planner_error"] == run.planner_error
    img = draw_closed_loop(sc, run)
    assert img.shape == (sc.height, 2 * sc.width + 6, 3)


# ---- localised from the camera (issue "Finding the robot and the goal") ----------------------


def test_localised_loop_bridges_missed_frames_with_the_track():
    """Seed 2's first pair, driven on the robot the camera sees (ArucoLocator + RobotTrack),
    not the simulator's pose: on the way the detector misses the marker in 4 frames in a row
    (steps 130-145: the robot passes behind furniture that hides half its marker); the track
    carries the pose through them with the commanded twist and the robot reaches the goal.
    Detection alone (no frame may be missed) loses the robot."""
    from select2plan.envs import Localise, generate_frames

    f = list(generate_frames(1, 2))[0]
    sc = generate_scene(2, 0, 0)
    goal = (f.goal.floor_x, f.goal.floor_y)

    def drive(opt):
        return run_closed_loop(sc, f.robot.floor, goal, OracleTPVPlanner(
            sc, params=f.keypoint_params), params=f.keypoint_params, keep_frames=False,
            localise=opt)

    run = drive(Localise())
    assert run.reached and not run.collided, run.stop_reason
    missed = [s for s in run.sightings if not s.found]
    assert missed and len(missed) < len(run.sightings)
    assert max(s.error for s in run.sightings) < 0.05  # the track's pose, metres off the truth
    assert run.to_json()["sightings"][0][:2] == [0, True]
    alone = drive(Localise(max_missed_frames=0))
    assert not alone.reached and alone.stop_reason.startswith("lost the robot"), \
        alone.stop_reason
    with pytest.raises(ValueError, match="localise.every"):
        Localise(every=0)
    with pytest.raises(ValueError, match="localise.locator"):
        Localise(locator=object())


def test_unoccluded_floor_frees_shadows_and_never_a_footprint():
    """The floor the fallback adds from the camera model (floor hidden behind furniture) is
    never inside a footprint, on every frame of several seeds, and it does add shadowed floor
    (the mask alone counts it as obstacle)."""
    from select2plan.planners.tpv import unoccluded_floor

    freed_total = 0
    for seed in (3, 16, 18, 26):
        f, sc = _seeded_pair(seed, 0)
        seen = unoccluded_floor(f.floor_mask, f.camera_model)
        assert (seen | ~f.floor_mask).all()  # the visible floor stays floor
        rr, cc = np.nonzero(seen & ~f.floor_mask)
        freed_total += len(rr)
        if not len(rr):
            continue
        X = f.camera_model.intersect_plane(np.column_stack([cc, rr]).astype(float), 0.0)
        inside = np.zeros(len(X), bool)
        for o in sc.obstacles:
            inside |= points_in_polygon(X[:, :2], o.footprint)
        assert not inside.any(), f"seed {seed}: {int(inside.sum())} freed pixels on furniture"
    assert freed_total > 1000


def test_unoccluded_floor_rejects_a_bad_band_or_frame():
    """A band that is not 0 < low <= high, a non-positive step or a mask of another size than
    the camera's frames is an InputError naming it."""
    from select2plan.errors import InputError
    from select2plan.planners.tpv import unoccluded_floor

    f, _ = _seeded_pair(3, 0)
    with pytest.raises(InputError, match="band"):
        unoccluded_floor(f.floor_mask, f.camera_model, band=(0.8, 0.3))
    with pytest.raises(InputError, match="step"):
        unoccluded_floor(f.floor_mask, f.camera_model, step=0.0)
    with pytest.raises(InputError, match="floor_mask"):
        unoccluded_floor(f.floor_mask[:-1], f.camera_model)
    with pytest.raises(InputError, match="furniture_band"):
        GeometricPlanner(furniture_band=(0.0, 0.5))


def test_fallback_plans_from_behind_furniture_with_the_camera_model():
    """Seed 11, pair 0: the mask counts the floor behind furniture as obstacle and the
    mask-only fallback stops short; with the frame's camera model it reaches the goal, without
    a collision."""
    f, sc = _seeded_pair(11, 0)
    goal = (f.goal.floor_x, f.goal.floor_y)
    old = run_closed_loop(sc, f.robot.floor, goal,
                          GeometricPlanner(keypoints=f.keypoint_params, furniture_band=None,
                                           bent_start=False),  # (the bent edge rescues it too)
                          params=f.keypoint_params, keep_frames=False)
    new = run_closed_loop(sc, f.robot.floor, goal, GeometricPlanner(keypoints=f.keypoint_params),
                          params=f.keypoint_params, keep_frames=False)
    assert not old.reached
    assert new.reached and not new.collided, new.stop_reason


def test_oracle_leaves_a_ring_by_ring_dead_end_with_a_longer_edge():
    """Seed 38, pair 0 (a fresh seed): after a few plans the oracle stood where no
    ring-by-ring chain gets nearer the goal at either clearance and stopped 2.3 m short; it
    now tries edges up to ``far_rings`` ring spacings (the world's clearance tests) and
    reaches the goal without a collision."""
    f, sc = _seeded_pair(38, 0)
    goal = (f.goal.floor_x, f.goal.floor_y)
    old = run_closed_loop(sc, f.robot.floor, goal,
                          OracleTPVPlanner(sc, params=f.keypoint_params, far_rings=None),
                          params=f.keypoint_params, keep_frames=False)
    assert not old.reached and old.stop_reason == "the planner returned no labels"
    new = run_closed_loop(sc, f.robot.floor, goal, OracleTPVPlanner(sc, params=f.keypoint_params),
                          params=f.keypoint_params, keep_frames=False)
    assert new.reached and not new.collided, new.stop_reason
    from select2plan.errors import InputError

    for bad in (2.5, float("nan")):
        with pytest.raises(InputError, match="far_rings"):
            OracleTPVPlanner(sc, far_rings=bad)


def test_fallback_takes_a_longer_straight_edge_where_the_rings_are_sparse():
    """Seed 26, pair 1: the robot stands behind a chair at the far side of the image, where the
    rings are 0.8 m apart; every ring-by-ring edge from it crosses the chair's silhouette
    (hidden floor), though the camera shows a way round. The fallback stopped there with no
    labels; it now tries edges up to ``far_neighbour`` ring spacings, under the same clearance
    tests, and reaches the goal without a collision."""
    f, sc = _seeded_pair(26, 1)
    goal = (f.goal.floor_x, f.goal.floor_y)
    old = run_closed_loop(sc, f.robot.floor, goal,
                          GeometricPlanner(keypoints=f.keypoint_params, far_neighbour=None,
                                           bent_start=False),  # (the bent edge rescues it too)
                          params=f.keypoint_params, keep_frames=False)
    assert not old.reached and not old.plans
    assert old.stop_reason == "the planner returned no labels"
    new = run_closed_loop(sc, f.robot.floor, goal, GeometricPlanner(keypoints=f.keypoint_params),
                          params=f.keypoint_params, keep_frames=False)
    assert new.reached and not new.collided, new.stop_reason


def test_fallback_rejects_a_far_neighbour_not_above_the_neighbour():
    """``far_neighbour`` must be None or a finite number of ring spacings above
    ``neighbour``: an InputError naming it."""
    from select2plan.errors import InputError

    for bad in (2.5, 1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="far_neighbour"):
            GeometricPlanner(neighbour=2.5, far_neighbour=bad)
    assert GeometricPlanner(far_neighbour=None).far_neighbour is None


def test_bench_seen_reachable_tells_shown_floor_from_hidden_floor(monkeypatch):
    """benches/closed_loop.py's classification: seed 18 pair 3 is reachable only through floor
    hidden behind furniture (not seen-reachable); seed 26 pair 1 has a way over shown floor."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benches" / "closed_loop.py"
    spec = importlib.util.spec_from_file_location("closed_loop_bench", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, bench)  # its dataclass looks itself up there
    spec.loader.exec_module(bench)
    f, sc = _seeded_pair(18, 3)
    assert not bench.seen_reachable(sc, f)
    f, sc = _seeded_pair(26, 1)
    assert bench.seen_reachable(sc, f)


def test_fallback_without_a_camera_model_sees_the_mask_alone():
    """A frame without a camera model (or ``furniture_band=None``) keeps the mask-only
    behaviour; with the model the fallback sees more floor than the mask, never less."""
    import dataclasses

    from select2plan.envs.tpv.closed_loop import frame_input

    f, _ = _seeded_pair(18, 2)
    inp = frame_input(f)
    assert inp.camera_model is f.camera_model is not None
    bare = dataclasses.replace(inp, camera_model=None)
    p = GeometricPlanner(keypoints=f.keypoint_params)
    assert np.array_equal(p.obstacle_view(bare), f.floor_mask)
    off = GeometricPlanner(keypoints=f.keypoint_params, furniture_band=None)
    assert np.array_equal(off.obstacle_view(inp), f.floor_mask)
    seen = p.obstacle_view(inp)
    assert (seen | ~f.floor_mask).all() and seen.sum() > f.floor_mask.sum()
    a = p.plan(bare, keypoints=f.keypoints)
    b = off.plan(inp, keypoints=f.keypoints)
    assert a.labels == b.labels and a.error == b.error


def test_fallback_bends_its_first_edge_out_of_a_gap_the_keypoints_miss():
    """Seed 44, pair 0: the robot stands in the gap between a chair and the wall; the camera
    shows the way out (down the gap, then under the chair), but every straight edge from the
    robot passes within the robot's radius of the chair's legs, so the fallback stopped with
    no labels. Its first edge may now bend along the shown floor: the plan carries the corners
    (``via_px``), each segment keeps the bent edge's clearance beyond the robot's own disc,
    and the closed loop drives through them to the goal without a collision."""
    from select2plan.envs.tpv.closed_loop import frame_input
    from select2plan.planners.tpv import BENT_MARGIN_M, _clearance_probe, _disc, _to_floor

    f, sc = _seeded_pair(44, 0)
    goal = (f.goal.floor_x, f.goal.floor_y)
    old_pl = GeometricPlanner(keypoints=f.keypoint_params, bent_start=False)
    assert not old_pl.plan(frame_input(f), keypoints=f.keypoints).labels
    old = run_closed_loop(sc, f.robot.floor, goal, old_pl, params=f.keypoint_params,
                          keep_frames=False)
    assert not old.reached and old.stop_reason == "the planner returned no labels"

    pl = GeometricPlanner(keypoints=f.keypoint_params)
    inp = frame_input(f)
    plan = pl.plan(inp, keypoints=f.keypoints)
    assert plan.ok and len(plan.via_px) == len(plan.labels) and len(plan.via_px[0])
    assert all(not len(v) for v in plan.via_px[1:])
    pts = plan.waypoints_px()
    assert len(pts) == len(plan.via_px[0]) + len(plan.labels)
    np.testing.assert_allclose(plan.pixel_path[1:], pts, atol=1e-3)
    # every segment of the bent edge keeps the robot's body + margin beyond its own disc
    H = inp.floor_homography
    seen = pl.obstacle_view(inp)
    robot = np.asarray(inp.robot_xy, np.float64)
    clear_at = _clearance_probe(seen | _disc(seen.shape, robot, pl.clearance_m, H), H)
    poly = np.vstack([robot[None], plan.via_px[0], pts[len(plan.via_px[0])][None]])
    body = pl.clearance_m * min(pl.fallback_ratios)
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        line = a + np.linspace(0, 1, int(np.hypot(*(b - a))) + 2)[:, None] * (b - a)
        away = np.hypot(*(_to_floor(H, line) - _to_floor(H, robot[None])[0]).T) >= \
            pl.clearance_m * min(pl.fallback_ratios)
        assert (clear_at(line)[away] >= body + BENT_MARGIN_M - 1e-9).all()
    new = run_closed_loop(sc, f.robot.floor, goal, pl, params=f.keypoint_params,
                          keep_frames=False)
    assert new.reached and not new.collided, new.stop_reason
    assert len(new.plans[0].waypoints_floor) > len(new.plans[0].labels)  # corners driven


def test_plan_waypoints_put_via_points_before_their_label():
    """``Plan.waypoints_px``: each label's via points, then the label; re-planning counts
    labels, not via points; a via list that does not match the labels is refused."""
    from select2plan.keypoints import KeypointParams
    from select2plan.planners.base import Plan

    kp = KeypointParams.default(320, 240).compute(np.ones((240, 320), bool), (160.0, 120.0))
    a, b = (int(v) for v in kp.labels[:2])
    via = [np.array([[150.0, 110.0], [140.0, 100.0]]), np.zeros((0, 2))]
    plan = Plan(labels=[a, b], pixel_path=kp.path([a, b]), dangerous=[], explanation="",
                planner="t", keypoints=kp, via_px=via)
    np.testing.assert_allclose(plan.waypoints_px(),
                               [[150, 110], [140, 100], kp.point(a), kp.point(b)])
    assert plan.points_before_replan(1, 4) == 3
    assert plan.points_before_replan(2, 5) == 4
    assert plan.points_before_replan(3, 5) == 5  # fewer labels: all, goal included
    straight = Plan(labels=[a, b], pixel_path=kp.path([a, b]), dangerous=[], explanation="",
                    planner="t", keypoints=kp)
    np.testing.assert_allclose(straight.waypoints_px(), kp.path([a, b], include_robot=False))
    assert straight.points_before_replan(1, 2) == 1
    assert "via_px" in straight.to_json()
    with pytest.raises(ValueError, match="via_px has 1 entries for 2 labels"):
        Plan(labels=[a, b], pixel_path=kp.path([a, b]), dangerous=[], explanation="",
             planner="t", keypoints=kp, via_px=via[:1]).waypoints_px()
    with pytest.raises(ValueError, match=r"via_px\[0\] is not finite"):
        Plan(labels=[a, b], pixel_path=kp.path([a, b]), dangerous=[], explanation="",
             planner="t", keypoints=kp, via_px=[np.array([[np.nan, 1.0]]), via[1]]
             ).waypoints_px()


def test_fallback_does_not_alternate_between_two_places_at_two_clearances():
    """Seed 63, pair 0: from one place nothing is reachable at the full clearance, so the
    fallback plans at the body's and its cost-to-go goes through a passage open only at that
    clearance; from the next place the full clearance plans again, and its cost-to-go (the
    wide detour) sent the robot back: 35 plans alternating between the two, gave up after
    120 s. An end must now make progress at the body's clearance too, so the robot goes on
    through the passage and reaches the goal."""
    f, sc = _seeded_pair(63, 0)
    run = run_closed_loop(sc, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                          GeometricPlanner(keypoints=f.keypoint_params),
                          params=f.keypoint_params, keep_frames=False, max_plans=12)
    assert run.reached and not run.collided, run.stop_reason
    places = {tuple(np.round(p.pose[:2], 2)) for p in run.plans}
    assert len(places) == len(run.plans)  # never planned twice from the same place
