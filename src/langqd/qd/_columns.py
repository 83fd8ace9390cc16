"""The elite columns, declared once: what each row of a search's store and of a repertoire holds.

Modelled on pyribs' ``ArrayStore`` field description (a mapping from a field's name to the
shape of one row and its dtype): :data:`ELITE_COLUMNS` says, for every column an evaluated
individual has, its dtype and the shape of one row. :class:`langqd.qd._store.ColumnStore`
allocates its buffers from it and :class:`langqd.qd.Repertoire` validates, saves, loads and
merges its arrays by it (:data:`REPERTOIRE_COLUMNS`, which adds the merged run's ``source``),
so a new column is added in one place.

Row shapes name the sizes that are fixed per run rather than per library symbolically: ``"G"``
genes per genome, ``"T"`` steps per episode, ``"D"`` observation values per step.

:class:`langqd.envs.Rollouts` declares its own three trajectory columns (``observations``,
``actions``, ``poses``): ``envs`` sits below ``qd`` and may not import it, and a rollout is an
environment record that exists without any search. ``tests/qd/test_columns.py`` keeps the two
declarations in agreement.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from langqd.envs import Rollouts

__all__ = ["ELITE_COLUMNS", "REPERTOIRE_COLUMNS", "ColumnSpec", "elite_arrays"]


@dataclass(frozen=True, slots=True)
class ColumnSpec:
    """One column: the dtype of its values and the shape of one row (ints, or ``"G"``/``"T"``/``"D"``)."""

    dtype: type[np.generic]
    row: tuple[int | str, ...]

    @property
    def ndim(self) -> int:
        """Rank of the whole column (rows first)."""
        return 1 + len(self.row)

    def shape(self, n: int, sizes: Mapping[str, int]) -> tuple[int, ...]:
        """The shape of ``n`` rows, with the symbolic sizes taken from ``sizes`` (e.g. ``{"T": 400}``)."""
        return (int(n), *(int(sizes[dim]) if isinstance(dim, str) else dim for dim in self.row))


#: What every evaluated individual of a search has, in storage order: its genome, its rollout
#: (as :class:`langqd.envs.Rollouts`), the generation it was evaluated in and its novelty.
ELITE_COLUMNS: Mapping[str, ColumnSpec] = MappingProxyType(
    {
        "genomes": ColumnSpec(np.float64, ("G",)),
        "observations": ColumnSpec(np.float32, ("T", "D")),
        "actions": ColumnSpec(np.float32, ("T", 2)),
        "poses": ColumnSpec(np.float64, ("T", 3)),
        "generation": ColumnSpec(np.int64, ()),
        "novelty": ColumnSpec(np.float64, ()),
    }
)

#: A repertoire's columns: the elite columns plus ``source``, the index of the run each elite
#: came from in a merged repertoire (a search's own store has no use for it).
REPERTOIRE_COLUMNS: Mapping[str, ColumnSpec] = MappingProxyType({**ELITE_COLUMNS, "source": ColumnSpec(np.int64, ())})


def elite_arrays(
    genomes: np.ndarray, rollouts: Rollouts, *, generation: np.ndarray, novelty: np.ndarray
) -> dict[str, np.ndarray]:
    """The :data:`ELITE_COLUMNS` of evaluated genomes: the genomes, their rollouts' arrays, and the given rest.

    The one place that says which :class:`~langqd.envs.Rollouts` array fills which column,
    for the search's store and for :meth:`langqd.qd.Repertoire.from_rollouts` alike.
    """
    return {
        "genomes": genomes,
        "observations": rollouts.observations,
        "actions": rollouts.actions,
        "poses": rollouts.poses,
        "generation": generation,
        "novelty": novelty,
    }
