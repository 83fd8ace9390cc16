"""MAP-Elites (Mouret and Clune): one elite per cell of a grid over the behaviour space."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from langqd._core._grid import grid_cells
from langqd._core._types import IntArray
from langqd.envs import MazeLayout, Rollouts
from langqd.errors import FormatError
from langqd.qd._algorithm_config import MapElitesConfig
from langqd.qd._base import AskTellBase
from langqd.qd._store import ColumnStore

__all__ = ["MapElites"]


class MapElites(AskTellBase[MapElitesConfig]):
    """MAP-Elites on a regular grid over ``[bd_low, bd_high]``, driven by ask/tell.

    * Generation 1: ``ask()`` returns ``initial_size`` uniform random genomes.
    * Later generations: ``batch_size`` polynomial bounded mutants of elites drawn uniformly
      (with replacement) from the occupied cells.
    * ``tell`` puts each individual in the cell of its BD (see :meth:`cell_index`). With
      ``fitness=None`` (default) an empty cell takes the first individual of the batch that
      lands in it and an occupied cell never changes. With ``fitness="novelty"`` every
      individual and elite is scored by novelty against elites + batch, and a cell takes its
      most novel newcomer if that beats the occupant's current novelty.

    The repertoire holds the elites in the order their cells were first filled; each row
    keeps the generation it was evaluated in and its novelty when it entered the grid.
    ``stats().fill`` is the fraction of occupied cells. The bounds are ``bd_low`` /
    ``bd_high`` when given, else ``config.bd_bounds``, else those of ``layout``
    (:attr:`~langqd.envs.MazeLayout.bd_bounds`: pass the layout the genomes are evaluated on,
    as the ``repertoire`` stage does), else the paper maze's behaviour space [0, 600]^2.
    """

    _KIND = "langqd.map-elites-state"
    _ALGORITHM = "map_elites"
    _CONFIG = MapElitesConfig
    _BD_CELLS_HINT = "one per grid dimension of config.cells"

    def __init__(
        self,
        config: MapElitesConfig | None = None,
        *,
        seed: int | np.random.Generator | None = None,
        bd_low: Sequence[float] | None = None,
        bd_high: Sequence[float] | None = None,
        layout: MazeLayout | None = None,
    ) -> None:
        super().__init__(
            config if config is not None else MapElitesConfig(), seed, bd_low=bd_low, bd_high=bd_high, layout=layout
        )
        self._n_cells = int(np.prod(self._config.grid_shape))
        self._row_of_cell = np.full(self._n_cells, -1, dtype=np.int64)  # elite row per cell, -1 if empty
        self._cell_of_row = np.zeros(0, dtype=np.int64)
        self._elites_store: ColumnStore | None = None

    def cell_index(self, bds: Sequence[Sequence[float]] | np.ndarray) -> IntArray:
        """Flat (row-major) grid cell of each descriptor (n, d): the final position, or the route's positions.

        With ``descriptor="route"`` a descriptor is :func:`~langqd.qd.route_descriptors`' row and the
        grid :attr:`MapElitesConfig.grid_shape` (each route point in the same box).

        Along each dimension cell ``i`` covers ``[low + i w, low + (i + 1) w)`` with
        ``w = (high - low) / cells``: a BD on an inner border belongs to the upper cell, the
        upper bound itself to the last cell, and BDs outside the bounds to the border cells.
        """
        shape = self._config.grid_shape
        repeat = len(shape) // len(self._bd_low)  # descriptor="route": the same box for every route point
        low, high = np.tile(self._bd_low, repeat), np.tile(self._bd_high, repeat)
        return grid_cells(np.asarray(bds, dtype=np.float64), low, high, shape)

    # -- hooks ----------------------------------------------------------------------------------
    def _bd_cells(self) -> tuple[int, ...]:
        return self._config.cells

    def _propose(self) -> np.ndarray:
        cfg = self._config
        store = self._elites_store
        if store is None or len(store) == 0:
            return self._random_genomes(cfg.initial_size)
        parents = self._rng.integers(0, len(store), size=cfg.batch_size)
        return self._mutate(store.take(parents)["genomes"])

    def _integrate(self, genomes: np.ndarray, rollouts: Rollouts) -> np.ndarray:
        if self._elites_store is None:
            self._elites_store = self._new_columns()
        store = self._elites_store
        born = ColumnStore.from_rollouts(genomes, rollouts, self._generation)
        bds = self._descriptors(born)
        cells = self.cell_index(bds)
        n_elites = len(store)
        reference = np.concatenate([self._descriptors(store), bds]) if n_elites else bds
        if self._config.fitness == "novelty":
            scores_all = self._novelty_of(reference, reference)
            occupant_scores, scores = scores_all[:n_elites], scores_all[n_elites:]
            order = np.argsort(-scores, kind="stable")  # the most novel newcomer of a cell comes first
        else:
            scores = self._novelty_of(bds, reference)
            occupant_scores = np.zeros(n_elites)
            order = np.arange(len(bds))
        born.column("novelty")[:] = scores
        _, first = np.unique(cells[order], return_index=True)
        winners = order[first]  # one candidate per touched cell
        rows = self._row_of_cell[cells[winners]]
        empty = rows < 0
        if self._config.fitness == "novelty":
            current = np.where(empty, np.inf, occupant_scores[np.maximum(rows, 0)] if n_elites else np.inf)
            better = ~empty & (scores[winners] > current)
            replace = winners[better]
            if replace.size:
                store.assign(rows[better], born.take(replace))
        new = np.sort(winners[empty])  # fill new cells in batch order
        if new.size:
            store.append(born.take(new))
            self._row_of_cell[cells[new]] = np.arange(n_elites, n_elites + new.size)
            self._cell_of_row = np.concatenate([self._cell_of_row, cells[new]])
        return scores

    def _elites(self) -> ColumnStore:
        return self._elites_store if self._elites_store is not None else self._new_columns()

    def _fill(self) -> float:
        return len(self._cell_of_row) / self._n_cells  # one elite per filled cell: no grid pass needed

    def _stores(self) -> dict[str, ColumnStore | None]:
        return {"elites": self._elites_store}

    def _extra_arrays(self) -> dict[str, np.ndarray]:
        return {"cell_of_row": self._cell_of_row}

    def _restore(self, stores: dict[str, ColumnStore | None], arrays: dict[str, np.ndarray]) -> None:
        self._elites_store = stores["elites"]
        cell_of_row = np.asarray(arrays["cell_of_row"], dtype=np.int64)
        n_rows = 0 if self._elites_store is None else len(self._elites_store)
        if cell_of_row.shape != (n_rows,) or (n_rows and (cell_of_row.min() < 0 or cell_of_row.max() >= self._n_cells)):
            raise FormatError(f"MapElites checkpoint: cell_of_row does not match the {n_rows} stored elites")
        self._cell_of_row = cell_of_row
        self._row_of_cell[cell_of_row] = np.arange(n_rows)

    def __repr__(self) -> str:
        return (
            f"MapElites(generation={self._generation}, elites={len(self._cell_of_row)}, "
            f"cells={self._config.cells}, fitness={self._config.fitness!r})"
        )
