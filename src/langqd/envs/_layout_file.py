"""Layout files: a maze as JSON, written atomically and read back with errors that name the field.

The format (``docs/formats.md``, "Layout files") holds everything a :class:`MazeLayout` is:
its name, the square's size in both frames, the walls, the start pose, the tile grid and the
named objects with their synonyms, all in the world frame (y down) since version 2. Version 1
files (objects and tile bounds in the annotation frame, y up) are still read: they are
converted on load, and written back as version 2.
:func:`layout_from_json` checks more than the constructor: walls inside the square, no wall
inside another, a free start, objects a robot can reach, unique non-empty names and synonyms.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from langqd._core._io import atomic_write_json, read_json
from langqd._core._validate import is_number
from langqd.envs._generator import reachable_mask
from langqd.envs._maze_layout import MazeLayout, Pose, SemanticObject, TileGrid, _annotation_to_world, _points_in_walls
from langqd.errors import FormatError, LayoutError

__all__ = ["LAYOUT_FORMAT", "layout_from_json", "layout_to_json", "load_layout", "save_layout"]

#: The ``format`` field of a layout file.
LAYOUT_FORMAT = "langqd.layout"
_VERSION = 2
#: Which frame each part of the file is given in (written for readers; checked on load), by version.
_FRAMES = {"walls": "world", "start": "world", "tiles": "world", "objects": "world"}
_FRAMES_V1 = {"walls": "world", "start": "world", "tiles": "annotation", "objects": "annotation"}
_TOP = ("format", "version", "name", "world_size", "annotation_size", "frames", "start", "walls", "tiles", "objects")
_REQUIRED = ("name", "start", "walls", "tiles", "objects")
#: A robot centre must get this close (world units) to an object for the object to count as reachable.
REACH_RADIUS = 20.0
_ROBOT_RADIUS = 10.0


def layout_to_json(layout: MazeLayout) -> dict[str, Any]:
    """The layout as JSON-ready data (the layout file's content); :func:`layout_from_json` reads it back."""
    return {
        "format": LAYOUT_FORMAT,
        "version": _VERSION,
        "name": layout.name,
        "world_size": float(layout.world_size),
        "annotation_size": float(layout.annotation_size),
        "frames": dict(_FRAMES),
        "start": {"x": layout.start.x, "y": layout.start.y, "theta": layout.start.theta},
        "walls": [[float(v) for v in wall] for wall in layout.walls],
        "tiles": {"colors": [list(row) for row in layout.tiles.colors], "bounds": list(layout.tiles.bounds)},
        "objects": [
            {"name": o.name, "position": list(o.position), "synonyms": list(o.aliases)} for o in layout.objects
        ],
    }


class _Reader:
    """Typed access to one file's fields; every error names the field (``objects[3].name``)."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, message: str) -> LayoutError:
        return LayoutError(f"{self.source}: {field}: {message}")

    def table(self, value: Any, field: str, keys: Sequence[str], required: Sequence[str] = ()) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.fail(field, f"must be a table (JSON object), got {type(value).__name__}")
        unknown = sorted(set(value) - set(keys))
        if unknown:
            raise self.fail(f"{field}.{unknown[0]}" if field else unknown[0], f"unknown field; allowed: {list(keys)}")
        missing = [k for k in required if k not in value]
        if missing:
            raise self.fail(f"{field}.{missing[0]}" if field else missing[0], "is required")
        return value

    def number(self, value: Any, field: str, *, positive: bool = False) -> float:
        if not is_number(value) or not math.isfinite(float(value)):
            raise self.fail(field, f"must be a finite number, got {value!r}")
        if positive and float(value) <= 0:
            raise self.fail(field, f"must be > 0, got {value!r}")
        return float(value)

    def numbers(self, value: Any, field: str, n: int) -> list[float]:
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(field, f"must be a list of {n} numbers, got {value!r}")
        return [self.number(v, f"{field}[{i}]") for i, v in enumerate(value)]

    def name(self, value: Any, field: str) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.fail(field, f"must be a non-empty string, got {value!r}")
        if value != value.strip():
            raise self.fail(field, f"must not start or end with spaces, got {value!r}")
        return value


def _walls(r: _Reader, value: Any, size: float) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise r.fail("walls", "must be a non-empty list of [x_min, y_min, x_max, y_max] (world frame)")
    walls = np.array([r.numbers(w, f"walls[{i}]", 4) for i, w in enumerate(value)], dtype=np.float64)
    for i, (x0, y0, x1, y1) in enumerate(walls):
        if not (x1 > x0 and y1 > y0):
            raise r.fail(f"walls[{i}]", f"{walls[i].tolist()} needs x_min < x_max and y_min < y_max")
        if min(x0, y0) < 0 or max(x1, y1) > size:
            raise r.fail(f"walls[{i}]", f"{walls[i].tolist()} lies outside the [0, {size:g}] world square")
    for i in range(len(walls)):
        inside = (
            (walls[:, 0] <= walls[i, 0])
            & (walls[:, 1] <= walls[i, 1])
            & (walls[:, 2] >= walls[i, 2])
            & (walls[:, 3] >= walls[i, 3])
        )
        inside[i] = False
        if inside.any():
            j = int(np.flatnonzero(inside)[0])
            what = "duplicates" if np.array_equal(walls[i], walls[j]) else "lies inside"
            raise r.fail(f"walls[{i}]", f"{walls[i].tolist()} {what} walls[{j}] {walls[j].tolist()}; remove one")
    return walls


def _objects(r: _Reader, value: Any, size: float, from_v1: float | None) -> tuple[SemanticObject, ...]:
    """The objects; ``from_v1``: the annotation size of a version-1 file, whose positions are converted."""
    if not isinstance(value, list):
        raise r.fail("objects", "must be a list of {name, position, synonyms} tables")
    objects: list[SemanticObject] = []
    seen: dict[str, str] = {}
    side = size if from_v1 is None else from_v1
    square = f"[0, {side:g}] {'world' if from_v1 is None else 'annotation'} square"
    for i, raw in enumerate(value):
        field = f"objects[{i}]"
        entry = r.table(raw, field, ("name", "position", "synonyms"), ("name", "position"))
        name = r.name(entry["name"], f"{field}.name")
        x, y = r.numbers(entry["position"], f"{field}.position", 2)
        if not (0 <= x <= side and 0 <= y <= side):
            raise r.fail(f"{field}.position", f"({x:g}, {y:g}) lies outside the {square}")
        if from_v1 is not None:
            x, y = (float(v) for v in _annotation_to_world(np.array([x, y]), size, from_v1))
        synonyms = entry.get("synonyms", [])
        if not isinstance(synonyms, list):
            raise r.fail(f"{field}.synonyms", f"must be a list of strings, got {synonyms!r}")
        words = [r.name(s, f"{field}.synonyms[{k}]") for k, s in enumerate(synonyms)]
        for k, word in enumerate([name, *words]):
            where = f"{field}.name" if k == 0 else f"{field}.synonyms[{k - 1}]"
            if word.lower() in seen:
                raise r.fail(where, f"{word!r} already names {seen[word.lower()]}; names and synonyms must be unique")
            seen[word.lower()] = f"objects[{i}] ({name!r})" if k else field
        objects.append(SemanticObject(name, (x, y), tuple(words)))
    return tuple(objects)


def _v1_tile_bounds(bounds: list[float], size: float, annotation_size: float) -> list[float]:
    """Version-1 tile bounds (annotation frame, y up) -> world frame (y down)."""
    lo = _annotation_to_world(np.array([bounds[0], bounds[3]]), size, annotation_size)
    hi = _annotation_to_world(np.array([bounds[2], bounds[1]]), size, annotation_size)
    return [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]


def _check_reachable(r: _Reader, layout: MazeLayout) -> None:
    mask = reachable_mask(layout, robot_radius=_ROBOT_RADIUS)
    res = layout.world_size / mask.shape[1]
    rows, cols = np.nonzero(mask)
    free = np.stack([(cols + 0.5) * res, (rows + 0.5) * res], axis=1)
    for i, obj in enumerate(layout.objects):
        world = np.asarray(obj.position, dtype=np.float64)
        gap = float(np.min(np.linalg.norm(free - world, axis=1))) if len(free) else math.inf
        if gap > REACH_RADIUS:
            raise r.fail(
                f"objects[{i}].position",
                f"{obj.name!r} at world ({world[0]:g}, {world[1]:g}) cannot be reached: the "
                f"nearest point a robot can get to from the start is {gap:.0f} world units away "
                f"(at most {REACH_RADIUS:g}); move it or open a passage",
            )


def layout_from_json(data: Any, *, source: str = "layout") -> MazeLayout:
    """A :class:`MazeLayout` from layout-file data, checked field by field.

    Raises :class:`~langqd.errors.LayoutError` naming the field (``walls[3]``,
    ``objects[2].name``, ...) for a missing or unknown field, a bad value, a wall outside
    the square or inside another wall, a start pose in a wall, an object inside a wall or
    out of every robot's reach, and duplicate or empty names. ``source`` prefixes the message
    (the file's path).
    """
    r = _Reader(source)
    top = r.table(data, "", _TOP, _REQUIRED)
    if top.get("format", LAYOUT_FORMAT) != LAYOUT_FORMAT:
        raise r.fail("format", f"must be {LAYOUT_FORMAT!r}, got {top['format']!r}: not a langqd layout file")
    # A file without a version: its frames field tells (version 1 wrote one); none at all: version 2.
    version = top.get("version", 1 if top.get("frames") == _FRAMES_V1 else _VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or version not in (1, _VERSION):
        raise r.fail("version", f"version {version!r} is not supported (this langqd reads 1 and {_VERSION})")
    frames = _FRAMES if version == _VERSION else _FRAMES_V1
    if "frames" in top and top["frames"] != frames:
        raise r.fail("frames", f"must be {frames} (the frames of version {version}), got {top['frames']!r}")
    name = r.name(top["name"], "name")
    size = r.number(top.get("world_size", 600.0), "world_size", positive=True)
    annotation_size = r.number(top.get("annotation_size", 200.0), "annotation_size", positive=True)
    start_table = r.table(top["start"], "start", ("x", "y", "theta", "theta_deg"), ("x", "y"))
    sx, sy = r.number(start_table["x"], "start.x"), r.number(start_table["y"], "start.y")
    if ("theta" in start_table) == ("theta_deg" in start_table):
        raise r.fail("start", "give the heading once: theta (radians) or theta_deg (degrees, from +x towards +y)")
    if "theta" in start_table:
        theta = r.number(start_table["theta"], "start.theta")
    else:
        theta = math.radians(r.number(start_table["theta_deg"], "start.theta_deg"))
    if not (0 <= sx <= size and 0 <= sy <= size):
        raise r.fail("start", f"({sx:g}, {sy:g}) lies outside the [0, {size:g}] world square")
    walls = _walls(r, top["walls"], size)
    tiles_table = r.table(top["tiles"], "tiles", ("colors", "bounds"), ("colors", "bounds"))
    colors = tiles_table["colors"]
    if not isinstance(colors, list) or not colors or not all(isinstance(row, list) and row for row in colors):
        raise r.fail("tiles.colors", "must be a non-empty list of non-empty rows of colour names (row 0: north)")
    grid = [[r.name(c, f"tiles.colors[{i}][{j}]") for j, c in enumerate(row)] for i, row in enumerate(colors)]
    if len({len(row) for row in grid}) != 1:
        raise r.fail("tiles.colors", f"every row needs the same number of colours, got {[len(row) for row in grid]}")
    bounds = r.numbers(tiles_table["bounds"], "tiles.bounds", 4)
    if version == 1:
        bounds = _v1_tile_bounds(bounds, size, annotation_size)
    objects = _objects(r, top["objects"], size, annotation_size if version == 1 else None)
    start = Pose(sx, sy, theta)
    if bool(_points_in_walls(walls, np.array([sx, sy]))):
        raise r.fail("start", f"({sx:g}, {sy:g}) lies inside a wall; move the start into a free corridor")
    try:
        tiles = TileGrid(tuple(tuple(row) for row in grid), bounds=(bounds[0], bounds[1], bounds[2], bounds[3]))
    except LayoutError as exc:
        raise r.fail("tiles", str(exc)) from None
    for i, obj in enumerate(objects):
        if bool(_points_in_walls(walls, np.array(obj.position))):
            raise r.fail(f"objects[{i}].position", f"{obj.name!r} at world {obj.position} lies inside a wall")
    layout = MazeLayout(name, walls, start, tiles, objects, world_size=size, annotation_size=annotation_size)
    _check_reachable(r, layout)
    return layout


def save_layout(layout: MazeLayout, path: str | os.PathLike[str]) -> Path:
    """Write ``layout`` as a layout file (JSON, atomically: a crash leaves the old file or the new)."""
    out = Path(path)
    atomic_write_json(out, layout_to_json(layout))
    return out


def load_layout(path: str | os.PathLike[str]) -> MazeLayout:
    """Read and check a layout file written by :func:`save_layout` or by hand (see ``docs/formats.md``)."""
    file = Path(path)
    try:
        data = read_json(file, what="layout file")
    except FormatError as exc:
        raise LayoutError(str(exc)) from None
    return layout_from_json(data, source=str(file))
