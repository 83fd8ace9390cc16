"""The records of a deployment: every rollout of every case (:class:`Deployment`), one rollout, the summary.

:class:`Deployment` holds all rollouts column-wise and derives each one's BD error and each
case's best rollout; :class:`RolloutResult` is one rollout as a record and
:class:`BDErrorSummary` the headline numbers (success within :data:`SUCCESS_RADIUS`).
:func:`~langqd.evaluate.deploy` makes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from langqd._core._types import Float64Array, FloatArray, IntArray
from langqd._core._validate import frozen
from langqd.envs import Rollouts, Trajectory
from langqd.errors import InputError
from langqd.evaluate._bd_error import bd_error
from langqd.evaluate._cases import EvalCase

__all__ = ["SUCCESS_RADIUS", "BDErrorSummary", "Deployment", "RolloutResult"]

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
