"""Novelty: how far a behaviour descriptor is from its nearest neighbours."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from langqd._core._types import Float64Array, FloatArray
from langqd._core._validate import is_int
from langqd.errors import ConfigError, InputError

__all__ = ["novelty"]


def _points(array: FloatArray, name: str) -> Float64Array:
    arr = np.asarray(array, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise InputError(f"{name} must be a (n, d) array of behaviour descriptors, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values; behaviour descriptors must be finite")
    return arr


def novelty(bds: FloatArray, reference: FloatArray, k: int = 15, *, exclude_self: bool) -> Float64Array:
    """Novelty of each of ``bds`` (n, d): the mean Euclidean distance to its ``k`` nearest ``reference`` points.

    Whether an individual counts itself is the caller's choice, made explicit by ``exclude_self``:

    * ``exclude_self=False``: every reference point counts. If a query point is itself in
      ``reference`` its zero distance to itself is one of its ``k`` neighbours.
    * ``exclude_self=True``: use this when the query points are part of ``reference`` (as in
      novelty search, where the reference is archive + population). The ``k + 1`` nearest
      reference points are found and the nearest one, which is the individual itself (the
      zero self-distance), is dropped, so the mean is over ``k`` *other* points. The original
      code queries ``k`` neighbours and drops the first column, i.e. averages ``k - 1`` others:
      ``novelty(bds, ref, k - 1, exclude_self=True)`` reproduces it exactly.

    When ``reference`` has fewer points than needed, all of them are used (minus the dropped
    one with ``exclude_self``). An empty reference, or one with a single point under
    ``exclude_self``, leaves no neighbour and raises :class:`InputError`.

    >>> novelty([[0.0, 0.0]], [[3.0, 4.0], [6.0, 8.0]], k=2, exclude_self=False)
    array([7.5])
    """
    if not is_int(k, numpy=True) or k < 1:
        raise ConfigError(f"k (number of nearest neighbours) must be an integer >= 1, got {k!r}")
    queries = _points(bds, "bds")
    ref = _points(reference, "reference")
    if ref.shape[1] != queries.shape[1]:
        raise InputError(
            f"bds have {queries.shape[1]} dimensions but reference has {ref.shape[1]}; both must be (n, d)"
        )
    skip = 1 if exclude_self else 0
    m = ref.shape[0]
    wanted = min(int(k) + skip, m)
    if wanted - skip < 1:
        raise InputError(
            f"reference holds {m} point(s): no neighbour is left"
            + (" once the individual itself is excluded" if exclude_self else "")
            + "; pass a reference with at least "
            + str(1 + skip)
            + " points"
        )
    if queries.shape[0] == 0:
        return np.zeros(0, dtype=np.float64)
    dists, _ = cKDTree(ref).query(queries, k=wanted)
    dists = np.asarray(dists, dtype=np.float64).reshape(queries.shape[0], wanted)
    return np.asarray(dists[:, skip:].mean(axis=1), dtype=np.float64)
