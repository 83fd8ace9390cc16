"""The widened ``SemanticLayout`` protocol and ``check_semantic_layout``: what every later stage reads."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd._core._types import FloatArray
from langqd.envs import (
    MazeConfig,
    SemanticLayout,
    SemanticMazeEnv,
    SemanticObject,
    SemanticTiles,
    TileGrid,
    check_semantic_env,
    check_semantic_layout,
    generate_maze,
    paper_layout,
)

MAZE_OBJECTS = ["lamp", "piano", "aquarium", "bookshelf"]
MAZE_COLORS = [["teal", "maroon"], ["olive", "navy"]]


def _maze(seed: int = 3) -> Any:
    return generate_maze(4, 4, seed=seed, objects=MAZE_OBJECTS, tile_colors=MAZE_COLORS)


class _Layout:
    """A SemanticLayout that delegates to a real one, with members overridden (to break one rule at a time)."""

    def __init__(self, base: Any, **overrides: Any) -> None:
        self._base = base
        self._over = overrides

    def _get(self, name: str) -> Any:
        return self._over[name] if name in self._over else getattr(self._base, name)

    @property
    def name(self) -> str:
        return self._get("name")  # type: ignore[no-any-return]

    @property
    def objects(self) -> Sequence[SemanticObject]:
        return self._get("objects")  # type: ignore[no-any-return]

    @property
    def tiles(self) -> Any:
        return self._get("tiles")

    @property
    def world_size(self) -> float:
        return self._get("world_size")  # type: ignore[no-any-return]

    @property
    def annotation_size(self) -> float:
        return self._get("annotation_size")  # type: ignore[no-any-return]

    @property
    def diagonal(self) -> float:
        return self._get("diagonal")  # type: ignore[no-any-return]

    @property
    def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
        return self._get("bd_bounds")  # type: ignore[no-any-return]

    def tile_at(self, point: Any) -> str:
        if "tile_at" in self._over:
            return self._over["tile_at"](point)  # type: ignore[no-any-return]
        return self.tiles.tile_at(point)  # type: ignore[no-any-return]

    def object_named(self, name: str) -> SemanticObject:
        if "object_named" in self._over:
            return self._over["object_named"](name)  # type: ignore[no-any-return]
        for obj in self.objects:
            if name in (obj.name, *obj.aliases):
                return obj
        raise KeyError(name)

    def to_annotation_frame(self, points: FloatArray) -> FloatArray:
        return self._get("to_annotation_frame")(points)  # type: ignore[no-any-return]

    def from_annotation_frame(self, points: FloatArray) -> FloatArray:
        return self._get("from_annotation_frame")(points)  # type: ignore[no-any-return]


def test_maze_layouts_and_tile_grids_conform() -> None:
    for layout in (paper_layout(), _maze()):
        assert isinstance(layout, SemanticLayout)
        assert isinstance(layout.tiles, SemanticTiles)
        check_semantic_layout(layout)
    assert isinstance(_Layout(_maze()), SemanticLayout)
    check_semantic_layout(_Layout(_maze()))


def test_an_object_missing_a_member_is_no_layout() -> None:
    class Old:  # the protocol before issue 14: no name, tiles, sizes, bd_bounds or object_named
        objects = ()
        diagonal = 1.0

        def tile_at(self, point: Any) -> str:
            return "white"

        def to_annotation_frame(self, points: Any) -> Any:
            return points

        def from_annotation_frame(self, points: Any) -> Any:
            return points

    assert not isinstance(Old(), SemanticLayout)
    with pytest.raises(AssertionError, match=r"not a langqd.envs.SemanticLayout: add \['name', 'tiles'"):
        check_semantic_layout(Old())  # type: ignore[arg-type]


def _broken() -> list[tuple[dict[str, Any], str]]:
    maze = _maze()
    lamp, piano = maze.objects[0], maze.objects[1]
    flip = maze.to_annotation_frame
    return [
        ({"name": ""}, "layout.name must be a non-empty str"),
        ({"world_size": -1.0}, "layout.world_size must be finite and > 0"),
        ({"annotation_size": float("nan")}, "layout.annotation_size must be finite and > 0"),
        ({"diagonal": "long"}, "layout.diagonal must be a number"),
        ({"bd_bounds": (np.zeros(3), np.ones(3))}, "two finite"),
        ({"bd_bounds": (np.ones(2), np.zeros(2))}, "low < high"),
        ({"tiles": "teal"}, "not a langqd.envs.SemanticTiles"),
        ({"objects": (lamp, SemanticObject("lamp", piano.position))}, r"unique, got \['lamp'\]"),
        ({"objects": (SemanticObject("piano", lamp.position, ("lamp",)), lamp)}, "another object's name"),
        ({"objects": (SemanticObject("lamp", (-5.0, 10.0)),)}, r"outside the world square \[0, 600\]\^2"),
        ({"tile_at": lambda p: "pink"}, "not a colour of the palette"),
        ({"object_named": lambda n: lamp}, "returned another object"),
        ({"object_named": lambda n: {"lamp": lamp}[n]}, r"object_named\('light'\) raised KeyError"),
        (
            {"object_named": lambda n: {o.name: o for o in maze.objects}.get(n, lamp)},
            r"object_named\('fish tank'\) returned 'lamp'",
        ),
        ({"object_named": lambda n: maze.object_named(n) if n != "\x00no such object\x00" else lamp}, "raise KeyError"),
        ({"from_annotation_frame": lambda p: np.asarray(p) * 2.0}, "not inverses"),
        ({"to_annotation_frame": lambda p: flip(p) + 300.0, "from_annotation_frame": lambda p: p}, "not inverses"),
        ({"annotation_size": 50.0, "objects": ()}, "corners of bd_bounds"),
    ]


@pytest.mark.parametrize(("overrides", "message"), _broken(), ids=lambda v: str(v)[:40])
def test_check_semantic_layout_names_the_broken_rule(overrides: dict[str, Any], message: str) -> None:
    with pytest.raises(AssertionError, match=message):
        check_semantic_layout(_Layout(_maze(), **overrides))


def test_tile_grid_palette_and_shape_are_checked() -> None:
    class BadPalette(TileGrid):
        @property
        def palette(self) -> tuple[str, ...]:
            return ("teal",)

    tiles = BadPalette((("teal", "maroon"),), bounds=(30.0, 30.0, 570.0, 570.0))  # world frame
    with pytest.raises(AssertionError, match="palette"):
        check_semantic_layout(_Layout(_maze(), tiles=tiles, objects=()))


def test_check_semantic_env_checks_the_widened_layout() -> None:
    env = SemanticMazeEnv(layout=_maze(), config=MazeConfig(episode_steps=20))
    check_semantic_env(env, steps=10)

    class NamelessEnv(SemanticMazeEnv):
        @property
        def layout(self) -> Any:
            return _Layout(super().layout, name=" ")

    with pytest.raises(AssertionError, match=r"layout\.name"):
        check_semantic_env(NamelessEnv(layout=_maze(), config=MazeConfig(episode_steps=20)), steps=10)

    class WrongBounds(SemanticMazeEnv):
        @property
        def bd_bounds(self) -> tuple[FloatArray, FloatArray]:
            return np.zeros(2), np.full(2, 1000.0)

    with pytest.raises(AssertionError, match=r"differ from env\.layout\.bd_bounds"):
        check_semantic_env(WrongBounds(layout=_maze(), config=MazeConfig(episode_steps=20)), steps=10)


@settings(max_examples=25, deadline=None)
@given(
    rows=st.integers(1, 4),
    cols=st.integers(1, 4),
    world=st.sampled_from([300.0, 600.0, 900.0]),
    seed=st.integers(0, 10_000),
    k=st.integers(0, 4),
)
def test_generated_mazes_pass_the_layout_check(rows: int, cols: int, world: float, seed: int, k: int) -> None:
    colors = [[f"c{r}{c}" for c in range(cols)] for r in range(rows)]
    names = MAZE_OBJECTS[: min(k, rows * cols)]
    layout = generate_maze(rows, cols, seed=seed, world_size=world, objects=names, tile_colors=colors)
    check_semantic_layout(layout)
    assert math.isclose(layout.diagonal, world * math.sqrt(2.0))
    for obj in layout.objects:
        assert layout.tile_at(obj.position) in layout.tiles.palette
