"""Defensive parsing of a model's answer into a JSON object, and a light schema check.

Models wrap JSON in code fences, put prose around it, prepend ``<think>`` blocks, or get cut off;
:func:`extract_json` finds the first complete top-level object anyway, and when it cannot, raises
``ValueError`` with a short reason that the repair turn sends back to the model.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Mapping
from typing import Any

_FENCE = re.compile(r"```[ \t]*([A-Za-z0-9_+-]*)[ \t]*\n?(.*?)```", re.DOTALL)
_THINK = re.compile(r"\A\s*<think>.*?</think>", re.DOTALL | re.IGNORECASE)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not valid JSON")


def _loads(text: str) -> Any:
    """Strict ``json.loads``: NaN / Infinity are rejected (they would not round-trip)."""
    return json.loads(text, parse_constant=_reject_constant)


def _balanced_spans(text: str) -> Iterator[tuple[int, int | None]]:
    """``(start, end)`` of each top-level ``{...}`` candidate, scanning braces outside JSON
    strings; ``end`` is None when the object opened at ``start`` is never closed."""
    i, n = 0, len(text)
    while True:
        start = text.find("{", i)
        if start < 0:
            return
        depth, in_str, esc = 0, False, False
        end = None
        for j in range(start, n):
            c = text[j]
            if in_str:
                if esc:
                    esc = False
                elif c == "\\":
                    esc = True
                elif c == '"':
                    in_str = False
            elif c == '"':
                in_str = True
            elif c == "{":
                depth += 1
            elif c == "}":
                depth -= 1
                if depth == 0:
                    end = j + 1
                    break
        yield start, end
        if end is None:
            return
        i = start + 1


def extract_json(text: str) -> dict[str, Any]:
    """The first JSON object in ``text``: fences (```` ``` ```` / ```` ```json ````) stripped,
    prose before and after ignored, braces inside strings respected.

    Raises ``ValueError`` with a short reason (no object, unclosed object, invalid JSON, or a
    top-level value that is not an object)."""
    if not isinstance(text, str):
        raise ValueError(f"expected text, got {type(text).__name__}")
    body = _THINK.sub("", text).strip()
    if not body:
        raise ValueError("empty answer")
    # Fast path: the whole answer (or a single fenced block) is the JSON value.
    candidates = [body] + [m.group(2).strip() for m in _FENCE.finditer(body)]
    for cand in candidates:
        try:
            value = _loads(cand)
        except ValueError:
            continue
        if isinstance(value, dict):
            return value
        raise ValueError(f"the answer is a JSON {type(value).__name__}, not an object")
    first_error: str | None = None
    for start, end in _balanced_spans(body):
        if end is None:
            if first_error is None:
                first_error = "the JSON object is not closed (truncated answer?)"
            break
        try:
            value = _loads(body[start:end])
        except ValueError as e:
            if first_error is None:
                first_error = f"invalid JSON: {_short(e)}"
            continue
        if isinstance(value, dict):
            return value
    raise ValueError(first_error or "no JSON object found in the answer")


def _short(e: ValueError) -> str:
    if isinstance(e, json.JSONDecodeError):
        return f"{e.msg} at line {e.lineno} column {e.colno}"
    return str(e)[:200]


_KNOWN = ("object", "array", "string", "integer", "number", "null")


def _is_type(value: Any, name: str) -> bool | None:
    """Whether ``value`` has JSON-schema type ``name``; None for a name we do not know."""
    if name == "boolean":
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False if name in _KNOWN else None
    if name == "integer":
        return isinstance(value, int) or (isinstance(value, float) and value.is_integer())
    if name == "number":
        return isinstance(value, int | float)
    kinds: dict[str, type] = {"object": dict, "array": list, "string": str, "null": type(None)}
    kind = kinds.get(name)
    return None if kind is None else isinstance(value, kind)


def check_schema(value: Any, schema: Mapping[str, Any], path: str = "$") -> None:
    """Raise ``ValueError`` where ``value`` breaks the plain parts of a JSON schema that matter
    for an answer (``type``, ``required``, ``properties``, ``items``, ``enum``, ``minItems``,
    ``maxItems``); anything else in the schema is ignored, never rejected."""
    if not schema:
        return
    want = schema.get("type")
    if want is not None:
        names = [str(want).lower()] if isinstance(want, str) else [str(w).lower() for w in want]
        verdicts = [_is_type(value, name) for name in names]
        if not any(v is None or v for v in verdicts):
            raise ValueError(f"{path} should be {' or '.join(names)}, "
                             f"got {type(value).__name__}")
    if "enum" in schema and value not in list(schema["enum"]):
        raise ValueError(f"{path} should be one of {list(schema['enum'])!r}, got {value!r}")
    if isinstance(value, dict):
        for key in schema.get("required", ()) or ():
            if key not in value:
                raise ValueError(f"{path} is missing the required key {key!r}")
        props = schema.get("properties") or {}
        for key, sub in props.items():
            if key in value and isinstance(sub, Mapping):
                check_schema(value[key], sub, f"{path}.{key}")
    if isinstance(value, list):
        lo, hi = schema.get("minItems"), schema.get("maxItems")
        if isinstance(lo, int) and len(value) < lo:
            raise ValueError(f"{path} needs at least {lo} items, got {len(value)}")
        if isinstance(hi, int) and len(value) > hi:
            raise ValueError(f"{path} allows at most {hi} items, got {len(value)}")
        items = schema.get("items")
        if isinstance(items, Mapping):
            for i, item in enumerate(value):
                check_schema(item, items, f"{path}[{i}]")
