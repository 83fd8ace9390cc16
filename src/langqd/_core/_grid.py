"""Regular grids over the behaviour space: which cell a BD falls in, and how many cells are filled.

MAP-Elites keeps one elite per cell of such a grid; Novelty Search reports the fill of one over
its archive (``GenerationStats.fill``); ``langqd.annotate.route_counts`` counts routes per cell of
one. All go through :func:`grid_cells`, so a BD on a cell border lands in the same cell for each.
"""

from __future__ import annotations

import numpy as np

from langqd.errors import InputError

__all__ = ["grid_cells", "grid_fill"]


def grid_fill(bds: np.ndarray, low: np.ndarray, high: np.ndarray, cells: tuple[int, ...]) -> float:
    """Fraction of the cells of a regular grid over ``[low, high]`` holding at least one of ``bds``."""
    total = int(np.prod(cells))
    if len(bds) == 0:
        return 0.0
    return float(np.unique(grid_cells(bds, low, high, cells)).size) / total


def grid_cells(bds: np.ndarray, low: np.ndarray, high: np.ndarray, cells: tuple[int, ...]) -> np.ndarray:
    """Flat (row-major) cell index of each BD in a regular grid of ``cells`` over ``[low, high]``.

    Cell ``i`` of a dimension covers ``[low + i w, low + (i + 1) w)`` with ``w = (high - low) / cells``;
    a BD on an inner border belongs to the upper cell, ``high`` itself to the last cell, and BDs
    outside the bounds are clipped into the border cells.
    """
    arr = np.asarray(bds, dtype=np.float64)
    c = np.asarray(cells, dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] != c.size:
        raise InputError(f"bds must have shape (n, {c.size}) for a {c.size}-d grid, got {arr.shape}")
    # multiply before dividing: a BD exactly on a border lands exactly on an integer
    scaled = np.floor((arr - low) * c / (high - low))
    idx = np.clip(scaled, 0, c - 1).astype(np.int64)
    flat: np.ndarray = np.asarray(np.ravel_multi_index(tuple(idx.T), tuple(int(x) for x in c)), dtype=np.int64)
    return flat
