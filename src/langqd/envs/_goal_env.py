"""The goal-conditioned form of the semantic maze: a gymnasium-robotics style goal env over :class:`SemanticMazeEnv`.

:class:`GoalMazeEnv` composes a :class:`SemanticMazeEnv` (same simulator, sensors, clip and
truncation) and adds a goal: a ``Dict`` observation with ``observation`` (the sensors),
``achieved_goal`` (the robot's position) and ``desired_goal`` (the goal), both in the world
frame; a vectorised :meth:`GoalMazeEnv.compute_reward` (sparse or dense) as hindsight relabelling
(HER) needs; the instruction text (``info["mission"]``, as BabyAI's ``mission``); and actions in
``[-1, 1]`` as an option.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any, Literal, cast

import numpy as np
import numpy.typing as npt
from gymnasium import Env, spaces

from langqd._core._types import BoolArray, Float32Array, Float64Array, FloatArray
from langqd._core._validate import is_number
from langqd.envs._generator import reachable_mask
from langqd.envs._maze_config import MazeConfig
from langqd.envs._maze_env import RENDER_FPS, RENDER_MODES, SemanticMazeEnv
from langqd.envs._maze_layout import MazeLayout
from langqd.errors import ConfigError, InputError, LangQDError

__all__ = ["GOAL_SUCCESS_FRACTION", "REWARD_TYPES", "GoalMazeEnv", "GoalObservation"]

GOAL_SUCCESS_FRACTION = 0.05
"""Default success radius as a fraction of the maze diagonal: 5 %, the evaluation's ``SUCCESS_RADIUS``.

``langqd.evaluate`` counts a rollout as reaching its target when it ends within 5 % of the
diagonal (42.4 world units in the paper's 600 x 600 maze); the goal env uses the same radius by
default so that its ``info["is_success"]`` and the evaluation agree.
"""

REWARD_TYPES: tuple[str, ...] = ("sparse", "dense")
"""``"sparse"``: 0 within the success radius, else -1; ``"dense"``: minus the distance to the goal."""

GoalObservation = dict[str, npt.NDArray[Any]]
"""A goal env observation: ``{"observation": (D,) float32, "achieved_goal": (2,), "desired_goal": (2,)}`` (float64)."""

_RESET_OPTIONS = ("goal", "mission", "pose")
_DRAWS_PER_TRY = 64  # candidate goals drawn at once by the rejection sampler
_TRIES = 100  # then give up: the reachable space is (almost) all within the success radius of the robot
_NEAR_FRACTION = 0.15  # "near" an object: 30 annotation units of 200, the annotator's default radius
_GOAL_RGB = np.array([220, 20, 60], dtype=np.uint8)


@functools.lru_cache(maxsize=16)
def _reachable_cells(layout: MazeLayout, robot_radius: float) -> tuple[Float64Array, float]:
    """World centres (M, 2) of the cells a robot of ``robot_radius`` can reach from the start, and the cell side.

    Cached per (layout, radius): layouts are immutable, so every env of one maze shares the grid.
    """
    resolution = 1.0 / layout.scale  # one annotation unit: 3 world units in the paper's maze
    rows, cols = np.nonzero(reachable_mask(layout, robot_radius, resolution))
    centres = np.stack([(cols + 0.5) * resolution, (rows + 0.5) * resolution], axis=-1).astype(np.float64)
    centres.setflags(write=False)
    return centres, resolution


def _as_goal(value: Any, layout: MazeLayout, error: type[LangQDError], where: str) -> Float64Array:
    """``value`` as a (2,) float64 world point inside the maze and outside every wall, or ``error``."""
    try:
        goal = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{where} must be two numbers [x, y] in the world frame, got {value!r}") from None
    if goal.shape != (2,) or not np.all(np.isfinite(goal)):
        raise error(f"{where} must be a finite [x, y] in the world frame (shape (2,)), got {value!r}")
    size = layout.world_size
    if np.any(goal < 0.0) or np.any(goal > size):
        raise error(f"{where} {goal.tolist()} lies outside the maze: x and y must be in [0, {size:g}] (world frame)")
    if bool(layout.point_in_wall(goal)):
        raise error(f"{where} {goal.tolist()} lies inside a wall; pick a free point (world frame, y down)")
    goal.setflags(write=False)
    return goal


def _as_mission(value: Any, error: type[LangQDError], where: str) -> str:
    """``value`` as a non-empty instruction string, or ``error``."""
    if not isinstance(value, str) or not value.strip():
        raise error(f"{where} must be a non-empty instruction string such as 'Go to the sofa.', got {value!r}")
    return value


class GoalMazeEnv(Env[GoalObservation, Float32Array]):
    """The semantic maze as a goal-conditioned env (gymnasium-robotics' ``GoalEnv`` interface), with a mission text.

    It wraps a :class:`SemanticMazeEnv` (its simulator, sensors, action clip and truncation after
    ``config.episode_steps`` steps are reused as they are) and adds a goal, in the world frame
    (600 x 600, y down, as poses and BDs):

    * observations are ``{"observation": sensors (as the base env), "achieved_goal": the robot's
      (x, y), "desired_goal": the goal (x, y)}``; the two goals are float64;
    * the reward is :meth:`compute_reward`: ``reward_type="sparse"`` gives 0 when the robot is within
      ``distance_threshold`` of the goal and -1 otherwise, ``"dense"`` minus the distance;
    * ``distance_threshold`` defaults to 5 % of the layout's diagonal (:data:`GOAL_SUCCESS_FRACTION`,
      42.4 in the paper's maze), the success radius of ``langqd.evaluate``;
    * with ``terminate_on_success=True`` an episode terminates on reaching the goal; by default it
      never terminates (the robot should also stay there) and is truncated as the base env;
    * ``info`` holds ``"pose"`` (``[x, y, theta]``), ``"mission"`` (the instruction text, as BabyAI's
      ``mission``), ``"is_success"`` and ``"distance"``. The mission is in ``info``, not in the
      observation, so that the observation stays a ``Dict`` of ``Box`` es every RL library batches;
    * ``action_space`` is the base env's ``Box(-4, 4)`` wheel speeds, or ``Box(-1, 1)`` scaled to
      ``config.max_wheel_speed`` with ``normalize_actions=True``.

    The goal of an episode is ``reset(options={"goal": (x, y)})``, else the constructor's ``goal``,
    else a point drawn uniformly from the space a robot can reach from the layout's start (cells of
    :func:`reachable_mask` with the robot's radius clear of every wall), farther than
    ``distance_threshold`` from the robot: the draw comes from :attr:`np_random`, so the same
    ``reset(seed=...)`` gives the same goal. The mission is ``options["mission"]``, else the
    constructor's ``mission``, else :meth:`default_mission` of the goal. ``options["pose"]``
    starts the robot elsewhere, as in the base env.

    >>> env = GoalMazeEnv(goal=(500.0, 100.0), mission="Go to the sofa.")
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs), info["mission"]
    (['achieved_goal', 'desired_goal', 'observation'], 'Go to the sofa.')
    >>> float(env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
    -1.0
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": RENDER_FPS}  # noqa: RUF012

    def __init__(
        self,
        layout: MazeLayout | None = None,
        config: MazeConfig | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        *,
        mission: str | None = None,
        goal: FloatArray | tuple[float, float] | list[float] | None = None,
        reward_type: Literal["sparse", "dense"] = "sparse",
        distance_threshold: float | None = None,
        terminate_on_success: bool = False,
        normalize_actions: bool = False,
    ) -> None:
        self._env = SemanticMazeEnv(layout, config, render_mode)
        self.render_mode = self._env.render_mode
        layout_ = self._env.layout
        if reward_type not in REWARD_TYPES:
            raise ConfigError(f"reward_type must be one of {list(REWARD_TYPES)}, got {reward_type!r}")
        self._reward_type = reward_type
        if distance_threshold is None:
            threshold = GOAL_SUCCESS_FRACTION * layout_.diagonal
        elif isinstance(distance_threshold, bool) or not is_number(distance_threshold, numpy=True):
            raise ConfigError(f"distance_threshold must be a positive number (world units), got {distance_threshold!r}")
        else:
            threshold = float(distance_threshold)
        if not (math.isfinite(threshold) and threshold > 0.0):
            raise ConfigError(f"distance_threshold must be a positive finite number of world units, got {threshold!r}")
        self._threshold = threshold
        for name, flag in (("terminate_on_success", terminate_on_success), ("normalize_actions", normalize_actions)):
            if not isinstance(flag, bool | np.bool_):
                raise ConfigError(f"{name} must be True or False, got {flag!r}")
        self._terminate_on_success = bool(terminate_on_success)
        self._normalize_actions = bool(normalize_actions)
        self._mission = None if mission is None else _as_mission(mission, ConfigError, "mission")
        self._fixed_goal = None if goal is None else _as_goal(goal, layout_, ConfigError, "goal")
        self._cells, self._cell_size = _reachable_cells(layout_, float(self._env.config.robot_radius))

        sensors = self._env.observation_space
        size = float(layout_.world_size)
        position = spaces.Box(low=0.0, high=size, shape=(2,), dtype=np.float64)
        goal_space = spaces.Dict({"observation": sensors, "achieved_goal": position, "desired_goal": position})
        # gymnasium types Dict as a space of dict[str, Space]; its elements are dicts of arrays
        self.observation_space = cast("spaces.Space[GoalObservation]", goal_space)
        if self._normalize_actions:
            self.action_space = spaces.Box(low=np.float32(-1.0), high=np.float32(1.0), shape=(2,))
            self._action_scale = float(self._env.config.max_wheel_speed)
        else:
            self.action_space = self._env.action_space
            self._action_scale = 1.0
        self._goal: Float64Array | None = None
        self._episode_mission = self._mission or ""

    # -- properties ---------------------------------------------------------------------------
    @property
    def maze_env(self) -> SemanticMazeEnv:
        """The wrapped :class:`SemanticMazeEnv` (read it, do not step it directly)."""
        return self._env

    @property
    def layout(self) -> MazeLayout:
        """The maze layout (walls, start, tiles, objects)."""
        return self._env.layout

    @property
    def config(self) -> MazeConfig:
        """The robot, sensor and episode settings."""
        return self._env.config

    @property
    def position(self) -> Float64Array:
        """Current (2,) position in the world frame: the ``achieved_goal``."""
        return self._env.position

    @property
    def pose(self) -> Float64Array:
        """Current (3,) pose ``[x, y, theta]`` in the world frame."""
        return self._env.pose

    @property
    def goal(self) -> Float64Array | None:
        """The episode's (2,) ``desired_goal`` in the world frame (None before the first reset)."""
        return None if self._goal is None else self._goal.copy()

    @property
    def mission(self) -> str:
        """The episode's instruction text (``info["mission"]``; empty before the first reset without one)."""
        return self._episode_mission

    @property
    def reward_type(self) -> str:
        """``"sparse"`` or ``"dense"`` (see :meth:`compute_reward`)."""
        return self._reward_type

    @property
    def distance_threshold(self) -> float:
        """Success radius in world units (default 5 % of the layout's diagonal)."""
        return self._threshold

    @property
    def terminate_on_success(self) -> bool:
        """Whether an episode terminates when the robot reaches the goal."""
        return self._terminate_on_success

    @property
    def normalize_actions(self) -> bool:
        """Whether actions are in ``[-1, 1]`` (scaled to ``config.max_wheel_speed``) rather than raw wheel speeds."""
        return self._normalize_actions

    # -- goals --------------------------------------------------------------------------------
    def _distance(self, achieved_goal: npt.ArrayLike, desired_goal: npt.ArrayLike) -> Float64Array:
        """Euclidean distances between (..., 2) goals, broadcast; InputError on other shapes."""
        try:
            a = np.asarray(achieved_goal, dtype=np.float64)
            b = np.asarray(desired_goal, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError("achieved_goal and desired_goal must be arrays of [x, y] points (..., 2)") from None
        if a.ndim == 0 or b.ndim == 0 or a.shape[-1] != 2 or b.shape[-1] != 2:
            raise InputError(
                f"achieved_goal and desired_goal must end in an axis of 2 ([x, y]), got shapes {a.shape} and {b.shape}"
            )
        try:
            shape = np.broadcast_shapes(a.shape, b.shape)
        except ValueError:
            raise InputError(
                f"achieved_goal {a.shape} and desired_goal {b.shape} do not broadcast: give (2,) or (B, 2) goals"
            ) from None
        diff = np.broadcast_to(a, shape) - np.broadcast_to(b, shape)
        distance: Float64Array = np.sqrt(np.sum(diff * diff, axis=-1))
        return distance

    def compute_reward(self, achieved_goal: npt.ArrayLike, desired_goal: npt.ArrayLike, info: Any = None) -> Any:
        """The reward for reaching ``achieved_goal`` when ``desired_goal`` was asked, vectorised (as HER needs).

        ``achieved_goal`` and ``desired_goal`` are (2,) or (B, 2) world points (broadcast);
        ``info`` is accepted for the ``GoalEnv`` signature and ignored. Sparse: 0.0 within
        :attr:`distance_threshold` (``<=``), else -1.0; dense: minus the Euclidean distance.
        Returns a float64 NumPy scalar for one pair and a (B,) array for a batch, so
        ``env.step``'s reward always equals ``compute_reward(obs["achieved_goal"], obs["desired_goal"], info)``.
        """
        distance = self._distance(achieved_goal, desired_goal)
        if self._reward_type == "sparse":
            reward = np.where(distance <= self._threshold, 0.0, -1.0)
        else:
            reward = -distance
        return reward[()]

    def compute_terminated(self, achieved_goal: npt.ArrayLike, desired_goal: npt.ArrayLike, info: Any = None) -> Any:
        """Whether the goal is reached (within :attr:`distance_threshold`) and that ends the episode; vectorised."""
        success = self._distance(achieved_goal, desired_goal) <= self._threshold
        return (success & self._terminate_on_success)[()]

    def compute_truncated(self, achieved_goal: npt.ArrayLike, desired_goal: npt.ArrayLike, info: Any = None) -> Any:
        """Always False, vectorised: truncation depends on the episode length only, never on the goals."""
        return np.zeros(self._distance(achieved_goal, desired_goal).shape, dtype=bool)[()]

    def default_mission(self, goal: npt.ArrayLike) -> str:
        """The instruction used when none is given: the tile under ``goal`` (world frame), and a nearby object.

        ``"Go to the blue tile, near the sofa."`` when an object lies within 15 % of the annotation
        frame's side of the goal (30 units of the paper's 200: the annotator's "near" radius),
        else ``"Go to the blue tile."``. Plain words of the descriptions' vocabulary, so a
        language-conditioned policy reads it like a description.
        """
        layout = self._env.layout
        point = np.asarray(goal, dtype=np.float64).reshape(2)
        mission = f"Go to the {layout.tile_at(point)} tile"
        if layout.objects:
            distances = np.linalg.norm(layout.object_positions - point, axis=-1)
            nearest = int(np.argmin(distances))
            if distances[nearest] <= _NEAR_FRACTION * layout.world_size:
                return f"{mission}, near the {layout.objects[nearest].name}."
        return f"{mission}."

    def _sample_goal(self, robot: Float64Array) -> Float64Array:
        """A uniform reachable point farther than the success radius from ``robot``, from :attr:`np_random`."""
        layout = self._env.layout
        radius = float(self._env.config.robot_radius)
        half = self._cell_size / 2.0
        for _ in range(_TRIES):
            index = self.np_random.integers(self._cells.shape[0], size=_DRAWS_PER_TRY)
            points = self._cells[index] + self.np_random.uniform(-half, half, size=(_DRAWS_PER_TRY, 2))
            ok: BoolArray = ~layout.disc_overlaps_wall(points, radius)
            ok &= np.linalg.norm(points - robot, axis=-1) > self._threshold
            if ok.any():
                goal: Float64Array = points[int(np.argmax(ok))]
                goal.setflags(write=False)
                return goal
        raise InputError(
            f"found no reachable goal farther than distance_threshold={self._threshold:g} from the robot at "
            f"{robot.tolist()}; pass a goal (reset(options={{'goal': (x, y)}})) or a smaller distance_threshold"
        )

    # -- the Gymnasium API --------------------------------------------------------------------
    def _observation(self, sensors: Float32Array) -> GoalObservation:
        assert self._goal is not None
        return {"observation": sensors, "achieved_goal": self._env.position, "desired_goal": self._goal.copy()}

    def _info(self, pose: Float64Array, distance: float) -> dict[str, Any]:
        return {
            "pose": pose,
            "mission": self._episode_mission,
            "is_success": bool(distance <= self._threshold),
            "distance": distance,
        }

    def reset(
        self,
        *,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[GoalObservation, dict[str, Any]]:
        """Start an episode: ``options`` may hold ``"goal"`` (x, y), ``"mission"`` (str) and ``"pose"`` [x, y, theta].

        Without a goal (here or at construction) one is drawn from :attr:`np_random` (seeded by
        ``seed``); without a mission the constructor's is used, else :meth:`default_mission`.
        """
        super().reset(seed=seed)
        options = dict(options) if options else {}
        unknown = set(options) - set(_RESET_OPTIONS)
        if unknown:
            raise InputError(f"unknown reset options {sorted(unknown)}; the options are {list(_RESET_OPTIONS)}")
        goal = None if options.get("goal") is None else _as_goal(options["goal"], self.layout, InputError, "goal")
        mission = options.get("mission")
        if mission is not None:
            mission = _as_mission(mission, InputError, "options['mission']")
        base_options = {"pose": options["pose"]} if options.get("pose") is not None else None
        sensors, info = self._env.reset(seed=seed, options=base_options)
        if goal is None:
            goal = self._fixed_goal if self._fixed_goal is not None else self._sample_goal(self._env.position)
        self._goal = goal
        self._episode_mission = mission if mission is not None else self._mission or self.default_mission(goal)
        distance = float(self._distance(self._env.position, goal))
        return self._observation(sensors), self._info(info["pose"], distance)

    def step(self, action: FloatArray) -> tuple[GoalObservation, float, bool, bool, dict[str, Any]]:
        """Apply one ``[v_left, v_right]`` command (in ``[-1, 1]`` with ``normalize_actions``); reward from the goal."""
        if self._goal is None:
            raise InputError("call reset() before step(): the episode's goal is set by reset")
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (2,):
            raise InputError(f"action must have shape (2,) = [v_left, v_right], got shape {act.shape}")
        sensors, _, _, truncated, info = self._env.step(act * self._action_scale)
        position = self._env.position
        reward = float(self.compute_reward(position, self._goal))
        distance = float(self._distance(position, self._goal))
        terminated = self._terminate_on_success and distance <= self._threshold
        return self._observation(sensors), reward, bool(terminated), bool(truncated), self._info(info["pose"], distance)

    def render(self) -> np.ndarray:
        """The base env's (H, W, 3) uint8 picture, with the goal and its success circle drawn in red."""
        img = self._env.render()
        if self._goal is None:
            return img
        scale = img.shape[1] / self._env.layout.world_size
        cx, cy = self._goal * scale
        r = self._threshold * scale
        rows, cols = np.ogrid[: img.shape[0], : img.shape[1]]
        d = np.sqrt((cols + 0.5 - cx) ** 2 + (rows + 0.5 - cy) ** 2)
        img[(np.abs(d - r) <= 1.0) | (d <= max(3.0, 4.0 * scale))] = _GOAL_RGB
        return img

    def close(self) -> None:
        """Close the wrapped env."""
        self._env.close()

    def __repr__(self) -> str:
        return (
            f"GoalMazeEnv(layout={self.layout.name!r}, reward_type={self._reward_type!r}, "
            f"distance_threshold={self._threshold:g}, terminate_on_success={self._terminate_on_success}, "
            f"normalize_actions={self._normalize_actions})"
        )
