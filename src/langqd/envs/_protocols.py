"""Extension points of ``langqd.envs``: what a semantic layout, a semantic environment and a policy must offer.

:class:`SemanticLayout` (with its :class:`SemanticTiles`) is what every stage after the
simulator reads; :class:`SemanticEnv` is what the QD search drives. All three are
runtime-checkable structural protocols with read-only properties, so frozen dataclasses
(like :class:`MazeLayout` and :class:`TileGrid`) and Gymnasium envs conform without
inheriting. :class:`Policy` is anything :func:`~langqd.envs.rollout` can drive.
:func:`check_semantic_env` tests the behaviour that ``isinstance`` cannot.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, SupportsFloat, runtime_checkable

import numpy as np
from gymnasium import spaces

from langqd._core._types import FloatArray
from langqd.envs._maze_layout import SemanticObject

__all__ = ["Policy", "SemanticEnv", "SemanticLayout", "SemanticTiles"]


@runtime_checkable
class SemanticTiles(Protocol):
    """Coloured floor tiles over part of the world frame: a colour grid, its palette and bounds.

    :class:`TileGrid` is the reference implementation. ``colors[r][c]`` has row 0 the
    **northern** row (the top, smallest y: the world frame's y points down); ``bounds =
    (x_min, y_min, x_max, y_max)`` is the world-frame box the grid covers (points outside take
    the nearest tile).
    """

    @property
    def colors(self) -> Sequence[Sequence[str]]:
        """The colour names, row 0 the northern row, each row listed from west to east."""
        ...

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the grid in the world frame."""
        ...

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the grid."""
        ...

    @property
    def palette(self) -> tuple[str, ...]:
        """The distinct colours, in reading order."""
        ...

    def index_at(self, points: FloatArray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices (each of shape ``(...)``) of the tiles under world-frame ``points`` (..., 2)."""
        ...

    def tile_at(self, point: Sequence[float] | FloatArray) -> str:
        """Colour of the tile under one world-frame point."""
        ...


@runtime_checkable
class SemanticLayout(Protocol):
    """A maze whose places have names: objects, floor tiles, sizes, bounds and the two coordinate frames.

    Everything after the simulator (annotators, describers, prompts, validators, judges,
    coverage) reads a layout through these members only, so any object that has them can
    be annotated, described and judged; walls are the simulator's business
    (:class:`MazeLayout` adds them). :func:`check_semantic_env` checks the behaviour that
    ``isinstance`` cannot: sizes, frames, tiles under the objects, unique names.
    """

    @property
    def name(self) -> str:
        """A name identifying the layout (recorded with every trajectory and annotation)."""
        ...

    @property
    def objects(self) -> Sequence[SemanticObject]:
        """The named objects, positions in the world frame; names are unique."""
        ...

    @property
    def tiles(self) -> SemanticTiles:
        """The coloured floor tiles (colour grid, palette, bounds)."""
        ...

    @property
    def world_size(self) -> float:
        """Side of the world-frame square (600 for the paper's maze)."""
        ...

    @property
    def annotation_size(self) -> float:
        """Side of the annotation-frame square (200 for the paper's maze)."""
        ...

    @property
    def diagonal(self) -> float:
        """Length of the maze diagonal in world units."""
        ...

    @property
    def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper (2,) bounds of the behaviour descriptor (the final world position)."""
        ...

    def tile_at(self, point: Sequence[float] | FloatArray) -> str:
        """Colour name of the floor tile under one world-frame point."""
        ...

    def object_named(self, name: str) -> SemanticObject:
        """The object called ``name`` or having it as an alias; ``KeyError`` when there is none."""
        ...

    def to_annotation_frame(self, points: FloatArray) -> FloatArray:
        """World-frame points (..., 2) -> annotation frame (origin bottom-left, y up)."""
        ...

    def from_annotation_frame(self, points: FloatArray) -> FloatArray:
        """Annotation-frame points (..., 2) -> world frame; the inverse of :meth:`to_annotation_frame`."""
        ...


@runtime_checkable
class SemanticEnv(Protocol):
    """A Gymnasium-style environment whose robot lives in a :class:`SemanticLayout`.

    Besides ``reset``/``step`` it exposes the robot's world ``position`` (the behaviour
    descriptor at the end of an episode), the ``layout`` and the descriptor's ``bd_bounds``.
    Its ``info`` dicts must carry ``"pose"``: the (3,) world pose ``[x, y, theta]``.
    """

    @property
    def observation_space(self) -> spaces.Space[Any]:
        """Space of one observation."""
        ...

    @property
    def action_space(self) -> spaces.Space[Any]:
        """Space of one action."""
        ...

    @property
    def position(self) -> FloatArray:
        """Current (2,) robot position in the world frame."""
        ...

    @property
    def layout(self) -> SemanticLayout:
        """The semantic layout the robot moves in."""
        ...

    @property
    def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds (each (2,)) of the behaviour descriptor, i.e. of the world positions."""
        ...

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Start an episode; returns ``(observation, info)`` with ``info["pose"]``."""
        ...

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Advance one step; returns ``(observation, reward, terminated, truncated, info)``."""
        ...


@runtime_checkable
class Policy(Protocol):
    """Anything :func:`rollout` can drive: maps a batch of observations to wheel commands.

    ``reset(n)`` is called once before an episode of ``n`` robots; ``act`` receives the
    (n, obs_dim) observations and returns (n, 2) ``[v_left, v_right]`` actions.
    """

    def reset(self, n: int) -> None:
        """Prepare for an episode of ``n`` robots (clear any recurrent state)."""
        ...

    def act(self, observations: FloatArray) -> FloatArray:
        """Return (n, 2) wheel displacements for (n, obs_dim) observations."""
        ...
