"""A path drawn on the maze picture, in pure NumPy (for the human-scoring page and galleries).

:func:`render_trajectory` draws on :func:`langqd.envs.render_layout`'s background: a line
fading from blue (start) to red (end), a green disc at the start, a red diamond at the end and
an optional magenta ring at a target, each outlined in black. Only world coordinates and a
:class:`MazeLayout` are needed, so this lives in ``langqd.envs`` and knows nothing of scoring.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from langqd._core._types import FloatArray
from langqd.envs._maze_layout import MazeLayout
from langqd.envs._render import UInt8Image, _disc_offsets, _paint, render_layout
from langqd.errors import InputError

__all__ = ["check_point", "render_trajectory"]

_PATH_START = np.array([40.0, 70.0, 200.0])
_PATH_END = np.array([215.0, 40.0, 40.0])
_DARK = np.array([15, 15, 20], dtype=np.uint8)
_START = np.array([30, 160, 70], dtype=np.uint8)
_END = np.array([215, 40, 40], dtype=np.uint8)
_TARGET = np.array([200, 0, 200], dtype=np.uint8)


def check_point(value: object, what: str) -> tuple[float, float]:
    """A finite 2D point as a tuple of floats; InputError naming ``what`` otherwise."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be two finite numbers (x, y), got {value!r}") from exc
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{what} must be two finite numbers (x, y), got {value!r}")
    return float(arr[0]), float(arr[1])


def _diamond_offsets(radius: float) -> npt.NDArray[np.int64]:
    """Integer (dx, dy) offsets with ``|dx| + |dy| <= radius`` (a square standing on a corner)."""
    r = max(1, math.ceil(radius))
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d)
    keep = np.abs(dx) + np.abs(dy) <= radius
    return np.stack([dx[keep], dy[keep]], axis=-1).astype(np.int64)


def _stamp(img: UInt8Image, points: FloatArray, offsets: npt.NDArray[np.int64], colors: UInt8Image) -> None:
    """Paint ``offsets`` around every (x, y) pixel point, clipped to the image; ``colors`` (3,) or (m, 3)."""
    _paint(img, points, offsets, np.broadcast_to(colors, (len(points), 3)))


def _resample(points: FloatArray, spacing: float) -> tuple[FloatArray, FloatArray]:
    """Points every ``spacing`` pixels along the polyline and their arc-length fraction in [0, 1]."""
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.diff(points, axis=0) != 0.0, axis=1)
    pts = points[keep]
    if len(pts) < 2:
        return pts[:1], np.zeros(1)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    total = float(cum[-1])
    s = np.linspace(0.0, total, max(2, math.ceil(total / spacing) + 1))
    xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=-1)
    return xy, s / total


def render_trajectory(
    layout: MazeLayout,
    positions: FloatArray,
    *,
    target_bd: Sequence[float] | FloatArray | None = None,
    scale: float = 1.0,
) -> UInt8Image:
    """The maze (:func:`langqd.envs.render_layout`) with a path drawn on it, as an (H, W, 3) uint8 image.

    ``positions`` (T, 2) are world coordinates. The path is a line fading from blue (start) to
    red (end), drawn in NumPy; the start is a green disc, the end a red diamond and the optional
    ``target_bd`` a magenta ring, each outlined in black.
    """
    pts = np.asarray(positions, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2 or pts.shape[0] == 0 or not np.all(np.isfinite(pts[:, :2])):
        raise InputError(f"positions must be a finite (T, 2) array of world positions, got shape {np.shape(positions)}")
    img = render_layout(layout, scale=scale)
    unit = max(1.0, img.shape[0] / 600.0)  # marker sizes follow the image size
    px = pts[:, :2] * scale
    line, frac = _resample(px, 0.5)
    colors = np.rint(_PATH_START + frac[:, None] * (_PATH_END - _PATH_START)).astype(np.uint8)
    _stamp(img, line, _disc_offsets(2.6 * unit), _DARK)
    _stamp(img, line, _disc_offsets(1.6 * unit), colors)
    if target_bd is not None:
        target = np.array([check_point(target_bd, "target_bd")]) * scale
        _stamp(img, target, _disc_offsets(14.0 * unit, 6.0 * unit), _DARK)
        _stamp(img, target, _disc_offsets(13.0 * unit, 7.0 * unit), _TARGET)
    _stamp(img, px[-1:], _diamond_offsets(12.0 * unit), _DARK)
    _stamp(img, px[-1:], _diamond_offsets(9.0 * unit), _END)
    _stamp(img, px[:1], _disc_offsets(9.0 * unit), _DARK)
    _stamp(img, px[:1], _disc_offsets(7.0 * unit), _START)
    return img
