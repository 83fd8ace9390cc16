"""Trajectory records and batched rollouts of any :class:`~langqd.envs.Policy` (``_protocols.py``)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from langqd._core._progress import progress as _progress
from langqd._core._types import FloatArray
from langqd._core._validate import frozen
from langqd.envs._protocols import Policy
from langqd.envs._sim import BatchSimulator
from langqd.errors import InputError

__all__ = ["Rollouts", "Trajectory", "rollout"]


@dataclass(frozen=True, slots=True, eq=False)
class Trajectory:
    """One episode: what the policy saw and did, and where the robot went.

    ``observations[t]`` is the input of step t, ``actions[t]`` the command applied at step t
    and ``poses[t]`` the world pose ``[x, y, theta]`` *after* step t (as the original's
    ``info["robot_pos"]``). The behaviour descriptor is the final position ``poses[-1, :2]``.
    """

    observations: FloatArray  # (T, obs_dim) float32
    actions: FloatArray  # (T, 2) float32
    poses: FloatArray  # (T, 3) float64, world frame
    layout_name: str = "paper-maze"

    def __post_init__(self) -> None:
        obs = frozen(self.observations, np.float32, name="observations")
        act = frozen(self.actions, np.float32, name="actions", last_dim=2)
        poses = frozen(self.poses, np.float64, name="poses", last_dim=3)
        if not (obs.ndim == act.ndim == poses.ndim == 2) or not (len(obs) == len(act) == len(poses) > 0):
            raise InputError(
                "a Trajectory needs observations (T, D), actions (T, 2) and poses (T, 3) with the same T > 0; "
                f"got {obs.shape}, {act.shape}, {poses.shape}"
            )
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions(self) -> FloatArray:
        """(T, 2) world positions after each step."""
        return self.poses[:, :2]

    @property
    def bd(self) -> FloatArray:
        """Behaviour descriptor: the final (x, y) in the world frame."""
        return self.poses[-1, :2]

    def __repr__(self) -> str:
        x, y = self.bd
        return f"Trajectory(steps={len(self)}, obs_dim={self.observations.shape[1]}, bd=({x:.1f}, {y:.1f}))"


@dataclass(frozen=True, slots=True, eq=False)
class Rollouts:
    """A batch of B episodes of equal length, stored column-wise (B, T, ...)."""

    observations: FloatArray  # (B, T, obs_dim) float32
    actions: FloatArray  # (B, T, 2) float32
    poses: FloatArray  # (B, T, 3) float64
    layout_name: str = "paper-maze"

    def __post_init__(self) -> None:
        obs = frozen(self.observations, np.float32, name="observations")
        act = frozen(self.actions, np.float32, name="actions", last_dim=2)
        poses = frozen(self.poses, np.float64, name="poses", last_dim=3)
        if not (obs.ndim == act.ndim == poses.ndim == 3) or not (obs.shape[:2] == act.shape[:2] == poses.shape[:2]):
            raise InputError(
                f"Rollouts need (B, T, ...) arrays with equal B and T; got {obs.shape}, {act.shape}, {poses.shape}"
            )
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "poses", poses)

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def __getitem__(self, index: int) -> Trajectory:
        return Trajectory(self.observations[index], self.actions[index], self.poses[index], self.layout_name)

    def __iter__(self) -> Iterator[Trajectory]:
        for i in range(len(self)):
            yield self[i]

    @property
    def bds(self) -> FloatArray:
        """(B, 2) behaviour descriptors (final positions)."""
        return self.poses[:, -1, :2]

    def __repr__(self) -> str:
        b, t, d = self.observations.shape
        return f"Rollouts(episodes={b}, steps={t}, obs_dim={d})"


def rollout(
    policy: Policy,
    simulator: BatchSimulator | None = None,
    *,
    n: int | None = None,
    steps: int | None = None,
    progress: bool = False,
) -> Rollouts:
    """Run ``policy`` on ``n`` robots of ``simulator`` in lockstep for ``steps`` steps.

    One simulator step advances every robot; the policy sees the whole (n, obs_dim) batch.
    ``steps`` defaults to the simulator's episode length (400). Deterministic: the maze has
    no noise, so the same policy gives the same rollouts.
    """
    sim = simulator if simulator is not None else BatchSimulator(n=n or 1)
    if n is not None and n != sim.n:
        sim = BatchSimulator(sim.layout, sim.config, n=n)
    horizon = int(steps if steps is not None else sim.config.episode_steps)
    if horizon < 1:
        raise InputError(f"steps must be >= 1, got {horizon}")
    obs_buf = np.empty((sim.n, horizon, sim.config.obs_dim), dtype=np.float32)
    act_buf = np.empty((sim.n, horizon, 2), dtype=np.float32)
    pose_buf = np.empty((sim.n, horizon, 3), dtype=np.float64)
    policy.reset(sim.n)
    obs = sim.reset()
    for t in _progress(range(horizon), desc="rollout", enabled=progress):
        # the simulator consumes exactly the float32 actions that are stored, so a stored
        # trajectory replays bit for bit from its actions
        action = np.asarray(policy.act(obs), dtype=np.float32)
        if action.shape != (sim.n, 2):
            raise InputError(f"policy.act returned shape {action.shape}, expected ({sim.n}, 2)")
        obs_buf[:, t] = obs
        act_buf[:, t] = action
        obs = sim.step(action)
        pose_buf[:, t] = sim.poses
    return Rollouts(obs_buf, act_buf, pose_buf, sim.layout.name)
