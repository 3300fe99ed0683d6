"""VLM clients for real: the google-genai and openai SDKs against a loopback HTTP stub.

Each behaviour runs for both clients: the stub records every request it receives (path, headers,
JSON body) and answers from a script (good, fenced, malformed, 429, 500, hang). No client object
is stubbed; retries sleep through an injected ``sleep`` that records the delays.
"""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stubs import LoopbackServer, Reply, gemini_answer, gemini_error, openai_answer, openai_error

from select2plan.vlm import (
    REPAIR_PROMPT,
    Conversation,
    ImagePart,
    ResponseCache,
    Turn,
    VLMBadAnswer,
    VLMCacheMiss,
    VLMClient,
    VLMConnectionError,
    VLMHTTPError,
    VLMRateLimited,
    VLMTimeout,
    cache_key,
    check_schema,
    extract_json,
    make_client,
)
from select2plan.vlm.retry import parse_retry_after

MODEL_G = "gemini-2.5-flash"
MODEL_O = "qwen2.5-vl-7b"
PNG_A = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) + b"example-1"
PNG_B = b"\x89PNG\r\n\x1a\n" + bytes(range(255, -1, -1)) + b"example-2"
JPG_LIVE = b"\xff\xd8\xff\xe0" + os.urandom(0) + b"live-frame" * 20
SCHEMA = {"type": "object",
          "properties": {"labels": {"type": "array", "items": {"type": "integer"}},
                         "explanation": {"type": "string"}},
          "required": ["labels"]}
GOOD = '{"labels": [3, 7, 12], "explanation": "around the chair"}'
GOOD_DATA = {"labels": [3, 7, 12], "explanation": "around the chair"}


# ---------------------------------------------------------------------------------------------
# The loopback stub (tests/stubs.py)


@pytest.fixture
def stub():
    with LoopbackServer() as s:
        yield s


@pytest.fixture(autouse=True)
def _env(monkeypatch):
    monkeypatch.setenv("GEMINI_API_KEY", "test-dummy-key")
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_GENAI_USE_VERTEXAI", raising=False)
    monkeypatch.delenv("GOOGLE_GENAI_API_VERSION", raising=False)
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy",
                "all_proxy"):
        monkeypatch.delenv(var, raising=False)


# ---------------------------------------------------------------------------------------------
# The two providers, behind one test-side adapter


class Sleeps(list):
    """An injectable ``sleep`` that records the delays instead of sleeping."""

    def __call__(self, s: float) -> None:
        self.append(s)


def _b64(data: str) -> bytes:
    """Standard or URL-safe base64, padded or not (google-genai sends URL-safe, unpadded)."""
    data = data.replace("-", "+").replace("_", "/")
    return base64.b64decode(data + "=" * (-len(data) % 4), validate=True)


class Gemini:
    name = "gemini"
    model = MODEL_G
    path = f"/v1beta/models/{MODEL_G}:generateContent"

    @staticmethod
    def client(url: str, **kw: Any):
        kw.setdefault("sleep", Sleeps())
        return make_client("gemini", MODEL_G, base_url=url, **kw)

    @staticmethod
    def answer(text: str, tin: int = 120, tout: int = 30, thoughts: int = 0) -> Reply:
        return gemini_answer(text, tin=tin, tout=tout, thoughts=thoughts, model=MODEL_G)

    @staticmethod
    def error(status: int, retry_after: str | None = None,
              details: list[Any] | None = None) -> Reply:
        return gemini_error(status, retry_after=retry_after, details=details)

    @staticmethod
    def turns(req: dict[str, Any]) -> list[tuple[str, str, list[tuple[str, bytes]]]]:
        out = []
        for c in req["contents"]:
            text = "".join(p["text"] for p in c["parts"] if "text" in p)
            images = []
            for p in c["parts"]:
                inline = p.get("inlineData") or p.get("inline_data")
                if inline:
                    mime = inline.get("mimeType") or inline.get("mime_type")
                    images.append((mime, _b64(inline["data"])))
            out.append((c["role"], text, images))
        return out

    @staticmethod
    def system(req: dict[str, Any]) -> str:
        return "".join(p["text"] for p in req["systemInstruction"]["parts"])

    @staticmethod
    def json_config(req: dict[str, Any]) -> tuple[str | None, Any, Any]:
        g = req["generationConfig"]
        return g.get("responseMimeType"), g.get("responseJsonSchema"), g.get("temperature")


class OpenAI:
    name = "openai"
    model = MODEL_O
    path = "/v1/chat/completions"

    @staticmethod
    def client(url: str, **kw: Any):
        kw.setdefault("sleep", Sleeps())
        return make_client("openai", MODEL_O, base_url=url + "/v1", **kw)

    @staticmethod
    def answer(text: str, tin: int = 120, tout: int = 30, thoughts: int = 0) -> Reply:
        return openai_answer(text, tin=tin, tout=tout + thoughts, model=MODEL_O)

    @staticmethod
    def error(status: int, retry_after: str | None = None,
              details: list[Any] | None = None) -> Reply:
        return openai_error(status, retry_after=retry_after)

    @staticmethod
    def turns(req: dict[str, Any]) -> list[tuple[str, str, list[tuple[str, bytes]]]]:
        out = []
        for m in req["messages"]:
            if m["role"] == "system":
                continue
            role = {"user": "user", "assistant": "model"}[m["role"]]
            content = m["content"]
            if isinstance(content, str):
                out.append((role, content, []))
                continue
            text = "".join(p["text"] for p in content if p["type"] == "text")
            images = []
            for p in content:
                if p["type"] == "image_url":
                    head, data = p["image_url"]["url"].split(",", 1)
                    assert head.startswith("data:") and head.endswith(";base64"), head
                    images.append((head[5:-7], _b64(data)))
            out.append((role, text, images))
        return out

    @staticmethod
    def system(req: dict[str, Any]) -> str:
        first = req["messages"][0]
        assert first["role"] == "system"
        return first["content"]

    @staticmethod
    def json_config(req: dict[str, Any]) -> tuple[str | None, Any, Any]:
        rf = req.get("response_format") or {}
        schema = rf["json_schema"].get("schema") if rf.get("type") == "json_schema" else None
        return rf.get("type"), schema, req.get("temperature")


PROVIDERS = [Gemini, OpenAI]
JSON_KIND = {"gemini": "application/json", "openai": "json_schema"}


@pytest.fixture(params=PROVIDERS, ids=lambda p: p.name)
def prov(request):
    return request.param


def history_conversation(live: bytes = JPG_LIVE) -> Conversation:
    """Two injected experiences (image + prompt / recorded answer) and the live turn."""
    return Conversation(
        system="You are a robot planner. Answer with JSON only.",
        turns=(Turn("user", "Experience 1: pick the labels.", (ImagePart(PNG_A),)),
               Turn("model", '{"labels": [1, 2]}'),
               Turn("user", "Experience 2: pick the labels.", (ImagePart(PNG_B),)),
               Turn("model", '{"labels": [4]}'),
               Turn("user", "Live frame: pick the labels.", (ImagePart(live, "image/jpeg"),))),
        response_schema=SCHEMA)


def simple_conversation(text: str = "Pick the labels.") -> Conversation:
    return Conversation("sys", (Turn("user", text, (ImagePart(PNG_A),)),), SCHEMA)


# ---------------------------------------------------------------------------------------------
# Request shape and a good answer


def test_request_shape_and_good_answer(stub, prov):
    stub.push(prov.answer(GOOD, tin=1000, tout=500))
    client = prov.client(stub.url, temperature=0.25, price_in_per_mtok=1.0,
                         price_out_per_mtok=2.0)
    assert isinstance(client, VLMClient)
    reply = client.complete(history_conversation())

    assert reply.data == GOOD_DATA and reply.text == GOOD
    assert (reply.attempts, reply.repairs, reply.cached) == (1, 0, False)
    assert reply.model == prov.model
    assert reply.usage.input_tokens == 1000 and reply.usage.output_tokens == 500
    assert reply.usage.calls == 1
    assert reply.usage.cost_usd == pytest.approx(1000 * 1.0 / 1e6 + 500 * 2.0 / 1e6)
    assert reply.latency_s >= 0

    [req] = stub.requests
    assert req.path == prov.path
    body = req.body
    turns = prov.turns(body)
    roles = [r for r, _, _ in turns]
    assert roles == ["user", "model", "user", "model", "user"]
    assert [t for _, t, _ in turns] == [
        "Experience 1: pick the labels.", '{"labels": [1, 2]}',
        "Experience 2: pick the labels.", '{"labels": [4]}', "Live frame: pick the labels."]
    assert [imgs for _, _, imgs in turns] == [
        [("image/png", PNG_A)], [], [("image/png", PNG_B)], [], [("image/jpeg", JPG_LIVE)]]
    assert prov.system(body) == "You are a robot planner. Answer with JSON only."
    kind, schema, temperature = prov.json_config(body)
    assert kind == JSON_KIND[prov.name]
    assert schema == SCHEMA
    assert temperature == 0.25
    if prov is Gemini:
        assert req.headers["x-goog-api-key"] == "test-dummy-key"
        assert body["generationConfig"]["maxOutputTokens"] == 8192
    else:
        assert body["model"] == MODEL_O
        assert body["messages"][0]["role"] == "system"
        assert [m["role"] for m in body["messages"]] == [
            "system", "user", "assistant", "user", "assistant", "user"]
        assert body["response_format"]["json_schema"]["name"] == "answer"
        assert body["response_format"]["json_schema"]["strict"] is False
        assert body["max_tokens"] == 2048
        assert req.headers["authorization"] == "Bearer EMPTY"


def test_gemini_thinking_tokens_count_as_output(stub):
    stub.push(Gemini.answer(GOOD, tin=10, tout=5, thoughts=20))
    reply = Gemini.client(stub.url).complete(simple_conversation())
    assert (reply.usage.input_tokens, reply.usage.output_tokens) == (10, 25)
    assert reply.usage.cost_usd is None


def test_fenced_answer_with_prose(stub, prov):
    stub.push(prov.answer(f"Sure! Here is the plan:\n```json\n{GOOD}\n```\nHope that helps {{:"))
    reply = prov.client(stub.url).complete(simple_conversation())
    assert reply.data == GOOD_DATA and reply.repairs == 0
    assert len(stub.requests) == 1


# ---------------------------------------------------------------------------------------------
# Repairs


def test_malformed_then_repaired(stub, prov):
    bad = '{"labels": [3, 7,'
    stub.push(prov.answer(bad, tin=100, tout=10), prov.answer(GOOD, tin=150, tout=20))
    client = prov.client(stub.url, price_in_per_mtok=1.0, price_out_per_mtok=1.0)
    reply = client.complete(simple_conversation())
    assert reply.data == GOOD_DATA
    assert (reply.repairs, reply.attempts, reply.usage.calls) == (1, 2, 2)
    assert (reply.usage.input_tokens, reply.usage.output_tokens) == (250, 30)
    assert reply.usage.cost_usd == pytest.approx(280 / 1e6)

    first, second = (prov.turns(r.body) for r in stub.requests)
    assert [r for r, _, _ in first] == ["user"]
    assert [r for r, _, _ in second] == ["user", "model", "user"]
    assert second[0] == first[0]  # the original turn, image included, is resent unchanged
    assert second[1] == ("model", bad, [])
    repair = second[2][1]
    assert repair.startswith("Your previous answer was not valid: ")
    assert "not closed" in repair
    assert repair.endswith("Answer again with only a JSON object that follows the schema.")
    assert second[2][2] == []  # no image in the repair turn
    assert prov.system(stub.requests[1].body) == "sys"


def test_validator_rejection_is_repaired(stub, prov):
    stub.push(prov.answer('{"labels": [99]}'), prov.answer(GOOD))

    def validate(data: dict[str, Any]) -> None:
        bad = [x for x in data["labels"] if x > 20]
        if bad:
            raise ValueError(f"labels {bad} do not exist in this frame")

    reply = prov.client(stub.url).complete(simple_conversation(), validate=validate)
    assert reply.data == GOOD_DATA and reply.repairs == 1
    repair = prov.turns(stub.requests[1].body)[-1][1]
    assert repair == REPAIR_PROMPT.format(reason="labels [99] do not exist in this frame")


def test_schema_violation_is_repaired(stub, prov):
    stub.push(prov.answer('{"explanation": "no labels"}'), prov.answer(GOOD))
    reply = prov.client(stub.url).complete(simple_conversation())
    assert reply.repairs == 1
    assert "missing the required key 'labels'" in prov.turns(stub.requests[1].body)[-1][1]


def test_always_malformed_raises_bad_answer(stub, prov):
    stub.default = prov.answer("I think you should go left.", tin=10, tout=3)
    client = prov.client(stub.url, max_repairs=2)
    with pytest.raises(VLMBadAnswer) as ei:
        client.complete(simple_conversation())
    assert len(stub.requests) == 3
    assert ei.value.text == "I think you should go left."
    assert "no JSON object" in str(ei.value)
    assert ei.value.usage.calls == 3 and ei.value.usage.input_tokens == 30
    assert client.usage_total.calls == 3
    # each repair request carries the whole exchange so far
    assert [r for r, _, _ in prov.turns(stub.requests[2].body)] == ["user", "model"] * 2 + [
        "user"]


def test_zero_repairs_means_one_request(stub, prov):
    stub.default = prov.answer("nope")
    with pytest.raises(VLMBadAnswer):
        prov.client(stub.url, max_repairs=0).complete(simple_conversation())
    assert len(stub.requests) == 1


# ---------------------------------------------------------------------------------------------
# Retries, backoff, timeouts


def _no_real_sleep(monkeypatch) -> None:
    def forbidden(s: float) -> None:
        raise AssertionError(f"real time.sleep({s}) called")

    monkeypatch.setattr(time, "sleep", forbidden)


def test_429_honours_retry_after(stub, prov, monkeypatch):
    stub.push(prov.error(429, retry_after="1"), prov.answer(GOOD))
    sleeps = Sleeps()
    client = prov.client(stub.url, sleep=sleeps)
    _no_real_sleep(monkeypatch)
    reply = client.complete(simple_conversation())
    assert reply.data == GOOD_DATA and reply.attempts == 2 and reply.usage.calls == 1
    assert sleeps == [pytest.approx(1.0)]
    assert len(stub.requests) == 2
    assert stub.requests[0].body == stub.requests[1].body  # the same request again


def test_429_retry_after_http_date(stub, prov, monkeypatch):
    when = time.strftime("%a, %d %b %Y %H:%M:%S GMT", time.gmtime(time.time() + 30))
    stub.push(prov.error(429, retry_after=when), prov.answer(GOOD))
    sleeps = Sleeps()
    prov.client(stub.url, sleep=sleeps).complete(simple_conversation())
    [s] = sleeps
    assert 27 <= s <= 31


def test_gemini_retry_info_in_error_body(stub, monkeypatch):
    details = [{"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "7s"}]
    stub.push(Gemini.error(429, details=details), Gemini.answer(GOOD))
    sleeps = Sleeps()
    Gemini.client(stub.url, sleep=sleeps).complete(simple_conversation())
    assert sleeps == [7.0]


def test_429_forever_raises_rate_limited(stub, prov):
    stub.default = prov.error(429)
    with pytest.raises(VLMRateLimited) as ei:
        prov.client(stub.url, max_retries=2).complete(simple_conversation())
    assert ei.value.status == 429 and len(stub.requests) == 3


def test_500_twice_then_success(stub, prov, monkeypatch):
    stub.push(prov.error(500), prov.error(503), prov.answer(GOOD))
    sleeps = Sleeps()
    client = prov.client(stub.url, sleep=sleeps, seed=1)
    _no_real_sleep(monkeypatch)
    reply = client.complete(simple_conversation())
    assert reply.data == GOOD_DATA and reply.attempts == 3
    assert len(stub.requests) == 3 and len(sleeps) == 2
    # exponential backoff (initial 1 s) with equal jitter: [0.5, 1] then [1, 2]
    assert 0.5 <= sleeps[0] <= 1.0 and 1.0 <= sleeps[1] <= 2.0


def test_500_forever_raises_after_max_retries(stub, prov):
    stub.default = prov.error(500)
    sleeps = Sleeps()
    with pytest.raises(VLMHTTPError) as ei:
        prov.client(stub.url, max_retries=3, sleep=sleeps).complete(simple_conversation())
    assert not isinstance(ei.value, VLMRateLimited)
    assert ei.value.status == 500
    assert len(stub.requests) == 4  # max_retries + 1: the SDK itself never retried
    assert len(sleeps) == 3
    assert ei.value.attempts == 4


def test_4xx_is_not_retried(stub, prov):
    stub.default = prov.error(400)
    sleeps = Sleeps()
    with pytest.raises(VLMHTTPError) as ei:
        prov.client(stub.url, sleep=sleeps).complete(simple_conversation())
    assert ei.value.status == 400 and len(stub.requests) == 1 and sleeps == []


def test_deadline_stops_retries(stub, prov):
    stub.default = prov.error(429, retry_after="3600")
    sleeps = Sleeps()
    with pytest.raises(VLMRateLimited, match="deadline"):
        prov.client(stub.url, sleep=sleeps, deadline_s=60).complete(simple_conversation())
    assert sleeps == [] and len(stub.requests) == 1


def test_timeout(stub, prov):
    stub.default = Reply(hang=True)
    sleeps = Sleeps()
    client = prov.client(stub.url, timeout_s=0.5, max_retries=1, sleep=sleeps)
    with pytest.raises(VLMTimeout):
        client.complete(simple_conversation())
    assert len(stub.requests) == 2 and len(sleeps) == 1


def test_connection_refused(prov):
    s = LoopbackServer()
    url = s.url
    s.close()  # nothing listens there any more
    sleeps = Sleeps()
    with pytest.raises(VLMConnectionError):
        prov.client(url, max_retries=2, sleep=sleeps).complete(simple_conversation())
    assert len(sleeps) == 2


def test_usage_total_accumulates(stub, prov):
    stub.push(prov.answer(GOOD, tin=10, tout=1), prov.answer(GOOD, tin=20, tout=2))
    client = prov.client(stub.url, price_in_per_mtok=3.0, price_out_per_mtok=15.0)
    client.complete(simple_conversation("a"))
    client.complete(simple_conversation("b"))
    u = client.usage_total
    assert (u.input_tokens, u.output_tokens, u.calls) == (30, 3, 2)
    assert u.cost_usd == pytest.approx((30 * 3.0 + 3 * 15.0) / 1e6)


# ---------------------------------------------------------------------------------------------
# Cache


def test_cache_hit_sends_nothing(stub, prov, tmp_path):
    cache = ResponseCache(tmp_path / "cache")
    stub.push(prov.answer(GOOD, tin=50, tout=5))
    client = prov.client(stub.url, cache=cache)
    first = client.complete(history_conversation())
    second = client.complete(history_conversation())
    assert len(stub.requests) == 1
    assert first.cached is False and second.cached is True
    assert second.data == first.data and second.text == first.text
    assert second.usage.input_tokens == 50 and second.usage.output_tokens == 5
    assert cache.count() == 1
    assert not list((tmp_path / "cache").rglob("*.tmp"))

    stub.push(prov.answer(GOOD))
    third = client.complete(history_conversation(live=JPG_LIVE + b"\x00"))  # new image bytes
    assert third.cached is False and len(stub.requests) == 2


def test_cache_replays_offline_in_read_mode(stub, prov, tmp_path):
    stub.push(prov.answer("not json"), prov.answer(GOOD))
    prov.client(stub.url, cache=ResponseCache(tmp_path)).complete(simple_conversation())
    assert len(stub.requests) == 2

    dead = LoopbackServer()
    dead_url = dead.url
    dead.close()
    replay = prov.client(dead_url, cache=ResponseCache(tmp_path, mode="read"))
    reply = replay.complete(simple_conversation())  # the repair path is replayed too
    assert reply.data == GOOD_DATA and reply.cached and reply.repairs == 1
    with pytest.raises(VLMCacheMiss, match="read-only"):
        replay.complete(simple_conversation("something never asked"))
    assert replay.requests_sent == 0


def test_cache_off_mode(stub, prov, tmp_path):
    stub.default = prov.answer(GOOD)
    client = prov.client(stub.url, cache=ResponseCache(tmp_path, mode="off"))
    client.complete(simple_conversation())
    client.complete(simple_conversation())
    assert len(stub.requests) == 2 and not any(tmp_path.iterdir())


def test_cache_key_covers_every_input():
    conv = history_conversation()
    params = {"temperature": 0.0, "max_tokens": 10}
    base = cache_key("gemini", "m", params, conv)
    assert base == cache_key("gemini", "m", dict(reversed(list(params.items()))), conv)
    schema2 = dict(reversed(list(SCHEMA.items())))
    assert base == cache_key("gemini", "m", params, Conversation(conv.system, conv.turns, schema2))
    variants = [
        cache_key("openai", "m", params, conv),
        cache_key("gemini", "m2", params, conv),
        cache_key("gemini", "m", {**params, "temperature": 0.5}, conv),
        cache_key("gemini", "m", params, Conversation("other", conv.turns, SCHEMA)),
        cache_key("gemini", "m", params, Conversation(conv.system, conv.turns, {"type": "object"})),
        cache_key("gemini", "m", params, history_conversation(live=JPG_LIVE[:-1])),
        cache_key("gemini", "m", params, Conversation(
            conv.system, conv.turns[:-1] + (Turn("user", "Live frame: pick the labels.",
                                                 (ImagePart(JPG_LIVE, "image/png"),)),), SCHEMA)),
        cache_key("gemini", "m", params, Conversation(
            conv.system, conv.turns[:-1] + (Turn("user", "changed", conv.turns[-1].images),),
            SCHEMA)),
    ]
    assert len({base, *variants}) == len(variants) + 1


def test_cache_corrupt_entry_is_a_miss(tmp_path):
    from select2plan.vlm import Usage

    cache = ResponseCache(tmp_path)
    key = "ab" + "0" * 62
    cache.put(key, "{}", Usage(1, 2, None, 1))
    assert cache.get(key).text == "{}"
    cache.path(key).write_text("{truncated")
    assert cache.get(key) is None
    with pytest.raises(ValueError):
        ResponseCache(tmp_path, mode="sometimes")


# ---------------------------------------------------------------------------------------------
# Parsing


@pytest.mark.parametrize("text", [
    GOOD,
    f"```json\n{GOOD}\n```",
    f"```\n{GOOD}\n```",
    f"```JSON {GOOD}```",
    f"Here you go: {GOOD} -- let me know {{if}} you need more.",
    f"<think>maybe {{labels}} are {{3}}</think>\n{GOOD}",
    f"Sets like {{a, b}} are not JSON. {GOOD}",
    f"prefix\n```json\n{GOOD}\n```\nand {{another}}",
])
def test_extract_json_finds_the_object(text):
    assert extract_json(text) == GOOD_DATA


def test_extract_json_braces_inside_strings():
    text = 'note: {"explanation": "use } and { and \\" freely", "labels": [1]} trailing }'
    assert extract_json(text) == {"explanation": 'use } and { and " freely', "labels": [1]}


@pytest.mark.parametrize("text, reason", [
    ("", "empty"),
    ("go left", "no JSON object"),
    ('{"labels": [1, 2', "not closed"),
    ('{"labels": [1, 2,]}', "invalid JSON"),
    ("[1, 2, 3]", "list, not an object"),
    ('{"x": NaN}', "invalid JSON"),
])
def test_extract_json_reasons(text, reason):
    with pytest.raises(ValueError, match=reason):
        extract_json(text)


_json = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids,
                                                              max_size=4),
    max_leaves=15)
_objects = st.dictionaries(st.text(max_size=8), _json, min_size=1, max_size=5)
_prose = st.text(alphabet=st.characters(blacklist_characters="{}`", codec="utf-8"), max_size=40)


@settings(max_examples=200, deadline=None)
@given(obj=_objects, before=_prose, after=st.text(max_size=40), fence=st.booleans(),
       indent=st.sampled_from([None, 2]))
def test_extract_json_property(obj, before, after, fence, indent):
    body = json.dumps(obj, indent=indent, ensure_ascii=False)
    if fence:
        body = f"```json\n{body}\n```"
    # prose before (no braces) and arbitrary text after (braces, fences) never change the answer
    assert extract_json(f"{before}\n{body}\n{after}") == obj


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=80))
def test_extract_json_never_crashes(text):
    try:
        assert isinstance(extract_json(text), dict)
    except ValueError:
        pass


def test_check_schema():
    check_schema(GOOD_DATA, SCHEMA)
    check_schema({"labels": []}, SCHEMA)
    for bad, why in [({"labels": "3"}, "should be array"),
                     ({"labels": [1, "x"]}, r"\$\.labels\[1\] should be integer"),
                     ({"labels": [True]}, "should be integer"),
                     ({}, "missing the required key 'labels'")]:
        with pytest.raises(ValueError, match=why):
            check_schema(bad, SCHEMA)
    with pytest.raises(ValueError, match="one of"):
        check_schema({"d": "up"}, {"properties": {"d": {"enum": ["left", "right"]}}})
    check_schema({"x": 1}, {"type": "OBJECT", "properties": {"x": {"type": "NUMBER"}}})
    check_schema({"x": 1}, {"type": "object", "properties": {"x": {"type": "exotic"}}})


def test_parse_retry_after():
    assert parse_retry_after("1") == 1.0
    assert parse_retry_after(" 2.5 ") == 2.5
    assert parse_retry_after("-3") == 0.0
    assert parse_retry_after(None) is None and parse_retry_after("soon") is None
    assert parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT", now=1445412470.0) == 10.0


# ---------------------------------------------------------------------------------------------
# Construction, registry, lazy import


def test_make_client_and_config_errors(monkeypatch):
    from select2plan.vlm import GeminiClient, OpenAICompatClient

    assert isinstance(make_client("gemini", MODEL_G), GeminiClient)
    assert isinstance(make_client("openai", "m", base_url="http://127.0.0.1:9/v1"),
                      OpenAICompatClient)
    with pytest.raises(ValueError, match="kind"):
        make_client("claude", "m")
    with pytest.raises(ValueError, match="base_url"):
        make_client("openai", "m")
    with pytest.raises(ValueError, match="model"):
        make_client("gemini", "")
    with pytest.raises(ValueError, match="json_mode"):
        make_client("openai", "m", base_url="http://127.0.0.1:9/v1", json_mode="yaml")
    monkeypatch.delenv("GEMINI_API_KEY")
    with pytest.raises(ValueError, match="GEMINI_API_KEY"):
        make_client("gemini", MODEL_G)


@pytest.mark.parametrize("kind, module, hint", [
    ("openai", "openai", 'pip install "select2plan[openai]"'),
    ("gemini", "google.genai", 'pip install "select2plan[gemini]"'),
])
def test_make_client_install_hint(monkeypatch, kind, module, hint):
    from select2plan.errors import MissingDependencyError

    mod = {"openai": "select2plan.vlm.openai_compat", "gemini": "select2plan.vlm.gemini"}[kind]
    monkeypatch.delitem(sys.modules, mod, raising=False)
    monkeypatch.setitem(sys.modules, module, None)  # import of it now fails
    with pytest.raises(ImportError, match=hint.replace("[", r"\[").replace("]", r"\]")) as e:
        make_client(kind, "m", base_url="http://127.0.0.1:9/v1")
    assert isinstance(e.value, MissingDependencyError)
    assert e.value.extra == kind and e.value.module == module
    assert "--vlm geometric" in str(e.value)  # the no-VLM fallback
    with pytest.raises(MissingDependencyError):  # the class itself, imported lazily
        import select2plan.vlm as v

        monkeypatch.delitem(v.__dict__, {"openai": "OpenAICompatClient",
                                         "gemini": "GeminiClient"}[kind], raising=False)
        getattr(v, {"openai": "OpenAICompatClient", "gemini": "GeminiClient"}[kind])


def test_vlm_errors_are_service_errors():
    from select2plan.errors import InputError, Select2PlanError, ServiceError
    from select2plan.vlm import TransientError, VLMError

    for cls in (VLMError, VLMHTTPError, VLMRateLimited, VLMTimeout, VLMBadAnswer, VLMCacheMiss,
                VLMConnectionError, TransientError):
        assert issubclass(cls, VLMError) and issubclass(cls, ServiceError)
        assert issubclass(cls, Select2PlanError) and not issubclass(cls, ValueError)
    assert issubclass(VLMRateLimited, VLMHTTPError)
    with pytest.raises(InputError, match="^kind:"):
        make_client("claude", "m")
    with pytest.raises(InputError, match="^mode:"):
        ResponseCache("/tmp/x", mode="write")
    with pytest.raises(InputError, match="^model:"):
        make_client("openai", " ", base_url="http://127.0.0.1:9/v1")


def test_import_vlm_stays_light():
    code = ("import sys, select2plan.vlm as v; v.Conversation; v.ResponseCache; "
            "print([m for m in ('google.genai', 'openai', 'httpx') if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       cwd=Path(__file__).parent)
    assert r.stdout.strip() == "[]"
