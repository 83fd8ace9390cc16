"""Crash-safe JSONL files and the request-hash cache: a re-run sends zero requests, no key is stored."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from langqd._core._jsonl import JsonlLog, read_jsonl
from langqd.errors import ConfigError, FormatError
from langqd.llm import (
    CachedBackend,
    Completion,
    CompletionRequest,
    DescribeConfig,
    OpenAICompatibleBackend,
    ResponseCache,
    check_backend,
    describe,
)
from langqd.llm.errors import LLMServerError
from tests.llm.conftest import TEST_KEY, TEST_KEY_ENV, LLMServer
from tests.llm.test_offline import synthetic_annotations


class CountingBackend:
    """Answers a valid sentence tagged by the request hash and counts calls; thread-safe."""

    def __init__(self, name: str = "counting") -> None:
        self._name = name
        self.calls = 0
        self._lock = threading.Lock()

    @property
    def name(self) -> str:
        return self._name

    def complete(self, request: CompletionRequest) -> Completion:
        with self._lock:
            self.calls += 1
        tag = request.hash()[:8].translate(str.maketrans("0123456789", "ghijklmnop"))
        return Completion(text=f"The robot moves ({tag}).", model="m", finish_reason="stop", usage={"t": 1})


# -- JSONL ------------------------------------------------------------------------------------------------


def test_torn_last_line_is_ignored_then_repaired(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    with JsonlLog(path) as log:
        log.append({"a": 1})
        log.append_many([{"a": 2}, {"a": 3}])
    with open(path, "ab") as handle:
        handle.write(b'{"a": 4, "b": "tor')  # a crash in the middle of a write
    assert read_jsonl(path) == [{"a": 1}, {"a": 2}, {"a": 3}]
    with JsonlLog(path) as log:  # repairs: cuts the torn line off
        log.append({"a": 5})
    assert read_jsonl(path) == [{"a": 1}, {"a": 2}, {"a": 3}, {"a": 5}]
    assert path.read_bytes().endswith(b"\n")
    with open(path, "ab") as handle:
        handle.write(b'{"a": 6}')  # whole JSON, only the newline is missing: kept
    assert read_jsonl(path)[-1] == {"a": 6}
    with JsonlLog(path) as log:
        log.append({"a": 7})
    assert [r["a"] for r in read_jsonl(path)] == [1, 2, 3, 5, 6, 7]


def test_damage_before_the_last_line_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    path.write_text('{"a": 1}\nnot json\n{"a": 2}\n')
    with pytest.raises(FormatError, match="line 2"):
        read_jsonl(path)
    assert read_jsonl(tmp_path / "missing.jsonl") == []


@pytest.mark.parametrize("fsync", [True, False, "line", "batch", "none"])
def test_every_durability_writes_whole_lines(tmp_path: Path, fsync: bool | str) -> None:
    path = tmp_path / "log.jsonl"
    log = JsonlLog(path, fsync=fsync)  # type: ignore[arg-type]
    for i in range(50):
        log.append({"i": i})
    assert [r["i"] for r in read_jsonl(path)] == list(range(50))  # visible before any close
    log.close()
    assert log.durability == {True: "line", False: "none"}.get(fsync, fsync)  # type: ignore[call-overload]
    with pytest.raises(ConfigError, match="fsync"):
        JsonlLog(tmp_path / "x.jsonl", fsync="sometimes")  # type: ignore[arg-type]


def test_one_writer_at_a_time(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    with JsonlLog(path), pytest.raises(ConfigError, match="another process"):
        JsonlLog(path)
    with JsonlLog(path) as log:  # released on close
        log.append({"ok": True})
    log.close()  # idempotent
    with pytest.raises(ConfigError, match="closed"):
        log.append({"late": True})


# -- the cache --------------------------------------------------------------------------------------------


def test_cache_round_trip_and_backend_names(tmp_path: Path) -> None:
    path = tmp_path / "cache.jsonl"
    request = CompletionRequest.from_prompt("hi", seed=3)
    completion = Completion("hello", "m", "stop", usage={"total_tokens": 5}, latency_s=0.5, attempts=2)
    with ResponseCache(path) as cache:
        assert cache.get("b", request) is None
        cache.put("b", request, completion)
        assert cache.get("b", request) == completion
        assert cache.get("other-backend", request) is None
    again = ResponseCache(path)
    assert len(again) == 1 and again.get("b", request) == completion
    assert (again.hits, again.misses) == (1, 0)
    assert json.loads(path.read_text().splitlines()[0]) == {"format": "langqd-llm-cache", "version": 1}
    (tmp_path / "foreign.jsonl").write_text('{"format": "something-else", "version": 1}\n')
    with pytest.raises(FormatError, match="not a langqd LLM cache"):
        ResponseCache(tmp_path / "foreign.jsonl")


def test_cached_backend_never_caches_errors(tmp_path: Path) -> None:
    class Flaky(CountingBackend):
        def complete(self, request: CompletionRequest) -> Completion:
            super().complete(request)
            if self.calls == 1:
                raise LLMServerError("busy", status=503)
            return Completion("fine", "m", "stop")

    inner = Flaky()
    backend = CachedBackend(inner, ResponseCache(tmp_path / "c.jsonl"))
    request = CompletionRequest.from_prompt("x")
    with pytest.raises(LLMServerError):
        backend.complete(request)
    assert backend.complete(request).text == "fine"
    assert backend.complete(request).text == "fine"
    assert inner.calls == 2 and backend.name == "counting"
    assert not hasattr(backend, "acomplete")
    check_backend(CachedBackend(CountingBackend(), ResponseCache(tmp_path / "check.jsonl")))


def test_second_run_of_a_job_sends_zero_requests(tmp_path: Path) -> None:
    annotations = synthetic_annotations(40, seed=2)
    inner = CountingBackend()
    cache = tmp_path / "cache.jsonl"
    first = describe(annotations, inner, log_path=tmp_path / "a.jsonl", seed=1, cache=cache, progress=False)
    assert inner.calls == 40 and first.stats.n_requests == 40 and first.stats.n_cache_hits == 0
    # a fresh log (e.g. other validation settings): everything comes from the cache
    config = DescribeConfig(drop_invalid=True)
    second = describe(
        annotations, inner, log_path=tmp_path / "b.jsonl", seed=1, cache=cache, progress=False, config=config
    )
    assert inner.calls == 40
    assert second.stats.n_cache_hits == 40
    assert [d.text for d in second.descriptions] == [d.text for d in first.descriptions]


def test_http_job_rerun_sends_zero_requests_and_stores_no_key(
    tmp_path: Path, llm_server: LLMServer, api_key: str
) -> None:
    annotations = synthetic_annotations(12, seed=5)
    cache_path = tmp_path / "cache.jsonl"

    def run(log: str) -> list[str]:
        with OpenAICompatibleBackend(llm_server.openai_url, "tiny", api_key_env=TEST_KEY_ENV) as backend:
            result = describe(
                annotations,
                backend,
                log_path=tmp_path / log,
                seed=0,
                cache=cache_path,
                progress=False,
                config=DescribeConfig(concurrency=4),
            )
        return [d.text for d in result.descriptions]

    first = run("one.jsonl")
    assert llm_server.count() == 12
    assert llm_server.last().headers["authorization"] == f"Bearer {api_key}"
    second = run("two.jsonl")
    assert llm_server.count() == 12  # zero new requests
    assert first == second
    for path in (cache_path, tmp_path / "one.jsonl", tmp_path / "two.jsonl"):
        content = path.read_text()
        assert TEST_KEY not in content and "authorization" not in content.lower() and "bearer" not in content.lower()
        assert llm_server.url not in content


def test_async_backends_stay_async_when_cached(tmp_path: Path, llm_server: LLMServer) -> None:
    with OpenAICompatibleBackend(llm_server.openai_url, "tiny", api_key_env=None) as inner:
        backend = CachedBackend(inner, ResponseCache(tmp_path / "c.jsonl"))
        assert hasattr(backend, "acomplete") and isinstance(backend, CachedBackend)
        from langqd.llm import complete_many

        requests = [CompletionRequest.from_prompt(f"q{i}") for i in range(6)]
        out = complete_many(backend, requests + requests, concurrency=3, progress=False)
        assert all(isinstance(c, Completion) for c in out)
        assert llm_server.count() <= 12 and backend.cache.hits + backend.cache.misses == 12
        again = complete_many(backend, requests, concurrency=3, progress=False)
        assert [c.text for c in again] == [c.text for c in out[:6]]  # type: ignore[union-attr]
        assert llm_server.count() <= 12
