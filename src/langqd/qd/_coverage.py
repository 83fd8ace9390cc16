"""Coverage: the fraction of the reachable maze that a set of behaviour descriptors visits.

The BD space (the layout's ``bd_bounds``, world frame) is cut into a grid of cells; a cell
counts as *reachable* when any pixel of :func:`langqd.envs.reachable_mask` inside it is (the
robot's centre can get there from the start), and as *covered* when at least one BD falls in
it. Dividing by the reachable cells, not all cells, makes 1.0 attainable in any maze.

:func:`coverage_history` gives the same quantity generation by generation (the elites of a
repertoire found by each generation), so a coverage curve ends at :func:`coverage` of the
whole repertoire: the number the repertoire stage's summary reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from langqd._core._types import BoolArray, FloatArray, IntArray
from langqd._core._validate import is_int
from langqd.envs import MazeLayout
from langqd.errors import ConfigError, InputError

__all__ = ["CoverageGrid", "CoverageHistory", "coverage", "coverage_grid", "coverage_history", "qd_score"]


@dataclass(frozen=True, slots=True, eq=False)
class CoverageGrid:
    """Per-cell BD counts over a layout's BD bounds, with the cells a robot can reach.

    ``counts[r, c]`` is the number of BDs in row ``r`` (world y, top row first, as
    :meth:`MazeLayout.occupancy`) and column ``c`` (world x); ``reachable`` has the same shape.
    ``bounds`` is ``(x_min, y_min, x_max, y_max)`` of the grid in the world frame.
    """

    counts: IntArray
    reachable: BoolArray
    bounds: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        counts = np.array(self.counts, dtype=np.int64, copy=True)
        reachable = np.array(self.reachable, dtype=bool, copy=True)
        if counts.ndim != 2 or counts.shape != reachable.shape or counts.size == 0:
            raise InputError(
                f"counts and reachable must be non-empty 2-d grids of one shape, got {counts.shape} and "
                f"{reachable.shape}"
            )
        if counts.min() < 0:
            raise InputError("counts must be >= 0")
        counts.setflags(write=False)
        reachable.setflags(write=False)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "reachable", reachable)
        object.__setattr__(self, "bounds", tuple(float(v) for v in self.bounds))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the grid."""
        return int(self.counts.shape[0]), int(self.counts.shape[1])

    @property
    def n_reachable(self) -> int:
        """Number of reachable cells (the coverage denominator)."""
        return int(self.reachable.sum())

    @property
    def n_covered(self) -> int:
        """Number of reachable cells holding at least one BD (the coverage numerator)."""
        return int(((self.counts > 0) & self.reachable).sum())

    @property
    def coverage(self) -> float:
        """Fraction of reachable cells holding at least one BD, in [0, 1]."""
        return self.n_covered / self.n_reachable if self.n_reachable else 0.0

    def __repr__(self) -> str:
        r, c = self.shape
        return (
            f"CoverageGrid(cells={r}x{c}, reachable={self.n_reachable}, covered={self.n_covered}, "
            f"coverage={self.coverage:.3f})"
        )


def _as_bds(bds_or_repertoire: Any) -> np.ndarray:
    """(N, 2) float64 BDs from an array or anything with a ``.bds`` (Repertoire, Rollouts)."""
    source = getattr(bds_or_repertoire, "bds", bds_or_repertoire)
    bds = np.asarray(source, dtype=np.float64)
    if bds.size == 0:
        return np.zeros((0, 2))
    if bds.ndim != 2 or bds.shape[1] != 2:
        raise InputError(f"BDs must be an (N, 2) array of final (x, y) positions, got shape {bds.shape}")
    if not np.all(np.isfinite(bds)):
        raise InputError("BDs contain NaN or infinite values")
    return bds


def _cells(cells: int | tuple[int, int]) -> tuple[int, int]:
    pair = (cells, cells) if isinstance(cells, (int, np.integer)) else tuple(cells)
    if len(pair) != 2 or any(not is_int(v, numpy=True) or v < 1 for v in pair):
        raise ConfigError(f"cells must be a positive int or a (rows, columns) pair of positive ints, got {cells!r}")
    return int(pair[0]), int(pair[1])


def _bin(values: FloatArray, low: float, high: float, n: int) -> np.ndarray:
    """Cell index of each value on [low, high] cut into n cells (the upper edge joins the last cell)."""
    idx = np.floor((np.asarray(values, dtype=np.float64) - low) / (high - low) * n).astype(np.int64)
    return np.clip(idx, 0, n - 1)


def _bounds_holding(bds: np.ndarray, layout: MazeLayout) -> tuple[float, float, float, float]:
    """The layout's BD bounds ``(x0, y0, x1, y1)``; InputError naming the first BD outside them."""
    lo, hi = (np.asarray(b, dtype=np.float64) for b in layout.bd_bounds)
    x0, y0, x1, y1 = float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
    outside = (bds[:, 0] < x0) | (bds[:, 0] > x1) | (bds[:, 1] < y0) | (bds[:, 1] > y1)
    if outside.any():
        bad = bds[np.flatnonzero(outside)[0]]
        raise InputError(
            f"BD ({bad[0]:g}, {bad[1]:g}) lies outside the layout's BD bounds [{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]; "
            "BDs must be final positions in the world frame of this layout"
        )
    return x0, y0, x1, y1


def _cell_of(
    bds: np.ndarray, bounds: tuple[float, float, float, float], rows: int, cols: int
) -> tuple[np.ndarray, np.ndarray]:
    """The (row, column) of the grid cell of each BD (row = world y, top row first)."""
    x0, y0, x1, y1 = bounds
    return _bin(bds[:, 1], y0, y1, rows), _bin(bds[:, 0], x0, x1, cols)


def coverage_grid(
    bds_or_repertoire: Any,
    layout: MazeLayout,
    *,
    cells: int | tuple[int, int] = (20, 20),
    robot_radius: float = 10.0,
    reachable: BoolArray | None = None,
) -> CoverageGrid:
    """Count BDs per cell of a ``cells = (rows, columns)`` grid over ``layout.bd_bounds``.

    ``bds_or_repertoire`` is an (N, 2) array of world-frame BDs or anything with ``.bds``
    (a :class:`Repertoire` or :class:`langqd.envs.Rollouts`). The reachable cells come from
    ``langqd.envs.reachable_mask(layout, robot_radius)``; pass ``reachable`` (a boolean grid of
    shape ``cells``, e.g. an earlier result's ``.reachable``) to skip that computation when
    scoring many repertoires of one maze. BDs outside the BD bounds raise InputError.
    """
    rows, cols = _cells(cells)
    bds = _as_bds(bds_or_repertoire)
    x0, y0, x1, y1 = _bounds_holding(bds, layout)
    counts = np.zeros((rows, cols), dtype=np.int64)
    np.add.at(counts, _cell_of(bds, (x0, y0, x1, y1), rows, cols), 1)
    if reachable is None:
        cell_mask = _reachable_cells(layout, robot_radius, (rows, cols), (x0, y0, x1, y1))
    else:
        cell_mask = np.asarray(reachable)
        if cell_mask.dtype != np.bool_ or cell_mask.shape != (rows, cols):
            raise InputError(
                f"reachable must be a boolean grid of shape {(rows, cols)} (the cells), got "
                f"{cell_mask.dtype} {cell_mask.shape}"
            )
    if not cell_mask.any():
        raise InputError("no cell of the grid is reachable; check the layout, robot_radius or the reachable mask")
    return CoverageGrid(counts, cell_mask, (x0, y0, x1, y1))


def qd_score(
    bds_or_repertoire: Any,
    layout: MazeLayout,
    *,
    objective: FloatArray | None = None,
    cells: int | tuple[int, int] = (20, 20),
    offset: float = 0.0,
) -> float:
    """The QD score of BDs on a ``cells`` grid over the BD bounds: sum of (best objective - offset) per filled cell.

    ``objective`` is one number per BD (larger is better); None gives every BD 1, so the QD
    score counts the filled cells (pure diversity, as Novelty Search has no objective): beside
    :func:`coverage`, which divides that count by the reachable cells. It is pyribs' QD score of
    the same grid (:func:`langqd.qd.to_ribs_archive` with the same objective and
    ``qd_score_offset``).

    >>> from langqd.envs import paper_layout
    >>> qd_score([[60.0, 450.0], [70.0, 460.0], [500.0, 100.0]], paper_layout(), cells=(2, 2))
    2.0
    """
    rows, cols = _cells(cells)
    bds = _as_bds(bds_or_repertoire)
    values = np.ones(len(bds)) if objective is None else np.asarray(objective, dtype=np.float64).reshape(-1)
    if values.shape != (len(bds),) or not np.all(np.isfinite(values)):
        raise InputError(f"objective must be {len(bds)} finite numbers (one per BD), got shape {values.shape}")
    row, col = _cell_of(bds, _bounds_holding(bds, layout), rows, cols)
    flat = row * cols + col
    best = np.full(rows * cols, -np.inf)
    np.maximum.at(best, flat, values)
    filled = best[np.isfinite(best)]
    return float(np.sum(filled - float(offset)))


def _reachable_cells(
    layout: MazeLayout, robot_radius: float, shape: tuple[int, int], bounds: tuple[float, float, float, float]
) -> BoolArray:
    """Cells holding at least one reachable pixel of :func:`langqd.envs.reachable_mask`."""
    from langqd.envs import reachable_mask

    resolution = 1.0 / layout.scale
    pixels = reachable_mask(layout, robot_radius=robot_radius, resolution=resolution)
    x0, y0, x1, y1 = bounds
    centres_y = (np.arange(pixels.shape[0]) + 0.5) * resolution
    centres_x = (np.arange(pixels.shape[1]) + 0.5) * resolution
    pr, pc = np.nonzero(pixels)
    mask = np.zeros(shape, dtype=bool)
    mask[_bin(centres_y[pr], y0, y1, shape[0]), _bin(centres_x[pc], x0, x1, shape[1])] = True
    return mask


def coverage(
    bds_or_repertoire: Any,
    layout: MazeLayout,
    *,
    cells: int | tuple[int, int] = (20, 20),
    robot_radius: float = 10.0,
    reachable: BoolArray | None = None,
) -> float:
    """Fraction of the reachable cells of a ``cells`` grid that hold at least one BD (see :func:`coverage_grid`).

    >>> from langqd.envs import paper_layout
    >>> layout = paper_layout()
    >>> coverage([[60.0, 450.0]], layout, cells=(2, 2))  # the start room: one of four quadrants
    0.25
    """
    return coverage_grid(
        bds_or_repertoire, layout, cells=cells, robot_radius=robot_radius, reachable=reachable
    ).coverage


@dataclass(frozen=True, slots=True, eq=False)
class CoverageHistory:
    """:func:`coverage` of a repertoire's elites found by each generation, merged and per run.

    ``generations`` (G,) are the generation numbers 0 .. the largest in the repertoire's
    ``generation`` column; ``coverage[g]`` is the coverage of the elites with
    ``generation <= generations[g]`` (its last value is :func:`coverage` of the whole
    repertoire); ``runs[r, g]`` the same for the elites of run ``r`` (the ``source`` column of
    a merged repertoire). ``cells`` is the grid, ``(rows, columns)``.
    """

    generations: IntArray
    coverage: FloatArray
    runs: FloatArray
    cells: tuple[int, int]

    @property
    def final(self) -> float:
        """Coverage of the whole repertoire (the last value)."""
        return float(self.coverage[-1]) if len(self.coverage) else 0.0


def coverage_history(
    repertoire: Any,
    layout: MazeLayout,
    *,
    cells: int | tuple[int, int] = (20, 20),
    robot_radius: float = 10.0,
    reachable: BoolArray | None = None,
) -> CoverageHistory:
    """Coverage of the reachable ``cells`` grid by the elites of ``repertoire`` found by each generation.

    ``repertoire`` is a :class:`~langqd.qd.Repertoire` (anything with ``bds``, ``generation``
    and ``source`` columns). The elites are the repertoire's, kept by the end of the search:
    for Novelty Search, whose archive only grows, the curve is the archive's coverage over the
    run; an elite replaced later (MAP-Elites) counts from the generation of its replacement.
    """
    bds = _as_bds(repertoire)
    shape = _cells(cells)
    generation = np.asarray(repertoire.generation, dtype=np.int64).reshape(-1)
    source = getattr(repertoire, "source", None)
    runs_col = np.zeros(len(bds), dtype=np.int64) if source is None else np.asarray(source, dtype=np.int64).reshape(-1)
    if generation.shape != (len(bds),) or runs_col.shape != (len(bds),):
        raise InputError("the repertoire's generation and source columns must have one entry per BD")
    grid = coverage_grid(bds, layout, cells=shape, robot_radius=robot_radius, reachable=reachable)
    mask = np.asarray(grid.reachable)
    last = int(generation.max()) if len(bds) else 0
    gens = np.arange(last + 1, dtype=np.int64)
    n_runs = int(runs_col.max()) + 1 if len(bds) else 1

    def curve(keep: np.ndarray) -> FloatArray:
        out = np.zeros(len(gens), dtype=np.float64)
        for g in gens:
            chosen = bds[keep & (generation <= g)]
            if len(chosen):
                out[g] = coverage_grid(chosen, layout, cells=shape, reachable=mask).coverage
        return out

    everything = np.ones(len(bds), dtype=bool)
    merged = curve(everything)
    per_run = np.stack([curve(runs_col == r) for r in range(n_runs)])
    return CoverageHistory(gens, merged, per_run, shape)
