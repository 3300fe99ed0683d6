"""`select2plan sim`: closed-loop simulations in the synthetic TPV world."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from select2plan.cli._common import (
    add_closed_loop_options,
    add_output_option,
    add_seed_option,
    emit,
    nonnegative_int,
    positive_float,
    say,
)
from select2plan.config import ClosedLoopConfig

_LOOP = ClosedLoopConfig()


def sim_tpv(args: argparse.Namespace) -> int:
    """Track the synthetic world's ground-truth plan (an oracle) in closed loop and draw it."""
    from select2plan._deps import cv2_module
    from select2plan.envs import draw_closed_loop, generate_frames, generate_scene, run_closed_loop
    from select2plan.planners.oracles import OracleTPVPlanner

    cv2 = cv2_module()
    cfg = ClosedLoopConfig(replan_after=args.replan_after, horizon=args.horizon, dt=args.dt)
    frame = list(generate_frames(args.frame + 1, args.seed, rooms=1, cameras=1))[-1]
    scene = generate_scene(args.seed, 0, 0)
    assert frame.goal is not None
    say("closed loop with the synthetic world's ground-truth planner (an oracle, no VLM)")
    run = run_closed_loop(scene, frame.robot.floor, (frame.goal.floor_x, frame.goal.floor_y),
                          OracleTPVPlanner(scene, horizon=cfg.horizon),
                          replan_after=cfg.replan_after, dt=cfg.dt,
                          max_plans=cfg.max_plans, tracker=cfg.gains.as_kwargs() or None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out / "run.png"), draw_closed_loop(scene, run)):
        raise OSError(f"{out / 'run.png'}: could not be written")
    doc = run.to_json()
    (out / "run.json").write_text(json.dumps(doc, indent=1))
    status = "reached the goal" if run.reached else run.stop_reason
    say(f"{status}: {len(run.plans)} plans, {run.time_s:.1f} s, {run.path_length:.2f} m, "
        f"{run.goal_distance:.2f} m from the goal; wrote {out / 'run.png'}, {out / 'run.json'}")
    emit({**{k: v for k, v in doc.items() if k != "poses"},
          "outputs": [str(out / "run.png"), str(out / "run.json")]})
    return 0 if run.reached else 1


def add_parsers(sub: Any) -> None:
    """The `sim` command group."""
    m = sub.add_parser("sim", help="closed-loop simulations")
    msub = m.add_subparsers(dest="sim_command", required=True)
    c = msub.add_parser("tpv", help="track the synthetic world's ground-truth plan in closed "
                        "loop (oracle planner, no VLM) and draw the run; exits 1 when the robot "
                        "does not reach the goal")
    add_output_option(c, "sim-out")
    add_seed_option(c)
    c.add_argument("--frame", type=nonnegative_int, default=0,
                   help="which sampled start/goal (default: 0)")
    add_closed_loop_options(c)
    c.add_argument("--dt", type=positive_float, default=_LOOP.dt,
                   help=f"control period, s (default: {_LOOP.dt})")
    c.set_defaults(func=sim_tpv)
