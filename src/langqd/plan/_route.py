"""Plans made concrete: each place becomes a reachable point, the route a path on the free grid.

:class:`FreeSpace` is the maze as a grid of cells where the robot's centre may go (every wall
at least a clearance away, connected to the start). :meth:`FreeSpace.point` turns a
:class:`~langqd.plan.Landmark` into such a point: the free cell nearest the object that also
satisfies the relation the annotator would name ("north of the fridge" as the annotator
reads it: within its radius, on the named side), on the right tile. :func:`route` chains the
points with A* (8-connected, no corner cutting, a cost that keeps to the middle of
corridors) and cuts the path into subgoals a closed-loop policy can reach one after another.
"""

from __future__ import annotations

import functools
import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from langqd._core._memo import cache_key
from langqd._core._types import FloatArray, IntArray
from langqd.annotate import RELATIONS as ANNOTATION_RELATIONS
from langqd.annotate import relation_codes
from langqd.envs import MazeLayout, reachable_mask
from langqd.errors import ConfigError, InputError, LayoutError
from langqd.plan._records import Landmark, Plan

__all__ = ["FreeSpace", "Route", "free_space", "route", "shortest_route"]

#: Radius (annotation units) within which the annotator names an object (SPEC section 4).
ANNOTATION_RADIUS = 30.0
_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True, slots=True, eq=False)
class Route:
    """A plan as world-frame geometry.

    * ``points``: (K, 2) one point per place of the plan (waypoints, then the end);
    * ``path``: (N, 2) the grid path from the start through every point (A*);
    * ``subgoals``: (M, 2) points along ``path`` at most ``spacing`` apart, each place's point
      among them, the end last; ``place_index`` (M,) gives, for each subgoal, the index in
      ``points`` of the place it leads to;
    * ``length``: the path's length, world units.
    """

    plan: Plan
    points: FloatArray
    path: FloatArray
    subgoals: FloatArray
    place_index: IntArray
    length: float

    def __post_init__(self) -> None:
        for name in ("points", "path", "subgoals", "place_index"):
            getattr(self, name).setflags(write=False)

    def __repr__(self) -> str:
        return (
            f"Route({self.plan.describe()!r}, places={len(self.points)}, subgoals={len(self.subgoals)}, "
            f"length={self.length:.0f})"
        )


class FreeSpace:
    """Where the robot's centre may go in one layout, as a grid, with path finding on it.

    Args:
        layout: the maze.
        clearance: the smallest distance to a wall a cell centre may have (world units); the
            robot's radius plus a margin, so that paths do not graze walls.
        resolution: world units per cell.
    """

    def __init__(self, layout: MazeLayout, *, clearance: float = 16.0, resolution: float = 6.0) -> None:
        if not (math.isfinite(clearance) and clearance > 0):
            raise ConfigError(f"clearance must be a positive number of world units, got {clearance!r}")
        if not (math.isfinite(resolution) and resolution > 0):
            raise ConfigError(f"resolution must be a positive number of world units, got {resolution!r}")
        from scipy import ndimage  # here, not at import: loading it costs about 0.15 s

        self.layout = layout
        self.resolution = float(resolution)
        self.mask = reachable_mask(layout, robot_radius=clearance, resolution=resolution)
        self.n = self.mask.shape[0]
        centres = (np.arange(self.n) + 0.5) * self.resolution
        xx, yy = np.meshgrid(centres, centres)  # row = y (top row first), column = x
        self.centres = np.stack([xx, yy], axis=-1)  # (n, n, 2) world frame
        self.annotation = layout.to_annotation_frame(self.centres)  # (n, n, 2)
        # distance to the nearest blocked cell, for a cost that prefers the middle of corridors
        self.clear = ndimage.distance_transform_edt(self.mask) * self.resolution
        self._cost = 1.0 + 2.0 * np.clip(1.0 - self.clear / 40.0, 0.0, 1.0)

    # -- cells -----------------------------------------------------------------------------
    def cell(self, point: Sequence[float] | FloatArray) -> tuple[int, int]:
        """The (row, column) of the grid cell under a world point (clipped to the grid)."""
        x, y = float(point[0]), float(point[1])
        col = min(self.n - 1, max(0, int(x / self.resolution)))
        row = min(self.n - 1, max(0, int(y / self.resolution)))
        return row, col

    def nearest(self, target: Sequence[float] | FloatArray, allowed: np.ndarray | None = None) -> FloatArray:
        """The centre of the free cell (among ``allowed`` ones) nearest a world point."""
        ok = self.mask if allowed is None else (self.mask & allowed)
        if not ok.any():
            raise InputError("no reachable point of the maze satisfies the place's conditions")
        d2 = ((self.centres - np.asarray(target, dtype=np.float64)) ** 2).sum(axis=-1)
        d2 = np.where(ok, d2, np.inf)
        row, col = np.unravel_index(int(np.argmin(d2)), d2.shape)
        return np.array(self.centres[row, col], dtype=np.float64)

    def tile_mask(self, colour: str) -> np.ndarray:
        """The cells whose centre lies on a tile of ``colour``."""
        tiles = self.layout.tiles
        rows, cols = tiles.index_at(self.centres.reshape(-1, 2))
        names = np.array([c for row in tiles.colors for c in row], dtype=object)
        grid_cols = len(tiles.colors[0])
        inside = (rows >= 0) & (cols >= 0)
        flat = np.where(inside, rows * grid_cols + cols, 0)
        colour_of = np.where(inside, names[flat], "")
        return np.asarray(colour_of == colour).reshape(self.n, self.n)

    def relation_mask(self, obj: str, relation: str) -> np.ndarray:
        """The cells from which the annotator would name ``obj`` with ``relation`` ("near": any relation)."""
        position = self.layout.to_annotation_frame(np.asarray(self.layout.object_named(obj).position, dtype=np.float64))
        offset = self.annotation - position
        within = (offset**2).sum(axis=-1) <= (ANNOTATION_RADIUS * 0.8) ** 2
        if relation == "near":
            return np.asarray(within)
        codes = relation_codes(self.annotation.reshape(-1, 2), position.reshape(1, 2)).reshape(self.n, self.n)
        return np.asarray(within & (codes == ANNOTATION_RELATIONS.index(relation)))

    # -- places ----------------------------------------------------------------------------
    def point(self, place: Landmark, *, tile: str | None = None) -> FloatArray:
        """A reachable world point for ``place`` (on a ``tile`` of that colour when given)."""
        layout = self.layout
        allowed = None if tile is None else self.tile_mask(tile)
        if place.kind == "object":
            position = layout.to_annotation_frame(
                np.asarray(layout.object_named(place.name).position, dtype=np.float64)
            )
            relation = str(place.relation)
            mask = self.relation_mask(place.name, relation)
            ideal = position + _RELATION_OFFSETS[relation]
            try:
                return self.nearest(layout.from_annotation_frame(ideal), mask if allowed is None else mask & allowed)
            except InputError:
                if relation == "near" and allowed is None:
                    raise InputError(f"no reachable point is within reach of the {place.name}") from None
                where = f" on the {tile} tile" if tile is not None else ""
                raise InputError(f"no reachable point is {place.text()}{where}") from None
        if place.kind == "tile":
            mask = self.tile_mask(place.name)
            # the deepest free point of the tile: far from walls, so the robot is surely on it
            score = np.where(self.mask & mask, self.clear, -1.0)
            if score.max() < 0:
                raise InputError(f"no reachable point lies on the {place.name} tile")
            row, col = np.unravel_index(int(np.argmax(score)), score.shape)
            return np.array(self.centres[row, col], dtype=np.float64)
        if place.kind == "between":
            a = np.asarray(layout.object_named(place.name).position, dtype=np.float64)
            b = np.asarray(layout.object_named(str(place.other)).position, dtype=np.float64)
            return self.nearest((a + b) / 2.0, allowed)
        if place.kind == "corner":
            x0, y0, x1, y1 = layout.free_interior()
            corner = {
                "north west": (x0, y0),
                "north east": (x1, y0),
                "south west": (x0, y1),
                "south east": (x1, y1),
            }[place.name]
            return self.nearest(corner, allowed)
        if place.kind == "centre":
            half = layout.world_size / 2.0
            return self.nearest((half, half), allowed)
        return np.array([layout.start.x, layout.start.y], dtype=np.float64)

    # -- paths -----------------------------------------------------------------------------
    def path(self, a: Sequence[float] | FloatArray, b: Sequence[float] | FloatArray) -> FloatArray:
        """The (N, 2) world-frame A* path between two points (their cells' centres between them)."""
        start, goal = self.cell(a), self.cell(b)
        if not self.mask[start]:
            start = self.cell(self.nearest(a))
        if not self.mask[goal]:
            goal = self.cell(self.nearest(b))
        cells = _astar(self.mask, self._cost, start, goal)
        pts = np.array([self.centres[r, c] for r, c in cells], dtype=np.float64).reshape(-1, 2)
        return np.vstack([np.asarray(a, dtype=np.float64)[None], pts, np.asarray(b, dtype=np.float64)[None]])


_D = 15.0  # annotation units from the object for a compass relation (the annotator's radius is 30)
_RELATION_OFFSETS: dict[str, FloatArray] = {
    "near": np.zeros(2),
    "north of": np.array([0.0, _D]),
    "south of": np.array([0.0, -_D]),
    "east of": np.array([_D, 0.0]),
    "west of": np.array([-_D, 0.0]),
    "north east of": np.array([_D, _D]) / _SQRT2 * 1.2,
    "north west of": np.array([-_D, _D]) / _SQRT2 * 1.2,
    "south east of": np.array([_D, -_D]) / _SQRT2 * 1.2,
    "south west of": np.array([-_D, -_D]) / _SQRT2 * 1.2,
}

_STEPS: tuple[tuple[int, int, float], ...] = (
    (-1, 0, 1.0),
    (1, 0, 1.0),
    (0, -1, 1.0),
    (0, 1, 1.0),
    (-1, -1, _SQRT2),
    (-1, 1, _SQRT2),
    (1, -1, _SQRT2),
    (1, 1, _SQRT2),
)


def _astar(free: np.ndarray, cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells of the cheapest 8-connected path (no corner cutting) from ``start`` to ``goal`` on ``free``."""
    if start == goal:
        return [start]
    n_rows, n_cols = free.shape
    gr, gc = goal
    best = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    frontier = [(math.hypot(start[0] - gr, start[1] - gc), 0.0, start)]
    while frontier:
        _, g, node = heapq.heappop(frontier)
        if node == goal:
            cells = [node]
            while node in parent:
                node = parent[node]
                cells.append(node)
            return cells[::-1]
        if g > best.get(node, math.inf):
            continue
        r, c = node
        for dr, dc, step in _STEPS:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < n_rows and 0 <= nc < n_cols) or not free[nr, nc]:
                continue
            if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                continue  # no cutting a wall's corner
            ng = g + step * 0.5 * (cost[r, c] + cost[nr, nc])
            if ng < best.get((nr, nc), math.inf):
                best[(nr, nc)] = ng
                parent[(nr, nc)] = node
                # octile distance: admissible, since every step costs at least its length
                dy, dx = abs(nr - gr), abs(nc - gc)
                h = max(dy, dx) + (_SQRT2 - 1.0) * min(dy, dx)
                heapq.heappush(frontier, (ng + h, ng, (nr, nc)))
    raise LayoutError(f"no path between cells {start} and {goal}: they are not connected")


def _length(path: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def _resample(path: FloatArray, spacing: float) -> FloatArray:
    """Points along ``path`` every ``spacing`` world units of arc length, its last point included."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    total = float(seg.sum())
    if total <= spacing:
        return path[-1:].copy()
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = math.ceil(total / spacing)
    stops = np.linspace(total / n, total, n)
    xs = np.interp(stops, arc, path[:, 0])
    ys = np.interp(stops, arc, path[:, 1])
    return np.stack([xs, ys], axis=-1)


_cached_space = functools.lru_cache(maxsize=8)(FreeSpace)


def free_space(layout: MazeLayout, *, clearance: float = 16.0, resolution: float = 6.0) -> FreeSpace:
    """The :class:`FreeSpace` of ``layout``, memoised for hashable layouts (building one takes milliseconds)."""
    key = cache_key(layout)
    if key is None:
        return FreeSpace(layout, clearance=clearance, resolution=resolution)
    return _cached_space(key, clearance=clearance, resolution=resolution)


def route(plan: Plan, layout: MazeLayout, *, spacing: float = 60.0, space: FreeSpace | None = None) -> Route:
    """The :class:`Route` of ``plan`` in ``layout``: a reachable point per place, A* between them, subgoals.

    ``spacing`` (world units) is the largest distance between consecutive subgoals; every
    place's own point is a subgoal too. A plan that stays near the start has the start as its
    one point. Raises :class:`~langqd.errors.InputError` when a place has no reachable point.
    """
    if not (math.isfinite(spacing) and spacing > 0):
        raise ConfigError(f"spacing must be a positive number of world units, got {spacing!r}")
    plan.check(layout)
    fs = space if space is not None else free_space(layout)
    start = np.array([layout.start.x, layout.start.y], dtype=np.float64)
    if plan.stay:
        home = start[None].copy()
        return Route(plan, home, home.copy(), home.copy(), np.zeros(1, dtype=np.int64), 0.0)
    points = [fs.point(w) for w in plan.waypoints]
    assert plan.end is not None  # checked by Plan: only a staying plan has no end
    points.append(fs.point(plan.end, tile=plan.end_tile))
    legs: list[FloatArray] = []
    goals: list[FloatArray] = []
    owners: list[IntArray] = []
    here = start
    for k, point in enumerate(points):
        leg = fs.path(here, point)
        legs.append(leg if not legs else leg[1:])
        stops = _resample(leg, spacing)
        goals.append(stops)
        owners.append(np.full(len(stops), k, dtype=np.int64))
        here = np.asarray(point, dtype=np.float64)
    path = np.vstack(legs)
    return Route(
        plan,
        np.array(points, dtype=np.float64).reshape(-1, 2),
        path,
        np.vstack(goals),
        np.concatenate(owners),
        _length(path),
    )


def shortest_route(plan: Plan, layout: MazeLayout, *, spacing: float = 60.0) -> Route:
    """The route to ``plan``'s end alone, its waypoints ignored: the shortest-path baseline."""
    direct = Plan(plan.prompt, (), plan.end, plan.end_tile, plan.stay, plan.planner)
    return route(direct, layout, spacing=spacing)
