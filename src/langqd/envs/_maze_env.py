"""The single-robot Gymnasium environment of the semantic maze, a thin shell over :class:`BatchSimulator`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import Env, spaces
from pydantic import ValidationError

from langqd._core._types import Float32Array, Float64Array, FloatArray
from langqd.envs._layout_file import layout_from_json
from langqd.envs._maze_config import MazeConfig
from langqd.envs._maze_layout import MazeLayout
from langqd.envs._render import render_layout
from langqd.envs._sim import BatchSimulator
from langqd.errors import ConfigError, InputError

__all__ = ["RENDER_FPS", "RENDER_MODES", "SemanticMazeEnv", "maze_action_space", "maze_observation_space"]

RENDER_MODES: tuple[str, ...] = ("rgb_array",)
"""Render modes both maze environments support (``None`` means no rendering)."""

RENDER_FPS = 30
"""Frames per second declared in the environments' metadata (for video recorders)."""


def maze_observation_space(config: MazeConfig) -> spaces.Box[np.float32]:
    """Observation space of one robot: the lasers in ``[0, laser_range]``, then the two bumpers in ``{0, 1}``."""
    high = np.array([config.laser_range] * config.n_lasers + [1.0, 1.0], dtype=np.float32)
    return spaces.Box(low=np.zeros_like(high), high=high)  # float32, Box's default dtype


def maze_action_space(config: MazeConfig) -> spaces.Box[np.float32]:
    """Action space of one robot: ``[v_left, v_right]`` wheel displacements in ``+-max_wheel_speed``.

    Not normalised to [-1, 1] on purpose: the paper's policies output raw wheel speeds.
    """
    v = np.float32(config.max_wheel_speed)
    return spaces.Box(low=-v, high=v, shape=(2,))  # float32, Box's default dtype


def check_render_mode(render_mode: str | None) -> str | None:
    """Validate a render mode against :data:`RENDER_MODES`; returns it unchanged."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ConfigError(f"render_mode must be None or one of {list(RENDER_MODES)}, got {render_mode!r}")
    return render_mode


def _maze_config(config: MazeConfig | Mapping[str, Any] | None) -> MazeConfig | None:
    """``config`` as a :class:`MazeConfig`, a mapping of its fields validated as one.

    A mapping is what JSON kwargs of ``gymnasium.make`` (and a Minari dataset's ``env_spec``)
    can hold, so the env can be rebuilt from plain data.
    """
    if config is None or isinstance(config, MazeConfig):
        return config
    if not isinstance(config, Mapping):
        raise ConfigError(f"config must be a MazeConfig or a mapping of its fields, got {type(config).__name__}")
    try:
        return MazeConfig.model_validate(dict(config))
    except ValidationError as exc:
        raise ConfigError(f"invalid maze config: {exc}") from None


def _maze_layout(layout: MazeLayout | Mapping[str, Any] | None) -> MazeLayout | None:
    """``layout`` as a :class:`MazeLayout`: a mapping is read as a layout file's JSON (:func:`layout_to_json`).

    Like ``config``, a layout must be plain data to travel in the JSON kwargs of an ``EnvSpec``
    (a Minari dataset's ``env_spec``): ``gymnasium.make(SEMANTIC_MAZE_ID, layout=layout_to_json(l))``
    builds the maze of ``l``, checked as a layout file is (a bad one raises :class:`LayoutError`).
    """
    if not isinstance(layout, Mapping):
        return layout  # a MazeLayout, None (the paper's maze) or anything else: the simulator's to judge, as before
    return layout_from_json(dict(layout), source="layout")


class SemanticMazeEnv(Env[Float32Array, Float32Array]):
    """One differential-drive robot in a semantic maze, with the Gymnasium API.

    Observations are ``[lasers..., left_bumper, right_bumper]`` (float32), actions the wheel
    displacements ``[v_left, v_right]``. The reward is always 0.0: quality-diversity search
    uses the behaviour descriptor (the final position, ``info["pose"][:2]``), not a reward.
    Episodes never terminate and are truncated after ``config.episode_steps`` steps.
    ``info["pose"]`` is the world pose ``[x, y, theta]`` (y down) after the reset or step.
    The dynamics are deterministic; ``reset(seed=...)`` still seeds :attr:`np_random`.
    ``layout`` and ``config`` may also be plain data (a layout file's JSON, :func:`layout_to_json`,
    and a mapping of :class:`MazeConfig` fields), what the JSON kwargs of an ``EnvSpec`` hold.

    >>> env = SemanticMazeEnv()
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(np.array([2.0, 2.0], dtype=np.float32))
    >>> info["pose"].shape
    (3,)
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": RENDER_FPS}  # noqa: RUF012

    def __init__(
        self,
        layout: MazeLayout | Mapping[str, Any] | None = None,
        config: MazeConfig | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = check_render_mode(render_mode)
        self._sim = BatchSimulator(_maze_layout(layout), _maze_config(config), n=1)
        self.observation_space = maze_observation_space(self._sim.config)
        self.action_space = maze_action_space(self._sim.config)
        self._last_obs: Float32Array = self._sim.reset()

    # -- properties ---------------------------------------------------------------------------
    @property
    def simulator(self) -> BatchSimulator:
        """The underlying one-robot :class:`BatchSimulator` (read its state, do not step it directly)."""
        return self._sim

    @property
    def layout(self) -> MazeLayout:
        """The maze layout (walls, start, tiles, objects)."""
        return self._sim.layout

    @property
    def config(self) -> MazeConfig:
        """The robot, sensor and episode settings."""
        return self._sim.config

    @property
    def position(self) -> Float64Array:
        """Current (2,) position in the world frame."""
        return np.array([self._sim.x[0], self._sim.y[0]], dtype=np.float64)

    @property
    def pose(self) -> Float64Array:
        """Current (3,) pose ``[x, y, theta]`` in the world frame."""
        pose: Float64Array = self._sim.poses[0]
        return pose

    @property
    def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of the behaviour descriptor (the final world position)."""
        return self._sim.layout.bd_bounds

    # -- the Gymnasium API --------------------------------------------------------------------
    def reset(
        self,
        *,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[Float32Array, dict[str, Any]]:
        """Put the robot at the layout's start, or at ``options["pose"] = [x, y, theta]`` (world frame)."""
        super().reset(seed=seed)
        poses = None
        if options:
            unknown = set(options) - {"pose"}
            if unknown:
                raise InputError(f"unknown reset options {sorted(unknown)}; the only option is 'pose': [x, y, theta]")
            pose = np.asarray(options["pose"], dtype=np.float64)
            if pose.shape != (3,):
                raise InputError(f"options['pose'] must be [x, y, theta] (shape (3,)), got shape {pose.shape}")
            poses = pose.reshape(1, 3)
        obs = self._sim.reset(poses)
        self._last_obs = obs
        return obs[0].copy(), {"pose": self._sim.poses[0]}

    def step(self, action: FloatArray) -> tuple[Float32Array, float, bool, bool, dict[str, Any]]:
        """Apply one ``[v_left, v_right]`` command (clipped to the action space); reward is always 0.0."""
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (2,):
            raise InputError(f"action must have shape (2,) = [v_left, v_right], got shape {act.shape}")
        obs = self._sim.step(act.reshape(1, 2))  # check_actions rejects NaN and inf
        self._last_obs = obs
        truncated = self._sim.steps >= self._sim.config.episode_steps
        return obs[0].copy(), 0.0, False, bool(truncated), {"pose": self._sim.poses[0]}

    def render(self) -> np.ndarray:
        """An (H, W, 3) uint8 picture of the maze with the robot and its laser rays."""
        if self.render_mode is None:
            raise ConfigError("this env was built with render_mode=None; pass render_mode='rgb_array' to render")
        lasers = self._last_obs[:, : self._sim.config.n_lasers]
        return render_layout(self._sim.layout, self._sim.poses, config=self._sim.config, lasers=lasers)

    def __repr__(self) -> str:
        return f"SemanticMazeEnv(layout={self._sim.layout.name!r}, episode_steps={self._sim.config.episode_steps})"
