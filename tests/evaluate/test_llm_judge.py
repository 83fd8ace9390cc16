"""The LLM judge against a real loopback HTTP server: good, malformed and missing-score answers."""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from langqd.errors import ConfigError, InputError
from langqd.evaluate import LLMJudge, check_judge
from langqd.evaluate.judges import JUDGE_RESPONSE_SCHEMA, PROMPT_VARIANTS, example_pair
from langqd.llm import Completion, CompletionRequest, OllamaBackend, OpenAICompatibleBackend, RetryPolicy
from langqd.llm.errors import LLMBadRequest
from tests.llm.conftest import OLLAMA_PATH, OPENAI_PATH, LLMServer, Reply, _Server


@pytest.fixture
def server() -> Iterator[LLMServer]:
    """The loopback server of tests/llm/conftest.py (both wire formats, scripted replies)."""
    state = LLMServer()
    srv = _Server(state)
    state.url = f"http://127.0.0.1:{srv.server_address[1]}"
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield state
    finally:
        srv.shutdown()
        srv.server_close()
        thread.join(timeout=5)


def openai_reply(content: str) -> Reply:
    return Reply(
        json={
            "id": "chatcmpl-1",
            "object": "chat.completion",
            "model": "judge-model",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
        }
    )


@pytest.fixture
def make_backend(server: LLMServer) -> Iterator[Callable[[], OpenAICompatibleBackend]]:
    """OpenAI-compatible backends on the loopback server, closed after the test."""
    made: list[OpenAICompatibleBackend] = []

    def make() -> OpenAICompatibleBackend:
        made.append(
            OpenAICompatibleBackend(
                server.openai_url, "judge-model", api_key_env=None, retry=RetryPolicy(max_attempts=1), timeout=5.0
            )
        )
        return made[-1]

    yield make
    for item in made:
        item.close()


PROMPT = "Go from the fridge past the fan to the sofa."


def test_good_structured_answer(server: LLMServer, make_backend: Callable[[], OpenAICompatibleBackend]) -> None:
    annotation, _ = example_pair()
    server.push(openai_reply(json.dumps({"reasoning": "It visits the fridge, the fan and the sofa.", "score": 0.9})))
    judge = LLMJudge(make_backend(), seed=7)
    result = judge.judge(PROMPT, annotation)
    assert result.parsed and result.score == 0.9 and result.judge == "llm:openai-compatible:judge-model:default"
    assert result.reasoning == "It visits the fridge, the fan and the sofa."
    assert result.details["read_as"] == "json" and result.details["requests"] == 1
    assert server.count() == 1
    body: Any = server.last().body
    assert server.last().path == OPENAI_PATH
    assert body["temperature"] == 0.0 and body["seed"] == 7 and body["max_tokens"] == 1024
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["schema"] == dict(JUDGE_RESPONSE_SCHEMA)
    system, user = body["messages"][0]["content"], body["messages"][1]["content"]
    # the frame, the tile layout and the object table (SPEC section 7)
    assert "x growing towards the east" in system and "red | green | blue" in system
    assert "| fridge (also called refrigerator) | [22, 28] | pink |" in system
    assert (
        "| cactus (also called plant) | [180, 67] |" in system
        and "| sofa (also called couch) | [167, 180] | blue |" in system
    )
    # the prompt, the path, the seven questions and the score format
    assert PROMPT in user and annotation.to_json_str() in user
    assert all(f"\n{k}. " in user for k in range(1, 8)) and "score==<value>" in user
    assert "context" not in body  # offline-only data never goes over the wire


def test_malformed_answer_is_asked_again_once(
    server: LLMServer, make_backend: Callable[[], OpenAICompatibleBackend]
) -> None:
    annotation, _ = example_pair()
    server.push(
        openai_reply('{"reasoning": "The robot reaches the sofa.", "score": "high"}'),
        openai_reply('{"reasoning": "Sorry.", "score": 0.6}'),
    )
    result = LLMJudge(make_backend()).judge(PROMPT, annotation)
    assert result.parsed and result.score == 0.6 and result.details["requests"] == 2
    assert result.reasoning == "The robot reaches the sofa."  # the first answer's reasoning is kept
    assert server.count() == 2
    messages = server.last().body["messages"]
    assert [m["role"] for m in messages] == ["system", "user", "assistant", "user"]
    assert "no readable score" in messages[-1]["content"]


def test_missing_score_is_missing_not_zero_and_never_retried_endlessly(
    server: LLMServer, make_backend: Callable[[], OpenAICompatibleBackend]
) -> None:
    annotation, _ = example_pair()
    server.push(openai_reply("I think it did well."), openai_reply("Yes, quite well."))
    result = LLMJudge(make_backend()).judge(PROMPT, annotation)
    assert not result.parsed and math.isnan(result.score) and result.value is None
    assert result.details["answers"] == ("I think it did well.", "Yes, quite well.")
    assert "no readable score in 2 answer(s)" in result.reasoning
    assert server.count() == 2  # one re-ask at most
    # the default echo server never gives a score either
    echo = LLMJudge(make_backend()).judge(PROMPT, annotation)
    assert not echo.parsed and server.count() == 4


def test_free_text_mode_and_no_reask(server: LLMServer, make_backend: Callable[[], OpenAICompatibleBackend]) -> None:
    annotation, _ = example_pair()
    server.push(openai_reply("1. The fridge, the fan, the sofa.\n...\nScore == 8."))
    judge = LLMJudge(make_backend(), structured=False, prompt_variant="concise")
    result = judge.judge(PROMPT, annotation)
    assert result.parsed and result.score == 0.8 and result.details["read_as"] == "score=="
    body: Any = server.last().body
    assert "response_format" not in body and "JSON object" not in body["messages"][1]["content"]
    assert judge.name.endswith(":concise")
    server.push(openai_reply("no score"))
    once = LLMJudge(make_backend(), reask=False).judge(PROMPT, annotation)
    assert not once.parsed and once.details["requests"] == 1 and server.count() == 2


def test_json_answer_in_a_code_fence_or_with_a_score_in_the_text(
    server: LLMServer, make_backend: Callable[[], OpenAICompatibleBackend]
) -> None:
    annotation, _ = example_pair()
    server.push(
        openai_reply('```json\n{"reasoning": "ok", "score": 7}\n```'),
        openai_reply("The server ignored the schema.\nscore==0.3"),
    )
    judge = LLMJudge(make_backend())
    assert judge.judge(PROMPT, annotation).score == 0.7
    text = judge.judge(PROMPT, annotation)
    assert text.score == 0.3 and text.details["read_as"] == "score=="


def test_backend_errors_propagate(server: LLMServer, make_backend: Callable[[], OpenAICompatibleBackend]) -> None:
    annotation, _ = example_pair()
    server.push(Reply(status=400, json={"error": {"message": "unknown model"}}))
    with pytest.raises(LLMBadRequest):
        LLMJudge(make_backend()).judge(PROMPT, annotation)
    server.push(Reply(status=400, json={"error": {"message": "unknown model"}}), openai_reply("score==0.5"))
    results = LLMJudge(make_backend()).judge_many(
        [PROMPT, PROMPT], [annotation, annotation], concurrency=1, on_error="missing"
    )
    assert not results[0].parsed and results[0].details["llm_error"] == "LLMBadRequest"
    assert results[1].parsed and results[1].score == 0.5


def test_ollama_backend(server: LLMServer) -> None:
    annotation, _ = example_pair()
    server.push(
        Reply(
            json={
                "model": "judge",
                "message": {"role": "assistant", "content": '{"reasoning": "fine", "score": 1.0}'},
                "done": True,
                "done_reason": "stop",
            }
        )
    )
    with OllamaBackend(server.url, "judge", retry=RetryPolicy(max_attempts=1), timeout=5.0) as ollama:
        result = LLMJudge(ollama).judge(PROMPT, annotation)
    assert result.score == 1.0 and server.last().path == OLLAMA_PATH
    assert server.last().body["format"] == dict(JUDGE_RESPONSE_SCHEMA)


class ScriptedJudgeBackend:
    """An offline backend that reads the judge request's context and answers from it."""

    def __init__(self) -> None:
        self.requests: list[CompletionRequest] = []
        self.lock = threading.Lock()

    @property
    def name(self) -> str:
        return "scripted"

    def complete(self, request: CompletionRequest) -> Completion:
        with self.lock:
            self.requests.append(request)
        context = request.context or {}
        if context.get("reask"):
            return Completion("score==0.2", "scripted", "stop")
        prompt = str(context.get("prompt", ""))
        if "sofa" in prompt:
            text = json.dumps({"reasoning": f"{len(context['events']['events'])} events", "score": 0.8})
        elif prompt.strip():
            text = "I cannot tell."
        else:
            text = json.dumps({"reasoning": "empty prompt", "score": 0.0})
        return Completion(text, "scripted", "stop")


def test_judge_many_and_context() -> None:
    annotation, _ = example_pair()
    stub = ScriptedJudgeBackend()
    judge = LLMJudge(stub)
    results = judge.judge_many([PROMPT, "Go to the bed.", ""], [annotation] * 3, concurrency=2)
    assert [r.score for r in results] == [0.8, 0.2, 0.0]
    assert [r.details["requests"] for r in results] == [1, 2, 1]
    assert len(stub.requests) == 4
    first = stub.requests[0]
    assert first.context is not None and first.context["task"] == "judge"
    assert first.context["annotation"] == annotation.to_json()
    assert judge.request(PROMPT, annotation) == judge.request(PROMPT, annotation)  # equal requests: cacheable
    check_judge(judge)
    with pytest.raises(InputError, match="prompts"):
        judge.judge_many([PROMPT], [])


def test_configuration_errors() -> None:
    stub = ScriptedJudgeBackend()
    assert PROMPT_VARIANTS == ("default", "concise")
    with pytest.raises(ConfigError, match="prompt_variant"):
        LLMJudge(stub, prompt_variant="long")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="backend"):
        LLMJudge("gpt")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="temperature"):
        LLMJudge(stub, temperature=-1.0)
    with pytest.raises(ConfigError, match="max_tokens"):
        LLMJudge(stub, max_tokens=2)
    with pytest.raises(ConfigError, match="on_error"):
        LLMJudge(stub).judge_many([], [], on_error="ignore")  # type: ignore[arg-type]
