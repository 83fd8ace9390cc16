"""A native Gymnasium vector environment: ``num_envs`` robots stepped by ONE :class:`BatchSimulator`."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from langqd._core._types import BoolArray, Float32Array, Float64Array, FloatArray
from langqd._core._validate import is_int
from langqd.envs._maze_config import MazeConfig
from langqd.envs._maze_env import (
    RENDER_FPS,
    RENDER_MODES,
    check_render_mode,
    maze_action_space,
    maze_observation_space,
)
from langqd.envs._maze_layout import MazeLayout
from langqd.envs._render import render_layout
from langqd.envs._sim import BatchSimulator, check_actions
from langqd.errors import ConfigError, InputError

__all__ = ["SemanticMazeVectorEnv"]


class SemanticMazeVectorEnv(VectorEnv[Float32Array, Float32Array, npt.NDArray[Any]]):
    """``num_envs`` independent semantic-maze robots in one batched simulator (no Python loop over robots).

    Robot ``i`` behaves exactly like a :class:`SemanticMazeEnv` fed the actions ``actions[i]``,
    with Gymnasium's next-step autoreset (``metadata["autoreset_mode"]``): the ``step`` after a
    robot is truncated resets it, ignores its action and returns its reset observation with
    reward 0 and ``terminated = truncated = False``. ``info["pose"]`` is the (B, 3) world poses.

    Extra :meth:`reset` options: ``"pose"`` ((3,) or (B, 3) start poses) and Gymnasium's
    ``"reset_mask"`` ((B,) bool: reset only those robots, keep the others running).

    >>> envs = SemanticMazeVectorEnv(4)
    >>> obs, info = envs.reset(seed=0)
    >>> obs, rewards, terminated, truncated, info = envs.step(np.full((4, 2), 2.0, dtype=np.float32))
    >>> info["pose"].shape
    (4, 3)
    """

    metadata: dict[str, Any] = {  # noqa: RUF012
        "render_modes": list(RENDER_MODES),
        "render_fps": RENDER_FPS,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int,
        layout: MazeLayout | None = None,
        config: MazeConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        if not is_int(num_envs, numpy=True) or num_envs < 1:
            raise ConfigError(f"num_envs must be a positive integer (the number of robots), got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.render_mode = check_render_mode(render_mode)
        self._sim = BatchSimulator(layout, config, n=self.num_envs)
        cfg = self._sim.config
        self.single_observation_space = maze_observation_space(cfg)
        self.single_action_space = maze_action_space(cfg)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs: Float32Array = self._sim.reset()
        self._start_obs: Float32Array = self._obs[0].copy()  # every robot's observation at the layout's start
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset: BoolArray = np.zeros(self.num_envs, dtype=bool)
        self._probe: BatchSimulator | None = None  # observes arbitrary reset poses for a masked reset

    # -- properties ---------------------------------------------------------------------------
    @property
    def simulator(self) -> BatchSimulator:
        """The underlying :class:`BatchSimulator` of ``num_envs`` robots (read it, do not step it directly)."""
        return self._sim

    @property
    def layout(self) -> MazeLayout:
        """The maze layout shared by all robots."""
        return self._sim.layout

    @property
    def config(self) -> MazeConfig:
        """The robot, sensor and episode settings shared by all robots."""
        return self._sim.config

    @property
    def positions(self) -> Float64Array:
        """(B, 2) current positions in the world frame."""
        return self._sim.positions

    @property
    def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of the behaviour descriptor (the final world position)."""
        return self._sim.layout.bd_bounds

    @property
    def episode_steps(self) -> npt.NDArray[np.int64]:
        """(B,) steps taken by each robot in its current episode."""
        return self._steps.copy()

    # -- the Gymnasium API --------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Float32Array, dict[str, Any]]:
        """Reset every robot (or those of ``options["reset_mask"]``) to the start or ``options["pose"]``."""
        super().reset(seed=seed)
        opts = dict(options) if options else {}
        unknown = set(opts) - {"pose", "reset_mask"}
        if unknown:
            raise InputError(f"unknown reset options {sorted(unknown)}; allowed: 'pose' ((3,) or (B, 3)), 'reset_mask'")
        mask = self._reset_mask(opts.get("reset_mask"))
        poses = self._reset_poses(opts.get("pose"))
        if mask.all():
            self._obs = self._sim.reset(poses)
        else:
            self._reset_some(mask, poses)
        self._steps[mask] = 0
        self._autoreset[mask] = False
        return self._obs.copy(), self._info()

    def step(
        self, actions: FloatArray
    ) -> tuple[Float32Array, npt.NDArray[np.float64], BoolArray, BoolArray, dict[str, Any]]:
        """Step every robot with ``actions`` (B, 2); robots truncated at the previous step are reset instead."""
        act = check_actions(actions, self.num_envs)  # (B, 2) float64 copy; rejects NaN and inf
        resetting = self._autoreset
        act[resetting] = 0.0  # their actions are ignored, as in Gymnasium's next-step autoreset
        obs = self._sim.step(act)
        self._steps += 1
        if resetting.any():
            self._reset_some(resetting, None, stepped=obs)
            self._steps[resetting] = 0
        else:
            self._obs = obs
        truncated = self._steps >= self._sim.config.episode_steps
        terminated = np.zeros(self.num_envs, dtype=bool)
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated.copy(), self._info()

    def render(self) -> np.ndarray:  # type: ignore[override]
        """One (H, W, 3) uint8 picture of the maze with every robot drawn on it (not one frame per robot)."""
        if self.render_mode is None:
            raise ConfigError("this env was built with render_mode=None; pass render_mode='rgb_array' to render")
        lasers = self._obs[:, : self._sim.config.n_lasers]
        return render_layout(self._sim.layout, self._sim.poses, config=self._sim.config, lasers=lasers)

    # -- helpers ------------------------------------------------------------------------------
    def _info(self) -> dict[str, Any]:
        """Per-step info: the (B, 3) poses and Gymnasium's ``_pose`` availability mask."""
        return {"pose": self._sim.poses, "_pose": np.ones(self.num_envs, dtype=bool)}

    def _reset_mask(self, value: object) -> BoolArray:
        """Validate ``options["reset_mask"]``; ``None`` means every robot."""
        if value is None:
            return np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(value)
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
            raise InputError(
                f"options['reset_mask'] must be a ({self.num_envs},) bool array, got {mask.dtype} {mask.shape}"
            )
        if not mask.any():
            raise InputError("options['reset_mask'] selects no robot; set at least one entry to True")
        return mask

    def _reset_poses(self, value: object) -> Float64Array | None:
        """Validate ``options["pose"]`` into (B, 3) poses; ``None`` means the layout's start."""
        if value is None:
            return None
        pose = np.asarray(value, dtype=np.float64)
        if pose.shape == (3,):
            pose = np.broadcast_to(pose, (self.num_envs, 3)).copy()
        if pose.shape != (self.num_envs, 3):
            raise InputError(f"options['pose'] must have shape (3,) or ({self.num_envs}, 3), got {pose.shape}")
        return pose

    def _reset_some(self, mask: BoolArray, poses: Float64Array | None, stepped: Float32Array | None = None) -> None:
        """Reset the robots of ``mask`` in place, leaving the others' state (and observations) untouched."""
        sim = self._sim
        obs = (stepped if stepped is not None else self._obs).copy()
        if poses is None:
            start = sim.layout.start
            sim.set_poses(start.as_array(), mask)
            obs[mask] = self._start_obs
        else:
            if self._probe is None:
                self._probe = BatchSimulator(sim.layout, sim.config, n=self.num_envs)
            full = np.broadcast_to(sim.layout.start.as_array(), (self.num_envs, 3)).copy()
            full[mask] = poses[mask]
            probe_obs = self._probe.reset(full)
            sim.set_poses(self._probe.poses[mask], mask)
            obs[mask] = probe_obs[mask]
        sim.bumpers[mask] = False
        sim.ever_collided[mask] = False
        self._obs = obs

    def __repr__(self) -> str:
        return f"SemanticMazeVectorEnv(num_envs={self.num_envs}, layout={self._sim.layout.name!r})"
