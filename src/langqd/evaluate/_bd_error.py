"""BD error: how far the reached final position is from the target, as a fraction of the maze diagonal."""

from __future__ import annotations

import math

import numpy as np

from langqd._core._types import Float64Array, FloatArray
from langqd._core._validate import is_number
from langqd.envs import SemanticLayout
from langqd.errors import InputError

__all__ = ["bd_error"]


def _diagonal_length(diagonal: float | SemanticLayout) -> float:
    """The diagonal in world units: a number, or a layout's ``diagonal``."""
    value = diagonal.diagonal if isinstance(diagonal, SemanticLayout) else diagonal
    if not is_number(value, numpy=True):
        raise InputError(
            f"diagonal must be a positive number (world units) or a layout, got {type(diagonal).__name__}; "
            "pass e.g. layout.diagonal"
        )
    length = float(value)
    if not math.isfinite(length) or length <= 0:
        raise InputError(f"diagonal must be a positive finite length, got {length}; pass e.g. layout.diagonal")
    return length


def _points(value: FloatArray, name: str) -> Float64Array:
    """``value`` as a finite float64 array with a last dimension of 2."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise InputError(f"{name} must be world-frame (x, y) points of shape (..., 2), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite coordinates")
    return arr


def bd_error(target: FloatArray, reached: FloatArray, diagonal: float | SemanticLayout) -> Float64Array:
    """Euclidean distance between ``target`` and ``reached`` BDs divided by the maze ``diagonal``.

    The paper reports BD errors as fractions of the maze diagonal (0.07 = 7 %), so results
    compare across maze sizes. ``target`` and ``reached`` are world-frame points of shape
    (..., 2) that broadcast against each other (e.g. (n_cases, 1, 2) targets against
    (n_cases, n_rollouts, 2) reached positions); the result has the broadcast shape without
    the last axis (a 0-d array for two single points: use ``float(...)``). ``diagonal`` is a
    length in world units or any layout with a ``diagonal`` (a :class:`~langqd.envs.MazeLayout`).

    >>> float(bd_error([0.0, 0.0], [30.0, 40.0], 500.0))
    0.1
    """
    length = _diagonal_length(diagonal)
    t = _points(target, "target")
    r = _points(reached, "reached")
    try:
        diff = t - r
    except ValueError as err:
        raise InputError(f"target {t.shape} and reached {r.shape} do not broadcast against each other") from err
    out: Float64Array = np.hypot(diff[..., 0], diff[..., 1]) / length
    return out
