"""Behaviour descriptors: what of a rollout the search compares (the final position, or the route).

The paper's BD is the final position, so a repertoire holds about one route per end place and
a description's waypoints carry no information the end does not. ``descriptor="route"`` makes
Novelty Search and MAP-Elites compare **positions at several evenly spaced times** instead (the
last one being the final position): two rollouts that end in the same place by different ways
are then different behaviours, and both are kept. The repertoire's BD stays the final position
(the target a policy is asked to reach); only the search's notion of "new" changes.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from langqd._core._types import Float64Array, IntArray
from langqd.errors import InputError

__all__ = ["DESCRIPTORS", "Descriptor", "descriptor_size", "route_descriptors", "route_timesteps"]

#: What a built-in algorithm compares: ``"final"`` (the paper's final position) or ``"route"``.
Descriptor = Literal["final", "route"]
DESCRIPTORS: tuple[str, ...] = get_args(Descriptor)


def descriptor_size(descriptor: Descriptor, route_points: int) -> int:
    """Dimensions of a descriptor: 2 for ``"final"``, ``2 * route_points`` for ``"route"``."""
    if descriptor not in DESCRIPTORS:
        raise InputError(f"descriptor must be one of {list(DESCRIPTORS)}, got {descriptor!r}")
    return 2 if descriptor == "final" else 2 * int(route_points)


def route_timesteps(steps: int, route_points: int) -> IntArray:
    """The pose indices a route descriptor reads: ``route_points`` evenly spaced, the last one ``steps - 1``.

    ``steps`` is the number of stored poses of an episode. Index ``i`` (from 1) is
    ``round(i * steps / route_points) - 1``: the first one an interval in, never the start,
    which every rollout shares.
    """
    if steps < 1 or route_points < 1:
        raise InputError(f"need steps >= 1 and route_points >= 1, got steps={steps}, route_points={route_points}")
    out = np.rint(np.arange(1, route_points + 1) * (steps / route_points)).astype(np.int64) - 1
    return np.asarray(np.clip(out, 0, steps - 1), dtype=np.int64)


def route_descriptors(poses: np.ndarray, route_points: int) -> Float64Array:
    """(n, T, >=2) poses -> (n, 2 * route_points) positions at :func:`route_timesteps`, in time order.

    Its last two columns are the final position, the paper's BD.
    """
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] < 2:
        raise InputError(f"poses must have shape (n, T, 2 or 3), got {arr.shape}")
    picked = arr[:, route_timesteps(arr.shape[1], route_points), :2]
    return np.ascontiguousarray(picked.reshape(len(arr), 2 * picked.shape[1]))  # not -1: n may be 0
