"""The archive parts of the built-in algorithms: Novelty Search's novelty archive and MAP-Elites' grid of cells."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np

from langqd._core._grid import grid_cells
from langqd._core._types import Float64Array, IntArray
from langqd.errors import FormatError, InputError
from langqd.qd._novelty import novelty
from langqd.qd._store import ColumnStore

__all__ = ["GridArchive", "NoveltyArchive", "novelty_or_zero"]

#: What an archive asks of its algorithm: the descriptors of every row of a store.
Describe = Callable[[ColumnStore], Float64Array]


def novelty_or_zero(bds: np.ndarray, reference: np.ndarray, k: int, exclude_self: bool) -> Float64Array:
    """:func:`~langqd.qd.novelty` with ``k`` and ``exclude_self``; 0 where there is nobody to compare with."""
    if len(reference) - int(exclude_self) < 1:
        return np.zeros(len(bds), dtype=np.float64)
    return novelty(bds, reference, k, exclude_self=exclude_self)


class NoveltyArchive:
    """Novelty Search's archive: past individuals that novelty is measured against, grown and cut back each generation.

    :meth:`novelty` scores candidates against the candidates themselves plus the archive
    (``k`` nearest neighbours, ``exclude_self``). :meth:`add` then considers ``add_count`` of
    them (a uniform sample when ``add_mode="random"``, else the most novel), keeps those whose
    novelty is strictly above ``threshold``, and cuts the archive back to ``capacity`` (random
    rows, or the oldest, by ``removal``). The rows live in :attr:`store`, ``None`` until the
    algorithm opens it at its first generation (a checkpoint records whether it exists).
    """

    def __init__(
        self,
        *,
        k: int,
        exclude_self: bool,
        add_count: int,
        add_mode: Literal["random", "most_novel"],
        threshold: float,
        capacity: int,
        removal: Literal["random", "oldest"],
    ) -> None:
        self.k, self.exclude_self = k, exclude_self
        self.add_count, self.add_mode, self.threshold = add_count, add_mode, threshold
        self.capacity, self.removal = capacity, removal
        self.store: ColumnStore | None = None

    def __len__(self) -> int:
        return 0 if self.store is None else len(self.store)

    def novelty(self, described: np.ndarray, describe: Describe) -> Float64Array:
        """Novelty of each candidate descriptor against the candidates (``described``, first) plus the archive."""
        archived = describe(self.store) if self.store is not None and len(self.store) else None
        reference = described if archived is None else np.concatenate([described, archived])
        return novelty_or_zero(described, reference, self.k, self.exclude_self)

    def add(self, candidates: ColumnStore, scores: np.ndarray, rng: np.random.Generator) -> None:
        """Let up to ``add_count`` of ``candidates`` (scored ``scores``) in, then cut back to ``capacity``."""
        if self.store is None:
            raise InputError("the novelty archive is not open yet: set its store before adding to it")
        if self.add_count > 0:
            if self.add_mode == "random":
                chosen = rng.choice(len(candidates), size=self.add_count, replace=False)
            else:
                chosen = np.argsort(-scores, kind="stable")[: self.add_count]
            chosen = chosen[scores[chosen] > self.threshold]
            self.store.append(candidates.take(chosen))
        excess = len(self.store) - self.capacity
        if excess > 0:
            if self.removal == "oldest":
                self.store.drop_oldest(excess)
            else:
                self.store.drop_rows(rng.choice(len(self.store), size=excess, replace=False))

    def __repr__(self) -> str:
        return f"NoveltyArchive(size={len(self)}, capacity={self.capacity}, removal={self.removal!r})"


class GridArchive:
    """MAP-Elites' archive: a regular grid over a box of the descriptor space, one elite per cell.

    ``grid_shape`` cells over ``[low, high]`` (one side per grid dimension, or per coordinate of
    a repeated point: a route descriptor uses the same box for every route point). With
    ``fitness=None`` an empty cell takes the first newcomer of a batch and an occupied cell never
    changes; with ``fitness="novelty"`` every newcomer and elite is scored by novelty (``k``,
    ``exclude_self``) against elites + batch, and a cell takes its most novel newcomer if that
    beats its occupant. The elites live in :attr:`store` in the order their cells were first
    filled; :attr:`cell_of_row` says each one's cell.
    """

    def __init__(
        self,
        grid_shape: Sequence[int],
        low: np.ndarray,
        high: np.ndarray,
        *,
        fitness: Literal["novelty"] | None,
        k: int,
        exclude_self: bool,
    ) -> None:
        self.grid_shape = tuple(int(c) for c in grid_shape)
        self.low, self.high = low, high
        self.fitness, self.k, self.exclude_self = fitness, k, exclude_self
        self.n_cells = int(np.prod(self.grid_shape))
        self.row_of_cell = np.full(self.n_cells, -1, dtype=np.int64)  # elite row per cell, -1 if empty
        self.cell_of_row = np.zeros(0, dtype=np.int64)
        self.store: ColumnStore | None = None

    def __len__(self) -> int:
        return len(self.cell_of_row)

    @property
    def fill(self) -> float:
        """The fraction of cells holding an elite."""
        return len(self.cell_of_row) / self.n_cells  # one elite per filled cell: no grid pass needed

    def cell_index(self, bds: Sequence[Sequence[float]] | np.ndarray) -> IntArray:
        """Flat (row-major) cell of each descriptor (n, d); outside the box: the border cells."""
        repeat = len(self.grid_shape) // len(self.low)  # a route: the same box for every route point
        low, high = np.tile(self.low, repeat), np.tile(self.high, repeat)
        return grid_cells(np.asarray(bds, dtype=np.float64), low, high, self.grid_shape)

    def insert(self, born: ColumnStore, describe: Describe) -> Float64Array:
        """Put each newcomer of ``born`` in its cell (writing its novelty into ``born``); return the novelties."""
        if self.store is None:
            raise InputError("the grid archive is not open yet: set its store before inserting into it")
        store = self.store
        bds = describe(born)
        cells = self.cell_index(bds)
        n_elites = len(store)
        reference = np.concatenate([describe(store), bds]) if n_elites else bds
        if self.fitness == "novelty":
            scores_all = novelty_or_zero(reference, reference, self.k, self.exclude_self)
            occupant_scores, scores = scores_all[:n_elites], scores_all[n_elites:]
            order = np.argsort(-scores, kind="stable")  # the most novel newcomer of a cell comes first
        else:
            scores = novelty_or_zero(bds, reference, self.k, self.exclude_self)
            occupant_scores = np.zeros(n_elites)
            order = np.arange(len(bds))
        born.column("novelty")[:] = scores
        _, first = np.unique(cells[order], return_index=True)
        winners = order[first]  # one candidate per touched cell
        rows = self.row_of_cell[cells[winners]]
        empty = rows < 0
        if self.fitness == "novelty":
            current = np.where(empty, np.inf, occupant_scores[np.maximum(rows, 0)] if n_elites else np.inf)
            better = ~empty & (scores[winners] > current)
            replace = winners[better]
            if replace.size:
                store.assign(rows[better], born.take(replace))
        new = np.sort(winners[empty])  # fill new cells in batch order
        if new.size:
            store.append(born.take(new))
            self.row_of_cell[cells[new]] = np.arange(n_elites, n_elites + new.size)
            self.cell_of_row = np.concatenate([self.cell_of_row, cells[new]])
        return scores

    def restore(self, store: ColumnStore | None, cell_of_row: np.ndarray) -> None:
        """Take back a checkpoint's elites and their cells (FormatError if they do not match)."""
        cells = np.asarray(cell_of_row, dtype=np.int64)
        n_rows = 0 if store is None else len(store)
        if cells.shape != (n_rows,) or (n_rows and (cells.min() < 0 or cells.max() >= self.n_cells)):
            raise FormatError(f"MapElites checkpoint: cell_of_row does not match the {n_rows} stored elites")
        self.store = store
        self.cell_of_row = cells
        self.row_of_cell[cells] = np.arange(n_rows)

    def __repr__(self) -> str:
        return f"GridArchive(elites={len(self)}, grid_shape={self.grid_shape}, fitness={self.fitness!r})"
