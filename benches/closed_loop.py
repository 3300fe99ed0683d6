"""Closed loop in the synthetic TPV world: the oracle and the geometric fallback over sampled
start/goal pairs (issue "Reaching the goal").

For each seed, the first ``--frames`` sampled start/goal pairs of room 0, camera 0 (every sampled
pair has a goal the keypoint graph reaches: the generator keeps only those), driven with the
world's ground truth (the oracle) and with the geometric fallback (mask + camera model). Prints
one row per run (seed, frame, planner, blocked, seen-reachable, reached, collided, path length,
time) and the totals; exits 1 when a must-hold fails: the oracle reaches >= 95 % of the
reachable goals (all of them), the fallback >= 90 % of the *seen-reachable* ones, no collisions.

Seen-reachable (:func:`seen_reachable`): a robot-radius disc can go from the start to the goal
(within the goal tolerance) over floor that is truly free AND that the camera shows free (the
floor mask plus what :func:`select2plan.planners.tpv.unoccluded_floor` frees), the robot's own
disc counting as free. The fallback must not drive through floor nobody has seen, so a goal
only reachable through hidden floor is not held against it; the bench still prints its rate over
all (truly reachable) goals.

    python benches/closed_loop.py                       # seeds 1-10 x 4 frames = 40 pairs
    python benches/closed_loop.py --seeds 1 2 --frames 2
    python benches/closed_loop.py --planners geometric-fallback   # one planner only
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from select2plan import geodesic_distance
from select2plan.envs import TPVFrame, TPVScene, generate_frames, generate_scene, run_closed_loop
from select2plan.planners import GeometricPlanner
from select2plan.planners.base import TPVPlannerProtocol
from select2plan.planners.oracles import OracleTPVPlanner
from select2plan.planners.tpv import unoccluded_floor

MUST = {"oracle": 0.95, "geometric-fallback": 0.90}


@dataclass
class Row:
    """One closed-loop run."""

    seed: int
    frame: int
    planner: str
    blocked: bool
    seen_reachable: bool
    reached: bool
    collided: bool
    path_m: float
    sim_s: float
    wall_s: float
    plans: int
    stop: str


def seen_reachable(scene: TPVScene, frame: TPVFrame) -> bool:
    """Whether the robot (a disc of the scene's radius) can reach the goal of ``frame`` (within
    goal radius + robot radius) through floor that is free in the world and shown free by the
    camera: the floor mask plus the hidden floor :func:`unoccluded_floor` proves free, and the
    robot's own disc (+3 cm: it stands there). Geodesic over those pixels
    (``select2plan.geodesic_distance`` in floor metres, clearance = robot radius)."""
    assert frame.goal is not None and frame.camera_model is not None
    true = scene.traversable_mask()
    h, w = true.shape
    ys, xs = np.mgrid[0:h, 0:w]
    fl = scene.to_floor(np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64))
    fl = fl.reshape(h, w, 2)
    r = scene.robot_radius
    rx, ry = frame.robot.floor.x, frame.robot.floor.y
    seen = unoccluded_floor(frame.floor_mask, frame.camera_model) & true
    seen |= true & (np.hypot(fl[..., 0] - rx, fl[..., 1] - ry) <= r + 0.03)
    try:
        field = geodesic_distance(seen, (frame.robot.x, frame.robot.y), clearance=r,
                                  floor_homography=scene.image_to_floor)
    except ValueError:  # the robot's pixel lacks the clearance in the seen floor
        return False
    tol = scene.goal_radius + scene.robot_radius
    near = np.hypot(fl[..., 0] - frame.goal.floor_x, fl[..., 1] - frame.goal.floor_y) <= tol
    return bool(np.isfinite(field[near]).any())


def run_pairs(seeds: list[int], frames: int,
              names: tuple[str, ...] = tuple(MUST)) -> list[Row]:
    """Every (seed, frame) pair with the planners named (both by default)."""
    rows: list[Row] = []
    for seed in seeds:
        redraws: list[dict[str, object]] = []
        pairs = list(generate_frames(frames, seed, redraws=redraws))
        variant = max((int(str(r["variant"])) for r in redraws if "variant" in r), default=0)
        scene = generate_scene(seed, 0, 0, variant=variant)
        for i, f in enumerate(pairs):
            assert f.goal is not None and f.ground_truth is not None
            seen = seen_reachable(scene, f)
            planners: list[TPVPlannerProtocol] = [
                OracleTPVPlanner(scene, params=f.keypoint_params),
                GeometricPlanner(keypoints=f.keypoint_params)]
            for planner in (p for p in planners if p.name in names):
                t0 = time.perf_counter()
                run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                                      planner, params=f.keypoint_params, keep_frames=False)
                rows.append(Row(seed, i, planner.name, f.ground_truth.blocked, seen, run.reached,
                                run.collided, run.path_length, run.time_s,
                                time.perf_counter() - t0, len(run.plans), run.stop_reason))
                r = rows[-1]
                print(f"| {r.seed:4d} | {r.frame:5d} | {r.planner:18s} "
                      f"| {'yes' if r.blocked else 'no':7s} "
                      f"| {'yes' if r.seen_reachable else 'no':14s} "
                      f"| {'yes' if r.reached else 'NO':7s} | {'YES' if r.collided else 'no':8s} "
                      f"| {r.path_m:6.2f} | {r.sim_s:6.1f} | {r.wall_s:6.2f} | {r.plans:5d} "
                      f"| {r.stop} |", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the pairs, print the table and totals; 1 when a must-hold fails."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 11)))
    ap.add_argument("--frames", type=int, default=4, help="start/goal pairs per seed")
    ap.add_argument("--planners", nargs="+", choices=list(MUST), default=list(MUST),
                    help="the planners to drive (default: both)")
    args = ap.parse_args(argv)
    print("| seed | frame | planner            | blocked | seen-reachable | reached | collided "
          "| path m | sim s  | wall s | plans | stop |")
    print("|---:|---:|---|---|---|---|---|---:|---:|---:|---:|---|")
    rows = run_pairs(args.seeds, args.frames, tuple(args.planners))
    ok = True
    print()
    print("| planner | pairs | reached | blocked pairs reached | seen-reachable | reached / "
          "seen-reachable | collisions | mean path m (reached) | mean wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, need in MUST.items():
        mine = [r for r in rows if r.planner == name]
        if not mine:
            continue
        reached = [r for r in mine if r.reached]
        blocked = [r for r in mine if r.blocked]
        seen = [r for r in mine if r.seen_reachable]
        seen_hit = sum(r.reached for r in seen)
        coll = sum(r.collided for r in mine)
        share = len(reached) / len(mine)
        seen_share = seen_hit / len(seen) if seen else 1.0
        mean_path = sum(r.path_m for r in reached) / max(1, len(reached))
        mean_wall = sum(r.wall_s for r in mine) / len(mine)
        print(f"| {name} | {len(mine)} | {len(reached)} ({100 * share:.0f} %) | "
              f"{sum(r.reached for r in blocked)}/{len(blocked)} | {len(seen)} | "
              f"{seen_hit}/{len(seen)} ({100 * seen_share:.0f} %) | {coll} | {mean_path:.2f} | "
              f"{mean_wall:.2f} |")
        # the oracle sees the world: its rate is over every (truly reachable) goal; the
        # fallback's over the goals the camera shows a way to
        rate, over = (share, "reachable") if name == "oracle" else (seen_share,
                                                                     "seen-reachable")
        if rate < need or coll:
            ok = False
            print(f"MUST-HOLD FAILED: {name} reached {100 * rate:.0f} % of the {over} goals "
                  f"(needs {100 * need:.0f} %), {coll} collisions", file=sys.stderr)
        else:
            print(f"must-hold ok: {name} reached {100 * rate:.1f} % of the {over} goals "
                  f"(needs {100 * need:.0f} %), 0 collisions")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
