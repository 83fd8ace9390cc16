"""Pure-NumPy pictures of a maze: pastel tiles, dark walls, objects, robots and their laser rays.

World coordinates map straight to image pixels: column = x * scale, row = y * scale (the
world frame's y points down, like image rows), so no flip is needed anywhere.
"""

from __future__ import annotations

import functools
import math
import zlib

import numpy as np
import numpy.typing as npt

from langqd._core._types import FloatArray
from langqd.envs._maze_config import MazeConfig
from langqd.envs._maze_layout import MazeLayout
from langqd.errors import ConfigError, InputError

__all__ = ["MAX_IMAGE_SIZE", "color_rgb", "render_layout"]

UInt8Image = npt.NDArray[np.uint8]

MAX_IMAGE_SIZE = 4096
"""Largest image side :func:`render_layout` draws (guards against a mistyped ``scale``)."""

_NAMED_COLORS: dict[str, tuple[int, int, int]] = {
    "red": (220, 50, 47),
    "green": (60, 170, 60),
    "blue": (50, 100, 220),
    "yellow": (235, 200, 40),
    "orange": (245, 130, 30),
    "purple": (140, 70, 180),
    "pink": (240, 120, 180),
    "gray": (128, 128, 128),
    "grey": (128, 128, 128),
    "white": (255, 255, 255),
    "black": (0, 0, 0),
    "brown": (140, 90, 50),
    "cyan": (40, 190, 200),
    "magenta": (200, 40, 200),
}
_WALL = np.array([40, 40, 48], dtype=np.uint8)
_OUTLINE = np.array([20, 20, 20], dtype=np.uint8)
_HEADING = np.array([0, 0, 0], dtype=np.uint8)
_LASER = np.array([230, 30, 30], dtype=np.uint8)
# distinct, saturated colours for objects and robots (tab10-like, chosen by hand)
_OBJECT_COLORS = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ],
    dtype=np.uint8,
)
_ROBOT_COLORS = np.array([(0, 90, 200), (200, 60, 0), (0, 140, 70), (150, 0, 150), (190, 150, 0)], dtype=np.uint8)


def color_rgb(name: str) -> tuple[int, int, int]:
    """RGB of a tile colour name; unknown names get a stable colour derived from the name's hash."""
    key = name.strip().lower()
    if key in _NAMED_COLORS:
        return _NAMED_COLORS[key]
    h = zlib.crc32(key.encode("utf-8"))
    return (h & 0xFF, (h >> 8) & 0xFF, (h >> 16) & 0xFF)


def _pastel(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    """Blend a colour halfway to white, so the floor stays light behind walls and robots."""
    r, g, b = rgb
    return ((r + 255) // 2, (g + 255) // 2, (b + 255) // 2)


def _image_size(layout: MazeLayout, scale: float) -> int:
    """Side of the square image for ``layout`` at ``scale`` pixels per world unit, validated."""
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ConfigError(f"scale must be a positive finite number of pixels per world unit, got {scale!r}")
    size = max(1, round(layout.world_size * scale))
    if size > MAX_IMAGE_SIZE:
        raise ConfigError(
            f"scale {scale:g} gives a {size} x {size} image (world size {layout.world_size:g}); "
            f"choose scale <= {MAX_IMAGE_SIZE / layout.world_size:g}"
        )
    return size


@functools.lru_cache(maxsize=8)
def _background(layout: MazeLayout, scale: float) -> UInt8Image:
    """Tiles, walls and objects (the static part of a frame); cached, read-only."""
    size = _image_size(layout, scale)
    centres = (np.arange(size) + 0.5) / scale
    xx, yy = np.meshgrid(centres, centres)  # row = y, column = x
    world = np.stack([xx, yy], axis=-1)
    palette = layout.tiles.palette
    table = np.array([_pastel(color_rgb(c)) for c in palette], dtype=np.uint8)
    index = np.array([[palette.index(c) for c in row] for row in layout.tiles.colors], dtype=np.int64)
    rows, cols = layout.tiles.index_at(world)
    img: UInt8Image = table[index[rows, cols]]
    img[layout.point_in_wall(world)] = _WALL
    if layout.objects:
        centres_px = layout.object_positions * scale
        half = max(2, round(0.012 * size))
        colors = _OBJECT_COLORS[np.arange(len(layout.objects)) % len(_OBJECT_COLORS)]
        _fill_squares(img, centres_px, half + 1, np.broadcast_to(_OUTLINE, colors.shape))
        _fill_squares(img, centres_px, half, colors)
    img.setflags(write=False)
    return img


def _fill_squares(img: UInt8Image, centres: FloatArray, half: int, colors: npt.NDArray[np.uint8]) -> None:
    """Fill axis-aligned squares of side ``2 * half + 1`` pixels at pixel ``centres`` (m, 2) as (x, y)."""
    d = np.arange(-half, half + 1)
    dx, dy = np.meshgrid(d, d)
    _paint(img, centres, np.stack([dx.ravel(), dy.ravel()], axis=-1), colors)


def _disc_offsets(radius: float, inner: float = -1.0) -> npt.NDArray[np.int64]:
    """Integer (dx, dy) pixel offsets with ``inner < distance <= radius`` (a disc, or a ring when ``inner >= 0``)."""
    r = max(1, math.ceil(radius))
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d)
    dist2 = dx * dx + dy * dy
    keep = dist2 <= radius * radius
    if inner >= 0:
        keep &= dist2 > inner * inner
    return np.stack([dx[keep], dy[keep]], axis=-1).astype(np.int64)


def _fill_discs(img: UInt8Image, centres: FloatArray, radius: float, colors: npt.NDArray[np.uint8]) -> None:
    """Fill discs of ``radius`` pixels (at least 1) at pixel ``centres`` (m, 2), one colour (m, 3) each."""
    _paint(img, centres, _disc_offsets(max(radius, 1.0)), colors)


def _paint(img: UInt8Image, centres: FloatArray, offsets: npt.NDArray[np.int64], colors: npt.NDArray[np.uint8]) -> None:
    """Set ``img`` at every ``floor(centre) + offset`` pixel inside the image, vectorized over shapes."""
    base = np.floor(np.asarray(centres, dtype=np.float64)).astype(np.int64)  # (m, 2) as (col, row)
    pix = base[:, None, :] + offsets[None, :, :]  # (m, P, 2)
    h, w = img.shape[:2]
    inside = (pix[..., 0] >= 0) & (pix[..., 0] < w) & (pix[..., 1] >= 0) & (pix[..., 1] < h)
    shape_index = np.broadcast_to(np.arange(pix.shape[0])[:, None], inside.shape)
    img[pix[..., 1][inside], pix[..., 0][inside]] = colors[shape_index[inside]]


def _draw_segments(img: UInt8Image, start: FloatArray, end: FloatArray, color: npt.NDArray[np.uint8]) -> None:
    """Draw one-pixel segments from ``start`` to ``end`` (m, 2) pixel coordinates, all at once."""
    if start.shape[0] == 0:
        return
    length = float(np.max(np.linalg.norm(end - start, axis=-1)))
    t = np.linspace(0.0, 1.0, max(2, math.ceil(2.0 * length) + 1))
    pts = np.floor(start[:, None, :] + t[None, :, None] * (end - start)[:, None, :]).astype(np.int64)
    h, w = img.shape[:2]
    inside = (pts[..., 0] >= 0) & (pts[..., 0] < w) & (pts[..., 1] >= 0) & (pts[..., 1] < h)
    img[pts[..., 1][inside], pts[..., 0][inside]] = color


def render_layout(
    layout: MazeLayout,
    poses: FloatArray | None = None,
    *,
    scale: float = 1.0,
    config: MazeConfig | None = None,
    lasers: FloatArray | None = None,
) -> UInt8Image:
    """Draw ``layout`` and optionally robots as an (H, W, 3) uint8 RGB image, in pure NumPy.

    ``poses`` is one ``[x, y, theta]`` (3,) or a batch (n, 3) in the world frame; each robot is
    a disc of ``config.robot_radius`` with a black heading line. ``lasers`` (n, n_lasers) adds
    the laser rays (e.g. the first columns of the observations). ``scale`` is pixels per world
    unit: the paper's 600-unit maze gives a 600 x 600 image at the default 1.0.
    """
    cfg = config if config is not None else MazeConfig()
    img = _background(layout, float(scale)).copy()
    if poses is None:
        if lasers is not None:
            raise InputError("lasers were given without poses; pass the robots' poses (n, 3) too")
        return img
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise InputError(f"poses must be a finite (3,) or (n, 3) array of [x, y, theta], got shape {np.shape(poses)}")
    centres = p[:, :2] * scale
    heading = np.stack([np.cos(p[:, 2]), np.sin(p[:, 2])], axis=-1)
    radius = cfg.robot_radius * scale
    if lasers is not None:
        d = np.asarray(lasers, dtype=np.float64)
        if d.shape != (p.shape[0], cfg.n_lasers) or not np.all(np.isfinite(d)):
            raise InputError(
                f"lasers must be a finite ({p.shape[0]}, {cfg.n_lasers}) array of distances, got shape {d.shape}"
            )
        angles = p[:, 2:3] + np.radians(np.asarray(cfg.laser_angles_deg, dtype=np.float64))[None, :]
        tips = p[:, None, :2] + d[..., None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        starts = np.repeat(centres, cfg.n_lasers, axis=0)
        _draw_segments(img, starts, tips.reshape(-1, 2) * scale, _LASER)
    colors = _ROBOT_COLORS[np.arange(p.shape[0]) % len(_ROBOT_COLORS)]
    _fill_discs(img, centres, radius + 1.0, np.broadcast_to(_OUTLINE, colors.shape))
    _fill_discs(img, centres, radius, colors)
    _draw_segments(img, centres, centres + heading * max(radius * 1.5, 3.0), _HEADING)
    return img
