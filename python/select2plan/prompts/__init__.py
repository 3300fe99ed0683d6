"""Prompt templates (package data, user-overridable) and the history-injection builder."""

from select2plan.prompts.tpv import (
    TPV_ANSWER_SCHEMA,
    Example,
    PromptTemplates,
    build_tpv_conversation,
    encode_png,
    tpv_answer_validator,
)

__all__ = [
    "TPV_ANSWER_SCHEMA",
    "Example",
    "PromptTemplates",
    "build_tpv_conversation",
    "encode_png",
    "tpv_answer_validator",
]
