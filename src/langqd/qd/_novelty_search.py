"""Novelty Search (Lehman and Stanley) with an archive, as in the original run (SPEC section 3)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from langqd.envs import MazeLayout, Rollouts
from langqd.qd._algorithm_config import NoveltySearchConfig
from langqd.qd._archives import NoveltyArchive
from langqd.qd._base import AskTellBase
from langqd.qd._descriptors import DescriptorFn
from langqd.qd._store import ColumnStore

__all__ = ["NoveltySearch"]


class NoveltySearch(AskTellBase[NoveltySearchConfig]):
    """Novelty Search with an archive, driven by ask/tell (the caller evaluates the genomes).

    * Generation 1: ``ask()`` returns ``pop_size`` uniform random genomes; after ``tell`` they
      are the population, scored against themselves (the archive starts empty).
    * Every later generation: ``ask()`` returns ``offspring`` children, each a polynomial
      bounded mutation of a parent drawn uniformly (with replacement) from the population.
      ``tell`` scores parents + children by :func:`langqd.qd.novelty` against archive +
      parents + children (``k``, ``exclude_self``), adds ``archive_add`` of the parents +
      children to the archive (a uniform sample, or the most novel) if their novelty is above
      ``novelty_threshold``, cuts the archive back to ``archive_max`` (random rows, or the
      oldest), and keeps the ``pop_size`` most novel as the next population (ties: parents
      first, then in order).

    The repertoire is the archive; each row keeps the generation it was evaluated in and its
    novelty when it entered the archive. The BD bounds only set the grid used to report the
    archive's ``fill`` in :meth:`stats`: ``bd_low`` / ``bd_high`` when given, else
    ``config.bd_bounds``, else those of ``layout`` (the layout the genomes are evaluated on),
    else the paper maze's [0, 600]^2.

    It composes three parts: the descriptor function (``descriptor_fn``: any callable turning
    (n, T, 3) poses into (n, d) descriptors; default: the config's ``descriptor``), the novelty
    archive and the emitter (parent selection and mutation). A custom ``descriptor_fn`` is not
    saved in checkpoints: :meth:`load` takes it again (``qd.run`` passes the algorithm's on resume).

    >>> from langqd.qd import NoveltySearchConfig, evaluate_genomes
    >>> from langqd.envs import MazeConfig
    >>> ns = NoveltySearch(NoveltySearchConfig(pop_size=8, offspring=8), seed=0)
    >>> for _ in range(3):
    ...     genomes = ns.ask()
    ...     ns.tell(genomes, evaluate_genomes(genomes, config=MazeConfig(episode_steps=20)))
    >>> ns.stats().generation, len(ns.repertoire())
    (3, 12)
    """

    _KIND = "langqd.novelty-search-state"
    _ALGORITHM = "novelty_search"
    _CONFIG = NoveltySearchConfig
    _BD_CELLS_HINT = "as config.stats_cells"

    def __init__(
        self,
        config: NoveltySearchConfig | None = None,
        *,
        seed: int | np.random.Generator | None = None,
        bd_low: Sequence[float] | None = None,
        bd_high: Sequence[float] | None = None,
        layout: MazeLayout | None = None,
        descriptor_fn: DescriptorFn | None = None,
    ) -> None:
        super().__init__(
            config if config is not None else NoveltySearchConfig(),
            seed,
            bd_low=bd_low,
            bd_high=bd_high,
            layout=layout,
            descriptor_fn=descriptor_fn,
        )
        cfg = self._config
        self._population: ColumnStore | None = None
        self._emitter = self._mutation_emitter(initial_size=cfg.pop_size, batch_size=cfg.offspring)
        self._archive = NoveltyArchive(
            k=cfg.k,
            exclude_self=cfg.exclude_self,
            add_count=cfg.archive_add,
            add_mode=cfg.archive_add_mode,
            threshold=cfg.novelty_threshold,
            capacity=cfg.archive_max,
            removal=cfg.archive_removal,
        )

    @property
    def population(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the current population's genomes (mu, G) and BDs (mu, 2)."""
        if self._population is None:
            return np.zeros((0, self._genome_size)), np.zeros((0, 2))
        return self._population.column("genomes").copy(), self._population.bds.copy()

    # -- hooks ----------------------------------------------------------------------------------
    def _bd_cells(self) -> tuple[int, ...]:
        return self._config.stats_cells

    def _propose(self) -> np.ndarray:
        return self._emitter.ask(self._population, self._rng)  # random genomes until there is a population

    def _integrate(self, genomes: np.ndarray, rollouts: Rollouts) -> np.ndarray:
        cfg = self._config
        born = ColumnStore.from_rollouts(genomes, rollouts, self._generation)
        if self._archive.store is None:
            self._archive.store = self._new_columns()
        if self._population is None:  # generation 1: the random population, no archive yet
            combined = born
        else:  # a copy: the population stays intact if anything below raises
            combined = ColumnStore.from_arrays(self._population.arrays())
            combined.append(born.arrays())
        scores = self._archive.novelty(self._descriptors(combined), self._descriptors)
        combined.column("novelty")[:] = scores
        if self._population is not None:
            self._archive.add(combined, scores, self._rng)
        order = np.argsort(-scores, kind="stable")[: cfg.pop_size]
        self._population = ColumnStore.from_arrays(combined.take(order))
        return scores

    def _elites(self) -> ColumnStore:
        return self._archive.store if self._archive.store is not None else self._new_columns()

    def _stores(self) -> dict[str, ColumnStore | None]:
        return {"population": self._population, "archive": self._archive.store}

    def _restore(self, stores: dict[str, ColumnStore | None], arrays: dict[str, np.ndarray]) -> None:
        self._population, self._archive.store = stores["population"], stores["archive"]

    def __repr__(self) -> str:
        size = len(self._archive)
        return f"NoveltySearch(generation={self._generation}, archive={size}, pop_size={self._config.pop_size})"
