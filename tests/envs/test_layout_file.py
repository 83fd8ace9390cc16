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
        r"objects\[0\]\.position: 'fridge' at \(3\.0, 100\.0\) lies inside a wall",
    ),
    "unreachable object": (
        lambda d: (d["walls"].extend(_ring(300.0, 300.0, 30.0)), d["objects"][0].update(position=[100.0, 100.0])),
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
        lambda d: d["objects"][3].update(position=[250.0, 10.0]),
        r"objects\[3\]\.position: \(250, 10\) lies outside the \[0, 200\] annotation square",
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
