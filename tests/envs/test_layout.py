from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from langqd.envs import MazeLayout, Pose, SemanticObject, TileGrid, paper_layout
from langqd.errors import LayoutError

# SPEC section 2: object tiles as read from the geometry of the 3 x 3 tile grid
EXPECTED_TILES = {
    "fridge": "pink",
    "stove": "pink",
    "chair": "gray",
    "table": "gray",
    "bed": "white",
    "bathtub": "yellow",
    "statue": "orange",
    "fan": "red",
    "wood cabinet": "red",
    "sofa": "blue",
}


def test_paper_layout_matches_the_spec() -> None:
    layout = paper_layout()
    assert len(layout.objects) == 12
    assert layout.world_size == 600.0
    assert layout.diagonal == pytest.approx(600.0 * math.sqrt(2))
    assert (layout.start.x, layout.start.y, layout.start.theta) == (60.0, 450.0, math.pi / 4)
    for obj in layout.objects:
        if obj.name in EXPECTED_TILES:
            assert layout.tile_at(obj.position) == EXPECTED_TILES[obj.name], obj.name
    # ENV.md section 4: 26.2 % obstacle pixels in the original bitmap
    assert layout.occupancy().mean() == pytest.approx(0.262, abs=0.002)
    assert layout.free_interior() == (30.0, 30.0, 570.0, 570.0)


def test_start_in_annotation_frame_is_20_50() -> None:
    layout = paper_layout()
    np.testing.assert_allclose(layout.to_annotation_frame(np.array([60.0, 450.0])), [20.0, 50.0])


def test_tiles_from_top_row_down() -> None:
    # world frame (y down): row 0 is the top; annotation (15, 185), (185, 185), (100, 100), (185, 15)
    tiles = paper_layout().tiles
    assert tiles.tile_at((45.0, 45.0)) == "red"
    assert tiles.tile_at((555.0, 45.0)) == "blue"
    assert tiles.tile_at((300.0, 300.0)) == "orange"
    assert tiles.tile_at((555.0, 555.0)) == "white"
    assert tiles.tile_at((-15.0, -900.0)) == "red"  # outside (annotation (-5, 500)): nearest tile


@given(hnp.arrays(np.float64, (7, 2), elements=st.floats(-1e3, 1e3)))
def test_frame_conversion_round_trips(points: np.ndarray) -> None:
    layout = paper_layout()
    np.testing.assert_allclose(layout.from_annotation_frame(layout.to_annotation_frame(points)), points, atol=1e-9)
    np.testing.assert_allclose(layout.to_annotation_frame(layout.from_annotation_frame(points)), points, atol=1e-9)


def test_layout_is_frozen_data() -> None:
    layout = paper_layout()
    with pytest.raises(ValueError, match="read-only"):
        layout.walls[0, 0] = 1.0
    with pytest.raises(AttributeError):
        layout.name = "x"  # type: ignore[misc]


def test_bad_layouts_give_clear_errors() -> None:
    layout = paper_layout()
    with pytest.raises(LayoutError, match="inside a wall"):
        replace(layout, start=Pose(10.0, 10.0, 0.0))
    with pytest.raises(LayoutError, match="outside the maze"):
        replace(layout, objects=(SemanticObject("moon", (750.0, 570.0)),))  # annotation (250, 10)
    with pytest.raises(LayoutError, match="inside a wall"):
        replace(layout, objects=(SemanticObject("brick", (198.0, 468.0)),))  # annotation (66, 44): wall 6
    with pytest.raises(LayoutError, match="x_max <= x_min"):
        replace(layout, walls=np.array([[5.0, 0.0, 1.0, 1.0]]))
    with pytest.raises(LayoutError, match="unique"):
        replace(layout, objects=(SemanticObject("a", (60.0, 540.0)), SemanticObject("a", (75.0, 525.0))))
    with pytest.raises(LayoutError, match="same number"):
        TileGrid((("a", "b"), ("c",)), (0, 0, 1, 1))
    with pytest.raises(LayoutError, match="NaN"):
        MazeLayout("x", np.array([[0.0, 0.0, np.nan, 1.0]]), layout.start, layout.tiles, ())


def test_object_lookup_by_name_and_alias() -> None:
    layout = paper_layout()
    assert layout.object_named("couch").name == "sofa"
    with pytest.raises(KeyError, match="known"):
        layout.object_named("piano")


# -- position_of: a place as a world-frame target -------------------------------------------------
def test_position_of_an_object_is_its_world_position() -> None:
    layout = paper_layout()
    sofa = layout.position_of("sofa")
    assert isinstance(sofa, np.ndarray) and sofa.shape == (2,)
    np.testing.assert_array_equal(sofa, [501.0, 60.0])
    # a synonym and any case give the same place
    np.testing.assert_array_equal(layout.position_of("couch"), sofa)
    np.testing.assert_array_equal(layout.position_of("SOFA"), sofa)
    np.testing.assert_array_equal(layout.position_of("  Couch "), sofa)
    # world frame: the result goes straight into tile_at and lands on the object's tile
    assert layout.tile_at(sofa) == "blue"
    for obj in layout.objects:
        np.testing.assert_array_equal(layout.position_of(obj.name), obj.position)
        assert layout.tile_at(layout.position_of(obj.name)) == layout.tile_at(obj.position)
        if obj.name in EXPECTED_TILES:
            assert layout.tile_at(layout.position_of(obj.name)) == EXPECTED_TILES[obj.name]
    np.testing.assert_array_equal(layout.position_of("fridge"), [66.0, 516.0])
    np.testing.assert_array_equal(layout.position_of("wood cabinet"), [69.0, 72.0])
    np.testing.assert_array_equal(layout.position_of("sculpture"), [360.0, 285.0])


def test_position_of_a_unique_tile_colour_is_its_centre() -> None:
    layout = paper_layout()
    # the 3 x 3 grid over (30, 30, 570, 570): 180-unit tiles; blue is row 0 (top), column 2
    np.testing.assert_array_equal(layout.position_of("blue"), [480.0, 120.0])
    np.testing.assert_array_equal(layout.position_of("Blue"), [480.0, 120.0])
    np.testing.assert_array_equal(layout.position_of("orange"), [300.0, 300.0])
    np.testing.assert_array_equal(layout.position_of("pink"), [120.0, 480.0])
    for r, row in enumerate(layout.tiles.colors):
        for c, colour in enumerate(row):
            centre = layout.position_of(colour)
            np.testing.assert_allclose(centre, layout.tiles.centre_of(r, c))
            assert layout.tile_at(centre) == colour


def test_tile_centre_of_lies_on_its_tile() -> None:
    tiles = paper_layout().tiles
    assert tiles.centre_of(0, 0) == (120.0, 120.0)
    assert tiles.centre_of(2, 2) == (480.0, 480.0)
    for r in range(3):
        for c in range(3):
            row, col = tiles.index_at(np.array(tiles.centre_of(r, c)))
            assert (int(row), int(col)) == (r, c)


def test_position_of_an_unknown_place_lists_the_places() -> None:
    layout = paper_layout()
    with pytest.raises(LayoutError) as info:
        layout.position_of("piano")
    message = str(info.value)
    assert "'piano'" in message
    for obj in layout.objects:
        assert repr(obj.name) in message, obj.name
    for colour in layout.tiles.palette:
        assert repr(colour) in message, colour


def test_position_of_a_repeated_tile_colour_is_refused() -> None:
    layout = replace(
        paper_layout(),
        tiles=TileGrid((("red", "red"), ("blue", "green")), bounds=(30.0, 30.0, 570.0, 570.0)),
    )
    with pytest.raises(LayoutError, match=r"2 tiles .* are red") as info:
        layout.position_of("red")
    assert "'sofa'" in str(info.value)  # it points to the objects instead
    np.testing.assert_array_equal(layout.position_of("green"), [435.0, 435.0])  # unique: fine
    np.testing.assert_array_equal(layout.position_of("sofa"), [501.0, 60.0])


# -- Pose in degrees -------------------------------------------------------------------------------
def test_pose_from_degrees() -> None:
    pose = Pose.from_degrees(10, 20, 90)
    assert pose.theta == math.pi / 2
    assert (pose.x, pose.y) == (10.0, 20.0) and isinstance(pose.x, float)
    assert pose.degrees == pytest.approx(90.0)
    assert Pose.from_degrees(60, 450, 45).theta == pytest.approx(paper_layout().start.theta)
    assert paper_layout().start.degrees == pytest.approx(45.0)
    assert Pose.from_degrees(0, 0, -90).theta == -math.pi / 2


@given(st.floats(-720.0, 720.0, allow_nan=False))
def test_pose_degrees_round_trip(degrees: float) -> None:
    pose = Pose.from_degrees(1.0, 2.0, degrees)
    assert pose.degrees == pytest.approx(degrees, abs=1e-9)
    assert Pose.from_degrees(pose.x, pose.y, pose.degrees).theta == pytest.approx(pose.theta, abs=1e-12)
