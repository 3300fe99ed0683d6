"""The tests' one loopback HTTP stub: a scripted server on 127.0.0.1 that records every request,
and the VLM answers (Gemini, OpenAI-compatible) the tests script it with.

``LoopbackServer`` is a ``ThreadingHTTPServer`` on an ephemeral port: each request is answered by
the next scripted :class:`Reply` (``push``), else by ``respond(request)`` when given, else by
``default``, else a 500. It is bounded: a context manager, ``close()`` is idempotent, a hanging
reply waits at most ``hang_s``, and the server stops by itself after ``lifetime_s``.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import TracebackType
from typing import Any


@dataclass(frozen=True)
class Reply:
    """One scripted answer: an HTTP status, a JSON body (or raw bytes), extra headers, an
    optional ``Retry-After``; or a hang (no answer until the server closes or ``hang_s``)."""

    status: int = 200
    body: Any = None
    headers: Mapping[str, str] = field(default_factory=dict)
    retry_after: str | None = None
    hang: bool = False


@dataclass(frozen=True)
class Request:
    """One request as the server received it: method, path, headers (lower-case names), bytes."""

    method: str
    path: str
    headers: Mapping[str, str]
    raw: bytes

    @property
    def body(self) -> Any:
        """The body parsed as JSON (None when empty)."""
        return json.loads(self.raw) if self.raw else None


Responder = Callable[[Request], Reply]


class LoopbackServer:
    """A scripted HTTP server on 127.0.0.1 (port 0); ``url`` has no trailing slash."""

    def __init__(self, respond: Responder | None = None, *, lifetime_s: float = 300.0,
                 hang_s: float = 10.0) -> None:
        self.requests: list[Request] = []
        self.script: deque[Reply] = deque()
        self.default: Reply | None = None
        self._respond = respond
        self._hang_s = hang_s
        self._lock = threading.Lock()
        self._release = threading.Event()
        self._closed = False
        self._server = ThreadingHTTPServer(("127.0.0.1", 0), self._handler())
        self._server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}"
        self._thread = threading.Thread(target=self._server.serve_forever,
                                        kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        self._timer = threading.Timer(lifetime_s, self.close)
        self._timer.daemon = True
        self._timer.start()

    def push(self, *replies: Reply) -> None:
        """Answer the next requests with these, in order."""
        with self._lock:
            self.script.extend(replies)

    def close(self) -> None:
        """Stop serving and free the port (idempotent; releases hanging replies)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._release.set()
        self._timer.cancel()
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)

    def __enter__(self) -> LoopbackServer:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _answer(self, request: Request) -> Reply:
        with self._lock:
            self.requests.append(request)
            if self.script:
                return self.script.popleft()
            reply = self._respond(request) if self._respond is not None else self.default
        if reply is None:
            return Reply(500, {"error": {"code": 500, "message": "stub: nothing scripted"}})
        return reply

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            def _handle(self) -> None:
                raw = self.rfile.read(int(self.headers.get("content-length") or 0))
                reply = server._answer(Request(self.command, self.path,
                                               {k.lower(): v for k, v in self.headers.items()},
                                               raw))
                if reply.hang:
                    server._release.wait(server._hang_s)
                    return
                data = reply.body if isinstance(reply.body, bytes) else json.dumps(
                    reply.body).encode()
                try:
                    self.send_response(reply.status)
                    self.send_header("content-type", "application/json")
                    self.send_header("content-length", str(len(data)))
                    if reply.retry_after is not None:
                        self.send_header("retry-after", reply.retry_after)
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    self.wfile.write(data)
                except OSError:  # the client gave up (a timeout test): nothing to answer
                    pass

            do_GET = do_POST = do_PUT = do_DELETE = _handle  # http.server's handler names

            def log_message(self, *args: Any) -> None:  # quiet
                pass

        return Handler


# ---- VLM answers -------------------------------------------------------------------------------


def gemini_answer(text: str, *, tin: int = 120, tout: int = 30, thoughts: int = 0,
                  model: str | None = None) -> Reply:
    """A generateContent answer with ``text`` and its token usage."""
    usage = {"promptTokenCount": tin, "candidatesTokenCount": tout,
             "totalTokenCount": tin + tout + thoughts}
    if thoughts:
        usage["thoughtsTokenCount"] = thoughts
    body: dict[str, Any] = {"candidates": [{"content": {"role": "model", "parts": [{"text": text}]},
                                            "finishReason": "STOP", "index": 0}],
                            "usageMetadata": usage}
    if model is not None:
        body["modelVersion"] = model
    return Reply(200, body)


def openai_answer(text: str, *, tin: int = 120, tout: int = 30, model: str = "m") -> Reply:
    """A /chat/completions answer with ``text`` and its token usage."""
    return Reply(200, {"id": "chatcmpl-1", "object": "chat.completion", "created": 0,
                       "model": model,
                       "choices": [{"index": 0, "finish_reason": "stop",
                                    "message": {"role": "assistant", "content": text}}],
                       "usage": {"prompt_tokens": tin, "completion_tokens": tout,
                                 "total_tokens": tin + tout}})


GEMINI_STATUS = {400: "INVALID_ARGUMENT", 401: "UNAUTHENTICATED", 429: "RESOURCE_EXHAUSTED",
                 500: "INTERNAL", 503: "UNAVAILABLE"}


def gemini_error(status: int, *, retry_after: str | None = None,
                 details: list[Any] | None = None) -> Reply:
    """A Google API error body (``details`` e.g. a RetryInfo)."""
    err: dict[str, Any] = {"code": status, "message": f"stub {status}",
                           "status": GEMINI_STATUS.get(status, "UNKNOWN")}
    if details:
        err["details"] = details
    return Reply(status, {"error": err}, retry_after=retry_after)


def openai_error(status: int, *, retry_after: str | None = None) -> Reply:
    """An OpenAI-style error body."""
    return Reply(status, {"error": {"message": f"stub {status}", "type": "server_error",
                                    "code": status}}, retry_after=retry_after)


def is_gemini(request: Request) -> bool:
    """Whether a request is a Gemini generateContent call (else OpenAI-compatible)."""
    return "generateContent" in request.path


class VLMStub(LoopbackServer):
    """A Gemini / OpenAI-compatible VLM that answers label 1 (drawn in every frame with
    keypoints), 100 input and 7 output tokens a call; ``malformed`` answers are prose instead
    (-1: all of them); a ``status`` other than 200 fails every request with that HTTP status."""

    PLAN = json.dumps({"labels": [1], "dangerous": [], "explanation": "stub: toward 1"})
    PROSE = "Sure! labels are one, I think"

    def __init__(self, malformed: int = 0, status: int = 200) -> None:
        self.malformed = malformed
        self.status = status
        super().__init__(self._reply)

    def _reply(self, request: Request) -> Reply:
        gemini = is_gemini(request)
        if self.status != 200:
            return gemini_error(self.status) if gemini else openai_error(self.status)
        bad = self.malformed != 0
        if self.malformed > 0:
            self.malformed -= 1
        text = self.PROSE if bad else self.PLAN
        if gemini:
            return gemini_answer(text, tin=100, tout=7)
        return openai_answer(text, tin=100, tout=7, model=(request.body or {}).get("model", "m"))


def scripted_openai(texts: list[str], *, tin: int = 50, tout: int = 5) -> LoopbackServer:
    """An OpenAI-compatible server answering the i-th request with ``texts[i]`` (the last one
    from then on); its API base is ``url + "/v1"``."""
    server = LoopbackServer()
    server.push(*(openai_answer(t, tin=tin, tout=tout) for t in texts))
    server.default = openai_answer(texts[-1], tin=tin, tout=tout)
    return server
