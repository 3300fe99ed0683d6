"""Moved to :mod:`select2plan.envs.tpv.closed_loop`; this old path re-exports its names."""

from select2plan.envs.tpv.closed_loop import (
    ClosedLoopRun,
    PlanStep,
    draw_closed_loop,
    frame_input,
    oracle_planner,
    run_closed_loop,
)

__all__ = ["ClosedLoopRun", "PlanStep", "draw_closed_loop", "frame_input", "oracle_planner",
           "run_closed_loop"]
