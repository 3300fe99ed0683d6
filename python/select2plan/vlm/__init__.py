"""VLM clients: one interface (``base.py``), Gemini through google-genai, any
OpenAI-compatible server (vLLM, Ollama, llama.cpp), defensive JSON parsing, a response cache."""

from __future__ import annotations

from typing import Any, Literal

from select2plan._lazy import lazy_attributes
from select2plan.errors import InputError
from select2plan.vlm.base import (
    Conversation,
    ImagePart,
    Turn,
    Usage,
    Validator,
    VLMBadAnswer,
    VLMClient,
    VLMError,
    VLMHTTPError,
    VLMRateLimited,
    VLMReply,
    VLMTimeout,
)
from select2plan.vlm.cache import ResponseCache, VLMCacheMiss, cache_key
from select2plan.vlm.parsing import check_schema, extract_json
from select2plan.vlm.retry import REPAIR_PROMPT, RetryPolicy, TransientError, VLMConnectionError

_LAZY = {
    "GeminiClient": "gemini",
    "OpenAICompatClient": "openai_compat",
}

__all__ = [
    "REPAIR_PROMPT",
    "Conversation",
    "GeminiClient",
    "ImagePart",
    "OpenAICompatClient",
    "ResponseCache",
    "RetryPolicy",
    "TransientError",
    "Turn",
    "Usage",
    "VLMBadAnswer",
    "VLMCacheMiss",
    "VLMClient",
    "VLMConnectionError",
    "VLMError",
    "VLMHTTPError",
    "VLMRateLimited",
    "VLMReply",
    "VLMTimeout",
    "Validator",
    "cache_key",
    "check_schema",
    "extract_json",
    "make_client",
]

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())

def make_client(kind: Literal["gemini", "openai"], model: str, base_url: str | None = None,
                **kw: Any) -> VLMClient:
    """A client by name: ``"gemini"`` (:class:`GeminiClient`) or ``"openai"``
    (:class:`OpenAICompatClient`, which needs ``base_url``); ``kw`` goes to the constructor.
    A missing SDK raises :class:`~select2plan.errors.MissingDependencyError` (an
    ``ImportError``) with the install command and the no-VLM fallback."""
    if kind not in ("gemini", "openai"):
        raise InputError(f"kind: expected 'gemini' or 'openai', got {kind!r}")
    if kind == "gemini":
        from select2plan.vlm.gemini import GeminiClient

        return GeminiClient(model, base_url=base_url, **kw)
    from select2plan.vlm.openai_compat import OpenAICompatClient

    if base_url is None:
        raise InputError("base_url: the OpenAI-compatible client needs the server's URL, "
                         "e.g. http://localhost:8000/v1")
    return OpenAICompatClient(model, base_url=base_url, **kw)
