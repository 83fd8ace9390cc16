from __future__ import annotations

import asyncio
import threading
import time

import httpx
import pytest

from langqd.errors import ConfigError, InputError
from langqd.llm import (
    Completion,
    CompletionRequest,
    LLMError,
    OllamaBackend,
    OpenAICompatibleBackend,
    RetryPolicy,
    complete_many,
)
from langqd.llm.errors import LLMBadRequest
from tests.llm.conftest import LLMServer, Reply

FAST = RetryPolicy(max_attempts=3, base_delay_s=0.001, max_delay_s=0.005, seed=0)
TIMEOUT = httpx.Timeout(connect=2.0, read=2.0, write=2.0, pool=2.0)
LATENCY = 0.05
N = 32


def _requests(n: int = N) -> list[CompletionRequest]:
    return [CompletionRequest.from_prompt(f"prompt {i}") for i in range(n)]


class _SyncOnly:
    """Hides ``acomplete`` so that ``complete_many`` takes the thread-pool path."""

    def __init__(self, inner: OpenAICompatibleBackend) -> None:
        self.inner = inner

    @property
    def name(self) -> str:
        return "sync-only"

    def complete(self, request: CompletionRequest) -> Completion:
        return self.inner.complete(request)


def _texts(results: list[Completion | LLMError]) -> list[str]:
    return [r.text if isinstance(r, Completion) else repr(r) for r in results]


def test_async_path_overlaps_requests_and_keeps_order(llm_server: LLMServer) -> None:
    llm_server.latency = LATENCY
    seen: list[int] = []
    with OpenAICompatibleBackend(llm_server.openai_url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT) as backend:
        results = complete_many(  # overlap: the server counts the requests in flight (no time limit: loaded CI)
            backend, _requests(), concurrency=16, progress=False, on_result=lambda i, r: seen.append(i)
        )
    assert _texts(results) == [f"echo: prompt {i}" for i in range(N)]
    assert llm_server.max_in_flight > 1
    assert llm_server.max_in_flight <= 16
    assert sorted(seen) == list(range(N))


def test_thread_path_overlaps_requests_and_keeps_order(llm_server: LLMServer) -> None:
    llm_server.latency = LATENCY
    with OpenAICompatibleBackend(llm_server.openai_url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT) as backend:
        results = complete_many(_SyncOnly(backend), _requests(), concurrency=16, progress=False)
    assert _texts(results) == [f"echo: prompt {i}" for i in range(N)]
    assert 1 < llm_server.max_in_flight <= 16


def test_concurrency_limit_is_respected(llm_server: LLMServer) -> None:
    llm_server.latency = 0.02
    with OllamaBackend(llm_server.url, "m", retry=FAST, timeout=TIMEOUT) as backend:
        results = complete_many(backend, _requests(12), concurrency=3, progress=False)
    assert all(isinstance(r, Completion) for r in results)
    assert llm_server.max_in_flight <= 3


def test_errors_are_returned_in_place(llm_server: LLMServer) -> None:
    llm_server.push(Reply(400, json={"error": {"message": "bad"}}))
    with OpenAICompatibleBackend(llm_server.openai_url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT) as backend:
        results = complete_many(backend, _requests(5), concurrency=1, progress=True)
    assert isinstance(results[0], LLMBadRequest)
    assert _texts(results)[1:] == [f"echo: prompt {i}" for i in range(1, 5)]


class _Local:
    """A sync backend without network: odd prompts fail with LLMBadRequest."""

    def __init__(self, delay: float = 0.0) -> None:
        self.delay = delay
        self.threads: set[int] = set()

    @property
    def name(self) -> str:
        return "local"

    def complete(self, request: CompletionRequest) -> Completion:
        self.threads.add(threading.get_ident())
        time.sleep(self.delay)
        number = int(request.messages[-1].content.split()[-1])
        if number % 2:
            raise LLMBadRequest(f"odd {number}")
        return Completion(text=str(number), model="local", finish_reason="stop")


def test_thread_path_collects_errors_and_calls_back_from_one_thread_at_a_time() -> None:
    backend = _Local(delay=0.005)
    calls: list[int] = []
    active = 0
    overlap = False
    lock = threading.Lock()

    def on_result(index: int, result: Completion | LLMError) -> None:
        nonlocal active, overlap
        with lock:
            active += 1
            overlap = overlap or active > 1
        time.sleep(0.001)
        calls.append(index)
        with lock:
            active -= 1

    results = complete_many(backend, _requests(20), concurrency=4, progress=False, on_result=on_result)
    assert not overlap
    assert sorted(calls) == list(range(20))
    for i, result in enumerate(results):
        if i % 2:
            assert isinstance(result, LLMBadRequest) and str(result) == f"odd {i}"
        else:
            assert isinstance(result, Completion) and result.text == str(i)
    assert len(backend.threads) > 1


def test_on_result_exceptions_propagate() -> None:
    def boom(index: int, result: Completion | LLMError) -> None:
        raise RuntimeError("callback failed")

    with pytest.raises(RuntimeError, match="callback failed"):
        complete_many(_Local(), _requests(8), concurrency=2, progress=False, on_result=boom)


def test_on_result_exceptions_propagate_on_the_async_path(llm_server: LLMServer) -> None:
    def boom(index: int, result: Completion | LLMError) -> None:
        raise RuntimeError("callback failed")

    with (
        OpenAICompatibleBackend(llm_server.openai_url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT) as backend,
        pytest.raises(RuntimeError, match="callback failed"),
    ):
        complete_many(backend, _requests(8), concurrency=2, progress=False, on_result=boom)


def test_works_inside_a_running_event_loop(llm_server: LLMServer) -> None:
    async def main() -> list[Completion | LLMError]:
        with OpenAICompatibleBackend(
            llm_server.openai_url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT
        ) as backend:
            return complete_many(backend, _requests(4), progress=False)

    assert _texts(asyncio.run(main())) == [f"echo: prompt {i}" for i in range(4)]


def test_backend_can_be_reused_across_calls(llm_server: LLMServer) -> None:
    with OpenAICompatibleBackend(llm_server.openai_url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT) as backend:
        first = complete_many(backend, _requests(3), progress=False)
        second = complete_many(backend, _requests(3), progress=False)
        assert _texts(first) == _texts(second)
        assert backend.complete(_requests(1)[0]).text == "echo: prompt 0"


def test_validation() -> None:
    assert complete_many(_Local(), [], progress=False) == []
    with pytest.raises(ConfigError, match="concurrency"):
        complete_many(_Local(), _requests(1), concurrency=0)
    with pytest.raises(InputError, match=r"requests\[1\]"):
        complete_many(_Local(), [_requests(1)[0], "nope"], progress=False)  # type: ignore[list-item]
    with pytest.raises(InputError, match="LLMBackend"):
        complete_many(object(), _requests(1), progress=False)  # type: ignore[arg-type]
