"""Splitting a repertoire's rows into seeded train / validation / test parts."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from langqd._core._rng import as_generator
from langqd._core._validate import check_int, is_int
from langqd.errors import ConfigError
from langqd.qd._repertoire import Repertoire

__all__ = ["split", "split_rows"]


def _split_counts(n: int, fractions: Sequence[float] | Sequence[int]) -> list[int]:
    """Part sizes from counts (ints summing to n) or fractions (floats summing to 1, largest remainder)."""
    values = list(fractions)
    if len(values) != 3:
        raise ConfigError(f"split needs three sizes (train, val, test), got {len(values)}: {fractions!r}")
    if all(is_int(v, numpy=True) for v in values):
        counts = [int(v) for v in values]
        if any(c < 0 for c in counts) or sum(counts) != n:
            raise ConfigError(f"split counts must be >= 0 and sum to the repertoire size {n}, got {counts}")
        return counts
    fr = [float(v) for v in values]
    if any(not math.isfinite(f) or f < 0 for f in fr) or not math.isclose(sum(fr), 1.0, abs_tol=1e-9):
        raise ConfigError(f"split fractions must be >= 0 and sum to 1 (or pass three int counts), got {fr}")
    exact = [f * n for f in fr]
    counts = [math.floor(e) for e in exact]
    order = sorted(range(3), key=lambda k: (-(exact[k] - counts[k]), k))
    for k in order[: n - sum(counts)]:
        counts[k] += 1
    return counts


def split_rows(
    n_rows: int,
    fractions: Sequence[float] | Sequence[int] = (0.9, 0.05, 0.05),
    *,
    seed: int | np.random.Generator | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted, disjoint train / validation / test row indices covering ``range(n_rows)``.

    ``fractions`` are three floats summing to 1 (sizes rounded by the largest-remainder
    rule) or three ints summing to ``n_rows``; the same ``seed`` gives the same rows.
    ``repertoire.select(rows)`` cuts one part; keep the rows themselves when other records
    (descriptions) are indexed by the repertoire's rows. The one split function of
    :mod:`langqd.qd` (the pipeline's ``split.json`` holds these rows).
    """
    n = check_int(n_rows, "n_rows", minimum=0, numpy=True)
    a, b, _ = _split_counts(n, fractions)
    perm = as_generator(seed).permutation(n)
    return np.sort(perm[:a]), np.sort(perm[a : a + b]), np.sort(perm[a + b :])


def split(
    repertoire: Repertoire,
    fractions: Sequence[float] | Sequence[int] = (0.9, 0.05, 0.05),
    *,
    seed: int | np.random.Generator | None,
) -> tuple[Repertoire, Repertoire, Repertoire]:
    """Shuffle-split a repertoire into disjoint train, validation and test repertoires covering it.

    ``fractions`` are three floats summing to 1 (sizes rounded by the largest-remainder
    rule) or three ints summing to ``len(repertoire)``. The same ``seed`` gives the same
    split; within each part rows keep their original order (see :func:`split_rows`).

    Deprecated as ``langqd.qd.split`` (one release): use :func:`split_rows` and
    :meth:`Repertoire.select`.
    """
    train, val, test = (repertoire.select(rows) for rows in split_rows(len(repertoire), fractions, seed=seed))
    return train, val, test
