"""A content-addressed disk cache of VLM answers, so that a run can be replayed exactly offline.

The key is the sha256 of a canonical JSON description of one request: provider, model,
generation parameters, system text, every turn's role, text and the sha256 (and MIME type) of each
image, and the answer schema. The value is the raw answer text and its usage. Every request the
exchange loop sends is cached, repair requests included, so a replay walks the same path (same
repairs, same final answer, same recorded usage) without a single HTTP request.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from select2plan.errors import InputError
from select2plan.vlm.base import Conversation, Usage, VLMError

CacheMode = Literal["readwrite", "read", "off"]
KEY_VERSION = 1


class VLMCacheMiss(VLMError):
    """A request is not in a cache opened in ``"read"`` (replay-only) mode."""


@dataclass(frozen=True)
class CachedAnswer:
    """What one request returned: the raw answer text and its usage."""

    text: str
    usage: Usage


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False, default=_default)


def _default(obj: Any) -> Any:
    """JSON for what canonical JSON meets in parameters: mappings, sequences, pydantic models
    (google-genai config types)."""
    if hasattr(obj, "model_dump"):
        return obj.model_dump(mode="json", exclude_none=True)
    if isinstance(obj, Mapping):
        return dict(obj)
    if isinstance(obj, tuple | set | frozenset):
        return list(obj)
    raise TypeError(f"cache key: {type(obj).__name__} is not JSON-serialisable")


def request_description(provider: str, model: str, params: Mapping[str, Any],
                        conversation: Conversation) -> dict[str, Any]:
    """The JSON description of a request that the cache key hashes (images by sha256)."""
    return {
        "v": KEY_VERSION,
        "provider": provider,
        "model": model,
        "params": dict(params),
        "system": conversation.system,
        "turns": [{"role": t.role, "text": t.text,
                   "images": [{"sha256": hashlib.sha256(im.data).hexdigest(),
                               "mime_type": im.mime_type} for im in t.images]}
                  for t in conversation.turns],
        "schema": dict(conversation.response_schema),
    }


def cache_key(provider: str, model: str, params: Mapping[str, Any],
              conversation: Conversation) -> str:
    """sha256 hex digest of the canonical JSON of :func:`request_description`."""
    desc = request_description(provider, model, params, conversation)
    return hashlib.sha256(_canonical(desc).encode("utf-8")).hexdigest()


class ResponseCache:
    """Answers on disk under ``dir/<key[:2]>/<key>.json``, written atomically (temp + rename).

    ``mode``: ``"readwrite"`` (default) reads hits and stores new answers; ``"read"`` replays
    only (a miss raises :class:`VLMCacheMiss`, no request is sent); ``"off"`` never reads or
    writes."""

    def __init__(self, dir: str | os.PathLike[str], mode: CacheMode = "readwrite") -> None:
        if mode not in ("readwrite", "read", "off"):
            raise InputError(f"mode: expected 'readwrite', 'read' or 'off', got {mode!r}")
        self.dir = Path(dir)
        self.mode: CacheMode = mode

    def __repr__(self) -> str:
        return f"ResponseCache({str(self.dir)!r}, mode={self.mode!r})"

    def path(self, key: str) -> Path:
        """Where the answer for ``key`` lives."""
        if len(key) < 3 or not all(c in "0123456789abcdef" for c in key):
            raise InputError(f"key: expected a hex digest, got {key!r}")
        return self.dir / key[:2] / f"{key}.json"

    def get(self, key: str) -> CachedAnswer | None:
        """The cached answer, or None on a miss (or in ``"off"`` mode). An unreadable entry
        counts as a miss (and is overwritten by the next ``put`` in ``"readwrite"`` mode)."""
        if self.mode == "off":
            return None
        try:
            raw = json.loads(self.path(key).read_text(encoding="utf-8"))
            u = raw["usage"]
            usage = Usage(int(u["input_tokens"]), int(u["output_tokens"]),
                          None if u.get("cost_usd") is None else float(u["cost_usd"]),
                          int(u.get("calls", 1)))
            return CachedAnswer(str(raw["text"]), usage)
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def require(self, key: str) -> CachedAnswer | None:
        """:meth:`get`, except that a miss in ``"read"`` mode raises :class:`VLMCacheMiss`."""
        hit = self.get(key)
        if hit is None and self.mode == "read":
            raise VLMCacheMiss(f"response cache {self.dir}: no entry {key} and the cache is "
                               "read-only (replay mode); run once with mode='readwrite' to "
                               "record it")
        return hit

    def put(self, key: str, text: str, usage: Usage,
            meta: Mapping[str, Any] | None = None) -> None:
        """Store an answer (only in ``"readwrite"`` mode). ``meta`` (e.g. provider, model) is
        kept alongside for people reading the cache; it is not part of the key."""
        if self.mode != "readwrite":
            return
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        record = {"key": key, "text": text, "usage": usage.to_json(), "meta": dict(meta or {})}
        fd, tmp = tempfile.mkstemp(prefix=f".{key[:8]}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(_canonical(record))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    def count(self) -> int:
        """Number of stored answers (a cache object is always truthy, whatever it holds)."""
        if not self.dir.is_dir():
            return 0
        return sum(1 for _ in self.dir.glob("??/*.json"))
