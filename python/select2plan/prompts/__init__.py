"""Prompt templates (package data, user-overridable) and the history-injection builder."""

from select2plan.prompts.fpv import (
    FPV_ANSWER_SCHEMA,
    FPVExample,
    FPVPromptTemplates,
    answer_objects,
    build_fpv_conversation,
    command_list,
    fpv_answer_validator,
)
from select2plan.prompts.tpv import (
    TPV_ANSWER_SCHEMA,
    Example,
    PromptTemplates,
    build_tpv_conversation,
    encode_png,
    tpv_answer_validator,
)

__all__ = [
    "FPV_ANSWER_SCHEMA",
    "FPVExample",
    "FPVPromptTemplates",
    "answer_objects",
    "build_fpv_conversation",
    "command_list",
    "fpv_answer_validator",
    "TPV_ANSWER_SCHEMA",
    "Example",
    "PromptTemplates",
    "build_tpv_conversation",
    "encode_png",
    "tpv_answer_validator",
]
