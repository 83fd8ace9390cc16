"""Deploying a generative policy on a test set: every case x rollout in one batched simulator.

The paper's protocol: each (prompt, target BD) case is rolled out ``n_rollouts`` times (5)
and the rollout with the smallest BD error is kept for scoring, while the spread over all
rollouts tells how reliable the policy is. :func:`deploy` runs all cases x rollouts in
lockstep (or in chunks of ``batch_size`` robots), keeps **every** rollout and marks the best.

Any object with ``condition(prompts, target_bds) -> Policy`` can be deployed (the
:class:`GenerativePolicy` protocol): the model stage's transformer, or the prompt-blind
baselines of ``_baselines.py``, :class:`RetrievalPolicy` and :class:`RandomMLPPolicy`. The
records it returns (:class:`Deployment`, :class:`RolloutResult`) are in ``_deployment.py``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from langqd._core._progress import ProgressBar
from langqd._core._rng import as_generator
from langqd._core._types import FloatArray
from langqd._core._validate import check_memory, is_int
from langqd.envs import BatchSimulator, MazeConfig, MazeLayout, Policy, layout_or_paper, rollout
from langqd.errors import ConfigError, InputError
from langqd.evaluate._cases import EvalCase, check_cases_in_world, check_unique_ids
from langqd.evaluate._deployment import Deployment
from langqd.evaluate._protocols import GenerativePolicy, accepts_seed
from langqd.plan import Planner, Route

__all__ = ["RouteFollower", "check_deploy_memory", "deploy"]

_SEED_BOUND = 2**31 - 1


def _check_count(value: Any, name: str) -> int:
    """A positive int argument, or a ConfigError naming it."""
    if not is_int(value, numpy=True) or value < 1:
        raise ConfigError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _checked_inputs(policy: GenerativePolicy, cases: Sequence[EvalCase]) -> tuple[EvalCase, ...]:
    """The cases as a tuple; :class:`InputError` for a policy without ``condition``, no cases or duplicate ids."""
    if not isinstance(policy, GenerativePolicy):
        raise InputError(
            f"policy must have a condition(prompts, target_bds) -> Policy method, got {type(policy).__name__}; "
            "wrap your model or use RetrievalPolicy / RandomMLPPolicy"
        )
    items = tuple(cases)
    if not items or not all(isinstance(c, EvalCase) for c in items):
        raise InputError("cases must be a non-empty sequence of EvalCase (see load_cases / cases_from_split)")
    check_unique_ids(items)
    return items


def _condition(
    policy: GenerativePolicy, prompts: Sequence[str], targets: FloatArray, seed: int, seeded: bool
) -> Policy:
    """``policy.condition`` of one chunk (with its seed when it takes one); :class:`InputError` if not a Policy."""
    if seeded:
        conditioned = policy.condition(prompts, targets, seed=seed)  # type: ignore[call-arg]
    else:
        conditioned = policy.condition(prompts, targets)
    if not isinstance(conditioned, Policy):
        raise InputError(
            f"{type(policy).__name__}.condition returned {type(conditioned).__name__}, which is not a "
            "langqd.envs.Policy (it needs reset(n) and act(observations))"
        )
    return conditioned


def _roll_out_chunks(
    policy: GenerativePolicy,
    maze: MazeLayout,
    settings: MazeConfig,
    prompts: Sequence[str],
    targets: FloatArray,
    *,
    size: int,
    chunk_seeds: Sequence[int],
    seeded: bool,
    progress: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Condition and roll out every chunk of ``size`` robots; the (robots, T, ...) observations, actions, poses."""
    total = len(prompts)
    starts = range(0, total, size)
    horizon, obs_dim = settings.episode_steps, settings.obs_dim
    obs = np.empty((total, horizon, obs_dim), dtype=np.float32)
    act = np.empty((total, horizon, 2), dtype=np.float32)
    poses = np.empty((total, horizon, 3), dtype=np.float64)
    with ProgressBar(total=total, desc="deploy", enabled=progress and len(starts) > 1) as bar:
        for start, chunk_seed in zip(starts, chunk_seeds, strict=True):
            stop = min(start + size, total)
            conditioned = _condition(policy, prompts[start:stop], targets[start:stop].copy(), chunk_seed, seeded)
            out = rollout(
                conditioned,
                BatchSimulator(maze, settings, n=stop - start),
                progress=progress and len(starts) == 1,
            )
            obs[start:stop], act[start:stop], poses[start:stop] = out.observations, out.actions, out.poses
            bar.update(stop - start)
    return obs, act, poses


def deploy(
    policy: GenerativePolicy,
    cases: Sequence[EvalCase],
    *,
    n_rollouts: int = 5,
    seed: int | np.random.Generator | None = 0,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    batch_size: int | None = None,
    progress: bool = True,
    planner: Planner | None = None,
) -> Deployment:
    """Roll out ``policy`` ``n_rollouts`` times on every case and keep all rollouts (the paper's protocol).

    Prompt-only cases (``target_bd=None``) are grounded first by ``planner`` (default
    :class:`~langqd.plan.RulePlanner`) into a route; the Deployment records each such case with
    the route's end point as its target (so BD errors are to the plan's end). A policy with a
    ``follow(routes, prompts, seed=)`` method (the steering policy) follows the routes; any
    other, and a steering policy with a route reader (``with_reader``), is conditioned on the
    prompts and the plans' end points. A test set that mixes cases
    with and without targets is refused: deploy them separately. A prompt that names nothing of
    the maze raises :class:`~langqd.plan.GroundingError` before anything runs.

    The C x R robots (case-major: robot ``c * R + r`` is rollout r of case c) run in one
    lockstep :class:`~langqd.envs.BatchSimulator` of ``layout`` (default: the paper's maze)
    with ``config`` (default: 400-step episodes), or in consecutive chunks of ``batch_size``
    robots to bound memory. Each chunk calls ``policy.condition`` once with its prompts and
    targets; when ``condition`` accepts a ``seed=`` keyword it receives a per-chunk seed drawn
    from ``seed``, so the same seed (and ``batch_size``) gives the same deployment. Policies
    whose ``condition`` takes no seed own their randomness (seed them yourself). The maze
    itself is deterministic, so a deterministic policy gives R identical rollouts.

    Raises :class:`~langqd.errors.InputError` for an empty test set, duplicate case ids or a
    target outside the maze, and when ``condition`` does not return a Policy.
    """
    items = _checked_inputs(policy, cases)
    reps = _check_count(n_rollouts, "n_rollouts")
    maze = layout_or_paper(layout)
    items, routes = _planned(items, maze, planner)
    if routes is not None and hasattr(policy, "follow") and getattr(policy, "reader", None) is None:
        policy = RouteFollower(policy, {r.plan.prompt: r for r in routes})
    settings = config if config is not None else MazeConfig()
    check_deploy_memory(len(items), reps, settings)
    check_cases_in_world(items, maze)
    total = len(items) * reps
    size = total if batch_size is None else _check_count(batch_size, "batch_size")
    starts = list(range(0, total, size))
    rng = as_generator(seed)
    chunk_seeds = [int(rng.integers(0, _SEED_BOUND)) for _ in starts]
    seeded = accepts_seed(policy)
    prompts = [case.prompt for case in items for _ in range(reps)]
    targets = np.repeat(np.stack([case.target for case in items]), reps, axis=0)
    obs, act, poses = _roll_out_chunks(
        policy, maze, settings, prompts, targets, size=size, chunk_seeds=chunk_seeds, seeded=seeded, progress=progress
    )
    horizon, obs_dim = settings.episode_steps, settings.obs_dim
    c = len(items)
    for buffer in (obs, act, poses):
        buffer.setflags(write=False)  # frozen before reshaping, so the Deployment shares them
    return Deployment(
        cases=items,
        observations=obs.reshape(c, reps, horizon, obs_dim),
        actions=act.reshape(c, reps, horizon, 2),
        poses=poses.reshape(c, reps, horizon, 3),
        diagonal=maze.diagonal,
        layout_name=maze.name,
        seed=None if seed is None or isinstance(seed, np.random.Generator) else int(seed),
        seeded=seeded,
    )


def check_deploy_memory(n_cases: int, n_rollouts: int, config: MazeConfig | None = None) -> None:
    """Refuse, before anything is allocated, a deployment whose (robots, T, ...) buffers would not fit in memory.

    ``n_cases * n_rollouts`` robots each keep their observations, actions and poses at every
    one of ``config.episode_steps`` steps (float64), plus their prompt and target; a
    :class:`~langqd.errors.ConfigError` states the estimate.
    """
    settings = config if config is not None else MazeConfig()
    robots = n_cases * n_rollouts
    per_robot = settings.episode_steps * (settings.obs_dim + 2 + 3) * 8 + 64
    check_memory(
        robots * per_robot,
        f"n_rollouts = {n_rollouts} on {n_cases} case(s) of {settings.episode_steps} steps ({robots:,} robots)",
        "use fewer rollouts or cases",
    )


def _planned(
    items: tuple[EvalCase, ...], maze: MazeLayout, planner: Planner | None
) -> tuple[tuple[EvalCase, ...], list[Route] | None]:
    """Prompt-only cases with the plan's end as target, and their routes (None when every case has a target)."""
    missing = [case.target_bd is None for case in items]
    if not any(missing):
        return items, None
    if not all(missing):
        raise InputError(
            f"{sum(missing)} of {len(items)} cases have no target: deploy prompt-only cases and targeted cases "
            "separately (a deployment follows plans or targets, not both)"
        )
    from langqd.plan import RulePlanner, route

    chosen = planner if planner is not None else RulePlanner()
    routes = [route(chosen.plan(case.prompt, maze), maze) for case in items]
    planned = tuple(
        dataclasses.replace(case, target_bd=np.asarray(r.points[-1], dtype=np.float64))
        for case, r in zip(items, routes, strict=True)
    )
    return planned, routes


class RouteFollower:
    """A policy with ``follow`` conditioned on each prompt's route (what :func:`deploy` rolls out)."""

    def __init__(self, policy: Any, routes: dict[str, Route]) -> None:
        self.policy = policy
        self.routes = routes

    def condition(self, prompts: Sequence[str], target_bds: FloatArray, *, seed: int | None = None) -> Policy:
        follow = self.policy.follow
        routes = [self.routes[p] for p in prompts]
        return cast(Policy, follow(routes, list(prompts)) if seed is None else follow(routes, list(prompts), seed=seed))
