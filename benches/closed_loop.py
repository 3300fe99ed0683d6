"""Closed loop in the synthetic TPV world: the oracle and the geometric fallback over sampled
start/goal pairs (issue "Reaching the goal").

For each seed, the first ``--frames`` sampled start/goal pairs of room 0, camera 0 (every sampled
pair has a goal the keypoint graph reaches: the generator keeps only those), driven with the
world's ground truth (the oracle) and with the geometric fallback (mask only). Prints one row per
run (seed, frame, planner, reached, collided, path length, time) and the totals; exits 1 when a
must-hold fails: the oracle reaches >= 95 % of the reachable goals, the fallback >= 90 %, no
collisions.

    python benches/closed_loop.py                       # seeds 1-10 x 4 frames = 40 pairs
    python benches/closed_loop.py --seeds 1 2 --frames 2
    python benches/closed_loop.py --planners geometric-fallback   # one planner only
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

from select2plan.envs import generate_frames, generate_scene, run_closed_loop
from select2plan.planners import GeometricPlanner
from select2plan.planners.base import TPVPlannerProtocol
from select2plan.planners.oracles import OracleTPVPlanner

MUST = {"oracle": 0.95, "geometric-fallback": 0.90}


@dataclass
class Row:
    """One closed-loop run."""

    seed: int
    frame: int
    planner: str
    blocked: bool
    reached: bool
    collided: bool
    path_m: float
    sim_s: float
    wall_s: float
    plans: int
    stop: str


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
            planners: list[TPVPlannerProtocol] = [
                OracleTPVPlanner(scene, params=f.keypoint_params),
                GeometricPlanner(keypoints=f.keypoint_params)]
            for planner in (p for p in planners if p.name in names):
                t0 = time.perf_counter()
                run = run_closed_loop(scene, f.robot.floor, (f.goal.floor_x, f.goal.floor_y),
                                      planner, params=f.keypoint_params, keep_frames=False)
                rows.append(Row(seed, i, planner.name, f.ground_truth.blocked, run.reached,
                                run.collided, run.path_length, run.time_s,
                                time.perf_counter() - t0, len(run.plans), run.stop_reason))
                r = rows[-1]
                print(f"| {r.seed:4d} | {r.frame:5d} | {r.planner:18s} "
                      f"| {'yes' if r.blocked else 'no':7s} "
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
    print("| seed | frame | planner            | blocked | reached | collided | path m "
          "| sim s  | wall s | plans | stop |")
    print("|---:|---:|---|---|---|---|---:|---:|---:|---:|---|")
    rows = run_pairs(args.seeds, args.frames, tuple(args.planners))
    ok = True
    print()
    print("| planner | pairs | reached | blocked pairs reached | collisions | mean path m "
          "(reached) | mean wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, need in MUST.items():
        mine = [r for r in rows if r.planner == name]
        if not mine:
            continue
        reached = [r for r in mine if r.reached]
        blocked = [r for r in mine if r.blocked]
        coll = sum(r.collided for r in mine)
        share = len(reached) / len(mine)
        mean_path = sum(r.path_m for r in reached) / max(1, len(reached))
        mean_wall = sum(r.wall_s for r in mine) / len(mine)
        print(f"| {name} | {len(mine)} | {len(reached)} ({100 * share:.0f} %) | "
              f"{sum(r.reached for r in blocked)}/{len(blocked)} | {coll} | {mean_path:.2f} | "
              f"{mean_wall:.2f} |")
        if share < need or coll:
            ok = False
            print(f"MUST-HOLD FAILED: {name} reached {100 * share:.0f} % (needs "
                  f"{100 * need:.0f} %), {coll} collisions", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
