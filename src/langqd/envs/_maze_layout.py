"""Maze layouts as data: walls, start pose, coloured floor tiles and semantic objects.

Every position a user gives or reads is in the **world frame** of the simulator: a
``world_size`` square (600 for the paper's maze), x to the right, **y pointing down** (image
rows; "north" is up, towards y = 0), headings measured from +x towards +y, as in the original
libfastsim simulator. Walls, the start, tiles, objects, targets, behaviour descriptors, plans
and figures all use it, so ``layout.position_of("sofa")`` can be passed as a target as it is.

The **annotation frame** (an ``annotation_size`` square, 200; origin bottom-left, x east, y
north) is what annotators, describers and judges write into their texts and records, as the
paper's prompts do; :meth:`MazeLayout.to_annotation_frame` and
:meth:`MazeLayout.from_annotation_frame` convert, and only :mod:`langqd.annotate` and the
stages reading its records need them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from langqd._core._types import BoolArray, FloatArray
from langqd.errors import LayoutError

__all__ = [
    "PAPER_OBJECTS",
    "PAPER_TILE_COLORS",
    "PAPER_WALLS",
    "MazeLayout",
    "Pose",
    "SemanticObject",
    "TileGrid",
    "layout_or_paper",
    "paper_layout",
]


@dataclass(frozen=True, slots=True)
class Pose:
    """A robot pose in the world frame: position (x, y) and heading ``theta`` in radians.

    The heading is measured from +x (east) towards +y (south, since y points down): 0 faces
    east, ``pi / 2`` south, ``-pi / 2`` north. :meth:`from_degrees` takes degrees.
    """

    x: float
    y: float
    theta: float

    @classmethod
    def from_degrees(cls, x: float, y: float, degrees: float) -> Pose:
        """A pose with its heading in degrees (0 east, 90 south, -90 or 270 north; y points down)."""
        return cls(float(x), float(y), math.radians(float(degrees)))

    @property
    def degrees(self) -> float:
        """The heading in degrees, measured as ``theta`` (from +x towards +y)."""
        return math.degrees(self.theta)

    def as_array(self) -> FloatArray:
        """The pose as a float64 array ``[x, y, theta]``."""
        return np.array([self.x, self.y, self.theta], dtype=np.float64)


@dataclass(frozen=True, slots=True)
class SemanticObject:
    """A named household object at ``position`` (x, y) in the world frame (not an obstacle)."""

    name: str
    position: tuple[float, float]
    aliases: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.name or not self.name.strip():
            raise LayoutError("a SemanticObject needs a non-empty name")
        if len(self.position) != 2 or not all(math.isfinite(float(v)) for v in self.position):
            raise LayoutError(f"object {self.name!r}: position must be two finite numbers, got {self.position!r}")
        object.__setattr__(self, "position", (float(self.position[0]), float(self.position[1])))


@dataclass(frozen=True, slots=True)
class TileGrid:
    """Coloured floor tiles: ``colors[r][c]`` with row 0 the **northern** (top, smallest y) row.

    The grid covers ``bounds = (x_min, y_min, x_max, y_max)`` of the world frame (y down, so
    row 0 starts at ``y_min``); points outside it (the border wall) take the nearest tile.
    """

    colors: tuple[tuple[str, ...], ...]
    bounds: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        if not self.colors or not self.colors[0]:
            raise LayoutError("a TileGrid needs at least one row and one column of colours")
        width = len(self.colors[0])
        if any(len(row) != width for row in self.colors):
            raise LayoutError("every TileGrid row must have the same number of colours")
        x0, y0, x1, y1 = (float(v) for v in self.bounds)
        if not (x1 > x0 and y1 > y0):
            raise LayoutError(f"TileGrid bounds must satisfy x_min < x_max and y_min < y_max, got {self.bounds}")
        object.__setattr__(self, "colors", tuple(tuple(row) for row in self.colors))
        object.__setattr__(self, "bounds", (x0, y0, x1, y1))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        return len(self.colors), len(self.colors[0])

    @property
    def palette(self) -> tuple[str, ...]:
        """The distinct colours, in reading order."""
        seen: dict[str, None] = {}
        for row in self.colors:
            for color in row:
                seen.setdefault(color, None)
        return tuple(seen)

    def index_at(self, points: FloatArray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of the tiles under world-frame ``points`` (..., 2)."""
        pts = np.asarray(points, dtype=np.float64)
        rows, cols = self.shape
        x0, y0, x1, y1 = self.bounds
        col = np.floor((pts[..., 0] - x0) / (x1 - x0) * cols).astype(np.int64)
        row = np.floor((pts[..., 1] - y0) / (y1 - y0) * rows).astype(np.int64)
        return np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)

    def centre_of(self, row: int, col: int) -> tuple[float, float]:
        """The world-frame centre of tile ``(row, col)``."""
        rows, cols = self.shape
        x0, y0, x1, y1 = self.bounds
        return x0 + (col + 0.5) * (x1 - x0) / cols, y0 + (row + 0.5) * (y1 - y0) / rows

    def tile_at(self, point: Sequence[float] | FloatArray) -> str:
        """Colour of the tile under one world-frame point."""
        row, col = self.index_at(np.asarray(point, dtype=np.float64).reshape(2))
        return self.colors[int(row)][int(col)]


def _points_in_walls(walls: FloatArray, points: FloatArray) -> BoolArray:
    """Whether world points (..., 2) lie inside (or on the edge of) any of the ``(W, 4)`` wall rectangles."""
    pts = np.asarray(points, dtype=np.float64)[..., None, :]
    w = walls
    inside = (pts[..., 0] >= w[:, 0]) & (pts[..., 0] <= w[:, 2]) & (pts[..., 1] >= w[:, 1]) & (pts[..., 1] <= w[:, 3])
    return np.asarray(inside.any(axis=-1))


def _annotation_to_world(points: FloatArray, world_size: float, annotation_size: float) -> FloatArray:
    """Annotation-frame points (..., 2; y up) -> world frame (y down) of a ``world_size`` square.

    Multiplied before divided, so whole annotation units give exact world values (22 -> 66).
    """
    pts = np.asarray(points, dtype=np.float64)
    out = np.empty((*pts.shape[:-1], 2), dtype=np.float64)
    out[..., 0] = pts[..., 0] * world_size / annotation_size
    out[..., 1] = (annotation_size - pts[..., 1]) * world_size / annotation_size
    return out


@dataclass(frozen=True, slots=True, eq=False)
class MazeLayout:
    """A complete semantic maze: axis-aligned wall rectangles, start pose, tiles and objects.

    ``walls`` is a ``(W, 4)`` float64 array of ``[x_min, y_min, x_max, y_max]`` in the world
    frame. Layouts are plain data: build your own, or use :func:`paper_layout` or
    :func:`langqd.envs.generate_maze`.
    """

    name: str
    walls: FloatArray
    start: Pose
    tiles: TileGrid
    objects: tuple[SemanticObject, ...]
    world_size: float = 600.0
    annotation_size: float = 200.0

    def __post_init__(self) -> None:
        walls = np.array(self.walls, dtype=np.float64, copy=True)
        if walls.ndim != 2 or walls.shape[1] != 4 or walls.shape[0] == 0:
            raise LayoutError(f"walls must be a non-empty (W, 4) array of [x0, y0, x1, y1], got shape {walls.shape}")
        if not np.all(np.isfinite(walls)):
            raise LayoutError("walls contain NaN or infinite coordinates")
        bad = np.flatnonzero((walls[:, 2] <= walls[:, 0]) | (walls[:, 3] <= walls[:, 1]))
        if bad.size:
            raise LayoutError(f"wall {int(bad[0])} {walls[bad[0]].tolist()} has x_max <= x_min or y_max <= y_min")
        if not (self.world_size > 0 and self.annotation_size > 0):
            raise LayoutError("world_size and annotation_size must be positive")
        walls.setflags(write=False)
        object.__setattr__(self, "walls", walls)
        object.__setattr__(self, "objects", tuple(self.objects))
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise LayoutError(f"object names must be unique, got {names}")
        start = np.array([self.start.x, self.start.y])
        if not np.all(np.isfinite(start)) or np.any(start < 0) or np.any(start > self.world_size):
            raise LayoutError(f"start pose {self.start} lies outside the {self.world_size:g} world square")
        if self.point_in_wall(start):
            raise LayoutError(
                f"start pose ({self.start.x:g}, {self.start.y:g}) lies inside a wall; "
                "move the start into a free corridor"
            )
        for obj in self.objects:
            px, py = obj.position
            if not (0.0 <= px <= self.world_size and 0.0 <= py <= self.world_size):
                raise LayoutError(
                    f"object {obj.name!r} at {obj.position} lies outside the maze "
                    f"(the world frame is [0, {self.world_size:g}]^2, y down)"
                )
            if self.point_in_wall(np.array(obj.position)):
                raise LayoutError(f"object {obj.name!r} at {obj.position} lies inside a wall")

    # -- frames ---------------------------------------------------------------------------
    @property
    def scale(self) -> float:
        """Annotation units per world unit (1/3 for the paper's maze)."""
        return self.annotation_size / self.world_size

    def to_annotation_frame(self, points: FloatArray) -> FloatArray:
        """World (y down) -> annotation frame (origin bottom-left, y up); shape (..., 2) kept."""
        pts = np.asarray(points, dtype=np.float64)
        out = np.empty((*pts.shape[:-1], 2), dtype=np.float64)
        out[..., 0] = pts[..., 0] * self.scale
        out[..., 1] = self.annotation_size - pts[..., 1] * self.scale
        return out

    def from_annotation_frame(self, points: FloatArray) -> FloatArray:
        """Annotation frame -> world frame; the inverse of :meth:`to_annotation_frame`."""
        return _annotation_to_world(points, self.world_size, self.annotation_size)

    @property
    def diagonal(self) -> float:
        """Length of the maze diagonal in world units (BD errors are fractions of it)."""
        return float(self.world_size * math.sqrt(2.0))

    @property
    def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of the behaviour descriptor (final world position)."""
        return np.zeros(2), np.full(2, float(self.world_size))

    # -- semantics ------------------------------------------------------------------------
    def tile_at(self, point: Sequence[float] | FloatArray) -> str:
        """Tile colour under a world-frame point."""
        return self.tiles.tile_at(point)

    def object_named(self, name: str) -> SemanticObject:
        """The object called ``name`` (or having it as an alias)."""
        for obj in self.objects:
            if obj.name == name or name in obj.aliases:
                return obj
        raise KeyError(f"no object named {name!r}; known: {[o.name for o in self.objects]}")

    def position_of(self, name: str) -> FloatArray:
        """The world-frame (x, y) of a place, ready to pass as a target: an object or a tile colour.

        ``name`` is an object's name or synonym (case-insensitive), or the colour of a tile
        that occurs once (its centre). An object is not an obstacle, so its position is one a
        robot can stand on; :mod:`langqd.plan` finds reachable points for relations
        ("north of the fridge") and for places a robot can only get near. Raises
        :class:`~langqd.errors.LayoutError` naming the places that exist.
        """
        key = str(name).strip().lower()
        for obj in self.objects:
            if key in (obj.name.lower(), *(a.lower() for a in obj.aliases)):
                return np.array(obj.position, dtype=np.float64)
        cells = [
            (r, c) for r, row in enumerate(self.tiles.colors) for c, colour in enumerate(row) if colour.lower() == key
        ]
        if len(cells) == 1:
            return np.array(self.tiles.centre_of(*cells[0]), dtype=np.float64)
        if cells:
            raise LayoutError(
                f"{len(cells)} tiles of layout {self.name!r} are {key}: name an object instead "
                f"(known: {[o.name for o in self.objects]})"
            )
        raise LayoutError(
            f"layout {self.name!r} has no place called {name!r}; objects: {[o.name for o in self.objects]}, "
            f"tile colours: {list(self.tiles.palette)}"
        )

    @property
    def object_positions(self) -> FloatArray:
        """(N, 2) world-frame positions of the objects, in layout order."""
        return np.array([o.position for o in self.objects], dtype=np.float64).reshape(-1, 2)

    # -- geometry -------------------------------------------------------------------------
    def point_in_wall(self, points: FloatArray) -> BoolArray:
        """Whether world points (..., 2) lie inside any wall rectangle."""
        return _points_in_walls(self.walls, points)

    def disc_overlaps_wall(self, centers: FloatArray, radius: float) -> BoolArray:
        """Whether discs of ``radius`` at world ``centers`` (..., 2) overlap any wall."""
        pts = np.asarray(centers, dtype=np.float64)[..., None, :]
        w = self.walls
        dx = np.maximum(np.maximum(w[:, 0] - pts[..., 0], pts[..., 0] - w[:, 2]), 0.0)
        dy = np.maximum(np.maximum(w[:, 1] - pts[..., 1], pts[..., 1] - w[:, 3]), 0.0)
        return np.asarray((dx * dx + dy * dy < radius * radius).any(axis=-1))

    def occupancy(self, resolution: float | None = None) -> BoolArray:
        """Boolean grid of wall cells (row = y, top row first) at ``resolution`` world units per cell.

        Cells are sampled at their centres; the default resolution is one annotation unit
        (3 world units for the paper's maze, i.e. the original bitmap's pixels).
        """
        res = float(resolution) if resolution is not None else 1.0 / self.scale
        n = math.ceil(self.world_size / res)
        centres = (np.arange(n) + 0.5) * res
        xx, yy = np.meshgrid(centres, centres)
        return self.point_in_wall(np.stack([xx, yy], axis=-1))

    def free_interior(self) -> tuple[float, float, float, float]:
        """Bounding box (world frame) of all cells not covered by walls."""
        grid = ~self.occupancy()
        res = self.world_size / grid.shape[0]
        rows, cols = np.nonzero(grid)
        return (
            float(cols.min() * res),
            float(rows.min() * res),
            float((cols.max() + 1) * res),
            float((rows.max() + 1) * res),
        )

    def __repr__(self) -> str:
        return (
            f"MazeLayout(name={self.name!r}, walls={self.walls.shape[0]}, world_size={self.world_size:g}, "
            f"start=({self.start.x:g}, {self.start.y:g}, {math.degrees(self.start.theta):g} deg), "
            f"tiles={self.tiles.shape[0]}x{self.tiles.shape[1]}, objects={len(self.objects)})"
        )


# -- the paper's maze (ENV.md section 4, SPEC section 2) -------------------------------------
PAPER_WALLS: tuple[tuple[float, float, float, float], ...] = (
    # outer border, 30 units thick
    (0.0, 0.0, 600.0, 30.0),
    (0.0, 570.0, 600.0, 600.0),
    (0.0, 30.0, 30.0, 570.0),
    (570.0, 30.0, 600.0, 570.0),
    # 1. Gamma shape
    (123.0, 123.0, 141.0, 249.0),
    (141.0, 231.0, 252.0, 249.0),
    (234.0, 249.0, 252.0, 279.0),
    # 2. T shape along the top
    (234.0, 123.0, 477.0, 141.0),
    (348.0, 141.0, 366.0, 207.0),
    (459.0, 141.0, 477.0, 231.0),
    # 3. vertical bar on the right
    (459.0, 267.0, 477.0, 366.0),
    # 4. horizontal bar splitting the left half, its stub, and the border stub
    (108.0, 348.0, 252.0, 366.0),
    (234.0, 315.0, 252.0, 348.0),
    (30.0, 348.0, 60.0, 366.0),
    # 5. vertical bar with its foot
    (348.0, 372.0, 366.0, 477.0),
    (327.0, 459.0, 348.0, 477.0),
    # 6. attached to the bottom border: the wall of the start room
    (123.0, 459.0, 279.0, 477.0),
    (234.0, 477.0, 252.0, 570.0),
    # 7. attached to the right border
    (459.0, 459.0, 570.0, 477.0),
)

PAPER_TILE_COLORS: tuple[tuple[str, ...], ...] = (
    ("red", "green", "blue"),
    ("yellow", "orange", "purple"),
    ("pink", "gray", "white"),
)

#: The paper's twelve objects, world frame (ENV.md gives them in the 200-unit annotation frame,
#: y up: world = (3 x, 600 - 3 y)).
PAPER_OBJECTS: tuple[SemanticObject, ...] = (
    SemanticObject("fridge", (66.0, 516.0), ("refrigerator",)),
    SemanticObject("stove", (192.0, 525.0), ("oven", "cooker")),
    SemanticObject("chair", (294.0, 525.0), ("seat",)),
    SemanticObject("table", (369.0, 525.0), ("desk",)),
    SemanticObject("bed", (492.0, 522.0), ()),
    SemanticObject("cactus", (540.0, 399.0), ("plant",)),
    SemanticObject("bathtub", (174.0, 309.0), ("tub", "bath")),
    SemanticObject("statue", (360.0, 285.0), ("sculpture",)),
    SemanticObject("fan", (180.0, 180.0), ()),
    SemanticObject("file cabinet", (420.0, 186.0), ("filing cabinet",)),
    SemanticObject("wood cabinet", (69.0, 72.0), ("cabinet", "cupboard")),
    SemanticObject("sofa", (501.0, 60.0), ("couch",)),
)


_L = TypeVar("_L")


@functools.cache
def paper_layout() -> MazeLayout:
    """The paper's semantic maze: maze_19_2 as rectangles, 3 x 3 tiles and twelve objects.

    The layout is immutable, so every call returns the same object (which also lets the
    simulator reuse its precomputed tables).
    """
    return MazeLayout(
        name="paper-maze",
        walls=np.array(PAPER_WALLS, dtype=np.float64),
        start=Pose(60.0, 450.0, math.pi / 4.0),
        tiles=TileGrid(PAPER_TILE_COLORS, bounds=(30.0, 30.0, 570.0, 570.0)),
        objects=PAPER_OBJECTS,
    )


def layout_or_paper(layout: _L | None) -> _L | MazeLayout:
    """``layout``, or the paper's maze (:func:`paper_layout`) when it is None.

    The one place where a library default of ``layout=None`` becomes the paper's maze: classes
    and functions outside :mod:`langqd.envs` that accept ``layout=None`` call this, never
    :func:`paper_layout` itself (``tests/test_architecture.py`` checks it), so a search for this
    name lists every such default. The pipeline's stages never rely on it: they read the layout
    their repertoire stage recorded.
    """
    return layout if layout is not None else paper_layout()
