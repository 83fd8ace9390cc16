"""How many different routes a repertoire holds per end place: the information a description's waypoints carry.

A route here is the ordered tuple of objects a trajectory passes on its way (the ``"object"``
events of its :class:`~langqd.annotate.EventProgram`), and an end place is a cell of a regular
grid over the final positions. With one route per end place, a description's "passes by X"
is redundant with its target and nothing can learn to read it; ``langqd.qd``'s
``descriptor="route"`` searches are meant to raise this number.
"""

from __future__ import annotations

import itertools
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from langqd._core._grid import grid_cells
from langqd.annotate._events import EventProgram
from langqd.errors import InputError

__all__ = ["RouteCounts", "route_counts", "route_of"]


def route_of(program: EventProgram) -> tuple[str, ...]:
    """The objects a trajectory passes, in order of first visit (its ``"object"`` events; start and end excluded)."""
    names: dict[str, None] = {}
    for event in program.events:
        if event.kind == "object":
            names.setdefault(event.name, None)
    return tuple(names)


@dataclass(frozen=True, slots=True)
class RouteCounts:
    """Distinct routes per occupied end cell of a ``cells`` grid over ``[low, high]``.

    ``per_cell`` holds, for every occupied end cell (in cell order), the number of distinct
    routes (:func:`route_of`) of the trajectories ending there; ``trajectories`` is how many
    were counted. :attr:`median` is the headline figure; :meth:`histogram` the distribution.
    """

    cells: tuple[int, int]
    per_cell: tuple[int, ...]
    trajectories: int

    @property
    def occupied(self) -> int:
        """End cells holding at least one trajectory."""
        return len(self.per_cell)

    @property
    def median(self) -> float:
        """Median distinct routes per occupied end cell (0 for an empty repertoire)."""
        return float(statistics.median(self.per_cell)) if self.per_cell else 0.0

    @property
    def mean(self) -> float:
        """Mean distinct routes per occupied end cell."""
        return float(np.mean(self.per_cell)) if self.per_cell else 0.0

    def fraction_at_least(self, k: int) -> float:
        """Fraction of the occupied end cells holding ``k`` or more distinct routes."""
        return float(np.mean(np.asarray(self.per_cell) >= k)) if self.per_cell else 0.0

    def histogram(self, edges: Sequence[int] = (1, 2, 4, 8, 16)) -> dict[str, int]:
        """Occupied end cells by number of routes: ``{"1": n, "2-3": n, "4-7": n, ..., "16+": n}``."""
        counts = np.asarray(self.per_cell, dtype=np.int64)
        out: dict[str, int] = {}
        bounds = [*edges, None]
        for low, high in itertools.pairwise(bounds):
            assert low is not None
            if high is None:
                label, mask = f"{low}+", counts >= low
            else:
                label = str(low) if high == low + 1 else f"{low}-{high - 1}"
                mask = (counts >= low) & (counts < high)
            out[label] = int(mask.sum())
        return out


def route_counts(
    programs: Sequence[EventProgram],
    end_positions: np.ndarray | Sequence[Sequence[float]],
    *,
    low: Sequence[float],
    high: Sequence[float],
    cells: tuple[int, int] = (10, 10),
) -> RouteCounts:
    """Count the distinct routes per occupied end cell (``end_positions`` in the BD frame, one per program).

    ``low`` / ``high`` bound the grid (a layout's ``bd_bounds``); the default 10 x 10 grid makes
    cells of 60 units on the paper maze (the robot's diameter is 20).
    """
    ends = np.asarray(end_positions, dtype=np.float64)
    if ends.shape == (0,):  # an empty list of positions: no programs either
        ends = ends.reshape(0, 2)
    if ends.ndim != 2 or ends.shape[1] != 2 or len(ends) != len(programs):
        raise InputError(
            f"end_positions must have shape ({len(programs)}, 2), one final position per program; got {ends.shape}"
        )
    if len(cells) != 2 or any(int(c) < 1 for c in cells):
        raise InputError(f"cells must be two positive counts (nx, ny), got {cells}")
    shape = (int(cells[0]), int(cells[1]))
    if not len(programs):
        return RouteCounts(shape, (), 0)
    where = grid_cells(ends, np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64), shape)
    routes: dict[int, set[tuple[str, ...]]] = {}
    for cell, program in zip(where.tolist(), programs, strict=True):
        routes.setdefault(int(cell), set()).add(route_of(program))
    return RouteCounts(shape, tuple(len(routes[c]) for c in sorted(routes)), len(programs))
