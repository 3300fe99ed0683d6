"""Planners: ``TPVPlanner`` (Select2Plan, third person) and ``GeometricPlanner`` (the geometric
fallback: a non-VLM baseline with the same output)."""

from select2plan.planners.tpv import (
    GeometricPlanner,
    KeypointSettings,
    Plan,
    TPVInput,
    TPVPlanner,
    plan_labels,
)

__all__ = ["GeometricPlanner", "KeypointSettings", "Plan", "TPVInput", "TPVPlanner",
           "plan_labels"]
