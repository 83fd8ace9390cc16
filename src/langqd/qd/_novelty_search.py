"""Novelty Search (Lehman and Stanley) with an archive, as in the original run (SPEC section 3)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel

from langqd.envs import Rollouts
from langqd.errors import InputError
from langqd.qd._config import NoveltySearchConfig
from langqd.qd._protocol import _AskTellBase, _Columns, grid_fill

if TYPE_CHECKING:
    from typing import Self

__all__ = ["NoveltySearch"]


class NoveltySearch(_AskTellBase[NoveltySearchConfig]):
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
    novelty when it entered the archive. ``bd_low`` / ``bd_high`` only set the grid used to
    report the archive's ``fill`` in :meth:`stats` (default: the paper maze's [0, 600]^2).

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

    def __init__(
        self,
        config: NoveltySearchConfig | None = None,
        *,
        seed: int | np.random.Generator | None = None,
        bd_low: Sequence[float] = (0.0, 0.0),
        bd_high: Sequence[float] = (600.0, 600.0),
    ) -> None:
        super().__init__(config if config is not None else NoveltySearchConfig(), seed)
        self._bd_low = np.asarray(bd_low, dtype=np.float64)
        self._bd_high = np.asarray(bd_high, dtype=np.float64)
        cells = self._config.stats_cells
        if (
            self._bd_low.shape != (len(cells),)
            or self._bd_high.shape != (len(cells),)
            or not np.all(np.isfinite(self._bd_low) & np.isfinite(self._bd_high))
            or not np.all(self._bd_low < self._bd_high)
        ):
            raise InputError(
                f"bd_low and bd_high must be finite, of length {len(cells)} (as config.stats_cells) with "
                f"bd_low < bd_high; got {tuple(bd_low)} and {tuple(bd_high)}"
            )
        self._population: _Columns | None = None
        self._archive: _Columns | None = None

    @property
    def population(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the current population's genomes (mu, G) and BDs (mu, 2)."""
        if self._population is None:
            return np.zeros((0, self._genome_size)), np.zeros((0, 2))
        return self._population.column("genomes").copy(), self._population.bds.copy()

    # -- hooks ----------------------------------------------------------------------------------
    def _propose(self) -> np.ndarray:
        cfg = self._config
        if self._population is None:
            return self._random_genomes(cfg.pop_size)
        parents = self._rng.integers(0, len(self._population), size=cfg.offspring)
        return self._mutate(self._population.take(parents)["genomes"])

    def _integrate(self, genomes: np.ndarray, rollouts: Rollouts) -> np.ndarray:
        cfg = self._config
        born = _Columns.from_rollouts(genomes, rollouts, self._generation)
        if self._archive is None:
            self._archive = self._new_columns()
        if self._population is None:  # generation 1: the random population, no archive yet
            combined = born
        else:  # a copy: the population stays intact if anything below raises
            combined = _Columns.from_arrays(self._population.arrays())
            combined.append(born.arrays())
        bds = combined.bds
        reference = np.concatenate([bds, self._archive.bds]) if len(self._archive) else bds
        scores = self._novelty_of(bds, reference)
        combined.column("novelty")[:] = scores
        if self._population is not None:
            self._grow_archive(combined, scores)
        order = np.argsort(-scores, kind="stable")[: cfg.pop_size]
        self._population = _Columns.from_arrays(combined.take(order))
        return scores

    def _grow_archive(self, combined: _Columns, scores: np.ndarray) -> None:
        cfg = self._config
        assert self._archive is not None
        if cfg.archive_add > 0:
            if cfg.archive_add_mode == "random":
                chosen = self._rng.choice(len(combined), size=cfg.archive_add, replace=False)
            else:
                chosen = np.argsort(-scores, kind="stable")[: cfg.archive_add]
            chosen = chosen[scores[chosen] > cfg.novelty_threshold]
            self._archive.append(combined.take(chosen))
        excess = len(self._archive) - cfg.archive_max
        if excess > 0:
            if cfg.archive_removal == "oldest":
                self._archive.drop_oldest(excess)
            else:
                self._archive.drop_rows(self._rng.choice(len(self._archive), size=excess, replace=False))

    def _elites(self) -> _Columns:
        return self._archive if self._archive is not None else self._new_columns()

    def _fill(self) -> float:
        return grid_fill(self._elites().bds, self._bd_low, self._bd_high, self._config.stats_cells)

    def _state_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for prefix, store in (("population", self._population), ("archive", self._archive)):
            if store is not None:
                out.update({f"{prefix}.{name}": col for name, col in store.arrays().items()})
        return out

    def _state_extra(self) -> dict[str, Any]:
        return {
            "bd_low": self._bd_low.tolist(),
            "bd_high": self._bd_high.tolist(),
            "has_population": self._population is not None,
            "has_archive": self._archive is not None,
        }

    @classmethod
    def _from_state(cls, config: BaseModel, extra: Any) -> Self:
        assert isinstance(config, NoveltySearchConfig)
        return cls(config, seed=0, bd_low=extra["bd_low"], bd_high=extra["bd_high"])

    def _restore(self, arrays: dict[str, np.ndarray], extra: Any) -> None:
        def store(prefix: str) -> _Columns:
            return _Columns.from_arrays({name: arrays[f"{prefix}.{name}"] for name in _Columns.NAMES})

        self._population = store("population") if extra["has_population"] else None
        self._archive = store("archive") if extra["has_archive"] else None

    def __repr__(self) -> str:
        size = 0 if self._archive is None else len(self._archive)
        return f"NoveltySearch(generation={self._generation}, archive={size}, pop_size={self._config.pop_size})"
