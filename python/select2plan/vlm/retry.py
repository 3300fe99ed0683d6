"""The exchange loop both clients share: send, retry transient failures, parse, validate, repair.

A client only knows how to turn a :class:`Conversation` into one HTTP request and its answer
(:meth:`ExchangeClient._send`), raising :class:`TransientError` for what is worth retrying (429,
5xx, timeouts, connection errors). Everything else lives here, once: exponential backoff with
jitter that honours ``Retry-After``, a bound on retries and on total time, defensive parsing,
the caller's validation, bounded repair turns, the response cache, and token / cost accounting.
"""

from __future__ import annotations

import email.utils
import math
import random
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from select2plan.errors import InputError
from select2plan.vlm.base import (
    Conversation,
    Exchange,
    Turn,
    Usage,
    Validator,
    VLMBadAnswer,
    VLMError,
    VLMHTTPError,
    VLMRateLimited,
    VLMReply,
    VLMTimeout,
)
from select2plan.vlm.cache import ResponseCache, cache_key
from select2plan.vlm.images import (
    OPENAI_IMAGE_BUDGET,
    OPENAI_MAX_REQUEST_BYTES,
    ImageBudget,
    check_request_size,
)
from select2plan.vlm.parsing import check_schema, extract_json

REPAIR_PROMPT = ("Your previous answer was not valid: {reason}. Answer again with only a JSON "
                 "object that follows the schema.")
"""The user turn sent after an unusable answer (``{reason}`` is the parse / validation error)."""

_MAX_ECHO_CHARS = 8000  # a bad answer echoed back as the model turn is cut to this length


class VLMConnectionError(VLMError):
    """The server could not be reached (refused, reset, DNS) after every retry."""


TransientKind = Literal["rate_limited", "server", "timeout", "connection"]


class TransientError(VLMError):
    """Raised by a client's ``_send`` for a failure worth retrying; ``retry_after_s`` is what
    the server asked for (``Retry-After`` or an equivalent), if anything. The loop turns the
    last one into :class:`VLMRateLimited`, :class:`VLMHTTPError`, :class:`VLMTimeout` or
    :class:`VLMConnectionError`; it is a :class:`VLMError` should a caller ever see one."""

    def __init__(self, message: str, *, kind: TransientKind, status: int | None = None,
                 retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.kind: TransientKind = kind
        self.status = status
        self.retry_after_s = retry_after_s


@dataclass(frozen=True)
class RawAnswer:
    """One request's answer as the server gave it: text and token counts."""

    text: str
    input_tokens: int = 0
    output_tokens: int = 0


@dataclass(frozen=True)
class RetryPolicy:
    """Bounds of one exchange. ``max_retries``: extra tries of one request after a transient
    failure; ``max_repairs``: repair turns after unusable answers; ``deadline_s``: total time of
    the exchange after which no retry is started (None: no deadline)."""

    max_retries: int = 4
    max_repairs: int = 2
    backoff_initial_s: float = 1.0
    backoff_max_s: float = 30.0
    deadline_s: float | None = 300.0

    def __post_init__(self) -> None:
        if self.max_retries < 0 or self.max_repairs < 0:
            raise InputError("max_retries and max_repairs must be >= 0")
        if self.backoff_initial_s < 0 or self.backoff_max_s < 0:
            raise InputError("backoff times must be >= 0")
        if self.deadline_s is not None and self.deadline_s <= 0:
            raise InputError("deadline_s must be > 0 (or None)")


def parse_retry_after(value: str | None, *, now: float | None = None) -> float | None:
    """Seconds to wait from a ``Retry-After`` value: delta-seconds or an HTTP-date; None when
    absent or unreadable; never negative."""
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    try:
        secs = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when is None:
            return None
        secs = when.timestamp() - (time.time() if now is None else now)
    if not math.isfinite(secs):
        return None
    return max(0.0, secs)


def retry_after_from_headers(headers: Mapping[str, str] | Any) -> float | None:
    """``retry-after-ms`` (OpenAI-style) or ``Retry-After`` from response headers, in seconds."""
    if headers is None:
        return None
    try:
        ms = headers.get("retry-after-ms")
        if ms is not None:
            secs = float(ms) / 1000.0
            if math.isfinite(secs):
                return max(0.0, secs)
    except (TypeError, ValueError):
        pass
    try:
        return parse_retry_after(headers.get("retry-after"))
    except (TypeError, AttributeError):
        return None


def backoff_delay(retry: int, policy: RetryPolicy, rng: random.Random) -> float:
    """Exponential backoff with "equal jitter": half the capped delay plus a random half."""
    base = min(policy.backoff_max_s, policy.backoff_initial_s * (2.0 ** retry))
    return base * (0.5 + 0.5 * rng.random())


def cost_usd(input_tokens: int, output_tokens: int, price_in_per_mtok: float | None,
             price_out_per_mtok: float | None) -> float | None:
    """Cost at per-million-token prices; None when no price is known (a missing one counts 0)."""
    if price_in_per_mtok is None and price_out_per_mtok is None:
        return None
    return (input_tokens * (price_in_per_mtok or 0.0)
            + output_tokens * (price_out_per_mtok or 0.0)) / 1e6


def _reason(e: Exception) -> str:
    if isinstance(e, KeyError):
        text = f"missing key {e.args[0]!r}" if e.args else "missing key"
    else:
        text = str(e) or type(e).__name__
    text = " ".join(text.split()).rstrip(". ")
    return text[:300] or type(e).__name__


def repair_conversation(conversation: Conversation, bad_text: str, reason: str) -> Conversation:
    """``conversation`` plus the model's unusable answer and a user turn asking for a fix."""
    echo = bad_text if bad_text.strip() else "(empty answer)"
    if len(echo) > _MAX_ECHO_CHARS:
        echo = echo[:_MAX_ECHO_CHARS] + " [...]"
    repair = Turn("user", REPAIR_PROMPT.format(reason=reason))
    return Conversation(conversation.system, conversation.turns + (Turn("model", echo), repair),
                        conversation.response_schema)


class ExchangeClient:
    """What the Gemini and OpenAI-compatible clients share: the policy, prices, cache, the
    injectable ``sleep`` / ``clock``, a running total of usage (``usage_total``, per run), and
    :meth:`complete`. Subclasses set ``provider`` and implement ``_send`` and ``_params``."""

    provider: str = "?"
    model_hint: str = "the provider's model name"  # the example a missing model id names
    model: str
    #: what the provider's model reads of an image (planners resize and encode to it)
    default_image_budget: ImageBudget = OPENAI_IMAGE_BUDGET
    #: the largest request the provider accepts, in bytes (checked before every send)
    default_max_request_bytes: int = OPENAI_MAX_REQUEST_BYTES

    def __init__(self, model: str, *, max_retries: int = 4, max_repairs: int = 2,
                 deadline_s: float | None = 300.0, backoff_initial_s: float = 1.0,
                 backoff_max_s: float = 30.0, cache: ResponseCache | None = None,
                 price_in_per_mtok: float | None = None,
                 price_out_per_mtok: float | None = None, check_schema: bool = True,
                 sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], float] = time.monotonic,
                 seed: int | None = None, image_budget: ImageBudget | None = None,
                 max_request_bytes: int | None = None) -> None:
        if not isinstance(model, str) or not model.strip():
            raise InputError(f"model: a model id is required ({self.model_hint})")
        self.model = model
        self.policy = RetryPolicy(max_retries=max_retries, max_repairs=max_repairs,
                                  backoff_initial_s=backoff_initial_s,
                                  backoff_max_s=backoff_max_s, deadline_s=deadline_s)
        self.cache = cache
        self.price_in_per_mtok = price_in_per_mtok
        self.price_out_per_mtok = price_out_per_mtok
        self.check_schema = check_schema
        self.sleep = sleep
        self.clock = clock
        self.rng = random.Random(seed)
        self.usage_total = Usage()
        self.requests_sent = 0  # HTTP requests, retries included (cache hits excluded)
        if image_budget is not None and not isinstance(image_budget, ImageBudget):
            raise InputError(f"image_budget: expected an ImageBudget, got "
                             f"{type(image_budget).__name__}")
        self.image_budget = image_budget or self.default_image_budget
        limit = self.default_max_request_bytes if max_request_bytes is None \
            else max_request_bytes
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1024:
            raise InputError(f"max_request_bytes: expected an integer >= 1024, got {limit!r}")
        self.max_request_bytes: int = limit

    # -- to implement --------------------------------------------------------------------
    def _send(self, conversation: Conversation) -> RawAnswer:  # pragma: no cover - abstract
        raise NotImplementedError

    def _params(self) -> dict[str, Any]:  # pragma: no cover - abstract
        """Generation parameters that change the answer (they enter the cache key)."""
        raise NotImplementedError

    # -- the loop ------------------------------------------------------------------------
    def complete(self, conversation: Conversation, *,
                 validate: Validator | None = None) -> VLMReply:
        """Send ``conversation``; return the first answer that parses, follows the schema and
        passes ``validate``, after at most ``max_repairs`` repair turns.

        Raises :class:`VLMBadAnswer` (the last text in ``.text``), :class:`VLMRateLimited`,
        :class:`VLMHTTPError`, :class:`VLMTimeout` or :class:`VLMConnectionError`; every error
        raised here carries ``.usage`` (what the exchange consumed) and ``.attempts``."""
        if not isinstance(conversation, Conversation):
            raise TypeError(f"conversation: expected Conversation, got "
                            f"{type(conversation).__name__}")
        state = _State(start=self.clock())
        try:
            return self._exchange(conversation, validate, state)
        except VLMError as e:
            e.usage = state.usage  # type: ignore[attr-defined]
            e.attempts = state.attempts  # type: ignore[attr-defined]
            e.exchanges = tuple(state.exchanges)  # type: ignore[attr-defined]
            raise
        finally:
            self.usage_total = self.usage_total + state.usage

    def _exchange(self, conversation: Conversation, validate: Validator | None,
                  state: _State) -> VLMReply:
        conv = conversation
        params = self._params()
        all_cached = True
        text, reason = "", ""
        for repair in range(self.policy.max_repairs + 1):
            cache = self.cache
            key = cache_key(self.provider, self.model, params, conv) if cache is not None else ""
            hit = cache.require(key) if cache is not None else None
            if hit is not None:
                answer = RawAnswer(hit.text, hit.usage.input_tokens, hit.usage.output_tokens)
                state.attempts += 1
            else:
                all_cached = False
                answer = self._send_with_retries(conv, state)
            usage = Usage(answer.input_tokens, answer.output_tokens,
                          cost_usd(answer.input_tokens, answer.output_tokens,
                                   self.price_in_per_mtok, self.price_out_per_mtok), 1)
            state.usage = state.usage + usage
            if hit is None and cache is not None:
                cache.put(key, answer.text, usage,
                          meta={"provider": self.provider, "model": self.model})
            text = answer.text
            try:
                data = extract_json(text)
                if self.check_schema:
                    check_schema(data, conv.response_schema)
                if validate is not None:
                    validate(data)
            except (ValueError, KeyError, TypeError, IndexError) as e:
                reason = _reason(e)
                state.exchanges.append(Exchange(conv, text, reason, hit is not None))
                if repair < self.policy.max_repairs:
                    conv = repair_conversation(conv, text, reason)
                continue
            state.exchanges.append(Exchange(conv, text, None, hit is not None))
            return VLMReply(text=text, data=data, model=self.model, usage=state.usage,
                            latency_s=self.clock() - state.start, cached=all_cached,
                            attempts=state.attempts, repairs=repair,
                            exchanges=tuple(state.exchanges))
        raise VLMBadAnswer(f"{self.provider} {self.model}: no valid answer after "
                           f"{self.policy.max_repairs} repair turn(s): {reason}", text=text)

    def _send_with_retries(self, conv: Conversation, state: _State) -> RawAnswer:
        # over the provider's limit is refused here, before anything leaves (never a 400 / 413)
        check_request_size(conv, self.max_request_bytes, f"{self.provider} {self.model}")
        retry = 0
        while True:
            state.attempts += 1
            self.requests_sent += 1
            try:
                return self._send(conv)
            except TransientError as e:
                err = e
            if retry >= self.policy.max_retries:
                raise self._final_error(err, f"after {retry + 1} request(s)") from err
            delay = (err.retry_after_s if err.retry_after_s is not None
                     else backoff_delay(retry, self.policy, self.rng))
            if self.policy.deadline_s is not None:
                left = state.start + self.policy.deadline_s - self.clock()
                if delay > left:
                    raise self._final_error(
                        err, f"after {retry + 1} request(s); the next retry (in {delay:.1f} s) "
                             f"would pass the {self.policy.deadline_s:g} s deadline") from err
            self.sleep(delay)
            retry += 1

    def _final_error(self, e: TransientError, when: str) -> VLMError:
        msg = f"{self.provider} {self.model}: {e} ({when})"
        if e.kind == "rate_limited":
            return VLMRateLimited(msg, status=e.status or 429)
        if e.kind == "server":
            return VLMHTTPError(msg, status=e.status)
        if e.kind == "timeout":
            return VLMTimeout(msg)
        return VLMConnectionError(msg)


@dataclass
class _State:
    """Running totals of one exchange."""

    start: float
    usage: Usage = field(default_factory=Usage)
    attempts: int = 0
    exchanges: list[Exchange] = field(default_factory=list)
