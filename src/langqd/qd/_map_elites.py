"""MAP-Elites (Mouret and Clune): one elite per cell of a grid over the behaviour space."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from langqd._core._types import IntArray
from langqd.envs import MazeLayout, Rollouts
from langqd.qd._algorithm_config import MapElitesConfig
from langqd.qd._archives import GridArchive
from langqd.qd._base import AskTellBase
from langqd.qd._descriptors import DescriptorFn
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

    It composes three parts: the descriptor function (``descriptor_fn``: any callable turning
    (n, T, 3) poses into (n, d) descriptors, d the number of grid dimensions
    :attr:`MapElitesConfig.grid_shape`; default: the config's ``descriptor``), the grid archive
    and the emitter (parent selection and mutation). A custom ``descriptor_fn`` is not saved in
    checkpoints: :meth:`load` takes it again (``qd.run`` passes the algorithm's on resume).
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
        descriptor_fn: DescriptorFn | None = None,
    ) -> None:
        super().__init__(
            config if config is not None else MapElitesConfig(),
            seed,
            bd_low=bd_low,
            bd_high=bd_high,
            layout=layout,
            descriptor_fn=descriptor_fn,
        )
        cfg = self._config
        self._emitter = self._mutation_emitter(initial_size=cfg.initial_size, batch_size=cfg.batch_size)
        self._grid = GridArchive(
            cfg.grid_shape, self._bd_low, self._bd_high, fitness=cfg.fitness, k=cfg.k, exclude_self=cfg.exclude_self
        )

    def cell_index(self, bds: Sequence[Sequence[float]] | np.ndarray) -> IntArray:
        """Flat (row-major) grid cell of each descriptor (n, d): the final position, or the route's positions.

        With ``descriptor="route"`` a descriptor is :func:`~langqd.qd.route_descriptors`' row and the
        grid :attr:`MapElitesConfig.grid_shape` (each route point in the same box).

        Along each dimension cell ``i`` covers ``[low + i w, low + (i + 1) w)`` with
        ``w = (high - low) / cells``: a BD on an inner border belongs to the upper cell, the
        upper bound itself to the last cell, and BDs outside the bounds to the border cells.
        """
        return self._grid.cell_index(bds)

    # -- hooks ----------------------------------------------------------------------------------
    def _bd_cells(self) -> tuple[int, ...]:
        return self._config.cells

    def _propose(self) -> np.ndarray:
        return self._emitter.ask(self._grid.store, self._rng)  # random genomes until a cell is filled

    def _integrate(self, genomes: np.ndarray, rollouts: Rollouts) -> np.ndarray:
        if self._grid.store is None:
            self._grid.store = self._new_columns()
        born = ColumnStore.from_rollouts(genomes, rollouts, self._generation)
        return self._grid.insert(born, self._descriptors)

    def _elites(self) -> ColumnStore:
        return self._grid.store if self._grid.store is not None else self._new_columns()

    def _fill(self) -> float:
        return self._grid.fill

    def _stores(self) -> dict[str, ColumnStore | None]:
        return {"elites": self._grid.store}

    def _extra_arrays(self) -> dict[str, np.ndarray]:
        return {"cell_of_row": self._grid.cell_of_row}

    def _restore(self, stores: dict[str, ColumnStore | None], arrays: dict[str, np.ndarray]) -> None:
        self._grid.restore(stores["elites"], arrays["cell_of_row"])

    def __repr__(self) -> str:
        return (
            f"MapElites(generation={self._generation}, elites={len(self._grid)}, "
            f"cells={self._config.cells}, fitness={self._config.fitness!r})"
        )
