"""`select2plan sim`: closed-loop simulations in the synthetic TPV world."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from select2plan.cli._common import (
    add_cache_options,
    add_closed_loop_options,
    add_output_option,
    add_retrieval_options,
    add_seed_option,
    add_vlm_options,
    emit,
    nonnegative_int,
    note_embedder,
    positive_float,
    retrieval_config,
    say,
    vlm_config,
)
from select2plan.config import ClosedLoopConfig

_LOOP = ClosedLoopConfig()
_NOTES = {"oracle": "the synthetic world's ground truth (an oracle, no VLM)",
          "geometric": "the geometric fallback (no VLM, a non-VLM baseline)"}


def sim_tpv(args: argparse.Namespace) -> int:
    """Drive the robot to the goal in closed loop with any TPV planner and draw the run."""
    from select2plan._deps import cv2_module
    from select2plan.envs import draw_closed_loop, generate_frames, generate_scene, run_closed_loop
    from select2plan.factory import make_retriever, make_tpv_planner

    cv2 = cv2_module()
    cfg = ClosedLoopConfig(replan_after=args.replan_after, horizon=args.horizon, dt=args.dt)
    vlm = vlm_config(args)
    retrieval = retrieval_config(args)
    redraws: list[dict[str, Any]] = []
    frame = list(generate_frames(args.frame + 1, args.seed, rooms=1, cameras=1,
                                 redraws=redraws))[-1]
    variant = max((int(r["variant"]) for r in redraws if "variant" in r), default=0)
    scene = generate_scene(args.seed, 0, 0, variant=variant)
    assert frame.goal is not None
    retriever = None
    if vlm.kind not in _NOTES:
        retriever = make_retriever(retrieval)
        if retriever is not None:
            note_embedder(retriever.embedder)
    try:
        planner = make_tpv_planner(vlm, retriever, horizon=cfg.horizon,
                                   scenario=retrieval.scenario, keypoints=frame.keypoint_params,
                                   fail_fast=True, scene=scene)
        say(f"closed loop with {_NOTES.get(vlm.kind, planner.name)}")
        run = run_closed_loop(scene, frame.robot.floor, (frame.goal.floor_x, frame.goal.floor_y),
                              planner, replan_after=cfg.replan_after, dt=cfg.dt,
                              max_plans=cfg.max_plans, params=frame.keypoint_params,
                              tracker=cfg.gains.as_kwargs() or None)
    finally:
        if retriever is not None:
            retriever.close()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out / "run.png"), draw_closed_loop(scene, run)):
        raise OSError(f"{out / 'run.png'}: could not be written")
    doc = {"planner": planner.name, "seed": args.seed, "frame": args.frame,
           "scene": scene.camera_id, **run.to_json(),
           "outputs": [str(out / "run.png"), str(out / "run.json")]}
    (out / "run.json").write_text(json.dumps(doc, indent=1))
    status = "reached the goal" if run.reached else run.stop_reason
    say(f"{status}: {len(run.plans)} plans, {run.time_s:.1f} s, {run.path_length:.2f} m, "
        f"{run.goal_distance:.2f} m from the goal; wrote {out / 'run.png'}, {out / 'run.json'}")
    emit(doc)
    return 0 if run.reached else 1


def add_parsers(sub: Any) -> None:
    """The `sim` command group."""
    m = sub.add_parser("sim", help="closed-loop simulations")
    msub = m.add_subparsers(dest="sim_command", required=True)
    c = msub.add_parser("tpv", help="drive the robot to the goal in the synthetic world in "
                        "closed loop with any TPV planner (default: the world's ground truth, "
                        "an oracle) and draw the run; prints run.json; exits 1 when the robot "
                        "does not reach the goal")
    add_output_option(c, "sim-out")
    add_seed_option(c)
    c.add_argument("--frame", type=nonnegative_int, default=0,
                   help="which sampled start/goal (default: 0)")
    add_vlm_options(c, kinds=("oracle", "geometric", "gemini", "openai"), default="oracle",
                    flag="--planner",
                    oracle_help="the synthetic world's ground truth, privileged, no VLM")
    add_retrieval_options(c)
    add_cache_options(c)
    add_closed_loop_options(c)
    c.add_argument("--dt", type=positive_float, default=_LOOP.dt,
                   help=f"control period, s (default: {_LOOP.dt})")
    c.set_defaults(func=sim_tpv)
