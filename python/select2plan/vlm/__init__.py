"""VLM clients: one interface (``base.py``), Gemini through google-genai, any
OpenAI-compatible server (vLLM, Ollama, llama.cpp), defensive JSON parsing, a response cache."""

from __future__ import annotations

from typing import Any, Literal

from select2plan._lazy import lazy_attributes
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
from select2plan.vlm.retry import REPAIR_PROMPT, RetryPolicy, VLMConnectionError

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

_HINTS = {"gemini": ('google-genai', 'pip install "select2plan[gemini]"'),
          "openai": ("openai", 'pip install "select2plan[openai]"')}


def make_client(kind: Literal["gemini", "openai"], model: str, base_url: str | None = None,
                **kw: Any) -> VLMClient:
    """A client by name: ``"gemini"`` (:class:`GeminiClient`) or ``"openai"``
    (:class:`OpenAICompatClient`, which needs ``base_url``); ``kw`` goes to the constructor.
    A missing SDK raises ImportError with the install command."""
    if kind not in _HINTS:
        raise ValueError(f"kind: expected 'gemini' or 'openai', got {kind!r}")
    try:
        if kind == "gemini":
            from select2plan.vlm.gemini import GeminiClient

            return GeminiClient(model, base_url=base_url, **kw)
        from select2plan.vlm.openai_compat import OpenAICompatClient

        if base_url is None:
            raise ValueError("base_url: the OpenAI-compatible client needs the server's URL, "
                             "e.g. http://localhost:8000/v1")
        return OpenAICompatClient(model, base_url=base_url, **kw)
    except ImportError as e:
        pkg, cmd = _HINTS[kind]
        if e.name and e.name.split(".")[0] in ("google", "openai", "httpx", "httpx2"):
            raise ImportError(f"the {kind} client needs {pkg}: {cmd}") from e
        raise
