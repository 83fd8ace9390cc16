"""Conformance checks of the extension points of ``langqd.evaluate``: judges and generative policies."""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from langqd.annotate import Annotation, Annotator
from langqd.envs import (
    BatchSimulator,
    MazeConfig,
    MazeLayout,
    Policy,
    Trajectory,
    layout_or_paper,
    paper_layout,
    rollout,
)
from langqd.errors import InputError
from langqd.evaluate._judges import Judgement, is_score
from langqd.evaluate._protocols import GenerativePolicy, Judge, accepts_seed

__all__ = ["CHECK_PROMPTS", "check_generative_policy", "check_judge", "example_pair"]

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


def _policy_fail(message: str) -> InputError:
    return InputError(f"GenerativePolicy check failed: {message}")


def _conditioned(policy: GenerativePolicy, prompts: list[str], targets: np.ndarray, seed: int | None) -> Policy:
    try:
        condition: Any = policy.condition  # a seed= keyword is optional in the protocol
        robots = condition(prompts, targets, seed=seed) if seed is not None else condition(prompts, targets)
    except Exception as error:
        raise _policy_fail(
            f"condition({len(prompts)} prompts, targets of shape {targets.shape}) raised "
            f"{type(error).__name__}: {error}"
        ) from error
    if not isinstance(robots, Policy):
        raise _policy_fail(
            "condition() must return a langqd.envs.Policy (reset(n) and act(observations)), got "
            f"{type(robots).__name__}"
        )
    return robots


def check_generative_policy(
    policy: GenerativePolicy,
    *,
    layout: MazeLayout | None = None,
    steps: int = 30,
    deterministic: bool = True,
) -> None:
    """Check that ``policy`` follows the :class:`~langqd.evaluate.GenerativePolicy` contract (``InputError`` if not).

    Checked, on ``layout`` (default: the paper's maze) with targets at its first objects
    (:meth:`~langqd.envs.MazeLayout.position_of`; the centre for a maze without objects) and
    episodes of ``steps`` steps:

    1. it has ``condition(prompts, target_bds)``;
    2. ``condition`` with three prompts (a sentence, an empty and a blank one) and (3, 2)
       targets returns a :class:`langqd.envs.Policy`, which :func:`langqd.envs.rollout` drives
       for ``steps`` steps with finite (3, 2) actions each step (raising fails the check);
    3. ``condition`` refuses, with an exception, targets whose count differs from the prompts'
       (a silent mismatch would pair prompts with the wrong targets);
    4. with ``deterministic`` and a ``condition`` that takes ``seed=``: the same seed gives the
       same actions (what :func:`~langqd.evaluate.deploy` relies on for reproducible runs).

    Use it in the tests of your policy; ``docs/extending/policy.md`` shows a complete one.
    """
    if not isinstance(policy, GenerativePolicy):
        raise _policy_fail(f"{type(policy).__name__} has no condition(prompts, target_bds) method")
    maze = layout_or_paper(layout)
    names = [o.name for o in maze.objects[:3]]
    points = [maze.position_of(n) for n in names] or [np.array([maze.world_size / 2] * 2)]
    targets = np.array([points[k % len(points)] for k in range(3)], dtype=np.float64)
    prompts = [f"Go to the {names[0]}." if names else "Go to the centre.", "", "   "]
    seed = 0 if accepts_seed(policy) else None
    config = MazeConfig(episode_steps=int(steps))
    runs = []
    for _ in range(2 if deterministic and seed is not None else 1):
        robots = _conditioned(policy, prompts, targets, seed)
        try:
            runs.append(rollout(robots, BatchSimulator(maze, config, n=3)))
        except Exception as error:
            raise _policy_fail(f"rolling out its robots raised {type(error).__name__}: {error}") from error
    actions = np.asarray(runs[0].actions)
    if actions.shape != (3, config.episode_steps, 2) or not np.all(np.isfinite(actions)):
        raise _policy_fail(f"act() must return finite (n, 2) wheel commands; got actions of shape {actions.shape}")
    try:
        policy.condition(prompts[:2], targets)
    except Exception:  # refused, as it must be
        pass
    else:
        raise _policy_fail("condition(2 prompts, 3 targets) must raise: one target per prompt")
    if len(runs) == 2 and not np.array_equal(runs[0].actions, runs[1].actions):
        raise _policy_fail(
            "condition(..., seed=0) twice gave different actions; a seeded policy must repeat "
            "(pass deterministic=False for a policy that owns its randomness)"
        )
