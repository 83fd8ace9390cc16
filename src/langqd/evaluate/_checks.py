"""The conformance check of a new generative policy (a `GenerativePolicy`): :func:`check_generative_policy`."""

from __future__ import annotations

from typing import Any

import numpy as np

from langqd.envs import (
    BatchSimulator,
    MazeConfig,
    MazeLayout,
    Policy,
    layout_or_paper,
    rollout,
)
from langqd.errors import InputError
from langqd.evaluate._protocols import GenerativePolicy, accepts_seed

__all__ = ["check_generative_policy"]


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
