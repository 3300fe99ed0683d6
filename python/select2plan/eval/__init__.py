"""Evaluation: the TPV Trajectory Score and dangerous count (``metrics``), and the harness that
writes traceable, resumable runs (``tpv``: manifest, frames.csv, summary.json, report.html)."""

from select2plan._lazy import lazy_attributes
from select2plan.eval.metrics import (
    dangerous_selected,
    lcs_length,
    path_crosses,
    summarize_runs,
    trajectory_score,
)

_LAZY = {"TPVEvaluation": "tpv", "EvalConfig": "tpv", "EvalError": "tpv", "compare": "tpv"}

__all__ = ["EvalConfig", "EvalError", "TPVEvaluation", "compare", "dangerous_selected",
           "lcs_length", "path_crosses", "summarize_runs", "trajectory_score"]

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
