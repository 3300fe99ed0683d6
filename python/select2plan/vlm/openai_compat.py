"""Any OpenAI-compatible chat-completions server: vLLM, Ollama, llama.cpp, LM Studio, OpenAI.

One request per attempt: ``chat.completions.create`` with a system message, user messages whose
content is a text part and image parts (``image_url`` data URLs), assistant messages holding the
recorded answers, and ``response_format`` asking for JSON (``json_schema``, or ``json_object`` for
servers without schema support). The SDK's retries are off (``max_retries=0``); the shared loop
(:mod:`select2plan.vlm.retry`) retries, honouring ``Retry-After``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from typing import Any, Literal

from select2plan._deps import missing
from select2plan.errors import InputError
from select2plan.vlm.base import Conversation, VLMHTTPError
from select2plan.vlm.cache import ResponseCache
from select2plan.vlm.images import (
    OPENAI_IMAGE_BUDGET,
    OPENAI_MAX_REQUEST_BYTES,
    ImageBudget,
    data_url,
)
from select2plan.vlm.retry import (
    ExchangeClient,
    RawAnswer,
    TransientError,
    TransientKind,
    retry_after_from_headers,
)

try:
    import openai
except ImportError as e:  # the install hint (and the no-VLM fallback) from the one table
    raise missing("openai", "the OpenAI-compatible client", e) from e

OpenAIJSONMode = Literal["json_schema", "json_object", "none"]

_RETRYABLE = {408, 409, 429}  # and every 5xx


class OpenAICompatClient(ExchangeClient):
    """A :class:`~select2plan.vlm.base.VLMClient` for an OpenAI-compatible server.

    ``model``: the served model id (e.g. ``"Qwen/Qwen2.5-VL-7B-Instruct"`` on vLLM,
    ``"qwen2.5vl"`` on Ollama). ``base_url``: required, including the ``/v1`` prefix (e.g.
    ``http://localhost:8000/v1``). ``api_key``: defaults to ``OPENAI_API_KEY``, else ``"EMPTY"``
    (local servers ignore it). ``json_mode``: ``"json_schema"`` (``response_format`` with the
    schema, ``strict`` off), ``"json_object"`` (JSON without a schema), ``"none"`` (no
    ``response_format``; the answer is still parsed and validated). ``extra_body`` is passed
    through (e.g. vLLM sampling options). Prices are USD per million tokens.
    ``image_budget`` (default :data:`~select2plan.vlm.images.OPENAI_IMAGE_BUDGET`, sized for
    Qwen2.5-VL) is what planners resize and encode images to; ``max_request_bytes`` (default
    20 MB) is the server's request limit, checked before every send.
    """

    provider = "openai"
    default_image_budget = OPENAI_IMAGE_BUDGET
    default_max_request_bytes = OPENAI_MAX_REQUEST_BYTES
    model_hint = "the server's model name, e.g. 'Qwen/Qwen2.5-VL-7B-Instruct'"

    def __init__(self, model: str, *, base_url: str, api_key: str | None = None,
                 timeout_s: float = 60.0, max_retries: int = 4, max_repairs: int = 2,
                 temperature: float | None = 0.0, max_tokens: int | None = 2048,
                 json_mode: OpenAIJSONMode = "json_schema", cache: ResponseCache | None = None,
                 price_in_per_mtok: float | None = None,
                 price_out_per_mtok: float | None = None, deadline_s: float | None = 300.0,
                 check_schema: bool = True, sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic, seed: int | None = None,
                 extra_body: Mapping[str, Any] | None = None,
                 image_budget: ImageBudget | None = None,
                 max_request_bytes: int | None = None) -> None:
        super().__init__(model, max_retries=max_retries, max_repairs=max_repairs,
                         deadline_s=deadline_s, cache=cache,
                         price_in_per_mtok=price_in_per_mtok,
                         price_out_per_mtok=price_out_per_mtok, check_schema=check_schema,
                         sleep=sleep, clock=clock, seed=seed, image_budget=image_budget,
                         max_request_bytes=max_request_bytes)
        if not base_url:
            raise InputError("base_url: required, e.g. 'http://localhost:8000/v1' (vLLM) or "
                             "'http://localhost:11434/v1' (Ollama)")
        if json_mode not in ("json_schema", "json_object", "none"):
            raise InputError(f"json_mode: expected 'json_schema', 'json_object' or 'none', "
                             f"got {json_mode!r}")
        if timeout_s <= 0:
            raise InputError(f"timeout_s must be > 0, got {timeout_s}")
        self.base_url = base_url
        self.timeout_s = float(timeout_s)
        self.temperature = temperature
        self.max_tokens = max_tokens
        self.json_mode: OpenAIJSONMode = json_mode
        self.extra_body = dict(extra_body or {})
        key = api_key or os.environ.get("OPENAI_API_KEY") or "EMPTY"
        self._client = openai.OpenAI(base_url=base_url, api_key=key, timeout=self.timeout_s,
                                     max_retries=0)

    def __repr__(self) -> str:
        return f"OpenAICompatClient({self.model!r}, base_url={self.base_url!r})"

    def _params(self) -> dict[str, Any]:
        return {"temperature": self.temperature, "max_tokens": self.max_tokens,
                "json_mode": self.json_mode, "extra_body": self.extra_body}

    def _messages(self, conversation: Conversation) -> list[dict[str, Any]]:
        messages: list[dict[str, Any]] = []
        if conversation.system:
            messages.append({"role": "system", "content": conversation.system})
        for turn in conversation.turns:
            if turn.role == "model":
                messages.append({"role": "assistant", "content": turn.text})
                continue
            content: list[dict[str, Any]] = []
            if turn.text or not turn.images:
                content.append({"type": "text", "text": turn.text})
            content += [{"type": "image_url", "image_url": {"url": data_url(im)}}
                        for im in turn.images]
            messages.append({"role": "user", "content": content})
        return messages

    def _response_format(self, conversation: Conversation) -> dict[str, Any] | None:
        schema = dict(conversation.response_schema)
        if self.json_mode == "json_schema" and schema:
            return {"type": "json_schema",
                    "json_schema": {"name": "answer", "schema": schema, "strict": False}}
        if self.json_mode in ("json_schema", "json_object"):
            return {"type": "json_object"}
        return None

    def _send(self, conversation: Conversation) -> RawAnswer:
        kwargs: dict[str, Any] = {"model": self.model, "messages": self._messages(conversation)}
        fmt = self._response_format(conversation)
        if fmt is not None:
            kwargs["response_format"] = fmt
        if self.temperature is not None:
            kwargs["temperature"] = self.temperature
        if self.max_tokens is not None:
            kwargs["max_tokens"] = self.max_tokens
        if self.extra_body:
            kwargs["extra_body"] = self.extra_body
        try:
            resp = self._client.chat.completions.create(**kwargs)
        except openai.APITimeoutError as e:  # before APIConnectionError: it is a subclass
            raise TransientError(f"no answer within {self.timeout_s:g} s", kind="timeout") from e
        except openai.APIConnectionError as e:
            raise TransientError(f"connection failed: {e}", kind="connection") from e
        except openai.APIStatusError as e:
            code = e.status_code
            msg = f"HTTP {code}: {_error_message(e)}"
            if code in _RETRYABLE or code >= 500:
                kind: TransientKind = ("rate_limited" if code == 429
                                       else "timeout" if code == 408 else "server")
                raise TransientError(msg, kind=kind, status=code,
                                     retry_after_s=retry_after_from_headers(e.response.headers)
                                     ) from e
            raise VLMHTTPError(f"openai {self.model}: {msg}", status=code) from e
        text = ""
        if resp.choices:
            text = resp.choices[0].message.content or ""
        u = resp.usage
        return RawAnswer(text, int(getattr(u, "prompt_tokens", 0) or 0),
                         int(getattr(u, "completion_tokens", 0) or 0))


def _error_message(e: openai.APIStatusError) -> str:
    body = e.body
    if isinstance(body, dict):
        err = body.get("error", body)
        if isinstance(err, dict) and err.get("message"):
            return str(err["message"])[:500]
        if isinstance(err, str):
            return err[:500]
    return str(e.message)[:500]
