"""The judge toolkit: the score scale, the three judges and what they are built from.

* :class:`Judge` (the protocol), :class:`Judgement` (a score on the eleven-value scale
  :data:`SCORES`; a missing score is ``parsed=False``, ``nan``), :func:`is_score`,
  :func:`quantise_score`.
* :func:`check_judge`, the conformance check for a new judge, with its :data:`CHECK_PROMPTS` and
  :func:`example_pair` (an annotated path and its trajectory).
* :class:`EventJudge`: prompt places against the event program; :func:`parse_prompt` reads a
  prompt into a :class:`ParsedPrompt` of :class:`Place` steps, :func:`route_places` the places
  a trajectory visits.
* :class:`PathJudge`: nDTW against a reference trajectory; :func:`path_scores` /
  :class:`PathScores`, :func:`dtw`, :func:`ndtw`, :func:`sdtw`, :func:`cls_score`.
* :class:`LLMJudge`: our SPEC section 7 prompt (:data:`JUDGE_PROMPT_VERSION`,
  :data:`PROMPT_VARIANTS`, :data:`JUDGE_RESPONSE_SCHEMA`); :func:`parse_score` and
  :func:`read_score_value` read the score out of an answer.

:class:`Judge`, :class:`Judgement`, :func:`check_judge` and the three judges are also in
:mod:`langqd.evaluate`.

The conformance check is written here. The scale, the record and the judges live in the private
modules beside it (``_judgement``, ``_event_judge``, ``_path_metrics``, ``_llm_judge``...),
which this module gathers: they import the record, so it cannot live here without an import
circle.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping

import numpy as np

from langqd.annotate import Annotation, Annotator
from langqd.envs import Trajectory, paper_layout
from langqd.errors import InputError
from langqd.evaluate._event_judge import EventJudge, route_places
from langqd.evaluate._judgement import SCORES, Judgement, is_score, quantise_score
from langqd.evaluate._llm_judge import JUDGE_PROMPT_VERSION, JUDGE_RESPONSE_SCHEMA, PROMPT_VARIANTS, LLMJudge
from langqd.evaluate._path_metrics import PathJudge, PathScores, cls_score, dtw, ndtw, path_scores, sdtw
from langqd.evaluate._prompt_parser import ParsedPrompt, Place, parse_prompt
from langqd.evaluate._protocols import Judge
from langqd.evaluate._score_parse import parse_score, read_score_value

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The protocol and the scale
    "Judge",
    "Judgement",
    "SCORES",
    "is_score",
    "quantise_score",
    # Conformance
    "check_judge",
    "CHECK_PROMPTS",
    "example_pair",
    # Event judge
    "EventJudge",
    "ParsedPrompt",
    "Place",
    "parse_prompt",
    "route_places",
    # Path judge
    "PathJudge",
    "PathScores",
    "path_scores",
    "dtw",
    "ndtw",
    "sdtw",
    "cls_score",
    # LLM judge
    "LLMJudge",
    "JUDGE_PROMPT_VERSION",
    "JUDGE_RESPONSE_SCHEMA",
    "PROMPT_VARIANTS",
    "parse_score",
    "read_score_value",
]

#: The prompts :func:`check_judge` sends, by role: one that matches :func:`example_pair`'s path
#: (fridge -> fan -> sofa), empty ones, and ones that contradict the path or themselves (read-only).
CHECK_PROMPTS: Mapping[str, str] = {
    "matching": "Start next to the fridge, pass the fan and then stop next to the sofa.",
    "empty": "",
    "blank": "   \n ",
    "reversed": "Go from the sofa to the fridge.",
    "contradictory": "Stay near the starting point and go to the bed, then the sofa.",
    "free text": "Please do a little dance around the kitchen, avoiding everything green!",
}


def _fail(message: str) -> InputError:
    return InputError(f"Judge check failed: {message}")


@functools.cache
def _example() -> tuple[Annotation, Trajectory]:
    layout = paper_layout()
    # fridge, up the west side past the bathtub and the fan, then east to the sofa (annotation frame)
    waypoints = np.array([(20.0, 50.0), (22.0, 30.0), (40.0, 97.0), (60.0, 135.0), (25.0, 170.0), (167.0, 180.0)])
    steps = 400
    s = np.linspace(0.0, len(waypoints) - 1, steps)
    i = np.minimum(s.astype(int), len(waypoints) - 2)
    frac = (s - i)[:, None]
    points = waypoints[i] * (1 - frac) + waypoints[i + 1] * frac
    poses = np.concatenate([layout.from_annotation_frame(points), np.zeros((steps, 1))], axis=1)
    trajectory = Trajectory(np.zeros((steps, 5), np.float32), np.zeros((steps, 2), np.float32), poses, layout.name)
    return Annotator(layout=layout).annotate(trajectory), trajectory


def example_pair() -> tuple[Annotation, Trajectory]:
    """A hand-made trajectory of the paper's maze (fridge -> bathtub -> fan -> wood cabinet -> sofa) and its annotation.

    Returns ``(annotation, trajectory)``; :func:`check_judge` uses them by default, and they
    make a quick example for docs and tests. Walls are ignored (straight segments through
    annotation-frame waypoints).
    """
    return _example()


def _same(a: Judgement, b: Judgement) -> bool:
    if a.parsed != b.parsed:
        return False
    return (math.isnan(a.score) and math.isnan(b.score)) or a.score == b.score


def _call(judge: Judge, prompt: str, annotation: Annotation, reference: Trajectory | None, role: str) -> Judgement:
    try:
        result = judge.judge(prompt, annotation, reference=reference)
    except Exception as error:
        raise _fail(
            f"judge({role} prompt {prompt!r}) raised {type(error).__name__}: {error}; every prompt must give a "
            "Judgement (a missing one, Judgement.missing(name, reason), when it cannot be scored)"
        ) from error
    if not isinstance(result, Judgement):
        raise _fail(f"judge() must return a langqd.evaluate.Judgement, got {type(result).__name__}")
    if result.judge != judge.name:
        raise _fail(f"Judgement.judge is {result.judge!r} but the judge's name is {judge.name!r}")
    if result.parsed and not is_score(result.score):
        raise _fail(f"score {result.score!r} ({role} prompt) is not one of 0.0, 0.1, ..., 1.0")
    if not result.parsed and not math.isnan(result.score):
        raise _fail(f"a missing Judgement (parsed=False) must have score nan, got {result.score!r}")
    if not isinstance(result.reasoning, str):
        raise _fail("Judgement.reasoning must be a str")
    return result


def check_judge(
    judge: Judge,
    *,
    annotation: Annotation | None = None,
    reference: Trajectory | None = None,
    prompts: Mapping[str, str] | None = None,
    deterministic: bool = True,
) -> None:
    """Check that ``judge`` follows the :class:`~langqd.evaluate.Judge` contract; raise ``InputError`` if not.

    ``annotation`` and ``reference`` default to :func:`example_pair` (give both or
    neither); ``prompts`` (role -> text) to :data:`CHECK_PROMPTS`. Checked:

    1. it is a ``Judge`` and ``name`` is a non-empty ``str``;
    2. every prompt, the empty, blank, contradictory and free-text ones included, gives a
       :class:`~langqd.evaluate.Judgement` (raising fails the check) whose ``judge`` is the
       judge's name, whose ``score`` is one of the eleven values when ``parsed`` and NaN when
       not, and whose ``reasoning`` is a ``str``;
    3. the same holds without a reference (``reference=None``: reference-based judges
       answer with a missing judgement);
    4. with ``deterministic`` (turn it off for sampling judges): judging the same pair again
       gives the same score and ``parsed`` flag.

    A networked judge (an LLM) is called about twice per prompt.
    """
    if not isinstance(judge, Judge):
        raise _fail(f"{type(judge).__name__} lacks a `name` property or a `judge(prompt, annotation, *, reference)`")
    name = judge.name
    if not isinstance(name, str) or not name:
        raise _fail(f"name must be a non-empty str, got {name!r}")
    if (annotation is None) != (reference is None):
        raise InputError("check_judge: give both annotation and reference, or neither")
    if annotation is None or reference is None:
        annotation, reference = example_pair()
    texts = CHECK_PROMPTS if prompts is None else prompts
    first: dict[str, Judgement] = {}
    for role, prompt in texts.items():
        first[role] = _call(judge, prompt, annotation, reference, role)
    _call(judge, texts.get("matching", next(iter(texts.values()), "")), annotation, None, "reference-free")
    if deterministic:
        for role, prompt in texts.items():
            again = _call(judge, prompt, annotation, reference, role)
            if not _same(first[role], again):
                raise _fail(
                    f"the {role} prompt gave {first[role].score!r} then {again.score!r}; a deterministic judge must "
                    "repeat (pass deterministic=False for a sampling judge)"
                )
