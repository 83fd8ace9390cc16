"""Properties of FreeSpace points and paths, of routes, and one closed-loop rollout along a route."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import langqd
from langqd.annotate import relation as annotate_relation
from langqd.envs import generate_maze, paper_layout
from langqd.errors import ConfigError, InputError
from langqd.plan import RELATIONS, GroundingError, Landmark, Plan, RulePlanner, free_space, route, shortest_route

PAPER = paper_layout()
GENERATED = generate_maze(seed=3)
LAYOUTS = {"paper": PAPER, "generated": GENERATED}
FS = {key: free_space(layout) for key, layout in LAYOUTS.items()}
FREE = {key: np.argwhere(fs.mask) for key, fs in FS.items()}
PLANNER = RulePlanner()
NEAR = 30.0  # the annotator's radius, annotation units
PAIRS = [(o.name, r) for o in PAPER.objects for r in RELATIONS]


def start_of(layout) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([layout.start.x, layout.start.y], dtype=np.float64)


def is_free_centre(fs, point: np.ndarray) -> bool:  # type: ignore[no-untyped-def]
    row, col = fs.cell(point)
    return bool(fs.mask[row, col]) and np.allclose(point, fs.centres[row, col])


# -- FreeSpace.path -----------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(
    which=st.sampled_from(sorted(LAYOUTS)),
    i=st.integers(min_value=0),
    j=st.integers(min_value=0),
    jitter=st.tuples(*[st.floats(-0.45, 0.45)] * 4),
)
def test_path_between_free_cells(which: str, i: int, j: int, jitter: tuple[float, float, float, float]) -> None:
    fs, free = FS[which], FREE[which]
    (ra, ca), (rb, cb) = free[i % len(free)], free[j % len(free)]
    h = fs.resolution
    a = fs.centres[ra, ca] + h * np.array(jitter[:2])
    b = fs.centres[rb, cb] + h * np.array(jitter[2:])
    assert fs.cell(a) == (ra, ca) and fs.cell(b) == (rb, cb)
    path = fs.path(a, b)
    assert path.ndim == 2 and path.shape[1] == 2 and len(path) >= 3
    np.testing.assert_array_equal(path[0], a)
    np.testing.assert_array_equal(path[-1], b)
    interior = path[1:-1]
    for p in interior:
        assert fs.mask[fs.cell(p)], p
        assert is_free_centre(fs, p)
    np.testing.assert_allclose(interior[0], fs.centres[ra, ca])
    np.testing.assert_allclose(interior[-1], fs.centres[rb, cb])
    steps = np.linalg.norm(np.diff(interior, axis=0), axis=1)
    assert np.all(steps <= h * math.sqrt(2.0) + 1e-9)
    assert np.all(steps > 0)  # no cell twice in a row
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert length >= float(np.linalg.norm(b - a)) - 1e-9


def test_path_from_a_blocked_point_starts_at_the_nearest_free_cell() -> None:
    fs = FS["paper"]
    blocked = np.argwhere(~fs.mask)[0]
    a = fs.centres[blocked[0], blocked[1]]
    b = start_of(PAPER)
    path = fs.path(a, b)
    np.testing.assert_array_equal(path[0], a)
    np.testing.assert_allclose(path[1], fs.nearest(a))
    assert all(fs.mask[fs.cell(p)] for p in path[1:-1])


# -- FreeSpace.point ----------------------------------------------------------------------------------


def relation_holds(name: str, relation: str) -> bool | None:
    """None when no reachable point exists (InputError); else whether the point satisfies the relation."""
    fs = FS["paper"]
    try:
        point = fs.point(Landmark("object", name, relation))
    except InputError:
        return None
    assert point.shape == (2,)
    assert is_free_centre(fs, point)  # free, and fs.mask holds only cells connected to the start
    ann = PAPER.to_annotation_frame(point)
    position = PAPER.to_annotation_frame(np.asarray(PAPER.object_named(name).position, dtype=np.float64))
    distance = float(np.linalg.norm(ann - position))
    assert distance <= NEAR, (name, relation, distance)
    if relation == "near":
        return True
    return annotate_relation(ann, position) == relation


@pytest.mark.parametrize(("name", "relation"), PAIRS)
def test_object_point_satisfies_the_relation(name: str, relation: str) -> None:
    holds = relation_holds(name, relation)
    assert holds is None or holds, f"{relation} the {name}: the annotator reads it otherwise"


def test_most_object_relations_have_a_point() -> None:
    results = [relation_holds(name, relation) for name, relation in PAIRS]
    ok = sum(1 for r in results if r)
    assert ok >= 0.8 * len(PAIRS), f"only {ok} of {len(PAIRS)} (object, relation) pairs have a point"
    # every object is within reach of some free point
    for obj in PAPER.objects:
        assert relation_holds(obj.name, "near")


def test_object_point_is_reachable_by_a_path() -> None:
    fs = FS["paper"]
    for obj in PAPER.objects:
        point = fs.point(Landmark("object", obj.name))
        path = fs.path(start_of(PAPER), point)
        np.testing.assert_array_equal(path[-1], point)


@pytest.mark.parametrize("which", sorted(LAYOUTS))
def test_tile_point_lies_on_the_tile(which: str) -> None:
    layout, fs = LAYOUTS[which], FS[which]
    for colour in layout.tiles.palette:
        try:
            point = fs.point(Landmark("tile", colour))
        except InputError:
            assert not (fs.mask & fs.tile_mask(colour)).any()
            continue
        assert is_free_centre(fs, point)
        assert layout.tile_at(point) == colour  # both world frame


@pytest.mark.parametrize("which", sorted(LAYOUTS))
def test_object_point_on_a_tile(which: str) -> None:
    layout, fs = LAYOUTS[which], FS[which]
    for obj in layout.objects:
        colour = layout.tile_at(obj.position)  # world frame, as the object's position
        point = fs.point(Landmark("object", obj.name), tile=colour)
        assert is_free_centre(fs, point)
        assert layout.tile_at(point) == colour


@pytest.mark.parametrize("which", sorted(LAYOUTS))
def test_other_places_are_free(which: str) -> None:
    layout, fs = LAYOUTS[which], FS[which]
    a, b = (o.name for o in layout.objects[:2])
    for place in (Landmark("corner", "north east"), Landmark("centre"), Landmark("between", a, other=b)):
        assert is_free_centre(fs, fs.point(place))
    np.testing.assert_array_equal(fs.point(Landmark("start")), start_of(layout))
    # corners: the north east one is up and right of the south west one (annotation frame)
    ne = layout.to_annotation_frame(fs.point(Landmark("corner", "north east")))
    sw = layout.to_annotation_frame(fs.point(Landmark("corner", "south west")))
    assert ne[0] > sw[0] and ne[1] > sw[1]


# -- route --------------------------------------------------------------------------------------------


def arc_positions(path: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Arc length along ``path`` of each of ``points`` (which lie on it, in order)."""
    seg = np.diff(path, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    out: list[float] = []
    k = 0
    for p in points:
        while True:
            assert k < len(seg), f"{p} is not on the path after arc {out[-1] if out else 0.0}"
            a, d = path[k], seg[k]
            dd = float(d @ d)
            t = 0.0 if dd == 0 else float(np.clip((p - a) @ d / dd, 0.0, 1.0))
            if np.linalg.norm(a + t * d - p) < 1e-6:
                out.append(cum[k] + t * math.sqrt(dd))
                break
            k += 1
    return np.array(out)


ROUTE_PROMPTS = [
    "pass the statue, then go to the sofa",
    "pass the wood cabinet, then go to the sofa",
    "go to the fridge",
    "Go to the sofa, then stop on the blue tile.",
    "pass the fridge and the cactus, then go to the fan",
    "the far corner",
]


def check_route(r, layout, spacing: float) -> None:  # type: ignore[no-untyped-def]
    fs = free_space(layout)
    k = len(r.plan.places)
    assert r.points.shape == (k, 2)
    # equal up to rounding: _resample interpolates the last stop at the path's summed length
    np.testing.assert_allclose(r.subgoals[-1], r.points[-1], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(r.path[0], start_of(layout))
    np.testing.assert_array_equal(r.path[-1], r.points[-1])
    assert r.length == pytest.approx(float(np.linalg.norm(np.diff(r.path, axis=0), axis=1).sum()))
    # place_index: non-decreasing, from the first place to the last
    idx = r.place_index
    assert idx.shape == (len(r.subgoals),)
    assert np.all(np.diff(idx) >= 0)
    assert idx[0] == 0 and idx[-1] == k - 1
    assert set(idx.tolist()) == set(range(k))
    # every place's point is a subgoal: the last one leading to it
    for place in range(k):
        last = np.flatnonzero(idx == place)[-1]
        np.testing.assert_allclose(r.subgoals[last], r.points[place], rtol=0, atol=1e-9)
    # subgoals lie on the path, in order, at most spacing (+ a cell) apart along it
    arcs = arc_positions(r.path, np.vstack([start_of(layout)[None], r.subgoals]))
    gaps = np.diff(arcs)
    assert np.all(gaps >= -1e-9)
    assert np.all(gaps <= spacing + fs.resolution * math.sqrt(2.0) + 1e-6), gaps.max()
    assert arcs[-1] == pytest.approx(r.length)
    for p in r.path[1:-1]:
        assert fs.mask[fs.cell(p)]


@pytest.mark.parametrize("prompt", ROUTE_PROMPTS)
@pytest.mark.parametrize("spacing", [25.0, 60.0])
def test_route_properties(prompt: str, spacing: float) -> None:
    plan = PLANNER.plan(prompt, PAPER)
    check_route(route(plan, PAPER, spacing=spacing), PAPER, spacing)


@settings(max_examples=30, deadline=None)
@given(
    which=st.sampled_from(sorted(LAYOUTS)),
    picks=st.lists(st.integers(0, 11), min_size=1, max_size=3),
    relation=st.sampled_from(RELATIONS),
    spacing=st.floats(20.0, 120.0),
)
def test_route_properties_random_plans(which: str, picks: list[int], relation: str, spacing: float) -> None:
    layout = LAYOUTS[which]
    objects = [o.name for o in layout.objects]
    places = [Landmark("object", objects[p % len(objects)]) for p in picks]
    end = Landmark("object", places[-1].name, relation)
    plan = Plan("", tuple(places[:-1]), end, planner="test")
    try:
        r = route(plan, layout, spacing=spacing)
    except InputError:
        with pytest.raises(InputError):
            free_space(layout).point(end)
        return
    check_route(r, layout, spacing)


@pytest.mark.parametrize(
    "prompt",
    [
        "pass the statue, then go to the sofa",
        "pass the wood cabinet, then go to the sofa",
        "pass the fridge and the cactus, then go to the fan",
    ],
)
def test_shortest_route_is_no_longer(prompt: str) -> None:
    plan = PLANNER.plan(prompt, PAPER)
    assert plan.waypoints
    full, direct = route(plan, PAPER), shortest_route(plan, PAPER)
    assert direct.plan.waypoints == () and direct.plan.end == plan.end
    assert len(direct.points) == 1
    np.testing.assert_array_equal(direct.points[-1], full.points[-1])
    assert direct.length <= full.length + 1e-9


@pytest.mark.parametrize("which", sorted(LAYOUTS))
def test_stay_route_is_the_start(which: str) -> None:
    layout = LAYOUTS[which]
    plan = PLANNER.plan("stay where you are", layout)
    r = route(plan, layout)
    start = start_of(layout)
    for array in (r.points, r.path, r.subgoals):
        np.testing.assert_array_equal(array, start[None])
    np.testing.assert_array_equal(r.place_index, [0])
    assert r.length == 0.0


def test_route_is_read_only_and_checks_its_plan() -> None:
    r = route(PLANNER.plan("go to the sofa", PAPER), PAPER)
    with pytest.raises(ValueError):
        r.subgoals[0, 0] = 1.0
    with pytest.raises(InputError):
        route(Plan("", (), Landmark("object", "unicorn")), PAPER)
    with pytest.raises(ConfigError):
        route(PLANNER.plan("go to the sofa", PAPER), PAPER, spacing=0.0)


# -- closed loop with the shipped policy ----------------------------------------------------------------


@pytest.fixture(scope="module")
def policy():  # type: ignore[no-untyped-def]
    from langqd.model import pretrained_policy

    return pretrained_policy("paper-maze", seed=0)


def test_policy_follows_a_route(policy) -> None:  # type: ignore[no-untyped-def]
    from langqd.model._steering_policy import RouteConditioned, SteeringConditioned

    layout = policy.layout
    prompts = ["pass the wood cabinet, then go to the sofa"] * 4
    robots = policy.condition(prompts, seed=0)
    assert isinstance(robots, RouteConditioned)
    runs = langqd.envs.rollout(robots, langqd.envs.BatchSimulator(layout, n=4))
    assert len(runs) == 4
    # the annotator's radius is in annotation units: compare in that frame
    cabinet = layout.to_annotation_frame(np.asarray(layout.object_named("wood cabinet").position, dtype=np.float64))
    sofa = layout.to_annotation_frame(np.asarray(layout.object_named("sofa").position, dtype=np.float64))
    good = 0
    for i in range(4):
        ann = layout.to_annotation_frame(runs[i].positions)
        passed = float(np.linalg.norm(ann - cabinet, axis=1).min()) <= NEAR
        ended = float(np.linalg.norm(ann[-1] - sofa)) <= NEAR
        good += passed and ended
    assert good >= 3, f"{good} of 4 rollouts passed the wood cabinet and ended at the sofa"
    # every robot went through its subgoals in order and stands still once at the end (hold)
    assert (robots.leg == len(robots.routes[0].subgoals) - 1).all()
    still = np.abs(runs.actions[:, -20:]).max(axis=(1, 2)) == 0.0
    assert still.sum() >= 3
    # without hold, the same robots keep moving at the end
    moving = policy.follow(robots.routes, prompts, seed=0, hold=False)
    again = langqd.envs.rollout(moving, langqd.envs.BatchSimulator(layout, n=4))
    assert (np.abs(again.actions[:, -20:]).max(axis=(1, 2)) > 0.0).sum() > still.size - still.sum()

    explicit = policy.condition(prompts, [[500.0, 100.0]] * 4)
    assert isinstance(explicit, SteeringConditioned) and not isinstance(explicit, RouteConditioned)


def test_policy_refuses_a_prompt_naming_nothing(policy) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GroundingError) as caught:
        policy.condition(["fly to the moon"])
    assert "sofa" in caught.value.places
