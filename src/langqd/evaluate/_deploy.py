"""Deploying a generative policy on a test set: every case x rollout in one batched simulator.

The paper's protocol: each (prompt, target BD) case is rolled out ``n_rollouts`` times (5)
and the rollout with the smallest BD error is kept for scoring, while the spread over all
rollouts tells how reliable the policy is. :func:`deploy` runs all cases x rollouts in
lockstep (or in chunks of ``batch_size`` robots), keeps **every** rollout and marks the best.

Any object with ``condition(prompts, target_bds) -> Policy`` can be deployed (the
:class:`GenerativePolicy` protocol): the model stage's transformer, or the two baselines
here, :class:`RetrievalPolicy` and :class:`RandomMLPPolicy`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import numpy as np
from scipy.spatial import cKDTree

from langqd._core._progress import ProgressBar
from langqd._core._rng import as_generator
from langqd._core._types import Float64Array, FloatArray, IntArray
from langqd._core._validate import check_memory, frozen, is_int
from langqd.envs import BatchSimulator, MazeConfig, MazeLayout, Policy, Rollouts, Trajectory, layout_or_paper, rollout
from langqd.errors import ConfigError, InputError
from langqd.evaluate._bd_error import bd_error
from langqd.evaluate._cases import EvalCase, check_cases_in_world, check_unique_ids
from langqd.evaluate._protocols import GenerativePolicy, accepts_seed
from langqd.plan import Planner, Route
from langqd.qd import DEFAULT_LAYER_SIZES, MLPPolicy, Repertoire, genome_size, uniform_genomes

__all__ = [
    "SUCCESS_RADIUS",
    "BDErrorSummary",
    "Deployment",
    "RandomElitePolicy",
    "RandomMLPPolicy",
    "RetrievalPolicy",
    "RolloutResult",
    "deploy",
]

_SEED_BOUND = 2**31 - 1

#: A rollout "reaches" its target when it ends within this fraction of the maze diagonal (5 %).
SUCCESS_RADIUS = 0.05


#: The leading axes of a Deployment's arrays, named in their rank error.
_AXES = "cases, rollouts, ..."


@dataclass(frozen=True, slots=True, eq=False)
class RolloutResult:
    """One rollout of one case: the trajectory the policy produced and its BD error.

    ``bd_error`` is the distance from the case's target to the trajectory's final position as
    a fraction of the maze diagonal; ``rollout_index`` is its index among the case's rollouts.
    """

    case: EvalCase
    trajectory: Trajectory
    bd_error: float
    rollout_index: int = 0

    @property
    def reached(self) -> FloatArray:
        """The (2,) final world position reached (the trajectory's BD)."""
        return self.trajectory.bd

    def __repr__(self) -> str:
        return (
            f"RolloutResult(case_id={self.case.case_id!r}, rollout={self.rollout_index}, bd_error={self.bd_error:.2%})"
        )


@dataclass(frozen=True, slots=True)
class BDErrorSummary:
    """The headline BD-error numbers of a deployment, as fractions of the maze diagonal.

    ``*_best``: over cases, of each case's best rollout (the paper's "best of n");
    ``*_all``: over every rollout of every case; ``mean_case_std``: the mean over cases of the
    standard deviation of the BD error over a case's rollouts (how consistent the policy is).
    Standard deviations are population ones (``ddof=0``). ``success_one``: the share of all
    rollouts that end within :data:`SUCCESS_RADIUS` (5 %) of the diagonal of their target, i.e.
    how often ONE rollout gets there; ``success_best``: the same for the best rollout of each
    case (what best-of-n buys).
    """

    n_cases: int
    n_rollouts: int
    median_best: float
    mean_best: float
    std_best: float
    median_all: float
    mean_all: float
    std_all: float
    mean_case_std: float
    success_one: float = math.nan
    success_best: float = math.nan

    def to_json_dict(self) -> dict[str, float | int]:
        """The fields as a JSON-ready dict."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass(frozen=True, slots=True, eq=False)
class Deployment:
    """All rollouts of a deployment, column-wise: (n_cases, n_rollouts, T, ...) read-only arrays.

    * ``cases``: the test cases, in order;
    * ``observations`` (C, R, T, D) float32, ``actions`` (C, R, T, 2) float32 and ``poses``
      (C, R, T, 3) float64 (world frame): rollout r of case c, as in :class:`langqd.envs.Rollouts`;
    * ``diagonal``: the maze diagonal the BD errors are fractions of; ``layout_name``: the maze;
    * ``seed``: the base seed of :func:`deploy` (None if it was a Generator or unseeded);
      ``seeded``: whether per-batch seeds were passed to the policy's ``condition``.

    Derived on construction: ``bd_errors`` (C, R) and ``best_index`` (C,), the rollout of
    each case with the smallest BD error (the first one on ties).
    """

    cases: tuple[EvalCase, ...]
    observations: FloatArray
    actions: FloatArray
    poses: FloatArray
    diagonal: float
    layout_name: str = "paper-maze"
    seed: int | None = None
    seeded: bool = False
    bd_errors: Float64Array = field(init=False)
    best_index: IntArray = field(init=False)

    def __post_init__(self) -> None:
        cases = tuple(self.cases)
        if not cases or not all(isinstance(c, EvalCase) for c in cases):
            raise InputError("a Deployment needs a non-empty sequence of EvalCase records")
        obs = frozen(self.observations, np.float32, name="observations", ndim=4, axes=_AXES, copy=None)
        act = frozen(self.actions, np.float32, name="actions", ndim=4, axes=_AXES, copy=None)
        poses = frozen(self.poses, np.float64, name="poses", ndim=4, axes=_AXES, copy=None)
        c = len(cases)
        if poses.shape[0] != c or poses.shape[-1] != 3 or poses.shape[1] < 1 or poses.shape[2] < 1:
            raise InputError(f"poses must have shape ({c}, n_rollouts >= 1, T >= 1, 3), got {poses.shape}")
        if act.shape != poses.shape[:3] + (2,) or obs.shape[:3] != poses.shape[:3]:
            raise InputError(
                f"observations {obs.shape}, actions {act.shape} and poses {poses.shape} must share "
                "(n_cases, n_rollouts, T); actions end in 2 and poses in 3"
            )
        if not np.all(np.isfinite(poses)):
            raise InputError("poses contain NaN or infinite values")
        targets = np.stack([case.target for case in cases])[:, None, :]
        errors = bd_error(targets, poses[:, :, -1, :2], self.diagonal)
        errors.setflags(write=False)
        best = np.argmin(errors, axis=1).astype(np.int64)
        best.setflags(write=False)
        object.__setattr__(self, "cases", cases)
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "diagonal", float(self.diagonal))
        object.__setattr__(self, "bd_errors", errors)
        object.__setattr__(self, "best_index", best)

    # -- shape ----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.cases)

    @property
    def n_cases(self) -> int:
        """Number of test cases C."""
        return len(self.cases)

    @property
    def n_rollouts(self) -> int:
        """Rollouts per case R."""
        return int(self.poses.shape[1])

    @property
    def reached(self) -> FloatArray:
        """(C, R, 2) final world positions of every rollout."""
        return self.poses[:, :, -1, :2]

    # -- records --------------------------------------------------------------------------------
    def result(self, case: int, rollout: int) -> RolloutResult:
        """Rollout ``rollout`` of case ``case`` as a :class:`RolloutResult`."""
        if not (-self.n_cases <= case < self.n_cases and -self.n_rollouts <= rollout < self.n_rollouts):
            raise InputError(
                f"no rollout ({case}, {rollout}): the deployment has {self.n_cases} cases x {self.n_rollouts} rollouts"
            )
        traj = Trajectory(
            self.observations[case, rollout], self.actions[case, rollout], self.poses[case, rollout], self.layout_name
        )
        return RolloutResult(self.cases[case], traj, float(self.bd_errors[case, rollout]), rollout % self.n_rollouts)

    @property
    def rollouts(self) -> tuple[tuple[RolloutResult, ...], ...]:
        """Every rollout as records, (n_cases, n_rollouts) nested tuples (built on access)."""
        return tuple(tuple(self.result(c, r) for r in range(self.n_rollouts)) for c in range(self.n_cases))

    def best(self) -> tuple[RolloutResult, ...]:
        """The best rollout (smallest BD error) of each case, in case order: what judges score."""
        return tuple(self.result(c, int(r)) for c, r in enumerate(self.best_index))

    def case_rollouts(self, case: int) -> Rollouts:
        """The R rollouts of case ``case`` as :class:`langqd.envs.Rollouts` (e.g. to plot them)."""
        return Rollouts(self.observations[case], self.actions[case], self.poses[case], self.layout_name)

    # -- numbers --------------------------------------------------------------------------------
    @property
    def best_bd_errors(self) -> Float64Array:
        """(C,) BD error of each case's best rollout."""
        out: Float64Array = np.take_along_axis(self.bd_errors, self.best_index[:, None], axis=1)[:, 0]
        return out

    @property
    def mean_bd_errors(self) -> Float64Array:
        """(C,) mean BD error over each case's rollouts."""
        out: Float64Array = self.bd_errors.mean(axis=1)
        return out

    @property
    def std_bd_errors(self) -> Float64Array:
        """(C,) standard deviation (ddof=0) of the BD error over each case's rollouts."""
        out: Float64Array = self.bd_errors.std(axis=1)
        return out

    def summary(self) -> BDErrorSummary:
        """Median / mean / std of the best-of-n and all-rollout BD errors (:class:`BDErrorSummary`)."""
        best, every = self.best_bd_errors, self.bd_errors.ravel()
        return BDErrorSummary(
            n_cases=self.n_cases,
            n_rollouts=self.n_rollouts,
            median_best=float(np.median(best)),
            mean_best=float(best.mean()),
            std_best=float(best.std()),
            median_all=float(np.median(every)),
            mean_all=float(every.mean()),
            std_all=float(every.std()),
            mean_case_std=float(self.std_bd_errors.mean()),
            success_one=float((every <= SUCCESS_RADIUS).mean()),
            success_best=float((best <= SUCCESS_RADIUS).mean()),
        )

    def __repr__(self) -> str:
        return (
            f"Deployment(cases={self.n_cases}, rollouts={self.n_rollouts}, steps={self.poses.shape[2]}, "
            f"median_best_bd_error={float(np.median(self.best_bd_errors)):.2%})"
        )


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


def _check_batch(prompts: Sequence[str], target_bds: FloatArray) -> Float64Array:
    """Validate a condition() batch: one prompt per (2,) finite target. Returns the targets."""
    bds = np.asarray(target_bds, dtype=np.float64)
    if isinstance(prompts, str):
        raise InputError("prompts must be a sequence of strings, not one string; wrap it in a list")
    if bds.ndim != 2 or bds.shape != (len(prompts), 2):
        raise InputError(
            f"target_bds must have shape ({len(prompts)}, 2): one world-frame (x, y) per prompt, got {bds.shape}"
        )
    if len(prompts) == 0:
        raise InputError("condition needs at least one prompt")
    if not np.all(np.isfinite(bds)):
        raise InputError("target_bds contain NaN or infinite values")
    return bds


def _check_repertoire(repertoire: Any, owner: str) -> Repertoire:
    """``repertoire`` if it is a non-empty :class:`~langqd.qd.Repertoire`, else an InputError naming ``owner``."""
    if not isinstance(repertoire, Repertoire):
        raise InputError(f"{owner} needs a langqd.qd.Repertoire, got {type(repertoire).__name__}")
    if len(repertoire) == 0:
        raise InputError(f"{owner} needs a non-empty repertoire")
    return repertoire


class RetrievalPolicy:
    """Baseline: replay the repertoire elite whose BD is nearest to the target (the prompt is ignored).

    ``condition`` finds, for each target, the repertoire row with the closest final position
    (a k-d tree query) and returns an :class:`langqd.qd.MLPPolicy` of those genomes. Deployed
    in the maze and settings the repertoire was built in, a target that *is* a repertoire BD is
    reached exactly (BD error 0). It shows how much a generative policy gains or loses
    against looking the behaviour up, and it ignores the text entirely. Deterministic: all
    rollouts of a case are the same.
    """

    def __init__(
        self,
        repertoire: Repertoire,
        *,
        round_actions: bool = True,
        dtype: Literal["float32", "float64"] = "float32",
    ) -> None:
        self.repertoire = _check_repertoire(repertoire, "RetrievalPolicy")
        self.round_actions = bool(round_actions)
        self.dtype: Literal["float32", "float64"] = dtype
        self._tree = cKDTree(np.asarray(repertoire.poses[:, -1, :2], dtype=np.float64))

    def nearest(self, target_bds: FloatArray) -> IntArray:
        """(B,) repertoire rows whose final positions are nearest to the (B, 2) world-frame targets."""
        bds = np.asarray(target_bds, dtype=np.float64)
        if bds.ndim != 2 or bds.shape[1] != 2 or not np.all(np.isfinite(bds)):
            raise InputError(f"target_bds must be a finite (B, 2) array of world positions, got shape {bds.shape}")
        _, rows = self._tree.query(bds, k=1)
        out: IntArray = np.asarray(rows, dtype=np.int64).reshape(len(bds))
        return out

    def condition(self, prompts: Sequence[str], target_bds: FloatArray) -> MLPPolicy:
        """An MLPPolicy replaying, for robot i, the elite nearest to ``target_bds[i]`` (prompts ignored)."""
        bds = _check_batch(prompts, target_bds)
        rows = self.nearest(bds)
        return MLPPolicy(
            self.repertoire.genomes[rows], self.repertoire.layer_sizes, self.round_actions, dtype=self.dtype
        )

    def __repr__(self) -> str:
        return f"RetrievalPolicy(elites={len(self.repertoire)})"


class RandomElitePolicy:
    """Baseline: replay a random repertoire elite per robot, ignoring the prompt and the target.

    It is the floor a conditioned policy must beat: a generator that only learned what the
    repertoire's behaviours look like, without reading its conditioning, reaches the BD errors
    of random elites (best of n rollouts: the nearest of n random final positions). ``condition``
    accepts a ``seed`` (which :func:`deploy` passes per batch); without one it draws from the
    generator seeded by ``seed`` at construction.
    """

    def __init__(
        self,
        repertoire: Repertoire,
        seed: int | np.random.Generator | None = 0,
        *,
        round_actions: bool = True,
    ) -> None:
        self.repertoire = _check_repertoire(repertoire, "RandomElitePolicy")
        self.round_actions = bool(round_actions)
        self._rng = as_generator(seed)

    def condition(self, prompts: Sequence[str], target_bds: FloatArray, *, seed: int | None = None) -> MLPPolicy:
        """An MLPPolicy replaying B elites drawn uniformly with replacement (prompts and targets ignored)."""
        bds = _check_batch(prompts, target_bds)
        rng = self._rng if seed is None else as_generator(seed)
        rows = rng.integers(0, len(self.repertoire), size=len(bds))
        return MLPPolicy(self.repertoire.genomes[rows], self.repertoire.layer_sizes, self.round_actions)

    def __repr__(self) -> str:
        return f"RandomElitePolicy(elites={len(self.repertoire)})"


class RandomMLPPolicy:
    """Baseline: a fresh random MLP per robot, ignoring both the prompt and the target (chance level).

    Genomes are drawn uniformly in ``[low, high)`` (the QD search's initial population), so
    its BD errors are what an uninformed controller reaches. ``condition`` accepts a ``seed``
    (which :func:`deploy` passes per batch); without one it draws from the generator seeded by
    ``seed`` at construction.
    """

    def __init__(
        self,
        seed: int | np.random.Generator | None = 0,
        *,
        layer_sizes: Sequence[int] = DEFAULT_LAYER_SIZES,
        low: float = -1.0,
        high: float = 1.0,
        round_actions: bool = True,
    ) -> None:
        self.layer_sizes = tuple(int(s) for s in layer_sizes)
        self.genome_size = genome_size(self.layer_sizes)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ConfigError(f"need finite genome bounds low < high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)
        self.round_actions = bool(round_actions)
        self._rng = as_generator(seed)

    def condition(self, prompts: Sequence[str], target_bds: FloatArray, *, seed: int | None = None) -> MLPPolicy:
        """An MLPPolicy of B random genomes (prompts and targets ignored; ``seed`` makes it reproducible)."""
        bds = _check_batch(prompts, target_bds)
        rng = self._rng if seed is None else as_generator(seed)
        genomes = uniform_genomes(len(bds), self.genome_size, low=self.low, high=self.high, rng=rng)
        return MLPPolicy(genomes, self.layer_sizes, self.round_actions)

    def __repr__(self) -> str:
        return f"RandomMLPPolicy(layer_sizes={self.layer_sizes}, bounds=[{self.low:g}, {self.high:g}))"
