"""check_judge: the conformance check of the Judge extension point, on good and broken judges."""

from __future__ import annotations

import itertools
import math

import pytest

from langqd.annotate import Annotation
from langqd.envs import Trajectory
from langqd.errors import InputError
from langqd.evaluate import EventJudge, Judge, Judgement, PathJudge, check_judge
from langqd.evaluate.judges import CHECK_PROMPTS, example_pair


class LengthJudge:
    """A toy judge: longer prompts score higher; the empty prompt is missing."""

    @property
    def name(self) -> str:
        return "length"

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        if not prompt.strip():
            return Judgement.missing(self.name, "empty prompt")
        return Judgement(min(len(prompt) // 10, 10) / 10, f"{len(prompt)} characters", self.name)


class Raising(LengthJudge):
    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        if not prompt:
            raise ValueError("empty")
        return super().judge(prompt, annotation, reference=reference)


class WrongType(LengthJudge):
    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        return 0.5  # type: ignore[return-value]


class WrongName(LengthJudge):
    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        return Judgement(0.5, "", "someone else")


class Flaky(LengthJudge):
    def __init__(self) -> None:
        self._scores = itertools.cycle([0.1, 0.9, 0.4])

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        return Judgement(next(self._scores), "coin", self.name)


class NoReference(LengthJudge):
    def judge(self, prompt: str, annotation: Annotation) -> Judgement:  # type: ignore[override]
        return super().judge(prompt, annotation)


class Nameless:
    name = ""

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        raise AssertionError("never called")


def test_builtin_and_toy_judges_pass() -> None:
    for judge in (LengthJudge(), EventJudge(), EventJudge(lenient=True), PathJudge()):
        assert isinstance(judge, Judge)
        check_judge(judge)
    check_judge(Flaky(), deterministic=False)


@pytest.mark.parametrize(
    ("judge", "message"),
    [
        (Raising(), "raised ValueError"),
        (WrongType(), "must return a langqd.evaluate.Judgement"),
        (WrongName(), "Judgement.judge is 'someone else'"),
        (Flaky(), "must repeat"),
        (NoReference(), "unexpected keyword argument 'reference'"),
        (Nameless(), "non-empty str"),
        (object(), "lacks a `name` property"),
    ],
)
def test_broken_judges_fail(judge: object, message: str) -> None:
    with pytest.raises(InputError, match=message):
        check_judge(judge)  # type: ignore[arg-type]


def test_inputs() -> None:
    annotation, trajectory = example_pair()
    assert len(annotation) == 11 and len(trajectory) == 400 and "empty" in CHECK_PROMPTS
    check_judge(LengthJudge(), annotation=annotation, reference=trajectory, prompts={"only": "Go to the sofa."})
    with pytest.raises(InputError, match="both annotation and reference"):
        check_judge(LengthJudge(), annotation=annotation)
    missing = LengthJudge().judge("", annotation)
    assert not missing.parsed and math.isnan(missing.score)


def test_judgement_record() -> None:
    good = Judgement(0.30000000000000004, "why", "event", True, {"recall": 0.5, "asked": ["fridge"]})
    assert good.score == 0.3 and good.value == 0.3 and good.details["asked"] == ("fridge",)
    assert Judgement.from_json(good.to_json()) == good
    with pytest.raises(TypeError):
        good.details["recall"] = 1.0  # type: ignore[index]
    missing = Judgement.missing("llm:x", "no score", {"answers": ["?"]})
    data = missing.to_json()
    assert data["score"] is None and data["parsed"] is False and data["details"]["missing_reason"] == "no score"
    again = Judgement.from_json(data)
    assert not again.parsed and math.isnan(again.score)
    with pytest.raises(InputError, match="quantise_score"):
        Judgement(0.35, "", "event")
    with pytest.raises(InputError, match="nan"):
        Judgement(0.0, "", "event", parsed=False)
    with pytest.raises(InputError, match="name"):
        Judgement(0.5, "", "")
    with pytest.raises(InputError, match="Judgement JSON"):
        Judgement.from_json({"score": 0.5})


def test_judgement_details_with_numpy_values_serialise() -> None:
    import json

    import numpy as np

    judgement = Judgement(0.5, "", "event", details={"x": np.float64(0.25), "n": np.int64(3), "ok": np.bool_(True)})
    assert json.loads(json.dumps(judgement.to_json()))["details"] == {"x": 0.25, "n": 3, "ok": True}
