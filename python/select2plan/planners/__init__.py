"""Planners: ``TPVPlanner`` (Select2Plan, third person), ``GeometricPlanner`` (the geometric
fallback: a non-VLM baseline with the same output), ``FPVPlanner`` (first person, in
:mod:`.fpv`) and the oracles (:mod:`.oracles`), all behind the protocols of :mod:`.base`
(:class:`TPVPlannerProtocol`, :class:`FPVPolicy`).

The oracles and ``FPVPlanner`` resolve lazily (``select2plan.planners.OracleTPVPlanner`` imports
the synthetic world on first use).
"""

from select2plan._lazy import lazy_attributes
from select2plan.planners.base import (
    Decision,
    FPVPolicy,
    Plan,
    TPVInput,
    TPVPlannerProtocol,
    transcript_json,
)
from select2plan.planners.tpv import GeometricPlanner, KeypointSettings, TPVPlanner

_LAZY = {
    "FPVPlanner": "fpv",
    "OracleFPVPlanner": "oracles.fpv",
    "OracleTPVPlanner": "oracles.tpv",
}

__all__ = ["Decision", "FPVPlanner", "FPVPolicy", "GeometricPlanner", "KeypointSettings",
           "OracleFPVPlanner", "OracleTPVPlanner", "Plan", "TPVInput", "TPVPlanner",
           "TPVPlannerProtocol", "transcript_json"]

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
