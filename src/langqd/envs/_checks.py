"""Conformance check for semantic environments: Gymnasium's ``check_env`` plus the langqd contract."""

from __future__ import annotations

import math
import re
import warnings
from typing import Any

import numpy as np
from gymnasium import Env
from gymnasium.utils.env_checker import check_env

from langqd._core._types import FloatArray
from langqd._core._validate import is_number
from langqd.envs._protocols import SemanticEnv, SemanticLayout, SemanticTiles
from langqd.errors import InputError

__all__ = ["EXPECTED_CHECK_ENV_WARNINGS", "check_semantic_env", "check_semantic_layout"]

EXPECTED_CHECK_ENV_WARNINGS: tuple[str, ...] = (
    # the maze's actions are raw wheel speeds (+-4 in the paper), deliberately not normalised to [-1, 1]
    "For Box action spaces, we recommend using a symmetric and normalized space",
    # an env built without gymnasium.make has no spec to rebuild it in its other render modes
    "Not able to test alternative render modes due to the environment not having a spec",
)
"""Substrings of the ``check_env`` warnings that :func:`check_semantic_env` accepts (and swallows)."""

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _gymnasium_checks(env: Env[Any, Any]) -> None:
    """Run ``check_env``, turning every warning not in :data:`EXPECTED_CHECK_ENV_WARNINGS` into an error."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=env.render_mode is None)
    unexpected = []
    for w in caught:
        message = _ANSI.sub("", str(w.message))
        if not any(expected in message for expected in EXPECTED_CHECK_ENV_WARNINGS):
            unexpected.append(f"{w.category.__name__}: {message}")
    if unexpected:
        raise AssertionError(
            "gymnasium.utils.env_checker.check_env warned about the environment; fix these:\n  "
            + "\n  ".join(unexpected)
        )


def _episode(env: Env[Any, Any], base: SemanticEnv, actions: list[Any], seed: int) -> dict[str, list[Any]]:
    """Roll out ``actions`` from ``reset(seed=seed)``, resetting on episode end, checking every ``info``."""
    low, high = (np.asarray(b, dtype=np.float64) for b in base.bd_bounds)
    record: dict[str, list[Any]] = {"obs": [], "pose": [], "reward": [], "done": []}

    def visit(obs: Any, info: dict[str, Any], where: str) -> None:
        if "pose" not in info:
            raise AssertionError(f"info returned by {where} has no 'pose'; add info['pose'] = [x, y, theta] (world)")
        pose = np.asarray(info["pose"], dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise AssertionError(f"info['pose'] from {where} must be a finite (3,) [x, y, theta], got {pose.shape}")
        position = np.asarray(base.position, dtype=np.float64)
        if position.shape != (2,) or not np.allclose(position, pose[:2]):
            raise AssertionError(
                f"env.position after {where} must be the (2,) position info['pose'][:2] = {pose[:2].tolist()}, "
                f"got {position.tolist()}"
            )
        if np.any(position < low) or np.any(position > high):
            raise AssertionError(
                f"after {where} the robot is at {position.tolist()}, outside the world bounds "
                f"[{low.tolist()}, {high.tolist()}] given by bd_bounds; walls must keep it inside"
            )
        record["obs"].append(np.array(obs, copy=True))
        record["pose"].append(pose)

    obs, info = env.reset(seed=seed)
    visit(obs, info, f"reset(seed={seed})")
    for t, action in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(action)
        visit(obs, info, f"step {t}")
        record["reward"].append(float(reward))
        record["done"].append((bool(terminated), bool(truncated)))
        if terminated or truncated:
            obs, info = env.reset()
            visit(obs, info, f"the reset after step {t}")
    return record


def _finite_positive(layout: SemanticLayout, member: str) -> float:
    value = getattr(layout, member)
    if not is_number(value, numpy=True):
        raise AssertionError(f"layout.{member} must be a number, got {type(value).__name__}")
    if not (math.isfinite(float(value)) and float(value) > 0):
        raise AssertionError(f"layout.{member} must be finite and > 0, got {value!r}")
    return float(value)


def _check_tiles(layout: SemanticLayout) -> tuple[str, ...]:
    """The tiles' types, grid shape, palette and bounds; returns the palette."""
    tiles = layout.tiles
    if not isinstance(tiles, SemanticTiles):
        raise AssertionError(
            f"layout.tiles ({type(tiles).__name__}) is not a langqd.envs.SemanticTiles: it needs colors, bounds, "
            "shape, palette, index_at and tile_at (langqd.envs.TileGrid has them)"
        )
    colors = [list(row) for row in tiles.colors]
    if not colors or not colors[0] or any(len(row) != len(colors[0]) for row in colors):
        raise AssertionError(f"layout.tiles.colors must be a non-empty rectangular grid, got {tiles.colors!r}")
    if not all(isinstance(c, str) and c.strip() for row in colors for c in row):
        raise AssertionError(f"every tile colour must be a non-empty str, got {tiles.colors!r}")
    if tuple(tiles.shape) != (len(colors), len(colors[0])):
        raise AssertionError(
            f"layout.tiles.shape is {tiles.shape} but the colour grid is {len(colors)}x{len(colors[0])}"
        )
    palette = tuple(tiles.palette)
    if set(palette) != {c for row in colors for c in row} or len(set(palette)) != len(palette):
        raise AssertionError(
            f"layout.tiles.palette {palette} must list each colour of the grid once, got grid {tiles.colors!r}"
        )
    bounds = tuple(float(v) for v in tiles.bounds)
    if (
        len(bounds) != 4
        or not all(math.isfinite(v) for v in bounds)
        or not (bounds[2] > bounds[0] and bounds[3] > bounds[1])
    ):
        raise AssertionError(f"layout.tiles.bounds must be finite (x_min, y_min, x_max, y_max), got {tiles.bounds}")
    return palette


def _check_objects(layout: SemanticLayout, size: float, palette: tuple[str, ...]) -> None:
    """Object types, unique names, positions inside the world square, ``object_named`` and their tiles."""
    objects = list(layout.objects)
    names = [getattr(o, "name", None) for o in objects]
    for obj, name in zip(objects, names, strict=True):
        if not isinstance(name, str) or not name.strip():
            raise AssertionError(f"every object needs a non-empty str name, got {name!r}")
        aliases = getattr(obj, "aliases", None)
        if not isinstance(aliases, (tuple, list)) or not all(isinstance(a, str) and a.strip() for a in aliases):
            raise AssertionError(f"object {name!r}: aliases must be a tuple of non-empty str, got {aliases!r}")
        position = np.asarray(getattr(obj, "position", ()), dtype=np.float64)
        if position.shape != (2,) or not np.all(np.isfinite(position)):
            raise AssertionError(f"object {name!r} needs a finite (x, y) world-frame position, got {position}")
        if np.any(position < 0.0) or np.any(position > size):
            raise AssertionError(
                f"object {name!r} at {position.tolist()} lies outside the world square [0, {size:g}]^2 "
                "(positions are in the world frame, y down, since layout files version 2; convert "
                "annotation-frame ones with layout.from_annotation_frame)"
            )
        tile = layout.tile_at(position)
        if tile not in palette:
            raise AssertionError(
                f"layout.tile_at({position.tolist()}) under object {name!r} returned {tile!r}, not a colour of "
                f"the palette {palette}"
            )
    duplicates = sorted({str(n) for n in names if names.count(n) > 1})
    if duplicates:
        raise AssertionError(f"object names must be unique, got {duplicates} more than once")
    for obj in objects:
        for alias in obj.aliases:
            if alias in names and alias != obj.name:
                raise AssertionError(f"object {obj.name!r} has the alias {alias!r}, which is another object's name")
        for surface in (obj.name, *obj.aliases):
            try:
                found = layout.object_named(surface)
            except KeyError:
                raise AssertionError(
                    f"layout.object_named({surface!r}) raised KeyError, but object {obj.name!r} is called so"
                ) from None
            if surface == obj.name and found.name != obj.name:
                raise AssertionError(f"layout.object_named({obj.name!r}) returned another object, {found.name!r}")
            if surface not in (found.name, *found.aliases):
                raise AssertionError(
                    f"layout.object_named({surface!r}) returned {found.name!r}, which is not called so"
                )
    unknown = "\x00no such object\x00"
    try:
        layout.object_named(unknown)
    except KeyError:
        pass
    else:
        raise AssertionError("layout.object_named must raise KeyError for a name no object has")


def _check_frames(layout: SemanticLayout, positions: FloatArray, size: float) -> None:
    """Frame round trip at world ``positions``; bd-bounds corners inside the annotation square."""
    annotated = np.asarray(layout.to_annotation_frame(positions), dtype=np.float64)
    if annotated.shape != positions.shape:
        raise AssertionError(
            f"to_annotation_frame must keep the shape (..., 2): {positions.shape} -> {annotated.shape}"
        )
    back = np.asarray(layout.from_annotation_frame(annotated), dtype=np.float64)
    tolerance = 1e-9 * max(1.0, float(layout.diagonal))
    if back.shape != positions.shape or not np.allclose(back, positions, rtol=0.0, atol=tolerance):
        worst = int(np.argmax(np.abs(back - positions).max(axis=-1))) if back.shape == positions.shape else 0
        raise AssertionError(
            "from_annotation_frame(to_annotation_frame(p)) != p: the two frame conversions are not inverses "
            f"(e.g. {positions[worst].tolist()} came back as {back.reshape(-1, 2)[worst].tolist()})"
        )
    corners = np.asarray(layout.to_annotation_frame(_corners(layout)), dtype=np.float64)
    slack = 1e-9 * max(1.0, size)
    if np.any(corners < -slack) or np.any(corners > size + slack):
        raise AssertionError(
            f"the corners of bd_bounds map to {corners.tolist()} in the annotation frame, outside [0, {size:g}]^2: "
            "annotation_size, bd_bounds and to_annotation_frame disagree"
        )


def _bounds(layout: SemanticLayout) -> tuple[FloatArray, FloatArray]:
    bounds = layout.bd_bounds
    if not isinstance(bounds, tuple) or len(bounds) != 2:
        raise AssertionError(f"layout.bd_bounds must be a (low, high) pair of (2,) arrays, got {bounds!r}")
    low, high = (np.asarray(b, dtype=np.float64) for b in bounds)
    if low.shape != (2,) or high.shape != (2,) or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise AssertionError(f"layout.bd_bounds must be two finite (2,) arrays, got shapes {low.shape}, {high.shape}")
    if not np.all(high > low):
        raise AssertionError(f"layout.bd_bounds must have low < high, got {low.tolist()} and {high.tolist()}")
    return low, high


def _corners(layout: SemanticLayout) -> FloatArray:
    low, high = _bounds(layout)
    return np.array([[low[0], low[1]], [high[0], low[1]], [low[0], high[1]], [high[0], high[1]]])


def check_semantic_layout(layout: SemanticLayout, positions: FloatArray | None = None) -> None:
    """Check that ``layout`` works with every stage after the simulator; ``AssertionError`` names the first broken rule.

    Rules: it is a :class:`SemanticLayout` whose ``tiles`` are :class:`SemanticTiles`; its
    ``name`` is a non-empty str; ``world_size``, ``annotation_size`` and ``diagonal`` are
    finite positive numbers; ``bd_bounds`` are two finite (2,) arrays with low < high; the
    colour grid is rectangular, of non-empty names, with ``shape`` and ``palette`` (each
    colour once) matching it and finite ``bounds``; objects have unique non-empty names,
    str aliases that are no other object's name, finite world-frame positions inside the
    world square on a palette tile, and ``object_named`` finds each by name and alias and raises
    ``KeyError`` otherwise; ``from_annotation_frame(to_annotation_frame(p)) == p`` at the
    world ``positions`` (default: a 7 x 7 grid over ``bd_bounds``), ``tile_at`` returns a
    palette colour there, and the corners of ``bd_bounds`` fall inside the annotation square.
    """
    if not isinstance(layout, SemanticLayout):
        missing = [m for m in _LAYOUT_MEMBERS if not hasattr(layout, m)]  # type: ignore[unreachable]
        raise AssertionError(
            f"{type(layout).__name__} is not a langqd.envs.SemanticLayout: add {missing} (see the protocol)"
        )
    name = layout.name
    if not isinstance(name, str) or not name.strip():
        raise AssertionError(f"layout.name must be a non-empty str, got {name!r}")
    world = _finite_positive(layout, "world_size")
    size = _finite_positive(layout, "annotation_size")
    _finite_positive(layout, "diagonal")
    low, high = _bounds(layout)
    palette = _check_tiles(layout)
    _check_objects(layout, world, palette)
    if positions is None:
        fractions = np.linspace(0.0, 1.0, 7)
        xx, yy = np.meshgrid(low[0] + fractions * (high[0] - low[0]), low[1] + fractions * (high[1] - low[1]))
        positions = np.stack([xx.ravel(), yy.ravel()], axis=-1)
    points = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    _check_frames(layout, points, size)
    for point in points[:: max(1, len(points) // 10)]:
        tile = layout.tile_at(point)
        if tile not in palette:
            raise AssertionError(
                f"layout.tile_at({point.tolist()}) must return a colour of the palette {palette}, got {tile!r}"
            )


_LAYOUT_MEMBERS = (
    "name",
    "objects",
    "tiles",
    "world_size",
    "annotation_size",
    "diagonal",
    "bd_bounds",
    "tile_at",
    "object_named",
    "to_annotation_frame",
    "from_annotation_frame",
)


def check_semantic_env(env: Env[Any, Any], *, steps: int = 50, seed: int = 0) -> None:
    """Check that ``env`` works with langqd; raises ``AssertionError`` naming the first broken rule.

    Runs Gymnasium's ``check_env`` (render checks only when ``env.render_mode`` is set; its
    warnings become errors except :data:`EXPECTED_CHECK_ENV_WARNINGS`), then the langqd
    contract: the unwrapped env is a :class:`SemanticEnv` with a :class:`SemanticLayout`;
    the same seed and ``steps`` actions give the same trajectory twice; every ``info`` has
    a (3,) ``"pose"``; positions stay inside ``bd_bounds``, which equal the layout's; and the
    layout passes :func:`check_semantic_layout` at the visited positions (names, sizes,
    tiles, objects, frames).
    """
    if not isinstance(env, Env):
        raise InputError(f"check_semantic_env needs a gymnasium.Env, got {type(env).__name__}")
    if steps < 1:
        raise InputError(f"steps must be >= 1, got {steps}")
    base = env.unwrapped
    if not isinstance(base, SemanticEnv):
        missing = [name for name in ("position", "layout", "bd_bounds") if not hasattr(base, name)]
        raise AssertionError(
            f"{type(base).__name__} is not a langqd.envs.SemanticEnv: add the properties {missing} (see the protocol)"
        )
    if not isinstance(base.layout, SemanticLayout):
        missing = [m for m in _LAYOUT_MEMBERS if not hasattr(base.layout, m)]  # type: ignore[unreachable]
        raise AssertionError(
            f"env.layout ({type(base.layout).__name__}) is not a langqd.envs.SemanticLayout: add {missing} "
            "(see the protocol)"
        )
    _gymnasium_checks(base)

    space = base.action_space
    space.seed(seed)
    actions = [space.sample() for _ in range(steps)]
    first = _episode(env, base, actions, seed)
    second = _episode(env, base, actions, seed)
    for key in ("obs", "pose"):
        for t, (a, b) in enumerate(zip(first[key], second[key], strict=True)):
            if a.shape != b.shape or not np.array_equal(a, b):
                raise AssertionError(
                    f"the same seed ({seed}) and actions gave different {key} at record {t}: {a.tolist()} vs "
                    f"{b.tolist()}; the dynamics must only depend on the seed (use self.np_random for noise)"
                )
    if first["reward"] != second["reward"] or first["done"] != second["done"]:
        raise AssertionError(f"the same seed ({seed}) and actions gave different rewards or episode ends")
    layout_low, layout_high = _bounds(base.layout)
    env_low, env_high = (np.asarray(b, dtype=np.float64) for b in base.bd_bounds)
    if not (np.allclose(layout_low, env_low) and np.allclose(layout_high, env_high)):
        raise AssertionError(
            f"env.bd_bounds ({env_low.tolist()}, {env_high.tolist()}) differ from env.layout.bd_bounds "
            f"({layout_low.tolist()}, {layout_high.tolist()}); the stages read both"
        )
    check_semantic_layout(base.layout, np.stack(first["pose"])[:, :2])
