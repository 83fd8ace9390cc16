"""Layout files: round trips, and one clear message naming the field for every kind of bad file."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from langqd.cli import main
from langqd.envs import (
    BatchSimulator,
    MazeConfig,
    generate_maze,
    layout_from_json,
    layout_to_json,
    load_layout,
    paper_layout,
    reachable_mask,
    save_layout,
)
from langqd.errors import LayoutError


def _paper() -> dict[str, Any]:
    return copy.deepcopy(layout_to_json(paper_layout()))


def test_the_paper_maze_round_trips_exactly(tmp_path: Path) -> None:
    path = save_layout(paper_layout(), tmp_path / "paper.json")
    loaded = load_layout(path)
    assert layout_to_json(loaded) == layout_to_json(paper_layout())
    assert np.array_equal(loaded.walls, paper_layout().walls) and loaded.start == paper_layout().start
    # the same layout simulates the same episode
    actions = np.random.default_rng(0).uniform(-4, 4, size=(30, 2, 2))
    a, b = BatchSimulator(paper_layout(), MazeConfig(), n=2), BatchSimulator(loaded, MazeConfig(), n=2)
    a.reset(), b.reset()
    for act in actions:
        a.step(act), b.step(act)
    assert np.array_equal(a.poses, b.poses)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rows=st.integers(2, 6),
    cols=st.integers(2, 6),
    seed=st.integers(0, 10_000),
    n_objects=st.integers(0, 6),
)
def test_generated_mazes_round_trip(rows: int, cols: int, seed: int, n_objects: int) -> None:
    layout = generate_maze(rows, cols, seed=seed, objects=min(n_objects, rows * cols))
    data = json.loads(json.dumps(layout_to_json(layout)))
    back = layout_from_json(data)
    assert layout_to_json(back) == layout_to_json(layout)
    assert [o.aliases for o in back.objects] == [o.aliases for o in layout.objects]


def test_a_hand_written_file_may_give_the_heading_in_degrees_and_omit_defaults() -> None:
    data = _paper()
    for key in ("format", "version", "frames", "world_size", "annotation_size"):
        del data[key]
    data["start"] = {"x": 60, "y": 450, "theta_deg": 45}
    layout = layout_from_json(data)
    assert layout.start.theta == pytest.approx(np.pi / 4) and layout.world_size == 600


def _ring(cx: float, cy: float, half: float, t: float = 6.0) -> list[list[float]]:
    """Four walls closing a square room around (cx, cy), world frame."""
    x0, y0, x1, y1 = cx - half, cy - half, cx + half, cy + half
    return [[x0, y0, x1, y0 + t], [x0, y1 - t, x1, y1], [x0, y0 + t, x0 + t, y1 - t], [x1 - t, y0 + t, x1, y1 - t]]


def _edit(change: Any) -> dict[str, Any]:
    data = _paper()
    change(data)
    return data


BAD_FILES = {
    "wall outside the square": (
        lambda d: d["walls"].append([550.0, 100.0, 620.0, 120.0]),
        r"walls\[19\]: .* lies outside the \[0, 600\] world square",
    ),
    "wall inside another": (
        lambda d: d["walls"].append([5.0, 5.0, 25.0, 25.0]),
        r"walls\[19\]: .* lies inside walls\[0\]",
    ),
    "duplicated wall": (lambda d: d["walls"].append(list(d["walls"][4])), r"walls\[4\]: .* duplicates walls\[19\]"),
    "empty wall": (lambda d: d["walls"].append([100.0, 100.0, 100.0, 120.0]), r"walls\[19\]: .* needs x_min < x_max"),
    "start in a wall": (
        lambda d: d.update(start={"x": 10.0, "y": 300.0, "theta": 0.0}),
        r"start: \(10, 300\) lies inside a wall",
    ),
    "object inside a wall": (
        lambda d: d["objects"][0].update(position=[3.0, 100.0]),
        r"objects\[0\]\.position: 'fridge' at world \(3\.0, 100\.0\) lies inside a wall",
    ),
    "unreachable object": (
        lambda d: (d["walls"].extend(_ring(300.0, 300.0, 30.0)), d["objects"][0].update(position=[300.0, 300.0])),
        r"objects\[0\]\.position: 'fridge' .* cannot be reached",
    ),
    "duplicate names": (
        lambda d: d["objects"][1].update(name="fridge"),
        r"objects\[1\]\.name: 'fridge' already names objects\[0\]",
    ),
    "a synonym naming another object": (
        lambda d: d["objects"][1]["synonyms"].append("refrigerator"),
        r"objects\[1\]\.synonyms\[2\]: 'refrigerator' already names objects\[0\]",
    ),
    "empty name": (lambda d: d["objects"][2].update(name="  "), r"objects\[2\]\.name: must be a non-empty string"),
    "empty layout name": (lambda d: d.update(name=""), r"name: must be a non-empty string"),
    "unknown field": (lambda d: d.update(wals=[]), r"wals: unknown field"),
    "missing field": (lambda d: d.pop("tiles"), r"tiles: is required"),
    "bad number": (lambda d: d["walls"][2].__setitem__(1, "thirty"), r"walls\[2\]\[1\]: must be a finite number"),
    "ragged tiles": (lambda d: d["tiles"]["colors"][1].pop(), r"tiles\.colors: every row needs the same number"),
    "object outside": (
        lambda d: d["objects"][3].update(position=[750.0, 570.0]),  # annotation (250, 10)
        r"objects\[3\]\.position: \(750, 570\) lies outside the \[0, 600\] world square",
    ),
    "foreign file": (lambda d: d.update(format="something.else"), r"format: must be 'langqd.layout'"),
    "two headings": (lambda d: d["start"].update(theta_deg=45.0), r"start: give the heading once"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_each_bad_layout_file_gets_one_message_naming_its_field(case: str, tmp_path: Path) -> None:
    change, message = BAD_FILES[case]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_edit(change)))
    with pytest.raises(LayoutError, match=message) as info:
        load_layout(path)
    assert str(info.value).startswith(f"{path}: ")


def test_a_file_that_is_not_json_is_a_layout_error(tmp_path: Path) -> None:
    path = tmp_path / "cut.json"
    path.write_text(json.dumps(_paper())[:200])
    with pytest.raises(LayoutError, match="not valid JSON"):
        load_layout(path)
    with pytest.raises(LayoutError, match="not found"):
        load_layout(tmp_path / "missing.json")


def test_layout_commands_generate_and_draw(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "maze.json"
    args = ["layout", "generate", "--seed", "3", "--rows", "4", "--cols", "5", "--objects", "lamp,piano,aquarium"]
    assert main([*args, "--out", str(out)]) == 0
    layout = load_layout(out)
    assert [o.name for o in layout.objects] == ["lamp", "piano", "aquarium"]
    assert layout_to_json(layout) == layout_to_json(generate_maze(4, 5, seed=3, objects=["lamp", "piano", "aquarium"]))
    pytest.importorskip("matplotlib")
    png = tmp_path / "maze.png"
    assert main(["layout", "show", str(out), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and "figure:" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_edit(lambda d: d["objects"][1].update(name="fridge"))))
    assert main(["layout", "show", str(bad), "--out", str(tmp_path / "b.png")]) == 2
    assert "objects[1].name: 'fridge' already names" in capsys.readouterr().err
    assert not (tmp_path / "b.png").exists()


def test_the_example_of_docs_formats_is_a_valid_layout() -> None:
    text = (Path(__file__).resolve().parents[2] / "docs" / "formats.md").read_text()
    block = text[text.index("## Layout files") :].split("```json\n", 1)[1].split("```", 1)[0]
    layout = layout_from_json(json.loads(block))
    assert layout.name == "my-flat" and [o.name for o in layout.objects] == ["piano", "lamp"]
    assert layout.objects[0].aliases == ("keyboard",)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rows", "0"], "a maze needs rows >= 1"),
        (["--objects", "lamp,lamp"], "object names must be distinct"),
        (["--loops", "99"], "loops=99 is out of range"),
    ],
)
def test_layout_generate_refuses_bad_settings_before_writing(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "maze.json"
    assert main(["layout", "generate", *args, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err and not out.exists()


# -- version 1 files (objects and tile bounds in the annotation frame) ----------------------------
V1_FRAMES = {"walls": "world", "start": "world", "tiles": "annotation", "objects": "annotation"}
#: The paper's objects as ENV.md gives them: the 200-unit annotation frame, origin bottom-left, y up.
V1_OBJECTS = [
    ("fridge", [22.0, 28.0], ["refrigerator"]),
    ("stove", [64.0, 25.0], ["oven", "cooker"]),
    ("chair", [98.0, 25.0], ["seat"]),
    ("table", [123.0, 25.0], ["desk"]),
    ("bed", [164.0, 26.0], []),
    ("cactus", [180.0, 67.0], ["plant"]),
    ("bathtub", [58.0, 97.0], ["tub", "bath"]),
    ("statue", [120.0, 105.0], ["sculpture"]),
    ("fan", [60.0, 140.0], []),
    ("file cabinet", [140.0, 138.0], ["filing cabinet"]),
    ("wood cabinet", [23.0, 176.0], ["cabinet", "cupboard"]),
    ("sofa", [167.0, 180.0], ["couch"]),
]


def _paper_v1() -> dict[str, Any]:
    """The paper's maze written by hand in the version-1 form."""
    walls = [[float(v) for v in wall] for wall in paper_layout().walls]  # walls and start were world already
    return {
        "format": "langqd.layout",
        "version": 1,
        "name": "paper-maze",
        "world_size": 600.0,
        "annotation_size": 200.0,
        "frames": dict(V1_FRAMES),
        "start": {"x": 60.0, "y": 450.0, "theta": np.pi / 4},
        "walls": walls,
        "tiles": {
            "colors": [["red", "green", "blue"], ["yellow", "orange", "purple"], ["pink", "gray", "white"]],
            "bounds": [10.0, 10.0, 190.0, 190.0],
        },
        "objects": [{"name": n, "position": list(p), "synonyms": list(s)} for n, p, s in V1_OBJECTS],
    }


def test_a_version_1_file_reads_as_the_same_layout(tmp_path: Path) -> None:
    expected = layout_to_json(paper_layout())
    assert expected["version"] == 2 and set(expected["frames"].values()) == {"world"}
    layout = layout_from_json(_paper_v1())
    assert layout_to_json(layout) == expected  # converted on load, written back as version 2
    assert layout.object_named("fridge").position == (66.0, 516.0)
    assert layout.object_named("sofa").position == (501.0, 60.0)
    assert layout.object_named("wood cabinet").position == (69.0, 72.0)
    assert layout.object_named("statue").position == (360.0, 285.0)
    assert layout.tiles.bounds == (30.0, 30.0, 570.0, 570.0)
    # from a file too, and saving it writes version 2
    path = tmp_path / "old.json"
    path.write_text(json.dumps(_paper_v1()))
    assert layout_to_json(load_layout(path)) == expected
    saved = json.loads(save_layout(load_layout(path), tmp_path / "new.json").read_text())
    assert saved["version"] == 2 and saved == json.loads(json.dumps(expected))


def test_a_file_without_version_is_version_1_only_with_the_version_1_frames() -> None:
    data = _paper_v1()
    del data["version"]
    assert layout_to_json(layout_from_json(data)) == layout_to_json(paper_layout())
    # without version and with world frames (or none): version 2, positions as given
    v2 = _paper()
    del v2["version"]
    assert layout_to_json(layout_from_json(v2)) == layout_to_json(paper_layout())
    # annotation-frame numbers read as version 2 are world positions, not converted
    data["frames"] = {"walls": "world", "start": "world", "tiles": "world", "objects": "world"}
    layout = layout_from_json(_edit_objects(data, keep=("bathtub", "statue")))
    assert layout.object_named("statue").position == (120.0, 105.0)


def _edit_objects(data: dict[str, Any], keep: tuple[str, ...]) -> dict[str, Any]:
    """``data`` with only the objects named ``keep`` (whose v1 numbers are also free world points)."""
    out = copy.deepcopy(data)
    out["objects"] = [o for o in out["objects"] if o["name"] in keep]
    return out


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(version=3), r"version: version 3 is not supported"),
        (lambda d: d.update(version="1"), r"version: version '1' is not supported"),
        (lambda d: d.update(version=True), r"version: version True is not supported"),
        (lambda d: d.update(frames=dict(V1_FRAMES, tiles="world")), r"frames: must be .* \(the frames of version 1\)"),
        (
            lambda d: d["objects"][3].update(position=[250.0, 10.0]),
            r"objects\[3\]\.position: \(250, 10\) lies outside the \[0, 200\] annotation square",
        ),
        (
            lambda d: d["objects"][0].update(position=[1.0, 100.0]),  # world (3, 300): the west border wall
            r"objects\[0\]\.position: 'fridge' at world \(3\.0, 300\.0\) lies inside a wall",
        ),
    ],
    ids=["version 3", "version as text", "version as bool", "frames of another version", "outside", "in a wall"],
)
def test_bad_version_1_files_name_their_field(change: Any, message: str, tmp_path: Path) -> None:
    data = _paper_v1()
    change(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(LayoutError, match=message) as info:
        load_layout(path)
    assert str(info.value).startswith(f"{path}: ")


def test_a_version_2_file_is_refused_with_the_version_1_frames() -> None:
    data = _paper()
    data["frames"] = dict(V1_FRAMES)
    with pytest.raises(LayoutError, match=r"frames: must be .* \(the frames of version 2\)"):
        layout_from_json(data)


_V1_MAZES = {"paper": paper_layout(), "generated": generate_maze(seed=3)}
_V1_FREE = {key: np.argwhere(reachable_mask(layout)) for key, layout in _V1_MAZES.items()}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.sampled_from(sorted(_V1_MAZES)),
    annotation_size=st.sampled_from([100.0, 200.0, 333.0, 600.0]),
    picks=st.lists(st.tuples(st.integers(0), st.floats(-0.45, 0.45), st.floats(-0.45, 0.45)), min_size=1, max_size=6),
    bounds=st.tuples(st.floats(0.0, 0.45), st.floats(0.0, 0.45), st.floats(0.55, 1.0), st.floats(0.55, 1.0)),
)
def test_version_1_positions_convert_back_to_their_numbers(
    which: str,
    annotation_size: float,
    picks: list[tuple[int, float, float]],
    bounds: tuple[float, float, float, float],
) -> None:
    base, free = _V1_MAZES[which], _V1_FREE[which]
    cell = base.world_size / reachable_mask(base).shape[0]
    # random reachable world points (within a cell of a free cell's centre), written in the annotation frame
    cells = [(free[i % len(free)], dx, dy) for i, dx, dy in picks]
    world = np.array([((c + 0.5 + dx) * cell, (r + 0.5 + dy) * cell) for (r, c), dx, dy in cells])
    scale = annotation_size / base.world_size
    ann = np.stack([world[:, 0] * scale, annotation_size - world[:, 1] * scale], axis=1)
    v1_bounds = [v * annotation_size for v in bounds]
    data = layout_to_json(base)
    data.update(
        version=1,
        frames=dict(V1_FRAMES),
        annotation_size=annotation_size,
        tiles={"colors": data["tiles"]["colors"], "bounds": v1_bounds},
        objects=[{"name": f"thing {k}", "position": [float(x), float(y)]} for k, (x, y) in enumerate(ann)],
    )
    layout = layout_from_json(json.loads(json.dumps(data)))
    assert layout.annotation_size == annotation_size
    back = layout.to_annotation_frame(layout.object_positions)
    np.testing.assert_allclose(back, ann, rtol=0, atol=1e-9)
    np.testing.assert_allclose(layout.object_positions, world, rtol=0, atol=1e-9)
    # tile bounds: the v1 box's corners (y up) are the world box's corners (y down)
    x0, y0, x1, y1 = layout.tiles.bounds
    assert x0 < x1 and y0 < y1
    corners = layout.to_annotation_frame(np.array([[x0, y1], [x1, y0]]))
    np.testing.assert_allclose(corners.ravel(), v1_bounds, rtol=0, atol=1e-9)
    # the row order is kept: row 0 is still the northern (top in the world, high y in annotation) row
    assert layout.tile_at((x0 + 1e-6, y0 + 1e-6)) == data["tiles"]["colors"][0][0]
    # written back, it is version 2 and reads back unchanged
    again = layout_to_json(layout)
    assert again["version"] == 2
    assert layout_to_json(layout_from_json(json.loads(json.dumps(again)))) == again


def test_the_shipped_checkpoint_layout_reads_as_the_paper_maze() -> None:
    import langqd

    path = Path(langqd.__file__).resolve().parent / "model" / "pretrained" / "paper-maze" / "checkpoint.json"
    raw = json.loads(path.read_text())["layout"]
    assert raw.get("version") == 1 and raw.get("frames") == V1_FRAMES  # written before version 2
    assert layout_to_json(layout_from_json(raw, source=str(path))) == layout_to_json(paper_layout())
