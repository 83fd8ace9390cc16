from __future__ import annotations

import dataclasses
import hashlib
import json

import pytest

from langqd.errors import InputError
from langqd.llm import ChatMessage, Completion, CompletionRequest


def _request(**kwargs: object) -> CompletionRequest:
    return CompletionRequest((ChatMessage("system", "s"), ChatMessage("user", "u")), **kwargs)  # type: ignore[arg-type]


def test_chat_message_validation() -> None:
    assert ChatMessage("assistant", "hi").to_json() == {"role": "assistant", "content": "hi"}
    with pytest.raises(InputError, match="role"):
        ChatMessage("tool", "x")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="content"):
        ChatMessage("user", 3)  # type: ignore[arg-type]
    with pytest.raises(dataclasses.FrozenInstanceError):
        ChatMessage("user", "x").content = "y"  # type: ignore[misc]


def test_request_defaults_and_list_messages() -> None:
    request = CompletionRequest([ChatMessage("user", "u")])  # type: ignore[arg-type]
    assert request.messages == (ChatMessage("user", "u"),)
    assert (request.temperature, request.max_tokens, request.seed) == (0.0, 256, None)
    assert request.response_schema is None and request.context is None
    assert isinstance(_request(temperature=1).temperature, float)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"temperature": -0.1}, "temperature"),
        ({"temperature": float("nan")}, "temperature"),
        ({"temperature": True}, "temperature"),
        ({"max_tokens": 0}, "max_tokens"),
        ({"max_tokens": 2.5}, "max_tokens"),
        ({"seed": 1.0}, "seed"),
        ({"seed": False}, "seed"),
        ({"response_schema": ["not", "a", "mapping"]}, "response_schema"),
        ({"context": {"x": object()}}, "JSON-serialisable"),
        ({"context": {"x": float("inf")}}, "finite"),
        ({"context": {1: "int key"}}, "string keys"),
    ],
)
def test_request_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        _request(**kwargs)


def test_request_message_validation() -> None:
    with pytest.raises(InputError, match="empty"):
        CompletionRequest(())
    with pytest.raises(InputError, match="wrap it"):
        CompletionRequest(("hello",))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="tuple"):
        CompletionRequest("hello")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="tuple"):
        CompletionRequest(ChatMessage("user", "x"))  # type: ignore[arg-type]


def test_openai_style_message_dicts_become_chat_messages() -> None:
    """A request built from OpenAI-style dicts equals (and hashes like) one built from ChatMessage."""
    from_dicts = CompletionRequest(
        [{"role": "system", "content": "You describe mazes."}, {"role": "user", "content": "go"}], max_tokens=9
    )
    from_records = CompletionRequest((ChatMessage("system", "You describe mazes."), ChatMessage("user", "go")), 0.0, 9)
    assert from_dicts.messages == from_records.messages
    assert all(isinstance(m, ChatMessage) for m in from_dicts.messages)
    assert from_dicts == from_records and from_dicts.hash() == from_records.hash()
    mixed = CompletionRequest([ChatMessage("user", "a"), {"role": "assistant", "content": "b"}])
    assert [m.role for m in mixed.messages] == ["user", "assistant"]
    assert ChatMessage.from_json({"role": "user", "content": "x"}) == ChatMessage("user", "x")


@pytest.mark.parametrize(
    ("message", "match"),
    [
        ({"role": "tool", "content": "x"}, r"messages\[1\]: role must be one of \['assistant', 'system', 'user'\]"),
        ({"role": "user"}, r"messages\[1\] lacks 'content'"),
        ({"content": "x"}, r"lacks 'role'"),
        ({}, r"lacks 'role' and 'content'"),
        ({"role": "user", "content": "x", "name": "bob"}, r"has keys \['name'\] besides 'role' and 'content'"),
        ({"role": "user", "content": ["a", "b"]}, r"content must be a str, got list"),
        ({"role": 3, "content": "x"}, r"role must be one of"),
    ],
    ids=["unknown-role", "missing-content", "missing-role", "empty", "extra-key", "content-list", "role-int"],
)
def test_bad_message_dicts_are_refused_clearly(message: dict[str, object], match: str) -> None:
    with pytest.raises(InputError, match=match):
        CompletionRequest([{"role": "system", "content": "s"}, message])  # type: ignore[list-item]


def test_canonical_json_is_sorted_compact_and_includes_context() -> None:
    request = _request(seed=3, response_schema={"b": 1, "a": 2}, context={"z": [1, 2], "a": {"y": 1, "x": 2}})
    text = request.canonical_json()
    assert text == json.dumps(json.loads(text), sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    data = json.loads(text)
    assert data["context"] == {"a": {"x": 2, "y": 1}, "z": [1, 2]}
    assert data["seed"] == 3 and data["temperature"] == 0.0 and data["max_tokens"] == 256
    assert request.hash() == hashlib.sha256(text.encode()).hexdigest()
    assert len(request.hash()) == 64


def test_hash_is_a_stable_cache_key() -> None:
    a = _request(context={"a": 1, "b": 2})
    b = _request(context={"b": 2, "a": 1})
    assert a == b and a.hash() == b.hash() and hash(a) == hash(b)
    assert len({a, b}) == 1
    assert _request(context={"a": 1}).hash() != _request(context={"a": 2}).hash()
    assert _request().hash() != _request(seed=0).hash()
    assert _request().hash() != _request(temperature=0.5).hash()
    assert _request().hash() != _request(max_tokens=10).hash()
    assert _request().hash() != _request(response_schema={"type": "object"}).hash()
    assert CompletionRequest.from_prompt("u").hash() != CompletionRequest.from_prompt("u", system="s").hash()
    # a fixed value: the canonical form must not change silently (it keys on-disk caches)
    fixed = CompletionRequest.from_prompt("hello", seed=1, context={"k": [1, "x"]})
    assert fixed.canonical_json() == (
        '{"context":{"k":[1,"x"]},"max_tokens":256,"messages":[{"content":"hello","role":"user"}],'
        '"response_schema":null,"seed":1,"temperature":0.0}'
    )


def test_mappings_are_private_copies() -> None:
    context = {"facts": [1, 2]}
    request = _request(context=context)
    context["facts"].append(3)
    assert request.context == {"facts": [1, 2]}
    assert request.to_json()["context"] is not request.context


def test_request_json_round_trip_and_replace() -> None:
    request = _request(temperature=0.3, max_tokens=9, seed=4, response_schema={"type": "object"}, context={"x": 1})
    assert CompletionRequest.from_json(json.loads(json.dumps(request.to_json()))) == request
    changed = dataclasses.replace(request, seed=5)
    assert changed.seed == 5 and changed.hash() != request.hash()
    with pytest.raises(InputError, match="to_json"):
        CompletionRequest.from_json({"temperature": 0})
    with pytest.raises(dataclasses.FrozenInstanceError):
        request.seed = 1  # type: ignore[misc]


def test_from_prompt() -> None:
    request = CompletionRequest.from_prompt("u", system="s", max_tokens=3)
    assert request.messages == (ChatMessage("system", "s"), ChatMessage("user", "u"))
    assert CompletionRequest.from_prompt("u").messages == (ChatMessage("user", "u"),)


def test_completion_validation_and_round_trip() -> None:
    completion = Completion("t", "m", "stop", usage={"prompt_tokens": 1}, latency_s=0.5, attempts=2)
    assert Completion.from_json(json.loads(json.dumps(completion.to_json()))) == completion
    assert hash(completion) == hash(Completion.from_json(completion.to_json()))
    assert Completion("t", "m", "stop").attempts == 1
    with pytest.raises(InputError, match="text"):
        Completion(None, "m", "stop")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="usage"):
        Completion("t", "m", "stop", usage={"prompt_tokens": 1.5})  # type: ignore[dict-item]
    with pytest.raises(InputError, match="attempts"):
        Completion("t", "m", "stop", attempts=0)
    with pytest.raises(InputError, match="latency_s"):
        Completion("t", "m", "stop", latency_s=-1.0)
    with pytest.raises(InputError, match="to_json"):
        Completion.from_json({"text": "x"})
