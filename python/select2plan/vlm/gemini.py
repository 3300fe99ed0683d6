"""Gemini through google-genai (``pip install "select2plan[gemini]"``).

One request per attempt: ``models.generate_content`` with multi-turn ``contents`` (user / model,
inline images), the system instruction, ``response_mime_type="application/json"`` and the answer's
JSON schema, temperature and an output-token bound. The SDK's own retries are switched off
(``HttpRetryOptions(attempts=1)``) so that the shared loop (:mod:`select2plan.vlm.retry`) is the
only one, with its bounds and its reading of ``Retry-After``.

The model id is configuration: pass the one you use (e.g. ``"gemini-2.5-flash"``); there is no
default, so nothing silently points at a retired model.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal

from select2plan._deps import missing
from select2plan.errors import InputError
from select2plan.vlm.base import Conversation, VLMHTTPError
from select2plan.vlm.cache import ResponseCache
from select2plan.vlm.images import GEMINI_IMAGE_BUDGET, GEMINI_MAX_REQUEST_BYTES, ImageBudget
from select2plan.vlm.retry import (
    ExchangeClient,
    RawAnswer,
    TransientError,
    TransientKind,
    retry_after_from_headers,
)

try:
    from google import genai
    from google.genai import errors as genai_errors
    from google.genai import types
except ImportError as e:  # the install hint (and the no-VLM fallback) from the one table
    raise missing("google.genai", "the Gemini client", e) from e

GeminiJSONMode = Literal["json_schema", "openapi", "json_object", "none"]

_RETRYABLE = {408, 429}  # and every 5xx


def _transport_errors() -> tuple[tuple[type[BaseException], ...], tuple[type[BaseException], ...]]:
    """(timeout classes, other transport classes) of httpx and httpx2, whichever are installed:
    google-genai sends with either, and lets their exceptions through."""
    timeouts: list[type[BaseException]] = []
    transport: list[type[BaseException]] = []
    for name in ("httpx", "httpx2"):
        try:
            mod = __import__(name)
        except ImportError:
            continue
        timeouts.append(mod.TimeoutException)
        transport.append(mod.TransportError)
    return tuple(timeouts), tuple(transport)


_TIMEOUTS, _TRANSPORT = _transport_errors()
_DURATION = re.compile(r"^\s*([0-9]+(?:\.[0-9]*)?)s\s*$")


def _retry_delay_from_details(details: Any) -> float | None:
    """``google.rpc.RetryInfo.retryDelay`` (e.g. ``"37s"``) from an error body, in seconds."""
    try:
        items = details.get("error", details).get("details") or []
    except AttributeError:
        return None
    for item in items:
        if isinstance(item, dict) and str(item.get("@type", "")).endswith("RetryInfo"):
            m = _DURATION.match(str(item.get("retryDelay", "")))
            if m:
                return float(m.group(1))
    return None


class GeminiClient(ExchangeClient):
    """A :class:`~select2plan.vlm.base.VLMClient` for the Gemini API.

    ``model``: the model id (required, e.g. ``"gemini-2.5-flash"``). ``api_key``: defaults to
    ``GEMINI_API_KEY``, then ``GOOGLE_API_KEY``. ``base_url``: another endpoint (a proxy, or a
    local stub in tests). ``api_version``: path version (``"v1beta"``, where the JSON-schema
    output config is documented). ``json_mode``: ``"json_schema"`` sends the schema as
    ``response_json_schema`` (plain JSON Schema), ``"openapi"`` as ``response_schema`` (Gemini's
    OpenAPI subset), ``"json_object"`` asks for JSON without a schema, ``"none"`` asks for
    nothing. ``max_output_tokens`` bounds thinking tokens too on thinking models; set
    ``thinking_budget`` to bound those. Prices are USD per million tokens (thinking tokens are
    billed as output). ``sleep`` / ``clock`` are injectable for tests. ``image_budget``
    (default :data:`~select2plan.vlm.images.GEMINI_IMAGE_BUDGET`) is what planners resize and
    encode images to; ``max_request_bytes`` (default 20 MB, the API's inline-request limit) is
    checked before every send.
    """

    provider = "gemini"
    default_image_budget = GEMINI_IMAGE_BUDGET
    default_max_request_bytes = GEMINI_MAX_REQUEST_BYTES
    model_hint = "e.g. 'gemini-2.5-flash'"

    def __init__(self, model: str, *, api_key: str | None = None, base_url: str | None = None,
                 api_version: str | None = "v1beta", timeout_s: float = 60.0,
                 max_retries: int = 4, max_repairs: int = 2, temperature: float | None = 0.0,
                 max_output_tokens: int | None = 8192, thinking_budget: int | None = None,
                 json_mode: GeminiJSONMode = "json_schema", cache: ResponseCache | None = None,
                 price_in_per_mtok: float | None = None,
                 price_out_per_mtok: float | None = None, deadline_s: float | None = 300.0,
                 check_schema: bool = True, sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic, seed: int | None = None,
                 extra_config: Mapping[str, Any] | None = None,
                 image_budget: ImageBudget | None = None,
                 max_request_bytes: int | None = None) -> None:
        super().__init__(model, max_retries=max_retries, max_repairs=max_repairs,
                         deadline_s=deadline_s, cache=cache,
                         price_in_per_mtok=price_in_per_mtok,
                         price_out_per_mtok=price_out_per_mtok, check_schema=check_schema,
                         sleep=sleep, clock=clock, seed=seed, image_budget=image_budget,
                         max_request_bytes=max_request_bytes)
        if json_mode not in ("json_schema", "openapi", "json_object", "none"):
            raise InputError(f"json_mode: expected 'json_schema', 'openapi', 'json_object' or "
                             f"'none', got {json_mode!r}")
        if timeout_s <= 0:
            raise InputError(f"timeout_s must be > 0, got {timeout_s}")
        key = api_key or os.environ.get("GEMINI_API_KEY") or os.environ.get("GOOGLE_API_KEY")
        if not key:
            raise InputError("api_key: no Gemini API key; pass api_key= or set GEMINI_API_KEY "
                             "(get one at https://aistudio.google.com/apikey)")
        self.base_url = base_url
        self.api_version = api_version
        self.timeout_s = float(timeout_s)
        self.temperature = temperature
        self.max_output_tokens = max_output_tokens
        self.thinking_budget = thinking_budget
        self.json_mode: GeminiJSONMode = json_mode
        self.extra_config = dict(extra_config or {})
        http_options = types.HttpOptions(
            base_url=base_url, api_version=api_version,
            timeout=max(1, round(self.timeout_s * 1000)),  # milliseconds
            retry_options=types.HttpRetryOptions(attempts=1),  # ours are the only retries
        )
        self._client = genai.Client(vertexai=False, api_key=key, http_options=http_options)

    def __repr__(self) -> str:
        where = f", base_url={self.base_url!r}" if self.base_url else ""
        return f"GeminiClient({self.model!r}{where})"

    def _params(self) -> dict[str, Any]:
        return {"temperature": self.temperature, "max_output_tokens": self.max_output_tokens,
                "thinking_budget": self.thinking_budget, "json_mode": self.json_mode,
                "extra_config": self.extra_config}

    def _contents(self, conversation: Conversation) -> list[types.Content]:
        contents = []
        for turn in conversation.turns:
            parts = [types.Part.from_text(text=turn.text)] if turn.text or not turn.images else []
            parts += [types.Part.from_bytes(data=im.data, mime_type=im.mime_type)
                      for im in turn.images]
            contents.append(types.Content(role=turn.role, parts=parts))
        return contents

    def _config(self, conversation: Conversation) -> types.GenerateContentConfig:
        cfg: dict[str, Any] = {"temperature": self.temperature,
                               "max_output_tokens": self.max_output_tokens}
        if conversation.system:
            cfg["system_instruction"] = conversation.system
        schema = dict(conversation.response_schema)
        if self.json_mode != "none":
            cfg["response_mime_type"] = "application/json"
        if schema and self.json_mode == "json_schema":
            cfg["response_json_schema"] = schema
        elif schema and self.json_mode == "openapi":
            cfg["response_schema"] = schema
        if self.thinking_budget is not None:
            cfg["thinking_config"] = types.ThinkingConfig(thinking_budget=self.thinking_budget)
        cfg.update(self.extra_config)
        return types.GenerateContentConfig(**{k: v for k, v in cfg.items() if v is not None})

    def _send(self, conversation: Conversation) -> RawAnswer:
        try:
            resp = self._client.models.generate_content(
                model=self.model, contents=self._contents(conversation),
                config=self._config(conversation))
        except genai_errors.APIError as e:
            code = int(e.code) if e.code is not None else None
            msg = f"HTTP {code} {e.status or ''}: {e.message or e}".strip()
            if code is not None and (code in _RETRYABLE or code >= 500):
                headers = getattr(getattr(e, "response", None), "headers", None)
                after = retry_after_from_headers(headers)
                if after is None:
                    after = _retry_delay_from_details(e.details)
                kind: TransientKind = ("rate_limited" if code == 429
                                       else "timeout" if code == 408 else "server")
                raise TransientError(msg, kind=kind, status=code, retry_after_s=after) from e
            raise VLMHTTPError(f"gemini {self.model}: {msg}", status=code) from e
        except _TIMEOUTS as e:
            raise TransientError(f"no answer within {self.timeout_s:g} s ({type(e).__name__})",
                                 kind="timeout") from e
        except _TRANSPORT as e:
            raise TransientError(f"connection failed: {type(e).__name__}: {e}",
                                 kind="connection") from e
        return RawAnswer(_answer_text(resp), *_usage(resp))


def _answer_text(resp: types.GenerateContentResponse) -> str:
    """The first candidate's non-thought text parts, joined ("" when there is none)."""
    if not resp.candidates:
        return ""
    content = resp.candidates[0].content
    if content is None or not content.parts:
        return ""
    return "".join(p.text for p in content.parts if p.text and not p.thought)


def _usage(resp: types.GenerateContentResponse) -> tuple[int, int]:
    um = resp.usage_metadata
    if um is None:
        return 0, 0
    out = (um.candidates_token_count or 0) + (um.thoughts_token_count or 0)
    return int(um.prompt_token_count or 0), int(out)
