"""Behaviour of RulePlanner on the paper maze and a generated maze; the Plan/Landmark records."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.envs import generate_maze, paper_layout
from langqd.errors import InputError
from langqd.plan import CORNERS, RELATIONS, GroundingError, Landmark, Plan, RulePlanner, check_planner

PAPER = paper_layout()
GENERATED = generate_maze(seed=3)
LAYOUTS = {"paper": PAPER, "generated": GENERATED}
PLANNER = RulePlanner()
#: colours the fuzzy speller turns into an object word (test_orange_is_a_colour_not_a_stove)
KNOWN_MISSPELT_COLOURS = {"orange"}


@pytest.fixture(params=sorted(LAYOUTS))
def layout(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    return LAYOUTS[request.param]


def names(layout) -> list[str]:  # type: ignore[no-untyped-def]
    return [o.name for o in layout.objects]


def need(layout, *wanted: str) -> None:  # type: ignore[no-untyped-def]
    missing = [w for w in wanted if w not in names(layout)]
    if missing:
        pytest.skip(f"{layout.name} has no {missing}")


def ends_at_object(plan: Plan, name: str, relation: str = "near") -> bool:
    return plan.end == Landmark("object", name, relation)


def far_corner(layout) -> str:  # type: ignore[no-untyped-def]
    """The corner of the free interior farthest from the start, in annotation-frame compass names."""
    x0, y0, x1, y1 = layout.free_interior()  # world frame, y down
    start = (layout.start.x, layout.start.y)
    corners = {"north west": (x0, y0), "north east": (x1, y0), "south west": (x0, y1), "south east": (x1, y1)}
    return max(corners, key=lambda k: (corners[k][0] - start[0]) ** 2 + (corners[k][1] - start[1]) ** 2)


# -- destinations -------------------------------------------------------------------------------


def test_destination_only(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "sofa")
    plan = PLANNER.plan("go to the sofa", layout)
    assert plan.waypoints == ()
    assert ends_at_object(plan, "sofa")
    assert plan.end_tile is None and not plan.stay
    assert plan.planner == "rules" and plan.prompt == "go to the sofa"
    plan.check(layout)


def test_every_object_by_its_name_and_aliases(layout) -> None:  # type: ignore[no-untyped-def]
    shared = {a for o in layout.objects for a in o.aliases for p in layout.objects if p is not o and a in p.name}
    for obj in layout.objects:
        assert ends_at_object(PLANNER.plan(f"go to the {obj.name}", layout), obj.name)
        for alias in obj.aliases:
            if alias in shared:
                continue  # e.g. "cabinet": another object is a cabinet too
            assert ends_at_object(PLANNER.plan(f"go to the {alias}", layout), obj.name), alias


@pytest.mark.parametrize(
    ("prompt", "name"),
    [
        ("the couch", "sofa"),
        ("drive over to the settee", "sofa"),
        ("the plant", "cactus"),
        ("fridge", "fridge"),
        ("refrigerator", "fridge"),
        ("head to the refrigerator", "fridge"),
        ("the sculpture", "statue"),
    ],
)
def test_synonyms(layout, prompt: str, name: str) -> None:  # type: ignore[no-untyped-def]
    need(layout, name)
    plan = PLANNER.plan(prompt, layout)
    assert ends_at_object(plan, name), plan.describe()
    assert plan.waypoints == ()


@pytest.mark.parametrize(("prompt", "colour"), [("the green square", "green"), ("stop on the blue tile", "blue")])
def test_tiles(layout, prompt: str, colour: str) -> None:  # type: ignore[no-untyped-def]
    assert colour in layout.tiles.palette
    plan = PLANNER.plan(prompt, layout)
    assert plan.end == Landmark("tile", colour)
    assert plan.waypoints == () and plan.end_tile is None


def test_every_tile_colour(layout) -> None:  # type: ignore[no-untyped-def]
    for colour in layout.tiles.palette:
        if colour in KNOWN_MISSPELT_COLOURS:
            continue
        assert PLANNER.plan(f"stop on the {colour} tile", layout).end == Landmark("tile", colour)
        assert RulePlanner(fuzzy=False).plan(f"stop on the {colour} tile", layout).end == Landmark("tile", colour)


def test_end_tile_merge_paper() -> None:
    assert PAPER.tile_at(PAPER.object_named("sofa").position) == "blue"
    plan = PLANNER.plan("Go to the sofa, then stop on the blue tile.", PAPER)
    assert ends_at_object(plan, "sofa")
    assert plan.end_tile == "blue"
    assert plan.waypoints == ()
    assert plan.describe() == "end at the sofa (on the blue tile)"


def test_end_tile_merge_on_the_tile_each_object_lies_on(layout) -> None:  # type: ignore[no-untyped-def]
    for obj in layout.objects:
        colour = layout.tile_at(obj.position)
        if colour in KNOWN_MISSPELT_COLOURS:
            continue
        plan = PLANNER.plan(f"Go to the {obj.name}, then stop on the {colour} tile.", layout)
        assert ends_at_object(plan, obj.name), plan.describe()
        assert plan.end_tile == colour and plan.waypoints == ()


def test_a_far_tile_after_an_object_is_the_end_not_the_end_tile(layout) -> None:  # type: ignore[no-untyped-def]
    # a tile the object does not lie on (nor within reach of) cannot be the object's end tile
    # probed in annotation units (up to 40 from the object, inside the tiles' [10, 190] square)
    obj = layout.objects[0]
    x, y = layout.to_annotation_frame(np.asarray(obj.position, dtype=np.float64))
    far = [
        c
        for c in layout.tiles.palette
        if all(
            layout.tile_at(
                layout.from_annotation_frame(np.array([min(190.0, max(10.0, x + dx)), min(190.0, max(10.0, y + dy))]))
            )
            != c
            for dx in range(-40, 41, 5)
            for dy in range(-40, 41, 5)
        )
    ]
    assert far, "some tile lies far from the first object"
    plan = PLANNER.plan(f"go to the {obj.name}, then stop on the {far[0]} tile", layout)
    assert plan.end == Landmark("tile", far[0]) and plan.end_tile is None
    assert plan.waypoints == (Landmark("object", obj.name),)


# -- waypoints and their order --------------------------------------------------------------------


@pytest.mark.parametrize(
    "prompt",
    [
        "pass the statue, then go to the sofa",
        "go to the sofa, passing by the statue",
        "Via the statue to the sofa.",
        "visit the statue and then end at the sofa",
    ],
)
def test_waypoint_then_end(layout, prompt: str) -> None:  # type: ignore[no-untyped-def]
    need(layout, "statue", "sofa")
    plan = PLANNER.plan(prompt, layout)
    assert plan.waypoints == (Landmark("object", "statue"),), plan.describe()
    assert ends_at_object(plan, "sofa")


def test_then_makes_the_first_place_a_waypoint(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "fridge", "sofa")
    plan = PLANNER.plan("go to the fridge, then the sofa", layout)
    assert plan.waypoints == (Landmark("object", "fridge"),)
    assert ends_at_object(plan, "sofa")


def test_waypoints_keep_the_prompts_order(layout) -> None:  # type: ignore[no-untyped-def]
    a, b, c = names(layout)[:3]
    for first, second in ((a, b), (b, a)):
        plan = PLANNER.plan(f"pass the {first} and the {second}, then go to the {c}", layout)
        assert [w.name for w in plan.waypoints] == [first, second], plan.describe()
        assert ends_at_object(plan, c)


def test_every_pair_of_objects_as_waypoint_and_end(layout) -> None:  # type: ignore[no-untyped-def]
    objects = names(layout)
    for a in objects:
        for b in objects:
            if a == b:
                continue
            plan = PLANNER.plan(f"pass the {a}, then go to the {b}", layout)
            assert plan.waypoints == (Landmark("object", a),), (a, b, plan.describe())
            assert ends_at_object(plan, b), (a, b, plan.describe())


# -- relations, between, corners, stay --------------------------------------------------------------


@pytest.mark.parametrize(
    ("prompt", "name", "relation"),
    [
        ("just north of the fridge", "fridge", "north of"),
        ("left of the statue", "statue", "west of"),
        ("stop to the right of the bed", "bed", "east of"),
        ("go below the sofa", "sofa", "south of"),
        ("end up to the north east of the table", "table", "north east of"),
        ("the bottom left of the chair", "chair", "south west of"),
        ("next to the fan", "fan", "near"),
    ],
)
def test_relations(layout, prompt: str, name: str, relation: str) -> None:  # type: ignore[no-untyped-def]
    need(layout, name)
    plan = PLANNER.plan(prompt, layout)
    assert ends_at_object(plan, name, relation), plan.describe()
    assert plan.waypoints == ()


def test_between(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "bed", "cactus")
    plan = PLANNER.plan("between the bed and the cactus", layout)
    assert plan.end == Landmark("between", "bed", other="cactus")
    assert plan.waypoints == ()
    assert plan.end.objects() == ("bed", "cactus")


@pytest.mark.parametrize(
    ("prompt", "corner"),
    [
        ("top right corner", "north east"),
        ("go to the bottom left corner", "south west"),
        ("the upper left corner", "north west"),
        ("drive to the south east corner", "south east"),
    ],
)
def test_corners(layout, prompt: str, corner: str) -> None:  # type: ignore[no-untyped-def]
    assert PLANNER.plan(prompt, layout).end == Landmark("corner", corner)


def test_far_corner_is_the_one_farthest_from_the_start(layout) -> None:  # type: ignore[no-untyped-def]
    plan = PLANNER.plan("the far corner", layout)
    assert plan.end == Landmark("corner", far_corner(layout))


@pytest.mark.parametrize("prompt", ["stay where you are", "Stay near the start.", "don't move", "stay put"])
def test_stay(layout, prompt: str) -> None:  # type: ignore[no-untyped-def]
    plan = PLANNER.plan(prompt, layout)
    assert plan.stay and plan.end is None and plan.waypoints == ()
    assert plan.describe() == "stay near the start"


@pytest.mark.parametrize(
    ("prompt", "name"), [("the frige", "fridge"), ("go to the sofà", "sofa"), ("the statu", "statue")]
)
def test_typos(layout, prompt: str, name: str) -> None:  # type: ignore[no-untyped-def]
    need(layout, name)
    assert ends_at_object(PLANNER.plan(prompt, layout), name)


def test_typos_need_fuzzy(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "fridge")
    with pytest.raises(GroundingError):
        RulePlanner(fuzzy=False).plan("the frige", layout)


# -- errors -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("prompt", ["fly to the moon", "xyzzy plugh", "", "do a little dance"])
def test_naming_nothing_raises_and_lists_the_places(layout, prompt: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GroundingError) as caught:
        PLANNER.plan(prompt, layout)
    error = caught.value
    assert isinstance(error, InputError)
    for name in names(layout):
        assert name in str(error)
        assert name in error.places
    for colour in layout.tiles.palette:
        assert any(colour in place for place in error.places)


def test_not_a_string_raises(layout) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(GroundingError):
        PLANNER.plan(None, layout)  # type: ignore[arg-type]


def test_ambiguous_cabinet(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "wood cabinet", "file cabinet")
    with pytest.raises(GroundingError) as caught:
        PLANNER.plan("the cabinet", layout)
    assert "wood cabinet" in str(caught.value) and "file cabinet" in str(caught.value)
    # either one, named fully, is fine
    assert ends_at_object(PLANNER.plan("the wood cabinet", layout), "wood cabinet")
    assert ends_at_object(PLANNER.plan("the file cabinet", layout), "file cabinet")


@pytest.mark.parametrize("prompt", ["avoid the fridge", "go anywhere but do not touch the fridge"])
def test_negation_raises(layout, prompt: str) -> None:  # type: ignore[no-untyped-def]
    need(layout, "fridge")
    with pytest.raises(GroundingError, match="avoid"):
        PLANNER.plan(prompt, layout)


# -- known misreadings (bugs in src/langqd/plan/_rules.py) ---------------------------------------------


def test_declared_alias_beats_the_thesaurus(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "wood cabinet", "file cabinet")
    assert "cupboard" in layout.object_named("wood cabinet").aliases
    assert ends_at_object(PLANNER.plan("go to the cupboard", layout), "wood cabinet")


def test_orange_is_a_colour_not_a_stove(layout) -> None:  # type: ignore[no-untyped-def]
    need(layout, "stove")
    assert "orange" in layout.tiles.palette
    assert RulePlanner(fuzzy=False).plan("stop on the orange tile", layout).end == Landmark("tile", "orange")
    assert PLANNER.plan("stop on the orange tile", layout).end == Landmark("tile", "orange")


def test_the_word_plan_is_not_a_plant() -> None:
    plan = PLANNER.plan("plan a path to the sofa", PAPER)
    assert plan.waypoints == ()
    assert ends_at_object(plan, "sofa")


def test_back_to_the_start() -> None:
    plan = PLANNER.plan("go back to the start", PAPER)
    assert plan.stay or plan.end == Landmark("start")


def test_statue_then_back_to_the_start() -> None:
    plan = PLANNER.plan("go to the statue, then come back to the start", PAPER)
    assert plan.waypoints == (Landmark("object", "statue"),)
    assert plan.end == Landmark("start")


# -- determinism, conformance ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "prompt",
    ["pass the statue, then go to the sofa", "Go to the sofa, then stop on the blue tile.", "the far corner"],
)
def test_deterministic(layout, prompt: str) -> None:  # type: ignore[no-untyped-def]
    one, two = PLANNER.plan(prompt, layout), RulePlanner().plan(prompt, layout)
    assert one == two
    assert one.to_json() == two.to_json()


def test_check_planner(layout) -> None:  # type: ignore[no-untyped-def]
    check_planner(RulePlanner(), layout)


def test_check_planner_default_layout() -> None:
    check_planner(RulePlanner())


# -- records ---------------------------------------------------------------------------------------------


def landmarks(layout) -> st.SearchStrategy[Landmark]:  # type: ignore[no-untyped-def]
    objects = st.sampled_from(names(layout))
    return st.one_of(
        st.builds(Landmark, st.just("object"), objects, st.none() | st.sampled_from(RELATIONS)),
        st.builds(Landmark, st.just("tile"), st.sampled_from(layout.tiles.palette)),
        st.builds(Landmark, st.just("corner"), st.sampled_from(CORNERS)),
        st.lists(objects, min_size=2, max_size=2, unique=True).map(lambda ab: Landmark("between", ab[0], other=ab[1])),
        st.just(Landmark("centre")),
        st.just(Landmark("start")),
    )


def plans(layout) -> st.SearchStrategy[Plan]:  # type: ignore[no-untyped-def]
    tiles = st.none() | st.sampled_from(layout.tiles.palette)
    going = st.builds(
        Plan,
        prompt=st.text(max_size=40),
        waypoints=st.lists(landmarks(layout), max_size=4).map(tuple),
        end=landmarks(layout),
        end_tile=tiles,
        stay=st.just(False),
        planner=st.sampled_from(["", "rules", "llm:test"]),
    )
    staying = st.builds(
        Plan,
        prompt=st.text(max_size=40),
        waypoints=st.just(()),
        end=st.none() | st.just(Landmark("start")),
        stay=st.just(True),
        planner=st.sampled_from(["", "rules"]),
    )
    return going | staying


@settings(max_examples=60, deadline=None)
@given(data=st.data(), which=st.sampled_from(sorted(LAYOUTS)))
def test_plan_json_round_trip(data: st.DataObject, which: str) -> None:
    layout = LAYOUTS[which]
    plan = data.draw(plans(layout))
    plan.check(layout)
    text = json.dumps(plan.to_json())
    again = Plan.from_json(json.loads(text))
    assert again == plan
    assert again.to_json() == plan.to_json()
    assert again.describe() == plan.describe()


@settings(max_examples=60, deadline=None)
@given(data=st.data(), which=st.sampled_from(sorted(LAYOUTS)))
def test_landmark_json_round_trip(data: st.DataObject, which: str) -> None:
    landmark = data.draw(landmarks(LAYOUTS[which]))
    assert Landmark.from_json(json.loads(json.dumps(landmark.to_json()))) == landmark
    assert landmark.kind != "object" or landmark.relation in RELATIONS


def test_round_trip_of_planned_prompts(layout) -> None:  # type: ignore[no-untyped-def]
    for prompt in ("pass the statue, then go to the sofa", "Go to the sofa, then stop on the blue tile.", "stay put"):
        plan = PLANNER.plan(prompt, layout)
        assert Plan.from_json(json.loads(json.dumps(plan.to_json()))) == plan


@pytest.mark.parametrize(
    "plan",
    [
        Plan("", (), Landmark("object", "unicorn")),
        Plan("", (Landmark("object", "unicorn"),), Landmark("object", "sofa")),
        Plan("", (), Landmark("between", "sofa", other="unicorn")),
        Plan("", (), Landmark("tile", "chartreuse")),
        Plan("", (), Landmark("object", "sofa"), end_tile="chartreuse"),
    ],
)
def test_plan_check_rejects_unknown_names(layout, plan: Plan) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError):
        plan.check(layout)


@pytest.mark.parametrize(
    "make",
    [
        lambda: Landmark("planet", "mars"),  # type: ignore[arg-type]
        lambda: Landmark("object", ""),
        lambda: Landmark("object", "sofa", "inside of"),
        lambda: Landmark("tile", "blue", "north of"),
        lambda: Landmark("tile", ""),
        lambda: Landmark("corner", "top"),
        lambda: Landmark("between", "sofa", other="sofa"),
        lambda: Landmark("between", "sofa"),
        lambda: Landmark("object", "sofa", other="bed"),
        lambda: Landmark("centre", "middle"),
        lambda: Landmark("start", "", "near"),
    ],
)
def test_landmark_validation(make) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError):
        make()


@pytest.mark.parametrize(
    "data",
    [
        [],
        {"waypoints": "statue", "end": {"kind": "object", "name": "sofa"}},
        {"end": {"kind": "object", "name": "sofa", "colour": "red"}},
        {"end": {"kind": "object", "name": 3}},
        {"end": None},
        {"end": {"kind": "object", "name": "sofa"}, "stay": "yes"},
        {"end": {"kind": "object", "name": "sofa"}, "end_tile": 7},
    ],
)
def test_plan_from_json_rejects_malformed(data: object) -> None:
    with pytest.raises(InputError):
        Plan.from_json(data)


def test_plan_validation() -> None:
    with pytest.raises(InputError):
        Plan("", (), None)
    with pytest.raises(InputError):
        Plan("", (), Landmark("object", "sofa"), stay=True)
    with pytest.raises(InputError):
        Plan("", ("sofa",), Landmark("object", "sofa"))  # type: ignore[arg-type]


def test_on_the_way_names_the_end() -> None:
    plan = PLANNER.plan("on your way to the cactus, swing by the bathtub", PAPER)
    assert plan.waypoints == (Landmark("object", "bathtub"),)
    assert ends_at_object(plan, "cactus")


def test_close_is_not_a_closet() -> None:
    assert ends_at_object(PLANNER.plan("finish close to the stove", PAPER), "stove")
