from __future__ import annotations

import asyncio
import re
import runpy
import time
from pathlib import Path

import httpx
import pytest

from langqd.errors import ConfigError, InputError
from langqd.llm import (
    ChatMessage,
    Completion,
    CompletionRequest,
    LLMBackend,
    LLMError,
    OllamaBackend,
    OpenAICompatibleBackend,
    RetryPolicy,
    check_backend,
)
from langqd.llm.errors import (
    LLMAuthError,
    LLMBadRequest,
    LLMConnectionError,
    LLMMalformedResponse,
    LLMQuotaExceeded,
    LLMRateLimited,
    LLMResponseError,
    LLMServerError,
    LLMTimeout,
    LLMTruncated,
)
from tests.llm.conftest import OLLAMA_PATH, OPENAI_PATH, TEST_KEY_ENV, LLMServer, Reply

DOC = Path(__file__).resolve().parents[2] / "docs" / "extending" / "llm_backend.md"
FAST = RetryPolicy(max_attempts=4, max_elapsed_s=10, base_delay_s=0.001, max_delay_s=0.01, seed=0)
TIMEOUT = httpx.Timeout(connect=2.0, read=2.0, write=2.0, pool=2.0)
SCHEMA = {
    "title": "maze description!",
    "type": "object",
    "properties": {"text": {"type": "string"}},
    "required": ["text"],
    "additionalProperties": False,
}


def _openai(server: LLMServer, **kwargs: object) -> OpenAICompatibleBackend:
    options: dict[str, object] = {"api_key_env": TEST_KEY_ENV, "retry": FAST, "timeout": TIMEOUT}
    options.update(kwargs)
    return OpenAICompatibleBackend(server.openai_url, "test-model", **options)  # type: ignore[arg-type]


def _request(prompt: str = "describe the maze", **kwargs: object) -> CompletionRequest:
    return CompletionRequest.from_prompt(prompt, system="You describe mazes.", **kwargs)  # type: ignore[arg-type]


# -- OpenAI-compatible: what is sent and what is parsed --------------------------------------------


def test_openai_sends_explicit_sampling_fields_and_the_exact_key(llm_server: LLMServer, api_key: str) -> None:
    request = _request(temperature=0.0, max_tokens=77, seed=None, context={"facts": [1, 2]})
    with _openai(llm_server) as backend:
        assert isinstance(backend, LLMBackend)
        completion = backend.complete(request)
    got = llm_server.last()
    assert got.path == OPENAI_PATH
    assert got.headers["authorization"] == f"Bearer {api_key}"
    assert got.body == {
        "model": "test-model",
        "messages": [
            {"role": "system", "content": "You describe mazes."},
            {"role": "user", "content": "describe the maze"},
        ],
        "temperature": 0.0,
        "seed": 0,
        "max_tokens": 77,
        "stream": False,
    }
    assert "context" not in got.body and "facts" not in str(got.body)
    assert completion.text == "echo: describe the maze"
    assert completion.model == "test-model-served"
    assert completion.finish_reason == "stop"
    assert completion.usage == {"prompt_tokens": 11, "completion_tokens": 3, "total_tokens": 14}
    assert completion.attempts == 1
    assert completion.latency_s > 0


def test_openai_sends_the_request_seed_and_temperature(llm_server: LLMServer, api_key: str) -> None:
    with _openai(llm_server, default_seed=99) as backend:
        backend.complete(_request(temperature=0.7, seed=1234))
        assert llm_server.last().body["seed"] == 1234
        assert llm_server.last().body["temperature"] == 0.7
        backend.complete(_request())
        assert llm_server.last().body["seed"] == 99


def test_openai_json_schema_response_format(llm_server: LLMServer, api_key: str) -> None:
    with _openai(llm_server) as backend:
        backend.complete(_request(response_schema=SCHEMA))
    assert llm_server.last().body["response_format"] == {
        "type": "json_schema",
        "json_schema": {"name": "maze_description_", "schema": SCHEMA, "strict": True},
    }


@pytest.mark.parametrize(("mode", "expected"), [("json_object", {"type": "json_object"}), ("none", None)])
def test_openai_other_structured_output_modes(llm_server: LLMServer, api_key: str, mode: str, expected: object) -> None:
    with _openai(llm_server, structured_output=mode) as backend:
        backend.complete(_request(response_schema=SCHEMA))
    assert llm_server.last().body.get("response_format") == expected


def test_openai_max_completion_tokens_field(llm_server: LLMServer, api_key: str) -> None:
    with _openai(llm_server, max_tokens_field="max_completion_tokens") as backend:
        backend.complete(_request(max_tokens=12))
    body = llm_server.last().body
    assert body["max_completion_tokens"] == 12 and "max_tokens" not in body


def test_local_server_without_key_sends_no_authorization(llm_server: LLMServer) -> None:
    with _openai(llm_server, api_key_env=None, extra_headers={"X-Trace": "abc"}) as backend:
        backend.complete(_request())
    headers = llm_server.last().headers
    assert "authorization" not in headers
    assert headers["x-trace"] == "abc"


def test_missing_key_fails_before_any_request(llm_server: LLMServer, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(TEST_KEY_ENV, raising=False)
    with pytest.raises(LLMAuthError, match=TEST_KEY_ENV) as info:
        _openai(llm_server)
    assert "api_key_env=None" in str(info.value)
    assert llm_server.count() == 0


def test_key_removed_after_construction_fails_without_sending(
    llm_server: LLMServer, api_key: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    with _openai(llm_server) as backend:
        monkeypatch.delenv(TEST_KEY_ENV)
        with pytest.raises(LLMAuthError, match=TEST_KEY_ENV):
            backend.complete(_request())
    assert llm_server.count() == 0


def test_401_is_not_retried_and_never_shows_the_key(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(
        Reply(401, json={"error": {"message": f"Incorrect API key provided: {api_key}", "code": "invalid_api_key"}})
    )
    with _openai(llm_server) as backend:
        with pytest.raises(LLMAuthError) as info:
            backend.complete(_request())
        assert api_key not in repr(backend) and api_key not in str(vars(backend))
    error = info.value
    assert error.status == 401 and error.attempts == 1
    assert api_key not in str(error) and api_key not in repr(error)
    assert TEST_KEY_ENV in str(error)
    assert "***" in str(error)
    assert llm_server.count() == 1


def test_403_is_an_auth_error(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(403, json={"error": {"message": "no access to model"}}))
    with _openai(llm_server) as backend, pytest.raises(LLMAuthError, match="no access"):
        backend.complete(_request())


@pytest.mark.parametrize("status", [400, 404, 422])
def test_client_errors_fail_fast(llm_server: LLMServer, api_key: str, status: int) -> None:
    llm_server.push(Reply(status, json={"error": {"message": "bad thing", "type": "invalid_request_error"}}))
    with _openai(llm_server) as backend, pytest.raises(LLMBadRequest, match="bad thing") as info:
        backend.complete(_request())
    assert info.value.status == status and info.value.attempts == 1
    assert llm_server.count() == 1


def test_404_says_to_check_the_url(llm_server: LLMServer, api_key: str) -> None:
    backend = OpenAICompatibleBackend(llm_server.url, "m", api_key_env=None, retry=FAST, timeout=TIMEOUT)
    with backend, pytest.raises(LLMBadRequest, match="/v1"):
        backend.complete(_request())  # posts to /chat/completions, which the server does not serve


@pytest.mark.parametrize(
    "error",
    [
        {"message": "You exceeded your current quota", "type": "insufficient_quota"},
        {"message": "You exceeded your current quota", "type": "requests", "code": "insufficient_quota"},
    ],
)
def test_insufficient_quota_is_not_retried(llm_server: LLMServer, api_key: str, error: dict[str, str]) -> None:
    quota = {"error": error}
    llm_server.push(Reply(429, json=quota, headers={"Retry-After": "0"}))
    with _openai(llm_server) as backend, pytest.raises(LLMQuotaExceeded, match="quota") as info:
        backend.complete(_request())
    assert info.value.attempts == 1
    assert llm_server.count() == 1


def test_429_honours_retry_after(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(
        Reply(
            429, json={"error": {"message": "slow down", "code": "rate_limit_exceeded"}}, headers={"Retry-After": "0.3"}
        )
    )
    with _openai(llm_server) as backend:
        start = time.perf_counter()
        completion = backend.complete(_request())
        elapsed = time.perf_counter() - start
    assert completion.attempts == 2
    assert elapsed >= 0.3
    assert completion.latency_s >= 0.3
    assert llm_server.count() == 2


def test_5xx_are_retried_then_succeed(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(500, raw=b"Internal Server Error"), Reply(503, json={"error": "overloaded"}))
    with _openai(llm_server) as backend:
        completion = backend.complete(_request())
    assert completion.attempts == 3
    assert completion.text == "echo: describe the maze"
    assert llm_server.count() == 3


@pytest.mark.parametrize("status", [408, 409])
def test_408_and_409_are_retried(llm_server: LLMServer, api_key: str, status: int) -> None:
    llm_server.push(Reply(status, json={"error": {"message": "try again"}}))
    with _openai(llm_server) as backend:
        assert backend.complete(_request()).attempts == 2


def test_persistent_5xx_gives_up_after_max_attempts(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(*[Reply(502, json={"error": {"message": "bad gateway"}})] * 3)
    policy = RetryPolicy(max_attempts=3, base_delay_s=0.001, max_delay_s=0.001, seed=1)
    with _openai(llm_server, retry=policy) as backend, pytest.raises(LLMServerError) as info:
        backend.complete(_request())
    error = info.value
    assert error.status == 502 and error.attempts == 3
    assert "gave up after 3 attempts" in str(error) and "max_attempts=3" in str(error)
    assert "bad gateway" in str(error)
    assert llm_server.count() == 3


def test_retry_after_past_the_elapsed_budget_gives_up_at_once(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(429, json={"error": {"message": "later"}}, headers={"Retry-After": "30"}))
    policy = RetryPolicy(max_elapsed_s=1.0, base_delay_s=0.001, max_delay_s=0.01)
    with _openai(llm_server, retry=policy) as backend, pytest.raises(LLMRateLimited, match="max_elapsed_s") as info:
        backend.complete(_request())
    assert info.value.retry_after == 30.0 and info.value.attempts == 1
    assert llm_server.count() == 1


def test_slow_response_past_the_read_timeout(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(delay=0.6), Reply(delay=0.6))
    timeout = httpx.Timeout(connect=1.0, read=0.15, write=1.0, pool=1.0)
    policy = RetryPolicy(max_attempts=2, base_delay_s=0.001, max_delay_s=0.001)
    with _openai(llm_server, timeout=timeout, retry=policy) as backend, pytest.raises(LLMTimeout) as info:
        backend.complete(_request())
    assert info.value.attempts == 2 and "read=0.15" in str(info.value)
    assert llm_server.count() == 2


def test_connection_refused(closed_port: int) -> None:
    policy = RetryPolicy(max_attempts=2, base_delay_s=0.001, max_delay_s=0.001)
    backend = OpenAICompatibleBackend(f"http://127.0.0.1:{closed_port}/v1", "m", api_key_env=None, retry=policy)
    with backend, pytest.raises(LLMConnectionError, match="server is running") as info:
        backend.complete(_request())
    assert info.value.attempts == 2


@pytest.mark.parametrize(
    "reply",
    [
        Reply(json={"choices": []}),
        Reply(json={"choices": [{"message": {"content": 3}}]}),
        Reply(json={"error": {"message": "model crashed"}}),
        Reply(json={"choices": [{"message": {"content": None, "refusal": "I cannot"}, "finish_reason": "stop"}]}),
    ],
    ids=["no-choices", "content-not-str", "error-in-200", "refusal"],
)
def test_malformed_responses(llm_server: LLMServer, api_key: str, reply: Reply) -> None:
    """JSON of the wrong shape is not transient: one attempt, not retried."""
    llm_server.push(reply)
    with _openai(llm_server) as backend, pytest.raises(LLMResponseError) as info:
        backend.complete(_request())
    assert not isinstance(info.value, LLMMalformedResponse)
    assert info.value.attempts == 1
    assert llm_server.count() == 1


@pytest.mark.parametrize(
    "raw",
    [b'{"id": "chatcmpl-1", "choices": [{"index": 0, "message": {"role": "assis', b"<html>bad gateway</html>", b""],
    ids=["cut-json", "html", "empty"],
)
def test_a_200_body_that_is_not_json_is_retried_like_a_5xx(llm_server: LLMServer, api_key: str, raw: bytes) -> None:
    """A cut or non-JSON HTTP 200 body is transient (an overloaded server or proxy): the next attempt answers."""
    llm_server.push(Reply(raw=raw))
    with _openai(llm_server) as backend:
        completion = backend.complete(_request())
    assert completion.text == "echo: describe the maze" and completion.attempts == 2
    assert llm_server.count() == 2


def test_a_body_that_stays_cut_gives_up_after_max_attempts(llm_server: LLMServer, api_key: str) -> None:
    policy = RetryPolicy(max_attempts=3, base_delay_s=0.001, max_delay_s=0.001, seed=1)
    llm_server.push(*[Reply(raw=b'{"choices": [{"mess')] * 3)
    with _openai(llm_server, retry=policy) as backend, pytest.raises(LLMMalformedResponse) as info:
        backend.complete(_request())
    assert isinstance(info.value, LLMResponseError) and info.value.retryable and info.value.status == 200
    assert info.value.attempts == 3 and "gave up after 3 attempts" in str(info.value)
    assert llm_server.count() == 3


def test_the_default_policy_makes_three_attempts_like_openai_python() -> None:
    assert RetryPolicy().max_attempts == 3


def test_finish_reason_length_raises_truncated(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(finish_reason="length"))
    with _openai(llm_server) as backend, pytest.raises(LLMTruncated, match="max_tokens=5"):
        backend.complete(_request(max_tokens=5))
    assert llm_server.count() == 1


def test_a_non_request_is_a_bad_request(llm_server: LLMServer, api_key: str) -> None:
    with _openai(llm_server) as backend, pytest.raises(LLMBadRequest, match="CompletionRequest"):
        backend.complete("hello")  # type: ignore[arg-type]
    assert llm_server.count() == 0


def test_async_complete(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(500, raw=b"oops"))

    async def main() -> list[Completion]:
        async with _openai(llm_server) as backend:
            return list(await asyncio.gather(*(backend.acomplete(_request(f"p{i}")) for i in range(3))))

    results = asyncio.run(main())
    assert [r.text for r in results] == ["echo: p0", "echo: p1", "echo: p2"]
    assert sorted(r.attempts for r in results) == [1, 1, 2]
    assert llm_server.last().headers["authorization"].startswith("Bearer ")


def test_async_errors_are_llm_errors(llm_server: LLMServer, api_key: str) -> None:
    llm_server.push(Reply(401, json={"error": {"message": "nope"}}))

    async def main() -> None:
        async with _openai(llm_server) as backend:
            await backend.acomplete(_request())

    with pytest.raises(LLMAuthError):
        asyncio.run(main())


def test_user_clients_are_used_and_left_open(llm_server: LLMServer, api_key: str) -> None:
    with httpx.Client(timeout=TIMEOUT) as client:
        backend = _openai(llm_server, client=client)
        backend.complete(_request())
        backend.close()
        assert not client.is_closed
        backend.complete(_request())
    assert llm_server.count() == 2


def test_repr_and_name(llm_server: LLMServer, api_key: str) -> None:
    with _openai(llm_server) as backend:
        assert backend.name == "openai-compatible:test-model"
        assert repr(backend) == (
            f"OpenAICompatibleBackend(base_url='{llm_server.openai_url}', model='test-model', "
            f"api_key_env='{TEST_KEY_ENV}')"
        )
        assert backend.url == llm_server.openai_url + "/chat/completions"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"base_url": "ftp://x/v1"}, "http://"),
        ({"base_url": "http://user:pw@127.0.0.1/v1"}, "credentials"),
        ({"base_url": "http://127.0.0.1/v1?key=1"}, "query"),
        ({"base_url": ""}, "non-empty"),
        ({"model": ""}, "model"),
        ({"structured_output": "xml"}, "structured_output"),
        ({"extra_headers": {"Authorization": "Bearer x"}}, "Authorization"),
        ({"timeout": -1}, "timeout"),
        ({"api_key_env": ""}, "api_key_env"),
    ],
)
def test_config_errors(kwargs: dict[str, object], match: str) -> None:
    options: dict[str, object] = {"base_url": "http://127.0.0.1:1/v1", "model": "m", "api_key_env": "HOME"}
    options.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        OpenAICompatibleBackend(**options)  # type: ignore[arg-type]


def test_check_backend_passes_for_openai(llm_server: LLMServer, api_key: str) -> None:
    with _openai(llm_server) as backend:
        check_backend(backend)


class _Flaky:
    """Sampling-like backend: a different text each call."""

    def __init__(self) -> None:
        self.calls = 0

    @property
    def name(self) -> str:
        return "flaky"

    def complete(self, request: CompletionRequest) -> Completion:
        if not isinstance(request, CompletionRequest):
            raise LLMBadRequest("flaky needs a CompletionRequest")
        self.calls += 1
        return Completion(text=f"t{self.calls}", model="flaky", finish_reason="stop")


class _Leaky(_Flaky):
    def complete(self, request: CompletionRequest) -> Completion:
        if not isinstance(request, CompletionRequest):
            raise ValueError("boom")
        return Completion(text="x", model="leaky", finish_reason="stop")


def test_check_backend_catches_contract_violations() -> None:
    with pytest.raises(InputError, match="different texts"):
        check_backend(_Flaky())
    check_backend(_Flaky(), deterministic=False)
    with pytest.raises(InputError, match="only LLMError"):
        check_backend(_Leaky())
    with pytest.raises(InputError, match="lacks"):
        check_backend(object())  # type: ignore[arg-type]


# -- Ollama native ---------------------------------------------------------------------------------


def _ollama(server: LLMServer, **kwargs: object) -> OllamaBackend:
    options: dict[str, object] = {"retry": FAST, "timeout": TIMEOUT}
    options.update(kwargs)
    return OllamaBackend(server.url, "llama3.1:8b", **options)  # type: ignore[arg-type]


def test_ollama_sends_native_options_and_schema(llm_server: LLMServer) -> None:
    request = _request(temperature=0.2, max_tokens=99, seed=5, response_schema=SCHEMA, context={"x": 1})
    with _ollama(llm_server, num_ctx=16384, keep_alive="5m", extra_options={"top_k": 1}) as backend:
        completion = backend.complete(request)
    got = llm_server.last()
    assert got.path == OLLAMA_PATH
    assert "authorization" not in got.headers
    assert got.body == {
        "model": "llama3.1:8b",
        "messages": [
            {"role": "system", "content": "You describe mazes."},
            {"role": "user", "content": "describe the maze"},
        ],
        "stream": False,
        "options": {"top_k": 1, "temperature": 0.2, "seed": 5, "num_ctx": 16384, "num_predict": 99},
        "format": SCHEMA,
        "keep_alive": "5m",
    }
    assert completion.text == "echo: describe the maze"
    assert completion.usage == {"prompt_tokens": 21, "completion_tokens": 5, "total_tokens": 26}
    assert completion.finish_reason == "stop"
    assert backend.name == "ollama:llama3.1:8b"


def test_ollama_defaults(llm_server: LLMServer) -> None:
    with _ollama(llm_server) as backend:
        backend.complete(_request())
    body = llm_server.last().body
    assert body["options"] == {"temperature": 0.0, "seed": 0, "num_ctx": 8192, "num_predict": 256}
    assert "format" not in body and "keep_alive" not in body


def test_ollama_length_raises_truncated(llm_server: LLMServer) -> None:
    llm_server.push(Reply(finish_reason="length"))
    with _ollama(llm_server) as backend, pytest.raises(LLMTruncated):
        backend.complete(_request())


def test_ollama_missing_model_says_pull(llm_server: LLMServer) -> None:
    llm_server.push(Reply(404, json={"error": "model 'llama3.1:8b' not found, try pulling it first"}))
    with _ollama(llm_server) as backend, pytest.raises(LLMBadRequest, match=r"ollama pull llama3\.1:8b"):
        backend.complete(_request())


def test_ollama_retries_and_async(llm_server: LLMServer) -> None:
    llm_server.push(Reply(503, json={"error": "loading model"}))

    async def main() -> Completion:
        async with _ollama(llm_server) as backend:
            return await backend.acomplete(_request())

    assert asyncio.run(main()).attempts == 2


def test_ollama_malformed(llm_server: LLMServer) -> None:
    llm_server.push(Reply(json={"done": True}))
    with _ollama(llm_server) as backend, pytest.raises(LLMResponseError, match="ollama"):
        backend.complete(_request())


def test_ollama_config_errors() -> None:
    with pytest.raises(ConfigError, match="num_ctx"):
        OllamaBackend(model="m", num_ctx=0)
    with pytest.raises(ConfigError, match="extra_options"):
        OllamaBackend(model="m", extra_options={"seed": 3})


def test_check_backend_passes_for_ollama(llm_server: LLMServer) -> None:
    with _ollama(llm_server) as backend:
        check_backend(backend)


# -- the probe: each backend checks its own server before a job --------------------------------------


def _listing(status: int, body: object, seen: list[httpx.Request]) -> httpx.Client:
    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(status, json=body)

    return httpx.Client(transport=httpx.MockTransport(handler))


def test_probe_uses_the_backends_own_endpoint_and_headers(api_key: str) -> None:
    seen: list[httpx.Request] = []
    openai = OpenAICompatibleBackend(
        "http://127.0.0.1:1/v1", "m", api_key_env=TEST_KEY_ENV, client=_listing(200, {"data": [{"id": "m"}]}, seen)
    )
    openai.probe()
    assert seen[-1].method == "GET" and seen[-1].url == "http://127.0.0.1:1/v1/models"
    assert seen[-1].headers["authorization"] == f"Bearer {api_key}"
    ollama = OllamaBackend(model="llama3", client=_listing(200, {"models": [{"name": "llama3:latest"}]}, seen))
    ollama.probe()
    assert seen[-1].url == "http://127.0.0.1:11434/api/tags" and "authorization" not in seen[-1].headers
    OllamaBackend(model="llama3", client=_listing(404, {}, seen)).probe()  # a live server without a model list


def test_probe_errors_are_llm_errors(api_key: str, closed_port: int) -> None:
    seen: list[httpx.Request] = []
    refused = OpenAICompatibleBackend(
        "http://127.0.0.1:1/v1", "m", api_key_env=TEST_KEY_ENV, client=_listing(401, {}, seen)
    )
    with pytest.raises(LLMAuthError, match=rf"refused the key in {TEST_KEY_ENV} \(HTTP 401\)") as info:
        refused.probe()
    assert api_key not in str(info.value)
    missing = OllamaBackend(model="qwen", client=_listing(200, {"models": [{"name": "x"}]}, seen))
    with pytest.raises(LLMBadRequest, match=r"does not serve model 'qwen'; it lists \['x'\]: ollama pull qwen"):
        missing.probe()
    with (
        OllamaBackend(f"http://127.0.0.1:{closed_port}", "m") as down,
        pytest.raises(LLMConnectionError, match=rf"cannot reach the ollama server at http://127.0.0.1:{closed_port}"),
    ):
        down.probe()


def test_every_error_is_an_llm_error() -> None:
    for cls in (
        LLMAuthError,
        LLMBadRequest,
        LLMConnectionError,
        LLMQuotaExceeded,
        LLMRateLimited,
        LLMResponseError,
        LLMServerError,
        LLMTimeout,
        LLMTruncated,
    ):
        assert issubclass(cls, LLMError)
    assert ChatMessage("user", "x").to_json() == {"role": "user", "content": "x"}


def test_docs_code_blocks_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENAI_API_KEY", "sk-docs-only")  # the OpenAI block builds a backend; nothing is sent
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.DOTALL)
    assert len(blocks) >= 3, f"no python code blocks in {DOC}"
    script = tmp_path / "llm_backend_md.py"
    script.write_text("\n".join(blocks), encoding="utf-8")
    runpy.run_path(str(script), run_name="docs_llm_backend_md")
