"""Evaluation: the metrics (``metrics``: TPV TS / D, FPV SR / SPL), the run-folder core every
harness writes through (``runfolder``: lock, atomic manifest, resumable results, failure
accounting and :func:`exit_status`), the TPV and FPV harnesses (``tpv``, ``fpv``), HTML reports
(``report``) and comparisons of finished runs (``comparison``)."""

from select2plan._lazy import lazy_attributes
from select2plan.eval.metrics import (
    dangerous_selected,
    lcs_length,
    path_crosses,
    spl_of,
    sr_spl,
    summarize_runs,
    trajectory_score,
)
from select2plan.eval.runfolder import EvalError, RunFolder, exit_status

_LAZY = {"TPVEvaluation": "tpv", "EvalConfig": "tpv", "FPVEvaluation": "fpv",
         "run_episode": "fpv", "compare": "comparison", "compare_html": "comparison",
         "compare_table": "comparison", "fpv_table": "comparison"}

__all__ = ["EvalConfig", "EvalError", "FPVEvaluation", "RunFolder", "TPVEvaluation", "compare",
           "compare_html", "compare_table", "dangerous_selected", "exit_status", "fpv_table",
           "lcs_length", "path_crosses", "run_episode", "spl_of", "sr_spl", "summarize_runs",
           "trajectory_score"]

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
