"""Behaviour descriptors: what of a rollout the search compares (the final position, or the route).

The paper's BD is the final position, so a repertoire holds about one route per end place and
a description's waypoints carry no information the end does not. ``descriptor="route"`` makes
Novelty Search and MAP-Elites compare **positions at several evenly spaced times** instead (the
last one being the final position): two rollouts that end in the same place by different ways
are then different behaviours, and both are kept. The repertoire's BD stays the final position
(the target a policy is asked to reach); only the search's notion of "new" changes.

The descriptor function is a part the built-in algorithms take (``descriptor_fn=``): any callable
turning (n, T, 3) poses into (n, d) descriptors. :func:`descriptor_function` builds the one a
config names (:class:`FinalPosition` or :class:`RoutePositions`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal, get_args

import numpy as np

from langqd._core._types import Float64Array, IntArray
from langqd.errors import InputError

__all__ = [
    "DESCRIPTORS",
    "Descriptor",
    "DescriptorFn",
    "FinalPosition",
    "RoutePositions",
    "descriptor_function",
    "descriptor_size",
    "route_descriptors",
    "route_timesteps",
    "validated_descriptors",
]

#: What a built-in algorithm compares: ``"final"`` (the paper's final position) or ``"route"``.
Descriptor = Literal["final", "route"]
DESCRIPTORS: tuple[str, ...] = get_args(Descriptor)

DescriptorFn = Callable[[np.ndarray], np.ndarray]
"""A descriptor function: (n, T, 3) poses of n rollouts -> (n, d) float behaviour descriptors."""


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


class FinalPosition:
    """The paper's descriptor function: each rollout's final (x, y) position (``descriptor="final"``)."""

    def __call__(self, poses: np.ndarray) -> Float64Array:
        """(n, T, >=2) poses -> (n, 2) final positions (a view when ``poses`` is float64 already)."""
        return np.asarray(poses[:, -1, :2], dtype=np.float64)

    def __repr__(self) -> str:
        return "FinalPosition()"


class RoutePositions:
    """The route descriptor function: positions at ``route_points`` evenly spaced times (``descriptor="route"``)."""

    def __init__(self, route_points: int) -> None:
        self.route_points = int(route_points)

    def __call__(self, poses: np.ndarray) -> Float64Array:
        """(n, T, >=2) poses -> (n, 2 * route_points) positions, as :func:`route_descriptors`."""
        return route_descriptors(poses, self.route_points)

    def __repr__(self) -> str:
        return f"RoutePositions(route_points={self.route_points})"


def descriptor_function(descriptor: Descriptor, route_points: int) -> FinalPosition | RoutePositions:
    """The descriptor function a config's ``descriptor`` and ``route_points`` name."""
    if descriptor not in DESCRIPTORS:
        raise InputError(f"descriptor must be one of {list(DESCRIPTORS)}, got {descriptor!r}")
    return RoutePositions(route_points) if descriptor == "route" else FinalPosition()


def validated_descriptors(values: object, n: int, source: object) -> Float64Array:
    """``values`` as (n, d) float64 descriptors, or InputError naming the descriptor function ``source``."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"the descriptor function {source!r} returned no numeric array: {exc}") from exc
    if arr.ndim != 2 or arr.shape[0] != n or arr.shape[1] < 1:
        raise InputError(
            f"the descriptor function {source!r} must return an (n, d) array with n = {n} rollouts and d >= 1, "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(f"the descriptor function {source!r} returned NaN or infinite descriptors")
    return arr
