"""LLMPlanner against a real loopback HTTP server (tests/llm/conftest.py), and check_planner."""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from langqd._core._jsonl import read_jsonl
from langqd.envs import SemanticLayout, paper_layout
from langqd.errors import ConfigError
from langqd.llm import OpenAICompatibleBackend, RetryPolicy
from langqd.llm.errors import LLMAuthError
from langqd.plan._checks import check_planner
from langqd.plan._llm import LLMPlanner
from langqd.plan._protocols import GroundingError, Planner
from langqd.plan._records import Landmark, Plan
from tests.llm.conftest import TEST_KEY, TEST_KEY_ENV, LLMServer, Reply

FAST = RetryPolicy(max_attempts=2, max_elapsed_s=5, base_delay_s=0.001, max_delay_s=0.01, seed=0)
TIMEOUT = httpx.Timeout(connect=2.0, read=2.0, write=2.0, pool=2.0)
LAYOUT = paper_layout()
PLACES = tuple(o.name for o in LAYOUT.objects) + tuple(LAYOUT.tiles.palette)
Make = Callable[..., OpenAICompatibleBackend]
GOOD = {
    "waypoints": [{"kind": "object", "name": "statue"}],
    "end": {"kind": "object", "name": "sofa", "relation": "north of"},
    "end_tile": None,
    "stay": False,
}


@pytest.fixture
def backend(llm_server: LLMServer) -> Iterator[Make]:
    """Build backends on the test server (``backend(key_env=...)``); all closed after the test."""
    made: list[OpenAICompatibleBackend] = []

    def build(key_env: str | None = None) -> OpenAICompatibleBackend:
        made.append(
            OpenAICompatibleBackend(llm_server.openai_url, "m", api_key_env=key_env, retry=FAST, timeout=TIMEOUT)
        )
        return made[-1]

    yield build
    for one in made:
        one.close()


def _answer(text: str) -> Reply:
    """The server's reply carrying ``text`` as the model's answer."""
    choice = {"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}
    return Reply(json={"id": "c1", "object": "chat.completion", "model": "test-model", "choices": [choice]})


def _messages(server: LLMServer, index: int = -1) -> list[dict[str, str]]:
    messages: list[dict[str, str]] = server.received[index].body["messages"]
    return messages


def test_a_json_answer_is_the_plan(backend: Make, llm_server: LLMServer) -> None:
    llm_server.push(_answer(json.dumps(GOOD)))
    planner = LLMPlanner(backend())
    assert isinstance(planner, Planner)
    plan = planner.plan("pass the sculpture, then go north of the couch", LAYOUT)
    assert plan.waypoints == (Landmark("object", "statue"),)
    assert plan.end == Landmark("object", "sofa", relation="north of")
    assert plan.planner == planner.name == "llm:openai-compatible:m"
    assert plan.prompt == "pass the sculpture, then go north of the couch"
    body = llm_server.last().body
    system, user = body["messages"]
    assert user == {"role": "user", "content": "pass the sculpture, then go north of the couch"}
    for word in ("fridge", "refrigerator", "sofa", "couch", "purple", "north east", "between", "north west of"):
        assert word in system["content"]
    assert body["temperature"] == 0.0 and body["max_tokens"] == 400
    assert "response_format" in body  # the answer's schema, with the layout's names


def test_a_fenced_answer_with_prose_is_read(backend: Make, llm_server: LLMServer) -> None:
    tile: dict[str, Any] = {"waypoints": [], "end": {"kind": "tile", "name": "blue"}, "end_tile": None, "stay": False}
    llm_server.push(_answer("Sure! Here is the plan {as asked}:\n```json\n" + json.dumps(tile) + "\n```\nEnjoy."))
    plan = LLMPlanner(backend()).plan("stop on the blue tile", LAYOUT)
    assert plan.end == Landmark("tile", "blue") and plan.waypoints == ()


def test_an_unknown_name_is_asked_again_with_feedback(backend: Make, llm_server: LLMServer) -> None:
    bad = {**GOOD, "end": {"kind": "object", "name": "piano"}}
    llm_server.push(_answer(json.dumps(bad)), _answer(json.dumps(GOOD)))
    plan = LLMPlanner(backend()).plan("go to the piano near the statue", LAYOUT)
    assert plan.end == Landmark("object", "sofa", relation="north of")
    assert llm_server.count() == 2
    first, second = _messages(llm_server, 0), _messages(llm_server, 1)
    assert second[: len(first)] == first
    assert second[-2] == {"role": "assistant", "content": json.dumps(bad)}
    assert second[-1]["role"] == "user" and "piano" in second[-1]["content"]


def test_always_invalid_raises_grounding_error_after_the_retries(backend: Make, llm_server: LLMServer) -> None:
    llm_server.push(*[_answer("I would rather not.")] * 3)
    with pytest.raises(GroundingError, match="go to the fridge") as caught:
        LLMPlanner(backend(), retries=1).plan("go to the fridge", LAYOUT)
    assert llm_server.count() == 2
    assert caught.value.places == PLACES
    message = str(caught.value)
    assert "no JSON object" in message and "file cabinet" in message and "purple" in message


def test_an_error_answer_raises_at_once(backend: Make, llm_server: LLMServer) -> None:
    llm_server.push(_answer('{"error": "there is no piano"}'), _answer(json.dumps(GOOD)))
    with pytest.raises(GroundingError, match="no piano") as caught:
        LLMPlanner(backend()).plan("play the piano", LAYOUT)
    assert llm_server.count() == 1
    assert caught.value.places == PLACES


def test_backend_errors_propagate(backend: Make, llm_server: LLMServer) -> None:
    llm_server.push(Reply(status=401, json={"error": {"message": "bad key"}}))
    with pytest.raises(LLMAuthError):
        LLMPlanner(backend()).plan("go to the fridge", LAYOUT)


def test_bad_settings_are_config_errors(backend: Make, llm_server: LLMServer) -> None:
    with pytest.raises(ConfigError, match="retries"):
        LLMPlanner(backend(), retries=-1)
    with pytest.raises(ConfigError, match="LLMBackend"):
        LLMPlanner("gpt")  # type: ignore[arg-type]


def test_the_cache_answers_without_a_request_and_holds_no_key(
    backend: Callable[..., OpenAICompatibleBackend], llm_server: LLMServer, api_key: str, tmp_path: Path
) -> None:
    cache = tmp_path / "plans.jsonl"
    llm_server.push(_answer(json.dumps(GOOD)))
    first = LLMPlanner(backend(TEST_KEY_ENV), cache=cache).plan("to the couch", LAYOUT)
    assert llm_server.last().headers["authorization"] == f"Bearer {TEST_KEY}"
    again = LLMPlanner(backend(TEST_KEY_ENV), cache=cache)  # a new process, say
    assert again.plan("to the couch", LAYOUT) == first
    assert llm_server.count() == 1
    text = cache.read_text(encoding="utf-8")
    assert api_key not in text and TEST_KEY_ENV not in text and "authorization" not in text.lower()
    header, entry = read_jsonl(cache)
    assert header["format"] == "langqd-plan-cache"
    assert Plan.from_json(entry["plan"]) == first and entry["key"] == again.cache_key("to the couch", LAYOUT)


def test_a_torn_last_line_of_the_cache_is_tolerated(backend: Make, llm_server: LLMServer, tmp_path: Path) -> None:
    cache = tmp_path / "plans.jsonl"
    llm_server.push(_answer(json.dumps(GOOD)), _answer(json.dumps(GOOD)))
    LLMPlanner(backend(), cache=cache).plan("to the couch", LAYOUT)
    with cache.open("a", encoding="utf-8") as file:
        file.write('{"key": "abc", "plan": {"prom')  # a crash mid-write
    planner = LLMPlanner(backend(), cache=cache)
    planner.plan("to the couch", LAYOUT)
    assert llm_server.count() == 1
    planner.plan("to the sofa", LAYOUT)  # appended after the torn line is repaired
    assert llm_server.count() == 2
    assert [r["plan"]["prompt"] for r in read_jsonl(cache)[1:]] == ["to the couch", "to the sofa"]
    assert cache.read_text(encoding="utf-8").endswith("\n")


def _grounded(body: Any) -> Reply:
    """A well-behaved model: answers the check's prompts (the first user message) correctly."""
    prompt = next(m["content"] for m in body["messages"] if m["role"] == "user")
    if match := re.fullmatch(r"pass the (.+), then go to the (.+)", prompt):
        plan: dict[str, Any] = {
            "waypoints": [{"kind": "object", "name": match[1]}],
            "end": {"kind": "object", "name": match[2]},
        }
    elif match := re.fullmatch(r"go to the (.+)", prompt):
        plan = {"waypoints": [], "end": {"kind": "object", "name": match[1]}}
    elif match := re.fullmatch(r"stop on the (\w+) tile", prompt):
        plan = {"waypoints": [], "end": {"kind": "tile", "name": match[1]}}
    else:
        plan = {"error": f"the maze has nothing called {prompt!r}"}
    return _answer(json.dumps(plan))


def test_check_planner_passes_a_grounded_llm_planner(backend: Make, llm_server: LLMServer) -> None:
    llm_server.respond = _grounded
    check_planner(LLMPlanner(backend()))
    assert llm_server.count() == 6


class _AlwaysTheFridge:
    name = "fridge-only"

    def plan(self, prompt: str, layout: SemanticLayout) -> Plan:
        return Plan(prompt, (), Landmark("object", "fridge"), planner=self.name)


def test_check_planner_rejects_a_broken_planner(backend: Make, llm_server: LLMServer) -> None:
    with pytest.raises(ConfigError, match="should end at the stove"):
        check_planner(_AlwaysTheFridge())
    with pytest.raises(ConfigError, match="name must be a non-empty str"):
        check_planner(object())
    llm_server.respond = lambda body: _answer('{"waypoints": [], "end": {"kind": "object", "name": "piano"}}')
    with pytest.raises(ConfigError, match="raised GroundingError"):
        check_planner(LLMPlanner(backend(), retries=0))
