"""Route counts: how many distinct routes (objects passed, in order) a repertoire holds per end place."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.annotate import Annotator, Event, EventProgram, RouteCounts, event_program, route_counts, route_of
from langqd.envs import MazeConfig, paper_layout
from langqd.errors import InputError
from langqd.qd import DEFAULT_LAYER_SIZES, evaluate_genomes, genome_size, uniform_genomes

LOW, HIGH = (0.0, 0.0), (10.0, 10.0)
OBJECTS = ("fridge", "sofa", "fan", "bathtub")


def program(*names: str, start: str = "fridge", end: str = "sofa") -> EventProgram:
    """A program passing ``names`` in order: an object name gives an ``"object"`` event, ``"tile:red"`` a tile event."""
    events = [Event("start", start, "on", 0)]
    for t, name in enumerate(names, start=1):
        if name.startswith("tile:"):
            events.append(Event("tile", name[5:], None, t))
        else:
            events.append(Event("object", name, "north of", t))
    events.append(Event("end", end, "on", len(names) + 1))
    return EventProgram(tuple(events), False, "pink", "blue", (f"on {end}",))


# -- route_of --------------------------------------------------------------------------------
def test_route_of_lists_the_objects_passed_in_first_visit_order() -> None:
    assert route_of(program("fan", "tile:red", "bathtub", "fan", "tile:gray", "bathtub")) == ("fan", "bathtub")
    assert route_of(program("bathtub", "fan")) == ("bathtub", "fan")  # order matters
    assert route_of(program("tile:red", "tile:gray")) == ()  # tiles are not objects
    # the start and end objects are the end place, not the route
    assert route_of(program(start="fridge", end="sofa")) == ()
    assert route_of(program("fridge", start="fridge")) == ("fridge",)  # passing by the start object again counts


# -- route_counts ----------------------------------------------------------------------------
def test_routes_are_counted_per_end_cell() -> None:
    same_cell = [[1.0, 1.0], [2.0, 2.0]]  # both in cell (0, 0) of a 2 x 2 grid over [0, 10]^2
    differ = route_counts([program("fan"), program("bathtub")], same_cell, low=LOW, high=HIGH, cells=(2, 2))
    assert differ.per_cell == (2,) and differ.occupied == 1 and differ.trajectories == 2
    alike = route_counts([program("fan", "tile:red"), program("fan")], same_cell, low=LOW, high=HIGH, cells=(2, 2))
    assert alike.per_cell == (1,)  # a tile on the way is not another route
    corners = [[1.0, 1.0], [9.0, 9.0]]
    apart = route_counts([program("fan"), program("bathtub")], corners, low=LOW, high=HIGH, cells=(2, 2))
    assert apart.per_cell == (1, 1) and apart.occupied == 2
    # per_cell is in cell order, whatever the order of the programs
    mixed = route_counts(
        [program("fan"), program("fan"), program("bathtub"), program("fan", "tile:red")],
        [[9.0, 9.0], [1.0, 1.0], [9.5, 8.0], [0.0, 0.0]],
        low=LOW,
        high=HIGH,
        cells=(2, 2),
    )
    assert mixed.per_cell == (1, 2) and mixed.cells == (2, 2)  # cell 0 (one route) before cell 3 (two)
    fine = route_counts([program("fan"), program("bathtub")], same_cell, low=LOW, high=HIGH, cells=(10, 10))
    assert fine.per_cell == (1, 1)  # a finer grid separates the two ends


def test_the_summary_figures() -> None:
    counts = RouteCounts((10, 10), (1, 2, 3, 4, 8, 20), 40)
    assert counts.occupied == 6
    assert counts.median == 3.5 and counts.mean == pytest.approx(38 / 6)
    assert counts.fraction_at_least(1) == 1.0 and counts.fraction_at_least(4) == 0.5
    assert counts.fraction_at_least(21) == 0.0
    assert counts.histogram() == {"1": 1, "2-3": 2, "4-7": 1, "8-15": 1, "16+": 1}
    assert list(counts.histogram()) == ["1", "2-3", "4-7", "8-15", "16+"]
    assert counts.histogram((1, 3)) == {"1-2": 2, "3+": 4}
    assert sum(counts.histogram().values()) == counts.occupied


def test_summary_figures_from_programs() -> None:
    # cell (0, 0): three routes; cell (1, 1): one route twice
    programs = [program("fan"), program("bathtub"), program("fan", "bathtub"), program("sofa"), program("sofa")]
    ends = [[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [8.0, 8.0], [9.0, 9.0]]
    counts = route_counts(programs, ends, low=LOW, high=HIGH, cells=(2, 2))
    assert counts.per_cell == (3, 1) and counts.trajectories == 5
    assert counts.median == 2.0 and counts.mean == 2.0 and counts.fraction_at_least(2) == 0.5
    assert counts.histogram() == {"1": 1, "2-3": 1, "4-7": 0, "8-15": 0, "16+": 0}


@pytest.mark.parametrize("ends", [[], np.zeros((0, 2))], ids=["list", "array"])
def test_an_empty_repertoire_has_no_occupied_cell(ends: object) -> None:
    counts = route_counts([], ends, low=LOW, high=HIGH)  # type: ignore[arg-type]
    assert counts.occupied == 0 and counts.trajectories == 0 and counts.cells == (10, 10)
    assert counts.median == 0.0 and counts.mean == 0.0 and counts.fraction_at_least(1) == 0.0
    assert counts.histogram() == {"1": 0, "2-3": 0, "4-7": 0, "8-15": 0, "16+": 0}


def test_bad_arguments_are_refused() -> None:
    two = [program("fan"), program("sofa")]
    for ends in ([[1.0, 1.0]], [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]], [1.0, 2.0], np.zeros((2, 2, 2))):
        with pytest.raises(InputError, match=r"end_positions must have shape \(2, 2\), one final position per program"):
            route_counts(two, ends, low=LOW, high=HIGH)  # type: ignore[arg-type]
    for cells in [(0, 3), (3,), (2, 2, 2), (-1, 4)]:
        with pytest.raises(InputError, match="cells must be two positive counts"):
            route_counts(two, [[1.0, 1.0], [2.0, 2.0]], low=LOW, high=HIGH, cells=cells)  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.lists(st.sampled_from([*OBJECTS, "tile:red", "tile:gray"]), max_size=5),
            st.floats(0.0, 10.0),
            st.floats(0.0, 10.0),
        ),
        max_size=30,
    ),
    st.integers(1, 4),
)
def test_route_counts_agree_with_a_direct_count(
    rows: list[tuple[list[str], float, float]],
    nx: int,
) -> None:
    programs = [program(*names) for names, _, _ in rows]
    ends = np.array([[x, y] for _, x, y in rows], dtype=np.float64).reshape(-1, 2)
    counts = route_counts(programs, ends, low=LOW, high=HIGH, cells=(nx, 3))
    expected: dict[tuple[int, int], set[tuple[str, ...]]] = {}
    for (names, x, y), _ in zip(rows, programs, strict=True):
        cell = (min(int(x * nx / 10.0), nx - 1), min(int(y * 3 / 10.0), 2))
        seen = tuple(dict.fromkeys(n for n in names if not n.startswith("tile:")))
        expected.setdefault(cell, set()).add(seen)
    assert counts.per_cell == tuple(len(expected[c]) for c in sorted(expected))
    assert counts.trajectories == len(rows) >= sum(counts.per_cell) >= counts.occupied
    assert sum(counts.histogram().values()) == counts.occupied


def test_route_counts_of_annotated_rollouts_on_the_paper_maze() -> None:
    layout = paper_layout()
    genomes = uniform_genomes(32, genome_size(DEFAULT_LAYER_SIZES), rng=1)
    rollouts = evaluate_genomes(genomes, layout=layout, config=MazeConfig(episode_steps=400))
    programs = [event_program(a) for a in Annotator(layout=layout).annotate_many(rollouts)]
    assert any(route_of(p) for p in programs)  # some random controllers pass an object on the way
    low, high = layout.bd_bounds
    counts = route_counts(programs, rollouts.bds, low=low, high=high)
    assert counts.trajectories == len(rollouts) == 32
    assert 1 <= counts.occupied <= sum(counts.per_cell) <= 32
    assert sum(counts.histogram().values()) == counts.occupied
    assert all(n >= 1 for n in counts.per_cell)
    assert all(set(route_of(p)) <= set(p.objects) for p in programs)  # the route's objects are the program's
    # one cell over the whole maze: every distinct route counted once
    whole = route_counts(programs, rollouts.bds, low=low, high=high, cells=(1, 1))
    assert whole.per_cell == (len({route_of(p) for p in programs}),)
