"""The offline grammar backend: three styles, variety, the held-out wording split, determinism."""

from __future__ import annotations

import functools
import re
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.annotate import Annotation, EventProgram, event_program, synthetic_annotations
from langqd.envs import paper_layout
from langqd.llm import STYLES, CompletionRequest, TemplateBackend, Validator, build_request, check_backend
from langqd.llm._vocabulary import object_aliases
from langqd.llm.errors import LLMBadRequest
from langqd.llm.offline import DESCRIPTOR, PHRASES, SLOTS, grammar, realise


@functools.cache
def _annotations() -> tuple[Annotation, ...]:
    return tuple(synthetic_annotations(240, seed=3))


def _requests(style_of: int = -1) -> list[CompletionRequest]:
    layout = paper_layout()
    out = []
    for i, annotation in enumerate(_annotations()):
        style = STYLES[i % 3] if style_of < 0 else STYLES[style_of]
        out.append(build_request(annotation, event_program(annotation), style, layout=layout, seed=i))
    return out


def _route(program: EventProgram) -> list[str]:
    return [e.name for e in program.events]


def _is_subsequence(small: list[str], big: list[str]) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


# -- the three styles ---------------------------------------------------------------------------------


def test_request_style_asks_for_a_policy_and_sometimes_uses_the_placeholder() -> None:
    backend = TemplateBackend(seed=0)
    texts = [backend.complete(r).text for r in _requests(style_of=0)]
    assert all("policy" in t or "controller" in t for t in texts)
    assert all(t[-1] in "?." for t in texts)
    with_placeholder = [t for t in texts if DESCRIPTOR in t]
    assert 0.1 < len(with_placeholder) / len(texts) < 0.45
    # the placeholder stands for the final place: nothing but politeness follows it
    assert all(
        re.search(re.escape(DESCRIPTOR) + r"(\?|\.|, please\?|, please\.)?( Thanks\.)?$", t) for t in with_placeholder
    )
    assert any(t.startswith("Can you make a policy that goes from the") for t in texts)


def test_instruction_style_is_imperative_and_idle_trajectories_stay_put() -> None:
    backend = TemplateBackend(seed=0)
    layout = paper_layout()
    idle = [a for a in _annotations() if event_program(a).idle]
    assert idle
    texts = [
        backend.complete(build_request(a, event_program(a), "instruction", layout=layout, seed=k)).text
        for k in range(12)
        for a in idle[:5]
    ]
    train_idle = {p.text for p in grammar("train").slot("idle")}
    assert all(any(t.lower().removeprefix("please ").startswith(x) for x in train_idle) for t in texts), texts
    assert any("stay near the starting point" in t.lower() for t in texts)
    moving = [backend.complete(r).text for r in _requests(style_of=1)]
    assert not any(t.startswith("The ") for t in moving)
    assert all(t.endswith(".") for t in moving)


def test_narrative_style_is_third_person() -> None:
    backend = TemplateBackend(seed=0)
    texts = [backend.complete(r).text for r in _requests(style_of=2)]
    assert all(t.startswith(("The robot ", "The agent ")) for t in texts)
    assert all(t.endswith(".") for t in texts)


def test_outputs_have_no_digits_and_mention_places_in_route_order() -> None:
    backend = TemplateBackend(seed=4)
    validator = Validator(paper_layout())
    for request, annotation in zip(_requests(), _annotations(), strict=True):
        real = backend.realise(request)
        assert not re.search(r"\d", real.text)
        program = event_program(annotation)
        places = [p for p in real.places if p != DESCRIPTOR]
        route = _route(program) + [program.end_tile]
        assert _is_subsequence(places, route), (real.text, places, route)
        verdict = validator.validate(real.text, annotation)
        assert verdict.valid, (real.text, verdict.issues)


# -- variety --------------------------------------------------------------------------------------------


def test_real_variety_across_trajectories_and_seeds() -> None:
    requests = _requests()
    texts = [TemplateBackend(seed=0).complete(r).text for r in requests]
    assert len(set(texts)) / len(texts) > 0.9
    # one request, many seeds: many phrasings of the same route
    same = {TemplateBackend(seed=s).complete(requests[5]).text for s in range(40)}
    assert len(same) > 20
    # aliases, relations and tile mentions all occur
    joined = " ".join(texts)
    aliases = [a for alts in object_aliases(paper_layout()).values() for a in alts]
    assert any(re.search(rf"\b{a}\b", joined) for a in aliases)
    assert " of the " in joined and " tile" in joined
    assert "the cabinet" not in joined  # ambiguous with "file cabinet": never used


def test_every_phrasing_of_each_split_gets_used() -> None:
    requests = _requests()
    for wording in ("train", "test"):
        used: Counter[str] = Counter()
        for seed in range(6):
            backend = TemplateBackend(seed=seed, wording=wording)
            for r in requests:
                used.update(p.key for p in backend.realise(r).phrases)
        expected = {p.key for p in grammar(wording).phrases}
        assert set(used) == expected, expected - set(used)


# -- held-out wording -------------------------------------------------------------------------------


def test_split_is_a_disjoint_partition_of_every_slot() -> None:
    train, test, every = grammar("train"), grammar("test"), grammar("all")
    assert {p.key for p in train.phrases}.isdisjoint({p.key for p in test.phrases})
    assert len(train.phrases) + len(test.phrases) == len(every.phrases) == len(PHRASES)
    assert len({p.key for p in PHRASES}) == len(PHRASES)
    for slot in SLOTS:
        assert train.slot(slot) and test.slot(slot), slot
        assert all(not p.held_out for p in train.slot(slot)) and all(p.held_out for p in test.slot(slot))


@pytest.mark.parametrize("wording", ["train", "test"])
def test_each_split_uses_only_its_own_phrasings(wording: str) -> None:
    allowed = grammar(wording)  # type: ignore[arg-type]
    for seed in range(3):
        backend = TemplateBackend(seed=seed, wording=wording)  # type: ignore[arg-type]
        for r in _requests():
            assert all(p in allowed for p in backend.realise(r).phrases)


def test_held_out_markers_never_appear_in_train_text_and_vice_versa() -> None:
    held_out = ["afterwards", "subsequently", "swing", "makes its way", "comes to rest", "winds up", "kindly", "upon"]
    held_out += ["would you be able", "thank you", "if possible", "patch", "square", "the bot", "our robot", "beside"]
    train_only = ["can you make", "thanks.", "then", "after that", "finally", "just ", "floor", "tile", "the robot"]
    train_only += ["stops", "ends up", "passes", "crosses", "next to"]
    requests = _requests()
    train_texts = [TemplateBackend(seed=s).complete(r).text.lower() for s in range(2) for r in requests]
    test_texts = [TemplateBackend(seed=s, wording="test").complete(r).text.lower() for s in range(2) for r in requests]
    for marker in held_out:
        assert not any(re.search(rf"\b{re.escape(marker)}", t) for t in train_texts), marker
        assert any(re.search(rf"\b{re.escape(marker)}", t) for t in test_texts), marker
    for marker in train_only:
        assert not any(re.search(rf"\b{re.escape(marker)}", t) for t in test_texts), marker


# -- determinism and the backend contract ---------------------------------------------------------------


def test_text_depends_only_on_seed_and_request() -> None:
    requests = _requests()[:30]
    a = [TemplateBackend(seed=7).complete(r).text for r in requests]
    b = [TemplateBackend(seed=7).complete(CompletionRequest.from_json(r.to_json())).text for r in requests]
    c = [TemplateBackend(seed=8).complete(r).text for r in requests]
    assert a == b
    assert sum(x != y for x, y in zip(a, c, strict=True)) > 15
    generator_seeded = TemplateBackend(seed=np.random.default_rng(1))
    assert TemplateBackend(seed=generator_seeded.seed).complete(requests[0]) == generator_seeded.complete(requests[0])


def test_backend_passes_check_backend_and_rejects_foreign_requests() -> None:
    backend = TemplateBackend()
    check_backend(backend, request=_requests()[0])
    assert backend.name == "template:train:0"
    with pytest.raises(LLMBadRequest, match="build_request"):
        backend.complete(CompletionRequest.from_prompt("hello"))
    bad = CompletionRequest.from_prompt("x", context={"task": "describe", "style": "poem", "events": {}})
    with pytest.raises(LLMBadRequest, match="style"):
        backend.complete(bad)
    bad = CompletionRequest.from_prompt("x", context={"task": "describe", "style": "request", "events": {"a": 1}})
    with pytest.raises(LLMBadRequest, match="malformed"):
        backend.complete(bad)
    with pytest.raises(ValueError, match="wording"):
        TemplateBackend(wording="dev")  # type: ignore[arg-type]


@settings(max_examples=40, deadline=None)
@given(
    index=st.integers(0, 239),
    style=st.sampled_from(STYLES),
    seed=st.integers(0, 2**32),
    wording=st.sampled_from(["train", "test", "all"]),
)
def test_realise_is_valid_for_any_seed(index: int, style: str, seed: int, wording: str) -> None:
    annotation = _annotations()[index]
    program = event_program(annotation)
    aliases = object_aliases(paper_layout())
    one = realise(program, style, wording=wording, seed=seed, aliases=aliases)  # type: ignore[arg-type]
    two = realise(program, style, wording=wording, seed=seed, aliases=aliases)  # type: ignore[arg-type]
    assert one == two
    assert one.text and one.text[0].isupper()
    assert Validator(paper_layout()).validate(one.text, annotation).valid
