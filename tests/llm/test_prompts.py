"""Prompts for real LLMs: what they explain and forbid, and the requests built from them."""

from __future__ import annotations

import json

import pytest

from langqd.annotate import EventProgram, event_program
from langqd.envs import paper_layout
from langqd.errors import ConfigError
from langqd.llm import STYLES, build_request, system_prompt
from langqd.llm.prompts import PROMPT_VERSION, unambiguous_aliases
from tests.llm.test_offline import synthetic_annotations


@pytest.mark.parametrize("style", STYLES)
def test_system_prompt_explains_frame_keys_tiles_and_rules(style: str) -> None:
    layout = paper_layout()
    text = system_prompt(style, layout)  # type: ignore[arg-type]
    for key in ('"timestep"', '"pos"', '"semantics"', '"colors"'):
        assert key in text
    assert "east" in text and "north" in text and "south-west corner" in text
    for color in layout.tiles.palette:
        assert color in text
    assert "red, green, blue; yellow, orange, purple; pink, gray, white" in text
    for obj in layout.objects:
        assert obj.name in text
    assert "also called refrigerator" in text
    lowered = text.lower()
    assert "never write numbers, digits, coordinates or timesteps" in lowered
    assert "dictionary" in lowered and "keys" in lowered


def test_each_style_has_its_own_task() -> None:
    layout = paper_layout()
    prompts = {s: system_prompt(s, layout) for s in STYLES}
    assert len(set(prompts.values())) == 3
    assert "<DESCRIPTOR>" in prompts["request"] and "policy" in prompts["request"]
    assert "imperative" in prompts["instruction"] and "Stay near the starting point." in prompts["instruction"]
    assert "third person" in prompts["narrative"]
    with pytest.raises(ConfigError, match="style"):
        system_prompt("poem", layout)  # type: ignore[arg-type]


def test_build_request_carries_annotation_and_context() -> None:
    layout = paper_layout()
    annotation = synthetic_annotations(3, seed=1)[2]
    events = event_program(annotation)
    request = build_request(annotation, events, "narrative", layout=layout, seed=11)
    system, user = request.messages
    assert system.role == "system" and user.role == "user"
    assert annotation.to_json_str() in user.content
    assert json.loads(user.content.split("\n", 1)[1]) == annotation.to_json()
    assert request.temperature == 0.2 and request.seed == 11
    context = request.context
    assert context is not None
    assert context["style"] == "narrative" and context["task"] == "describe"
    assert EventProgram.from_json(context["events"]) == events
    assert context["events"] == events.to_json()  # a dict, as the LLM judge's context has it (not JSON text)
    assert user.content.startswith("The robot's path:\n[")
    assert context["annotation"] == annotation.to_json_str()
    assert context["prompt_version"] == PROMPT_VERSION
    assert set(context["aliases"]) <= set(events.objects)
    # equal inputs, equal hashes; any change, another hash
    again = build_request(annotation, events, "narrative", layout=layout, seed=11)
    assert again.hash() == request.hash()
    assert build_request(annotation, events, "request", layout=layout, seed=11).hash() != request.hash()
    assert build_request(annotation, events, "narrative", layout=layout, seed=12).hash() != request.hash()
    warm = build_request(annotation, events, "narrative", layout=layout, seed=11, temperature=0.7)
    assert warm.temperature == 0.7 and warm.hash() != request.hash()


def test_ambiguous_aliases_are_dropped() -> None:
    table = unambiguous_aliases(
        {"wood cabinet": ["cabinet", "cupboard"], "file cabinet": ["filing cabinet"], "x": ["a1"]}
    )
    assert table == {"wood cabinet": ("cupboard",), "file cabinet": ("filing cabinet",), "x": ()}
