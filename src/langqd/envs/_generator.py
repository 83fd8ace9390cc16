"""Seeded maze generation and reachability on any :class:`MazeLayout`.

:func:`generate_maze` carves a rectangular cell maze with a randomized depth-first search
(the recursive backtracker: a uniformly branching spanning tree), optionally knocks out
extra walls to create cycles, and returns a complete semantic :class:`MazeLayout`: wall
rectangles snapped to the simulator's pixel grid, a start pose, 3 x 3 coloured tiles and
named household objects. :func:`reachable_mask` tells which parts of a layout a robot of a
given radius can actually reach from the start (coverage metrics divide by it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from langqd._core._rng import as_generator
from langqd._core._types import BoolArray, Float64Array
from langqd._core._validate import check_int, is_int
from langqd.envs._maze_layout import PAPER_OBJECTS, PAPER_TILE_COLORS, MazeLayout, Pose, SemanticObject, TileGrid
from langqd.errors import ConfigError, LayoutError

__all__ = ["generate_maze", "reachable_mask"]

#: Object names (with aliases) used by generate_maze: the paper's twelve first, then more. The
#: validator's everyday objects (``langqd.llm.validation.OTHER_OBJECTS``) are these, less ambiguous words.
HOUSEHOLD_OBJECTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    *((obj.name, obj.aliases) for obj in PAPER_OBJECTS),
    ("lamp", ("light",)),
    ("bookshelf", ("bookcase",)),
    ("television", ("tv",)),
    ("piano", ()),
    ("washing machine", ("washer",)),
    ("dishwasher", ()),
    ("armchair", ()),
    ("wardrobe", ("closet",)),
    ("sink", ("basin",)),
    ("toilet", ()),
    ("mirror", ()),
    ("clock", ()),
    ("rug", ("carpet",)),
    ("microwave", ()),
    ("bench", ()),
    ("dresser", ()),
    ("aquarium", ("fish tank",)),
    ("fireplace", ()),
    ("coat rack", ()),
    ("vase", ()),
    ("treadmill", ()),
    ("umbrella stand", ()),
    ("coffee machine", ()),
    ("rocking horse", ()),
)

# Pixels of the simulator's collision bitmap per world side (ENV.md: the original 200 x 200 image).
_PIXELS_PER_SIDE = 200
# Corridor slack beyond the robot's diameter, in pixels: the pixel collision model rounds the
# centre to the pixel grid, so a robot needs about this much extra room to pass.
_MARGIN_PIXELS = 2.0

Edge = tuple[int, int]  # (cell a, cell b) with a < b, cells numbered row-major (row 0 = top)


def _neighbours(cell: int, rows: int, cols: int) -> list[int]:
    """Cells sharing a side with ``cell`` (row-major numbering)."""
    r, c = divmod(cell, cols)
    out = []
    if r > 0:
        out.append(cell - cols)
    if r < rows - 1:
        out.append(cell + cols)
    if c > 0:
        out.append(cell - 1)
    if c < cols - 1:
        out.append(cell + 1)
    return out


def _all_edges(rows: int, cols: int) -> list[Edge]:
    """Every interior wall position, as the pair of cells it separates, in a fixed order."""
    edges: list[Edge] = []
    for cell in range(rows * cols):
        edges.extend((cell, n) for n in _neighbours(cell, rows, cols) if n > cell)
    return edges


def _carve(rows: int, cols: int, loops: int, rng: np.random.Generator) -> set[Edge]:
    """Passages of a randomized-DFS spanning tree plus ``loops`` extra ones chosen at random."""
    n = rows * cols
    visited = np.zeros(n, dtype=bool)
    first = int(rng.integers(n))
    visited[first] = True
    stack = [first]
    passages: set[Edge] = set()
    while stack:
        cell = stack[-1]
        options = [m for m in _neighbours(cell, rows, cols) if not visited[m]]
        if not options:
            stack.pop()
            continue
        nxt = options[int(rng.integers(len(options)))]
        visited[nxt] = True
        passages.add((min(cell, nxt), max(cell, nxt)))
        stack.append(nxt)
    if loops:
        walls = [e for e in _all_edges(rows, cols) if e not in passages]
        for i in rng.choice(len(walls), size=loops, replace=False):
            passages.add(walls[int(i)])
    return passages


def _runs(present: Sequence[bool]) -> list[tuple[int, int]]:
    """Maximal runs ``[start, stop)`` of consecutive True values: collinear segments merged."""
    runs: list[tuple[int, int]] = []
    start: int | None = None
    for i, flag in enumerate([*present, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            runs.append((start, i))
            start = None
    return runs


def _object_names(objects: int | Sequence[str]) -> list[tuple[str, tuple[str, ...]]]:
    """Resolve the ``objects`` argument into (name, aliases) pairs."""
    known = dict(HOUSEHOLD_OBJECTS)
    if is_int(objects, numpy=True):
        count = int(objects)
        if not 0 <= count <= len(HOUSEHOLD_OBJECTS):
            raise ConfigError(
                f"objects={count} is out of range: pass 0 to {len(HOUSEHOLD_OBJECTS)} "
                "or a sequence of object names for more"
            )
        return list(HOUSEHOLD_OBJECTS[:count])
    if isinstance(objects, str) or not isinstance(objects, Sequence):
        raise ConfigError(f"objects must be an int or a sequence of names (e.g. ['sofa', 'lamp']), got {objects!r}")
    names = [str(o) for o in objects]
    if len(set(names)) != len(names) or any(not name.strip() for name in names):
        raise ConfigError(f"object names must be distinct and non-empty, got {names}")
    aliases: list[tuple[str, tuple[str, ...]]] = []
    for name in names:
        # keep an alias only if it does not collide with another object's name
        aliases.append((name, tuple(a for a in known.get(name, ()) if a not in names)))
    return aliases


def _default_name(rows: int, cols: int, loops: int, seed: int | np.random.Generator | None) -> str:
    """``maze-<rows>x<cols>-loops<loops>``, with ``-seed<seed>`` for an integer seed."""
    suffix = f"-seed{int(seed)}" if isinstance(seed, (int, np.integer)) else ""
    return f"maze-{rows}x{cols}-loops{loops}{suffix}"


def _check_maze_args(
    rows: int,
    cols: int,
    loops: int,
    world_size: float,
    border: float,
    wall_thickness: float,
    robot_radius: float,
    start_cell: tuple[int, int] | None,
    objects: int | Sequence[str],
) -> tuple[int, int, int, tuple[int, int], list[tuple[str, tuple[str, ...]]]]:
    """Validate :func:`generate_maze`'s arguments: ``(rows, cols, loops, start, names)`` as plain ints."""
    for label, value in (("rows", rows), ("cols", cols), ("loops", loops)):
        check_int(value, label, numpy=True)
    rows, cols, loops = int(rows), int(cols), int(loops)
    if rows < 1 or cols < 1:
        raise ConfigError(f"a maze needs rows >= 1 and cols >= 1, got rows={rows}, cols={cols}")
    max_loops = (rows - 1) * (cols - 1)
    if not 0 <= loops <= max_loops:
        raise ConfigError(
            f"loops={loops} is out of range: a {rows}x{cols} maze has {max_loops} removable walls "
            f"beyond its spanning tree, so pass 0 <= loops <= {max_loops}"
        )
    for label, fvalue in (
        ("world_size", world_size),
        ("wall_thickness", wall_thickness),
        ("robot_radius", robot_radius),
    ):
        if not (math.isfinite(fvalue) and fvalue > 0):
            raise ConfigError(f"{label} must be a positive finite number, got {fvalue!r}")
    if not (math.isfinite(border) and 0 < border < world_size / 2):
        raise ConfigError(f"border must lie in (0, world_size / 2) = (0, {world_size / 2:g}), got {border!r}")
    if start_cell is None:
        start_cell = (rows - 1, 0)
    start_row, start_col = (int(v) for v in start_cell)
    if not (0 <= start_row < rows and 0 <= start_col < cols):
        raise ConfigError(f"start_cell {start_cell} is outside the maze: use 0 <= row < {rows} and 0 <= col < {cols}")
    names = _object_names(objects)
    if len(names) > rows * cols:
        raise ConfigError(
            f"{len(names)} objects need as many distinct cells but a {rows}x{cols} maze has {rows * cols}: "
            f"pass objects={rows * cols} or fewer, or a larger maze"
        )
    return rows, cols, loops, (start_row, start_col), names


Span = tuple[float, float]  # [lo, hi] along one axis, in world units


class _Grid:
    """The maze's pixel-snapped geometry: per axis, each boundary line's wall span and each cell's free span."""

    def __init__(
        self, rows: int, cols: int, world_size: float, border: float, wall_thickness: float, robot_radius: float
    ) -> None:
        self.world_size = float(world_size)
        self.pixel = world_size / _PIXELS_PER_SIDE
        self.inner_lo, self.inner_hi = self.snap(border), self.snap(world_size - border)
        if self.inner_hi <= self.inner_lo:
            raise ConfigError(f"border={border:g} leaves no inner area in a {world_size:g} world; use a thinner border")
        self.xlines, self.xfree = self._wall_spans(cols, wall_thickness)
        self.ylines, self.yfree = self._wall_spans(rows, wall_thickness)
        narrowest = min(hi - lo for lo, hi in (*self.xfree, *self.yfree))
        needed = 2 * robot_radius + _MARGIN_PIXELS * self.pixel
        if narrowest <= needed:
            cell = (self.inner_hi - self.inner_lo) / max(rows, cols)
            raise ConfigError(
                f"corridors are {narrowest:g} wide (cell {cell:g} - wall {wall_thickness:g}) but a robot of radius "
                f"{robot_radius:g} needs more than {needed:g}: "
                "use fewer rows/cols, thinner walls or a larger world_size"
            )

    def snap(self, v: float) -> float:
        """``v`` rounded to the simulator's pixel grid."""
        return float(round(v / self.pixel) * self.pixel)

    def _wall_spans(self, n: int, wall_thickness: float) -> tuple[list[Span], list[Span]]:
        """Per boundary line k = 0..n: the wall's [lo, hi] span, and per cell the free span."""
        step = (self.inner_hi - self.inner_lo) / n
        lines: list[Span] = [(0.0, self.inner_lo)]
        for k in range(1, n):
            centre = self.inner_lo + k * step
            lo = self.snap(centre - wall_thickness / 2)
            hi = max(self.snap(centre + wall_thickness / 2), lo + self.pixel)
            lines.append((lo, hi))
        lines.append((self.inner_hi, self.world_size))
        free = [(lines[k][1], lines[k + 1][0]) for k in range(n)]
        return lines, free

    def cell_centre(self, r: int, c: int) -> tuple[float, float]:
        """World position of the centre of the free part of cell ``(r, c)``."""
        return (self.xfree[c][0] + self.xfree[c][1]) / 2, (self.yfree[r][0] + self.yfree[r][1]) / 2


def _wall_rects(grid: _Grid, rows: int, cols: int, passages: set[Edge]) -> list[tuple[float, float, float, float]]:
    """The outer walls, then the interior walls as merged runs of closed boundaries."""
    size, lo, hi = grid.world_size, grid.inner_lo, grid.inner_hi
    walls: list[tuple[float, float, float, float]] = [
        (0.0, 0.0, size, lo),
        (0.0, hi, size, size),
        (0.0, lo, lo, hi),
        (hi, lo, size, hi),
    ]
    # horizontal walls: between row k-1 and row k, one run of columns at a time
    for k in range(1, rows):
        closed = [((k - 1) * cols + c, k * cols + c) not in passages for c in range(cols)]
        y0, y1 = grid.ylines[k]
        for a, b in _runs(closed):
            walls.append((max(grid.xlines[a][0], lo), y0, min(grid.xlines[b][1], hi), y1))
    # vertical walls: between column k-1 and column k, one run of rows at a time
    for k in range(1, cols):
        closed = [(r * cols + k - 1, r * cols + k) not in passages for r in range(rows)]
        x0, x1 = grid.xlines[k]
        for a, b in _runs(closed):
            walls.append((x0, max(grid.ylines[a][0], lo), x1, min(grid.ylines[b][1], hi)))
    return walls


def _place_objects(
    grid: _Grid,
    cols: int,
    cells: int,
    names: list[tuple[str, tuple[str, ...]]],
    rng: np.random.Generator,
) -> list[SemanticObject]:
    """Each named object at the centre of a distinct random cell (world frame)."""
    placed: list[SemanticObject] = []
    if names:
        chosen = rng.choice(cells, size=len(names), replace=False)
        for (obj_name, aliases), cell_index in zip(names, chosen, strict=True):
            placed.append(SemanticObject(obj_name, grid.cell_centre(*divmod(int(cell_index), cols)), aliases))
    return placed


def generate_maze(
    rows: int = 5,
    cols: int = 5,
    *,
    loops: int = 0,
    seed: int | np.random.Generator | None = None,
    world_size: float = 600.0,
    border: float = 30.0,
    wall_thickness: float = 18.0,
    tile_colors: Sequence[Sequence[str]] = PAPER_TILE_COLORS,
    objects: int | Sequence[str] = 12,
    robot_radius: float = 10.0,
    start_cell: tuple[int, int] | None = None,
    name: str | None = None,
) -> MazeLayout:
    """A seeded ``rows x cols`` cell maze as a :class:`MazeLayout`; same seed, same maze.

    The passages form a spanning tree carved by a randomized depth-first search (a
    "perfect" maze: exactly one route between any two cells); ``loops`` extra walls,
    chosen at random, are then removed to create cycles (0 to ``(rows-1)*(cols-1)``).

    Geometry (world frame, y down): a ``border``-thick outer wall around the square and
    ``wall_thickness``-thick interior walls centred on the cell boundaries. Collinear wall
    segments are merged into single rectangles (the ray caster's cost grows with the wall
    count) and wall edges are snapped to the simulator's pixel grid (``world_size / 200``)
    so that the default ``'pixel'`` collision model sees exactly these walls.

    The robot starts at the centre of the free part of ``start_cell`` = ``(row, col)``,
    row 0 being the top (northern) row; the default is the bottom-left cell, heading
    45 degrees (down-right, as in the paper). ``tile_colors`` is cut evenly over the inner
    area (default: the paper's 3 x 3 colours). ``objects`` is a count (names taken in order
    from a built-in household list, the paper's twelve first) or a list of names; each is
    put at the centre of a distinct, randomly chosen cell.

    Raises :class:`~langqd.errors.ConfigError` when a parameter is out of range, e.g. when
    corridors would be too narrow for a robot of ``robot_radius``.
    """
    rows, cols, loops, (start_row, start_col), names = _check_maze_args(
        rows, cols, loops, world_size, border, wall_thickness, robot_radius, start_cell, objects
    )
    grid = _Grid(rows, cols, world_size, border, wall_thickness, robot_radius)
    rng = as_generator(seed)
    passages = _carve(rows, cols, loops, rng)
    walls = _wall_rects(grid, rows, cols, passages)
    sx, sy = grid.cell_centre(start_row, start_col)
    placed = _place_objects(grid, cols, rows * cols, names, rng)
    a0, a1 = grid.inner_lo, grid.inner_hi
    return MazeLayout(
        name=name if name is not None else _default_name(rows, cols, loops, seed),
        walls=np.array(walls, dtype=np.float64),
        start=Pose(sx, sy, math.pi / 4.0),
        tiles=TileGrid(tuple(tuple(str(c) for c in row) for row in tile_colors), bounds=(a0, a0, a1, a1)),
        objects=tuple(placed),
        world_size=float(world_size),
        annotation_size=200.0,
    )


def reachable_mask(layout: MazeLayout, robot_radius: float = 10.0, resolution: float | None = None) -> BoolArray:
    """Which grid cells a robot of ``robot_radius`` can reach from the layout's start.

    The grid is that of :meth:`MazeLayout.occupancy` (row = y, top row first, ``resolution``
    world units per cell, default one annotation unit). A cell is True when its centre lies
    at least ``robot_radius`` from every wall (the occupancy eroded by the robot) and it is
    4-connected to the start's cell. Use it as the denominator of coverage metrics: the
    fraction of the *reachable* maze a repertoire's final positions visit.
    """
    if not (math.isfinite(robot_radius) and robot_radius >= 0):
        raise ConfigError(f"robot_radius must be a non-negative finite number, got {robot_radius!r}")
    res = float(resolution) if resolution is not None else 1.0 / layout.scale
    if not (math.isfinite(res) and res > 0):
        raise ConfigError(f"resolution must be a positive number of world units per cell, got {resolution!r}")
    n = math.ceil(layout.world_size / res)
    centres = (np.arange(n) + 0.5) * res
    free = np.empty((n, n), dtype=bool)
    xx = np.stack([centres, np.zeros(n)], axis=-1)
    chunk = max(1, 2_000_000 // max(1, n * layout.walls.shape[0]))  # bound the (rows, n, W) temporary
    for r0 in range(0, n, chunk):
        pts: Float64Array = np.repeat(xx[None], min(chunk, n - r0), axis=0)
        pts[..., 1] = centres[r0 : r0 + chunk, None]
        free[r0 : r0 + chunk] = ~layout.disc_overlaps_wall(pts, robot_radius)
    if not free.any():
        raise LayoutError(f"no point of layout {layout.name!r} is {robot_radius:g} away from every wall")
    start = np.array([layout.start.x, layout.start.y])
    rows_idx, cols_idx = np.nonzero(free)
    d2 = (centres[cols_idx] - start[0]) ** 2 + (centres[rows_idx] - start[1]) ** 2
    best = int(np.argmin(d2))
    if d2[best] > 2 * res * res:
        raise LayoutError(
            f"the start ({layout.start.x:g}, {layout.start.y:g}) of layout {layout.name!r} is within "
            f"robot_radius={robot_radius:g} of a wall; move the start into a corridor or lower robot_radius"
        )
    from scipy import ndimage  # here, not at import: loading it costs about 0.15 s

    labels, _ = ndimage.label(free)
    mask: BoolArray = np.asarray(labels == labels[rows_idx[best], cols_idx[best]])
    return mask
