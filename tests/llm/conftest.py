"""A real HTTP server on 127.0.0.1 that speaks both wire formats, with scripted faults.

``llm_server`` serves ``POST /v1/chat/completions`` (OpenAI) and ``POST /api/chat``
(Ollama). By default it answers ``"echo: <last message content>"``; ``push(Reply(...))``
queues scripted replies (status, JSON or raw body, headers, delay), taken one per request in
arrival order. ``respond`` (a function of the request body, e.g. a :class:`FaultMix`) answers
before the script when it returns a reply. Every request is recorded (path, lower-cased
headers, JSON body).
"""

from __future__ import annotations

import hashlib
import json
import random
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

OPENAI_PATH = "/v1/chat/completions"
OLLAMA_PATH = "/api/chat"
TEST_KEY_ENV = "LANGQD_TEST_LLM_KEY"
TEST_KEY = "sk-test-Zq8dN3secretvalue"


@dataclass
class Reply:
    """One scripted reply; ``status=200`` with neither ``json`` nor ``raw`` means the normal answer."""

    status: int = 200
    json: Any = None
    raw: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    delay: float = 0.0
    finish_reason: str | None = None  # for the normal answer: override finish_reason / done_reason
    cut: bool = False  # send only the first half of the body (with a matching Content-Length)
    content: str | None = None  # for the normal answer: this text instead of the echo
    echo_header: str | None = None  # for the normal answer: echo this request header (e.g. authorization)
    drip_s: float = 0.0  # > 0: send the body one byte every drip_s seconds ...
    drip_max_s: float = 10.0  # ... for at most this long, then hang up (a bounded hostile server)


#: The faults a :class:`FaultMix` draws from.
FAULTS = ("429", "500", "503", "slow", "cut")


@dataclass
class FaultMix:
    """Faults mixed randomly but deterministically over the requests of a job (a ``respond`` hook).

    The ``n``-th arrival of one request body draws from ``random.Random((seed, body, n))``:
    with probability ``rate`` one of ``kinds`` (429 with ``Retry-After``, 500, 503, a ``slow``
    normal answer, a ``cut`` JSON body), at most ``max_per_request`` times per body, so a job
    with 3 attempts per request always gets through. Independently, a share ``long_rate`` of the
    prompts (drawn from the messages alone) needs more than ``long_tokens`` tokens: asked with a
    smaller ``max_tokens`` they answer ``finish_reason = "length"``, every time, like a real
    model. ``drawn`` counts what was served.
    """

    rate: float = 0.4
    seed: int = 0
    max_per_request: int = 2
    kinds: tuple[str, ...] = FAULTS
    slow_s: float = 0.15
    retry_after: str = "0.01"
    long_rate: float = 0.15
    long_tokens: int = 200
    drawn: Counter[str] = field(default_factory=Counter)
    _seen: Counter[str] = field(default_factory=Counter)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __call__(self, body: Any) -> Reply | None:
        text = json.dumps(body, sort_keys=True)
        key = hashlib.sha256(text.encode()).hexdigest()
        prompt = hashlib.sha256(json.dumps(body.get("messages"), sort_keys=True).encode()).hexdigest()
        with self._lock:
            seen = self._seen[key]
            self._seen[key] += 1
        kind: str | None = None
        rng = random.Random(f"{self.seed}:{key}:{seen}")
        if seen < self.max_per_request and rng.random() < self.rate:
            kind = rng.choice(self.kinds)
        long = random.Random(f"{self.seed}:{prompt}").random() < self.long_rate
        if kind is None and long and int(body.get("max_tokens", 0)) < self.long_tokens:
            kind = "length"
        with self._lock:
            self.drawn[kind or "ok"] += 1
        if kind == "429":
            limited = {"error": {"message": "slow down"}}
            return Reply(status=429, json=limited, headers={"Retry-After": self.retry_after})
        if kind in ("500", "503"):
            return Reply(status=int(kind), json={"error": {"message": f"transient {kind}"}})
        if kind == "slow":
            return Reply(delay=self.slow_s)
        if kind == "cut":
            return Reply(cut=True)
        if kind == "length":
            return Reply(finish_reason="length")
        return None


@dataclass
class Received:
    path: str
    headers: dict[str, str]
    body: Any


def echo_text(body: Any) -> str:
    return "echo: " + str(body["messages"][-1]["content"])


def openai_answer(body: Any, finish_reason: str = "stop", content: str | None = None) -> dict[str, Any]:
    return {
        "id": "chatcmpl-1",
        "object": "chat.completion",
        "model": body.get("model", "?") + "-served",
        "choices": [
            {
                "index": 0,
                "message": {"role": "assistant", "content": echo_text(body) if content is None else content},
                "finish_reason": finish_reason,
            }
        ],
        "usage": {"prompt_tokens": 11, "completion_tokens": 3, "total_tokens": 14, "details": {"cached": 0}},
    }


def ollama_answer(body: Any, done_reason: str = "stop", content: str | None = None) -> dict[str, Any]:
    return {
        "model": body.get("model", "?"),
        "created_at": "2024-01-01T00:00:00Z",
        "message": {"role": "assistant", "content": echo_text(body) if content is None else content},
        "done": True,
        "done_reason": done_reason,
        "prompt_eval_count": 21,
        "eval_count": 5,
    }


class LLMServer:
    """The state shared by the handler threads; tests read and script it."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.script: deque[Reply] = deque()
        self.received: list[Received] = []
        self.latency = 0.0
        self.in_flight = 0
        self.max_in_flight = 0
        self.url = ""
        self.respond: Callable[[Any], Reply | None] | None = None

    @property
    def openai_url(self) -> str:
        return self.url + "/v1"

    def push(self, *replies: Reply) -> None:
        with self.lock:
            self.script.extend(replies)

    def count(self) -> int:
        with self.lock:
            return len(self.received)

    def last(self) -> Received:
        with self.lock:
            return self.received[-1]

    def _next(self, body: Any) -> Reply:
        respond = self.respond
        if respond is not None and isinstance(body, dict):
            reply = respond(body)
            if reply is not None:
                return reply
        with self.lock:
            return self.script.popleft() if self.script else Reply()


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True  # headers and body go out in two writes: no 40 ms delayed-ACK stalls
    timeout = 5  # idle keep-alive connections end after this
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        pass

    def do_POST(self) -> None:
        state = self.server.state
        length = int(self.headers.get("content-length", "0"))
        raw = self.rfile.read(length)
        try:
            body: Any = json.loads(raw)
        except ValueError:
            body = None
        with state.lock:
            state.received.append(Received(self.path, {k.lower(): v for k, v in self.headers.items()}, body))
            state.in_flight += 1
            state.max_in_flight = max(state.max_in_flight, state.in_flight)
        try:
            reply = state._next(body)
            time.sleep(state.latency + reply.delay)
            self._send(reply, body)
        finally:
            with state.lock:
                state.in_flight -= 1

    def _send(self, reply: Reply, body: Any) -> None:
        content = reply.content
        if reply.echo_header is not None:
            content = f"{reply.echo_header}: {self.headers.get(reply.echo_header, '')}"
        if reply.raw is not None:
            payload = reply.raw
        elif reply.json is not None:
            payload = json.dumps(reply.json).encode()
        elif self.path == OPENAI_PATH:
            payload = json.dumps(openai_answer(body, reply.finish_reason or "stop", content)).encode()
        elif self.path == OLLAMA_PATH:
            payload = json.dumps(ollama_answer(body, reply.finish_reason or "stop", content)).encode()
        else:
            reply = Reply(status=404)
            payload = json.dumps({"error": {"message": f"no route {self.path}"}}).encode()
        if reply.cut:
            payload = payload[: len(payload) // 2]
        try:
            self.send_response(reply.status)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(payload)))
            for name, value in reply.headers.items():
                self.send_header(name, value)
            self.end_headers()
            if reply.drip_s > 0:
                self._drip(payload, reply)
            else:
                self.wfile.write(payload)
        except (BrokenPipeError, ConnectionResetError):  # the client gave up (read timeout tests)
            self.close_connection = True

    def _drip(self, payload: bytes, reply: Reply) -> None:
        """One byte every ``drip_s`` seconds, for at most ``drip_max_s`` seconds, then hang up."""
        self.wfile.flush()
        end = time.monotonic() + reply.drip_max_s
        for i in range(len(payload)):
            if time.monotonic() >= end:
                self.close_connection = True
                return
            self.wfile.write(payload[i : i + 1])
            self.wfile.flush()
            time.sleep(reply.drip_s)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False
    request_queue_size = 128  # the default 5 drops concurrent connects (then retried after 1 s)

    def __init__(self, state: LLMServer) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.state = state

    def handle_error(self, request: Any, client_address: Any) -> None:
        pass  # clients that hang up mid-reply are part of the tests


@pytest.fixture
def llm_server() -> Iterator[LLMServer]:
    state = LLMServer()
    server = _Server(state)
    state.url = f"http://127.0.0.1:{server.server_address[1]}"
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield state
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


@pytest.fixture
def api_key(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv(TEST_KEY_ENV, TEST_KEY)
    return TEST_KEY


@pytest.fixture
def closed_port() -> int:
    """A loopback port with nothing listening on it."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
    return port
