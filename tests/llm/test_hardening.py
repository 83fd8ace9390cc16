"""Hostile servers and hostile keys (issue 23, items 1-3 and 6): the key never shown, a deadline, no crash."""

from __future__ import annotations

import asyncio
import base64
import json
import time
import urllib.parse
from collections.abc import Iterator
from pathlib import Path

import pytest

from langqd._core._jsonl import JsonlLog, read_jsonl
from langqd.annotate import synthetic_annotations
from langqd.errors import ConfigError
from langqd.llm import CompletionRequest, DescribeConfig, OpenAICompatibleBackend, RetryPolicy, describe
from langqd.llm._redact import redact, sanitise_text
from langqd.llm.errors import LLMBadRequest, LLMError, LLMTimeout
from langqd.pipeline import DescribeStageConfig, make_backend
from langqd.pipeline._describe_stage import _describe_summary
from tests.llm.conftest import TEST_KEY, TEST_KEY_ENV, LLMServer, Reply

NEWLINE_KEY = "sk-abc\nX-Evil: 1"
UNICODE_KEY = "sk-ü"


_OPEN: list[OpenAICompatibleBackend] = []


@pytest.fixture(autouse=True)
def _close_backends() -> Iterator[None]:
    yield
    while _OPEN:
        _OPEN.pop().close()


def _backend(server: LLMServer, **kw: object) -> OpenAICompatibleBackend:
    kw.setdefault("retry", RetryPolicy(max_attempts=1))
    backend = OpenAICompatibleBackend(server.openai_url, "m", api_key_env=TEST_KEY_ENV, **kw)  # type: ignore[arg-type]
    _OPEN.append(backend)
    return backend


def _forms(key: str) -> list[str]:
    raw = key.encode("utf-8")
    return [
        key,
        repr(key)[1:-1],
        json.dumps(key)[1:-1],
        urllib.parse.quote(key, safe=""),
        base64.b64encode(raw).decode(),
        base64.b64encode(b"user:" + raw).decode(),
        *[p for p in key.split("\n") if len(p) >= 4],
    ]


def _leaks(text: str, key: str) -> list[str]:
    return [form for form in _forms(key) if form and form in text]


# -- item 1: the key ---------------------------------------------------------------------------------


@pytest.mark.parametrize("key", [NEWLINE_KEY, UNICODE_KEY, "sk-a\tb", "sk-a\rb\x7f"])
def test_a_key_with_control_or_non_ascii_characters_is_refused_up_front(
    key: str, llm_server: LLMServer, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(TEST_KEY_ENV, key)
    with pytest.raises(ConfigError) as caught:
        _backend(llm_server)
    message = str(caught.value)
    assert TEST_KEY_ENV in message and "\n" not in message and _leaks(message, key) == []
    assert llm_server.count() == 0
    # the pipeline builds the backend before anything is written (probe = false too): exit 2
    config = DescribeStageConfig.create(
        backend={
            "kind": "openai-compatible",
            "base_url": llm_server.openai_url,
            "model": "m",
            "api_key_env": TEST_KEY_ENV,
            "probe": False,
        }
    )
    with pytest.raises(ConfigError) as again:
        make_backend(config)
    assert _leaks(str(again.value), key) == [] and TEST_KEY_ENV in str(again.value)
    captured = capsys.readouterr()
    assert _leaks(captured.out + captured.err, key) == []


def test_redact_masks_every_form_of_the_key() -> None:
    for key in (TEST_KEY, NEWLINE_KEY, "sk-ü-long-secret"):
        for form in _forms(key):
            text = f"before {form} after"
            assert form not in redact(text, key), (key, form)
            assert redact(text, key).startswith("before ")
    assert redact("nothing here", TEST_KEY) == "nothing here"
    assert redact("x", None) == "x"


def test_the_key_in_any_form_in_a_server_error_is_redacted_everywhere(
    llm_server: LLMServer, api_key: str, tmp_path: Path
) -> None:
    escaped = "".join(f"\\u{ord(c):04x}" for c in api_key)  # decodes to the key verbatim
    echoed = " | ".join([*_forms(api_key)[1:], "ESC"])
    raw = json.dumps({"error": {"message": echoed}}).replace("ESC", escaped).encode()
    llm_server.respond = lambda body: Reply(status=400, raw=raw)
    backend = _backend(llm_server)
    with pytest.raises(LLMBadRequest) as caught:
        backend.complete(CompletionRequest.from_prompt("hi"))
    assert _leaks(str(caught.value), api_key) == [] and "***" in str(caught.value)
    log = tmp_path / "descriptions.jsonl"
    result = describe(synthetic_annotations(3, seed=0), backend, log_path=log, seed=0, progress=False)
    assert len(result.failures) == 3
    assert _leaks(log.read_text(encoding="utf-8"), api_key) == []


def test_a_key_echoed_in_the_answer_is_redacted_before_it_is_stored(
    llm_server: LLMServer, api_key: str, tmp_path: Path
) -> None:
    escaped = "".join(f"\\u{ord(c):04x}" for c in api_key)
    answer = {"choices": [{"message": {"content": f"Bearer {escaped} walks"}, "finish_reason": "stop"}]}
    raw = json.dumps(answer).replace("\\\\u", "\\u").encode()
    llm_server.respond = lambda body: Reply(raw=raw)
    backend = _backend(llm_server)
    completion = backend.complete(CompletionRequest.from_prompt("hi"))
    assert api_key not in completion.text and "***" in completion.text and "redacted" in completion.flags
    log = tmp_path / "d.jsonl"
    result = describe(synthetic_annotations(2, seed=0), backend, log_path=log, seed=0, progress=False)
    assert all("redacted" in d.flags for d in result.descriptions)
    assert _leaks(log.read_text(encoding="utf-8"), api_key) == []


# -- item 2: the deadline -----------------------------------------------------------------------------


def test_timeout_bounds_the_whole_request_against_a_dripping_server(llm_server: LLMServer, api_key: str) -> None:
    llm_server.respond = lambda body: Reply(drip_s=0.05, drip_max_s=4.0)
    backend = _backend(llm_server, timeout=0.6)
    started = time.monotonic()
    with pytest.raises(LLMTimeout, match=r"deadline 0\.6 s"):
        backend.complete(CompletionRequest.from_prompt("hi"))
    assert time.monotonic() - started < 1.5
    # retried within the policy's cap
    retried = _backend(llm_server, timeout=0.4, retry=RetryPolicy(max_attempts=2, base_delay_s=0.0))
    started = time.monotonic()
    with pytest.raises(LLMTimeout) as caught:
        retried.complete(CompletionRequest.from_prompt("again"))
    assert caught.value.attempts == 2 and time.monotonic() - started < 2.0


def test_timeout_bounds_the_whole_async_request(llm_server: LLMServer, api_key: str) -> None:
    llm_server.respond = lambda body: Reply(drip_s=0.05, drip_max_s=4.0)
    backend = _backend(llm_server, timeout=0.6)

    async def run() -> None:
        try:
            await backend.acomplete(CompletionRequest.from_prompt("hi"))
        finally:
            await backend.aclose()

    started = time.monotonic()
    with pytest.raises(LLMTimeout):
        asyncio.run(run())
    assert time.monotonic() - started < 1.5


def test_a_slow_but_whole_answer_within_the_deadline_is_read(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(drip_s=0.001, drip_max_s=5.0))
    assert _backend(llm_server, timeout=5.0).complete(CompletionRequest.from_prompt("hi")).text == "echo: hi"


# -- item 3: lone surrogates --------------------------------------------------------------------------


def test_an_answer_with_a_lone_surrogate_never_stops_describe(
    llm_server: LLMServer, api_key: str, tmp_path: Path
) -> None:
    llm_server.respond = lambda body: Reply(content="The robot \ud800 walks to the sofa.")
    log = tmp_path / "descriptions.jsonl"
    result = describe(synthetic_annotations(4, seed=0), _backend(llm_server), log_path=log, seed=0, progress=False)
    assert len(result.descriptions) == 4 and result.failures == ()
    assert all("sanitised" in d.flags and "\ufffd" in d.text for d in result.descriptions)
    log.read_bytes().decode("utf-8")  # valid UTF-8
    assert all("sanitised" in r.get("flags", []) for r in read_jsonl(log) if r["type"] == "description")


def test_the_jsonl_log_writes_a_record_with_a_lone_surrogate(tmp_path: Path) -> None:
    with JsonlLog(tmp_path / "x.jsonl") as log:
        log.append({"text": "a\ud800b"})
        log.append_many([{"text": "c\udfffd"}, {"text": "ok"}])
    assert [r["text"] for r in read_jsonl(tmp_path / "x.jsonl")] == ["a\ufffdb", "c\ufffdd", "ok"]
    assert sanitise_text("x\ud800") == ("x\ufffd", True) and sanitise_text("x") == ("x", False)


# -- item 6: answer size -------------------------------------------------------------------------------


def test_a_huge_answer_is_truncated_flagged_and_kept_out_of_the_manifest(
    llm_server: LLMServer, api_key: str, tmp_path: Path
) -> None:
    llm_server.respond = lambda body: Reply(content="The robot walks. " * 300_000)  # about 5 MB
    backend = _backend(llm_server)
    completion = backend.complete(CompletionRequest.from_prompt("hi"))
    assert len(completion.text) == 20_000 and "truncated" in completion.flags
    log = tmp_path / "descriptions.jsonl"
    config = DescribeConfig(max_answer_chars=2_000)
    result = describe(synthetic_annotations(6, seed=0), backend, log_path=log, config=config, seed=0, progress=False)
    assert all(len(d.text) <= 2_000 and "truncated" in d.flags for d in result.descriptions)
    assert log.stat().st_size < 6 * 3_000 + 2_000
    summary = _describe_summary(result, backend.name, "paper")
    assert len(json.dumps(summary)) < 6 * 600 + 2_000
    assert all(len(e["text"]) <= 500 for e in summary["examples"])


def test_max_answer_chars_is_checked() -> None:
    with pytest.raises(ValueError):
        DescribeConfig(max_answer_chars=0)
    with pytest.raises(ConfigError, match="max_answer_chars"):
        OpenAICompatibleBackend("http://127.0.0.1:1/v1", "m", api_key_env=None, max_answer_chars=0)


def test_llm_errors_never_carry_the_key_on_a_refused_connection(closed_port: int, api_key: str) -> None:
    with (
        OpenAICompatibleBackend(
            f"http://127.0.0.1:{closed_port}/v1", "m", api_key_env=TEST_KEY_ENV, retry=RetryPolicy(max_attempts=1)
        ) as backend,
        pytest.raises(LLMError) as caught,
    ):
        backend.complete(CompletionRequest.from_prompt("hi"))
    assert api_key not in str(caught.value)


def test_timeout_bounds_a_server_dripping_its_status_line(api_key: str) -> None:
    """The sync path too: a server that drips its status line and headers (not only the body) times out."""
    import socket
    import threading

    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    stop = threading.Event()

    def serve() -> None:
        listener.settimeout(5.0)
        try:
            conn, _ = listener.accept()
        except OSError:
            return
        with conn:
            conn.settimeout(5.0)
            conn.recv(65536)  # the request
            end = time.monotonic() + 4.0  # bounded: at most 4 s of dripping
            for byte in b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n":
                if stop.is_set() or time.monotonic() > end:
                    return
                try:
                    conn.sendall(bytes([byte]))
                except OSError:
                    return
                time.sleep(0.05)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{listener.getsockname()[1]}/v1"
        backend = OpenAICompatibleBackend(
            url, "m", api_key_env=TEST_KEY_ENV, timeout=0.6, retry=RetryPolicy(max_attempts=1)
        )
        started = time.monotonic()
        with pytest.raises(LLMTimeout, match="whole-request deadline"):
            backend.complete(CompletionRequest.from_prompt("hi"))
        assert time.monotonic() - started < 1.5
        backend.close()
    finally:
        stop.set()
        listener.close()
        thread.join(timeout=6.0)
