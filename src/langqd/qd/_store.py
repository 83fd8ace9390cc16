"""The growable column store in which the built-in algorithms keep their evaluated individuals.

A population or an archive changes every generation (rows appended, the oldest or random rows
dropped, cells overwritten), so it lives in preallocated buffers, one per column of
:data:`langqd.qd._columns.ELITE_COLUMNS`, rather than in a frozen :class:`langqd.qd.Repertoire`
rebuilt each time; the repertoire is a snapshot taken from it.
"""

from __future__ import annotations

import numpy as np

from langqd.envs import Rollouts
from langqd.qd._columns import ELITE_COLUMNS, elite_arrays

__all__ = ["ColumnStore"]


class ColumnStore:
    """Growable column store of evaluated individuals (amortised O(1) append, cheap removal).

    Rows ``[start, start + n)`` of the buffers are valid; dropping the oldest rows moves
    ``start``, appending past the capacity compacts or doubles the buffers. The columns are
    those of :data:`~langqd.qd._columns.ELITE_COLUMNS`, sized by the run's genome size,
    episode length and observation size.
    """

    def __init__(self, genome_size: int, steps: int, obs_dim: int, capacity: int = 0) -> None:
        self.sizes = {"G": int(genome_size), "T": int(steps), "D": int(obs_dim)}
        self._start = 0
        self._n = 0
        self._buffers = self._allocate(max(int(capacity), 0))

    def _allocate(self, capacity: int) -> dict[str, np.ndarray]:
        return {
            name: np.empty(spec.shape(capacity, self.sizes), dtype=spec.dtype) for name, spec in ELITE_COLUMNS.items()
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ColumnStore:
        """A store holding copies of ``arrays`` (one per elite column, equal lengths)."""
        g = arrays["genomes"].shape[1]
        _, t, d = arrays["observations"].shape
        out = cls(g, t, d, capacity=len(arrays["genomes"]))
        out.append(arrays)
        return out

    @classmethod
    def from_rollouts(cls, genomes: np.ndarray, rollouts: Rollouts, generation: int) -> ColumnStore:
        """A store of freshly evaluated individuals (novelty 0 until scored)."""
        n = len(genomes)
        return cls.from_arrays(
            elite_arrays(
                genomes,
                rollouts,
                generation=np.full(n, generation, dtype=np.int64),
                novelty=np.zeros(n, dtype=np.float64),
            )
        )

    @classmethod
    def from_prefixed(cls, arrays: dict[str, np.ndarray], prefix: str) -> ColumnStore:
        """The store that :meth:`prefixed` wrote into ``arrays`` under ``prefix`` (a checkpoint's arrays)."""
        return cls.from_arrays({name: arrays[f"{prefix}.{name}"] for name in ELITE_COLUMNS})

    def __len__(self) -> int:
        return self._n

    def column(self, name: str) -> np.ndarray:
        """A view of the valid rows of column ``name``."""
        return self._buffers[name][self._start : self._start + self._n]

    @property
    def bds(self) -> np.ndarray:
        """(n, 2) final positions."""
        return self._buffers["poses"][self._start : self._start + self._n, -1, :2]

    def arrays(self) -> dict[str, np.ndarray]:
        """Views of every valid column."""
        return {name: self.column(name) for name in ELITE_COLUMNS}

    def prefixed(self, prefix: str) -> dict[str, np.ndarray]:
        """Views of every valid column named ``<prefix>.<column>``, for one checkpoint file of several stores."""
        return {f"{prefix}.{name}": col for name, col in self.arrays().items()}

    def append(self, arrays: dict[str, np.ndarray]) -> None:
        """Append rows (a dict of columns, e.g. another store's :meth:`arrays`)."""
        k = len(arrays["genomes"])
        if k == 0:
            return
        capacity = len(self._buffers["genomes"])
        if self._start + self._n + k > capacity:
            if self._n + k <= capacity and self._start > 0:
                for buf in self._buffers.values():  # compact to the front
                    buf[: self._n] = buf[self._start : self._start + self._n]
            else:
                new = self._allocate(max(2 * capacity, self._n + k, 16))
                for name, buf in self._buffers.items():
                    new[name][: self._n] = buf[self._start : self._start + self._n]
                self._buffers = new
            self._start = 0
        end = self._start + self._n
        for name in ELITE_COLUMNS:
            self._buffers[name][end : end + k] = arrays[name]
        self._n += k

    def take(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Copies of the valid rows ``rows`` (indices relative to the valid range)."""
        idx = np.asarray(rows, dtype=np.int64) + self._start
        return {name: self._buffers[name][idx] for name in ELITE_COLUMNS}

    def drop_oldest(self, count: int) -> None:
        """Remove the first ``count`` valid rows (insertion order is kept)."""
        count = min(max(int(count), 0), self._n)
        self._start += count
        self._n -= count

    def drop_rows(self, rows: np.ndarray) -> None:
        """Remove the valid rows ``rows``; the last rows move into the holes (order is not kept)."""
        drop = np.unique(np.asarray(rows, dtype=np.int64))
        if drop.size == 0:
            return
        n_left = self._n - drop.size
        holes = drop[drop < n_left]
        tail = np.arange(n_left, self._n)
        movers = tail[~np.isin(tail, drop)]
        for buf in self._buffers.values():
            buf[self._start + holes] = buf[self._start + movers]
        self._n = n_left

    def assign(self, rows: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
        """Overwrite the valid rows ``rows`` with ``arrays`` (same number of rows)."""
        idx = np.asarray(rows, dtype=np.int64) + self._start
        for name in ELITE_COLUMNS:
            self._buffers[name][idx] = arrays[name]
