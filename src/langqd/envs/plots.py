"""Matplotlib figures of maze layouts, trajectories and behaviour descriptors.

In the style of the paper's figure 2: pale coloured floor tiles, dark walls, the objects
as labelled markers, and trajectories as lines from a start marker to an end marker.
Matplotlib is the optional extra ``plot`` (``pip install 'langqd[plot]'``); it is imported
only when a function here is called.

Every figure is drawn by default in the **world frame**, the frame of ``langqd generate
--target`` and of the BDs: x to the right, y *down*, both in world units (0-600 in the paper's
maze), the axes labelled ``x (world units)`` and ``y (world units)``. ``frame="annotation"``
draws the 200 x 200 frame the annotator and its prompts use (y up) instead, labelled as such.

The building blocks that the figures of :mod:`langqd.qd.plots`, :mod:`langqd.evaluate.plots`
and the pipeline's report share live here: :func:`draw_maze` (tiles, walls, object names,
the start), :func:`draw_path` (a trajectory coloured by time), :func:`mark_target`,
:func:`add_map_legend` (start, target, end) and :func:`add_time_colorbar` (path colour = time
step).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from langqd._core._deps import require
from langqd._core._types import FloatArray
from langqd.envs._maze_layout import MazeLayout
from langqd.envs._rollout import Rollouts, Trajectory
from langqd.errors import ConfigError, InputError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "AXIS_LABELS",
    "TrajectoryLike",
    "add_map_legend",
    "add_time_colorbar",
    "draw_maze",
    "draw_path",
    "mark_target",
    "plot_bds",
    "plot_layout",
    "to_frame",
]

#: What :func:`plot_layout` accepts as trajectories: records, or world positions (T, 2) / (B, T, 2).
TrajectoryLike = Trajectory | Rollouts | FloatArray | Sequence[Trajectory | Rollouts | FloatArray]

_Frame = Literal["annotation", "world"]

_WALL_COLOR = "#2b2b2b"
_TILE_ALPHA = 0.28
_OBJECT_COLOR = "#8c510a"
_TIME_CMAP = "viridis"

# legends sit under the axes, clear of the maze
_BELOW: dict[str, Any] = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.1), "ncol": 4}

#: The axis labels of each drawing frame: ``(x label, y label)``.
AXIS_LABELS: dict[str, tuple[str, str]] = {
    "world": ("x (world units)", "y (world units)"),
    "annotation": ("x (annotation frame)", "y (annotation frame, north up)"),
}

# marker styles shared by the drawing and the legend
_START_STYLE: dict[str, Any] = {
    "marker": "o",
    "markersize": 8,
    "markerfacecolor": "white",
    "markeredgecolor": "black",
    "markeredgewidth": 1.6,
}
_END_STYLE: dict[str, Any] = {"marker": "X", "markersize": 8, "markeredgecolor": "black", "markeredgewidth": 0.8}
_TARGET_STYLE: dict[str, Any] = {
    "marker": "*",
    "markersize": 15,
    "markerfacecolor": "red",
    "markeredgecolor": "black",
    "markeredgewidth": 0.8,
}


def _pyplot() -> Any:
    """Import ``matplotlib.pyplot`` lazily, with an install hint when it is missing."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ImportError("langqd.envs.plots needs matplotlib, an optional extra: pip install 'langqd[plot]'") from err
    require("matplotlib")
    return plt


def _check_frame(frame: str) -> None:
    """Reject unknown frame names with the allowed values."""
    if frame not in ("annotation", "world"):
        raise ConfigError(f"frame must be 'annotation' or 'world', got {frame!r}")


def to_frame(layout: MazeLayout, world_xy: FloatArray, frame: Literal["annotation", "world"] = "world") -> FloatArray:
    """World positions (..., 2) in the drawing ``frame`` (``"world"``: unchanged; ``"annotation"``: y up, 0-200)."""
    _check_frame(frame)
    pts = np.asarray(world_xy, dtype=np.float64)
    return layout.to_annotation_frame(pts) if frame == "annotation" else pts


def _as_paths(trajectories: object) -> list[FloatArray]:
    """Flatten every accepted trajectory form into a list of (T, 2) world-position arrays."""
    if trajectories is None:
        return []
    if isinstance(trajectories, Trajectory):
        return [np.asarray(trajectories.positions, dtype=np.float64)]
    if isinstance(trajectories, Rollouts):
        return [np.asarray(p, dtype=np.float64) for p in trajectories.poses[:, :, :2]]
    if isinstance(trajectories, np.ndarray):
        arr = np.asarray(trajectories, dtype=np.float64)
        if arr.ndim not in (2, 3) or arr.shape[-1] not in (2, 3) or arr.shape[-2] == 0:
            raise InputError(
                "trajectory arrays must be world positions (T, 2) or (B, T, 2) (poses (..., 3) also work), "
                f"got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr[..., :2])):
            raise InputError("trajectory positions contain NaN or infinite values")
        return [arr[..., :2]] if arr.ndim == 2 else list(arr[..., :2])
    hint = (
        "trajectories must be a Trajectory, a Rollouts, an array of world positions (T, 2) / (B, T, 2), "
        f"or a sequence of those; got {type(trajectories).__name__}"
    )
    if not isinstance(trajectories, Sequence) or isinstance(trajectories, str):
        raise InputError(hint)
    if trajectories and not any(isinstance(t, (Trajectory, Rollouts, np.ndarray)) for t in trajectories):
        try:  # nested lists of numbers: one array of positions
            whole = np.asarray(trajectories, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise InputError(hint) from err
        return _as_paths(whole)
    paths: list[FloatArray] = []
    for item in trajectories:
        if not isinstance(item, (Trajectory, Rollouts, np.ndarray)):
            try:
                item = np.asarray(item, dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise InputError(hint) from err
        paths.extend(_as_paths(item))
    return paths


def _new_axes(ax: Axes | None) -> tuple[Figure, Axes]:
    """The figure and axes to draw on: ``ax``'s, or a fresh square pyplot figure."""
    if ax is not None:
        root = ax.figure.figure  # the root Figure, also when ax lives in a SubFigure
        return root, ax
    plt = _pyplot()
    fig, new_ax = plt.subplots(figsize=(6.4, 6.0))
    return fig, new_ax


def _note(ax: Axes, text: str, xy: tuple[float, float], offset: tuple[float, float], **style: Any) -> None:
    """Write ``text`` at ``offset`` points from ``xy`` (a tile's colour, an object's name)."""
    ax.annotate(text, xy, xytext=offset, textcoords="offset points", **style)


def _draw_tiles(ax: Axes, layout: MazeLayout, frame: _Frame, labels: bool, fontsize: float) -> None:
    """The floor tiles as pale rectangles, with each tile's colour in its corner when ``labels``."""
    from matplotlib.colors import is_color_like
    from matplotlib.patches import Rectangle

    n_rows, n_cols = layout.tiles.shape
    x0, y0, x1, y1 = layout.tiles.bounds
    w, h = (x1 - x0) / n_cols, (y1 - y0) / n_rows
    for r, row in enumerate(layout.tiles.colors):
        for c, color in enumerate(row):
            lo: FloatArray = np.array([x0 + c * w, y0 + r * h])  # world frame, row 0 on top (smallest y)
            hi: FloatArray = lo + np.array([w, h])
            if frame == "annotation":
                lo, hi = layout.to_annotation_frame(lo), layout.to_annotation_frame(hi)
            ax.add_patch(
                Rectangle(
                    (min(lo[0], hi[0]), min(lo[1], hi[1])),
                    abs(hi[0] - lo[0]),
                    abs(hi[1] - lo[1]),
                    facecolor=color if is_color_like(color) else "0.85",
                    edgecolor="none",
                    alpha=_TILE_ALPHA,
                    zorder=0,
                )
            )
            if labels:  # in the tile's top-left corner, clear of the objects at cell centres
                corner = (min(lo[0], hi[0]), max(lo[1], hi[1]) if frame == "annotation" else min(lo[1], hi[1]))
                _note(ax, color, corner, (3, -3), ha="left", va="top", fontsize=fontsize, color="0.45", zorder=1)


def _draw_walls_and_start(ax: Axes, layout: MazeLayout, frame: _Frame) -> None:
    """The walls as dark rectangles and the start pose as the legend's white circle."""
    from matplotlib.patches import Rectangle

    for x0w, y0w, x1w, y1w in layout.walls:
        corners = to_frame(layout, np.array([[x0w, y0w], [x1w, y1w]]), frame)
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], facecolor=_WALL_COLOR, zorder=2))
    start = to_frame(layout, np.array([layout.start.x, layout.start.y]), frame)
    ax.plot(start[0], start[1], linestyle="none", zorder=6, gid="start", **_START_STYLE)


def _draw_objects(ax: Axes, layout: MazeLayout, frame: _Frame, labels: bool, fontsize: float) -> None:
    """The objects as square markers, each named above it when ``labels``."""
    pos = to_frame(layout, layout.object_positions, frame)
    ax.scatter(pos[:, 0], pos[:, 1], marker="s", s=30, color=_OBJECT_COLOR, edgecolors="white", zorder=4)
    if labels:
        for obj, (px, py) in zip(layout.objects, pos, strict=True):
            _note(
                ax,
                obj.name,
                (px, py),
                (0, 5),
                ha="center",
                va="bottom",
                fontsize=fontsize,
                color="black",
                zorder=7,
                gid="object-name",
            )


def draw_maze(
    ax: Axes,
    layout: MazeLayout,
    *,
    frame: Literal["annotation", "world"] = "world",
    show_tiles: bool = True,
    show_objects: bool = True,
    labels: bool = True,
    fontsize: float = 7.0,
) -> None:
    """Draw ``layout`` on ``ax``: floor tiles, walls, the objects and the start; set limits, aspect and axis labels.

    ``labels`` writes each object's name beside it and each tile's colour in its corner.
    The start pose is a white circle (the legend's "start", see :func:`add_map_legend`). The
    axes get the limits of ``frame`` (world: y inverted, growing downwards) and its
    :data:`AXIS_LABELS`; the title is the layout's name.
    """
    _check_frame(frame)
    size = layout.annotation_size if frame == "annotation" else layout.world_size
    if show_tiles:
        _draw_tiles(ax, layout, frame, labels, fontsize)
    _draw_walls_and_start(ax, layout, frame)
    if show_objects and layout.objects:
        _draw_objects(ax, layout, frame, labels, fontsize)
    ax.set_xlim(0.0, size)
    ax.set_ylim((0.0, size) if frame == "annotation" else (size, 0.0))
    ax.set_aspect("equal")
    ax.set_title(layout.name)
    xlabel, ylabel = AXIS_LABELS[frame]
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)


def _time_norm(n_steps: int) -> Any:
    from matplotlib.colors import Normalize

    return Normalize(vmin=0.0, vmax=float(max(1, n_steps - 1)))


def draw_path(
    ax: Axes,
    layout: MazeLayout,
    positions: FloatArray,
    *,
    frame: Literal["annotation", "world"] = "world",
    color: Any = None,
    n_steps: int | None = None,
    linewidth: float = 1.6,
) -> None:
    """Draw one trajectory (world positions (T, 2)) from its start to an end cross.

    ``color=None`` colours the line by time step (the :func:`add_time_colorbar` scale,
    0..``n_steps - 1``; default ``T``), any matplotlib colour draws it in that colour. The end
    is a cross ("end" in :func:`add_map_legend`); the first position gets a start circle only
    when it is not the layout's start (which :func:`draw_maze` draws).
    """
    from matplotlib.collections import LineCollection

    xy = to_frame(layout, np.asarray(positions, dtype=np.float64)[:, :2], frame)
    steps = len(xy) if n_steps is None else int(n_steps)
    cmap = _pyplot().get_cmap(_TIME_CMAP)
    if color is None:
        norm = _time_norm(steps)
        if len(xy) > 1:
            segments = np.stack([xy[:-1], xy[1:]], axis=1)
            lines = LineCollection(list(segments), cmap=cmap, norm=norm, linewidths=linewidth, zorder=3)
            lines.set_array(np.arange(len(segments), dtype=np.float64) + 0.5)
            ax.add_collection(lines)
        end_color = cmap(norm(len(xy) - 1))
    else:
        ax.plot(xy[:, 0], xy[:, 1], color=color, linewidth=linewidth, zorder=3)
        end_color = color
    start = to_frame(layout, np.array([layout.start.x, layout.start.y]), frame)
    if np.hypot(*(xy[0] - start)) > 1e-6 * layout.world_size + 1e-9:
        ax.plot(xy[0, 0], xy[0, 1], linestyle="none", zorder=5, **_START_STYLE)
    ax.plot(xy[-1, 0], xy[-1, 1], linestyle="none", markerfacecolor=end_color, zorder=5, gid="end", **_END_STYLE)


def mark_target(
    ax: Axes, layout: MazeLayout, target: FloatArray, *, frame: Literal["annotation", "world"] = "world"
) -> None:
    """Mark a target final position (world frame, (2,)) with a red star ("target" in :func:`add_map_legend`)."""
    point = to_frame(layout, np.asarray(target, dtype=np.float64).reshape(2), frame)
    ax.plot(point[0], point[1], linestyle="none", zorder=6, gid="target", **_TARGET_STYLE)


def add_map_legend(
    where: Axes | Figure,
    *,
    target: bool = False,
    end: bool = True,
    objects: bool = False,
    **kwargs: Any,
) -> Any:
    """Add the legend of the map markers to an axes or a figure: start, target (optional), end, objects (optional).

    ``kwargs`` go to matplotlib's ``legend`` (default: small font, upper right for an axes).
    Returns the Legend.
    """
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], linestyle="none", label="start", **_START_STYLE)]
    if target:
        handles.append(Line2D([], [], linestyle="none", label="target", **_TARGET_STYLE))
    if end:
        handles.append(Line2D([], [], linestyle="none", markerfacecolor="0.75", label="end", **_END_STYLE))
    if objects:
        handles.append(
            Line2D(
                [],
                [],
                linestyle="none",
                marker="s",
                markersize=6,
                color=_OBJECT_COLOR,
                markeredgecolor="white",
                label="object",
            )
        )
    options: dict[str, Any] = {"fontsize": 8, "framealpha": 0.9}
    options.update(kwargs)
    return where.legend(handles=handles, **options)


def add_time_colorbar(fig: Figure, ax: Axes | Sequence[Axes], n_steps: int, **kwargs: Any) -> Any:
    """A colour bar of the path colour: the time step 0..``n_steps - 1`` of :func:`draw_path`. Returns the Colorbar."""
    from matplotlib.cm import ScalarMappable

    mappable = ScalarMappable(norm=_time_norm(n_steps), cmap=_pyplot().get_cmap(_TIME_CMAP))
    options: dict[str, Any] = {"shrink": 0.8}
    options.update(kwargs)
    bar = fig.colorbar(mappable, ax=ax, **options)
    bar.set_label("time step (path colour)")
    return bar


def plot_layout(
    layout: MazeLayout,
    trajectories: TrajectoryLike | None = None,
    *,
    ax: Axes | None = None,
    frame: Literal["annotation", "world"] = "world",
    show_tiles: bool = True,
    show_objects: bool = True,
    labels: bool = True,
    color_by: str = "time",
    legend: bool = True,
    colorbar: bool | None = None,
) -> Figure:
    """Draw ``layout`` (tiles, walls, start, objects) and optional trajectories; return the Figure.

    ``trajectories`` is a :class:`Trajectory`, a :class:`Rollouts`, a sequence of them, or an
    array of world positions (T, 2) / (B, T, 2). Each is drawn as a line from the start to a
    cross (its last position). ``color_by`` is ``"time"`` (colour along the episode, with a
    colour bar of the time step), ``"trajectory"`` (one colour each) or any matplotlib colour.
    ``frame="world"`` (the default) draws the simulator's frame of ``--target`` and the BDs
    (y down, world units); ``"annotation"`` the 200 x 200 frame annotators read (y up).
    ``legend`` adds the start / end legend, ``colorbar`` (None: when colouring by time with
    trajectories) the time-step colour bar. Pass ``ax`` to draw into an existing figure.
    """
    _check_frame(frame)
    paths = _as_paths(trajectories)
    plt = _pyplot()
    from matplotlib.colors import is_color_like

    if color_by not in ("time", "trajectory") and not is_color_like(color_by):
        raise ConfigError(f"color_by must be 'time', 'trajectory' or a matplotlib colour, got {color_by!r}")
    fig, axes = _new_axes(ax)
    draw_maze(axes, layout, frame=frame, show_tiles=show_tiles, show_objects=show_objects, labels=labels)
    cycle = plt.get_cmap("tab10")
    n_steps = max((len(p) for p in paths), default=1)
    for i, world in enumerate(paths):
        color = None if color_by == "time" else cycle(i % 10) if color_by == "trajectory" else color_by
        draw_path(axes, layout, world, frame=frame, color=color, n_steps=n_steps)
    if legend:
        add_map_legend(axes, end=bool(paths), **_BELOW)
    if colorbar if colorbar is not None else (color_by == "time" and bool(paths)):
        add_time_colorbar(fig, axes, n_steps)
    return fig


def plot_bds(
    layout: MazeLayout,
    bds: FloatArray | Rollouts,
    *,
    ax: Axes | None = None,
    values: FloatArray | None = None,
    value_label: str | None = None,
    frame: Literal["annotation", "world"] = "world",
    show_objects: bool = True,
    labels: bool = True,
) -> Figure:
    """Scatter behaviour descriptors (final world positions, (N, 2)) over the maze; return the Figure.

    Shows at a glance which parts of the maze a repertoire covers. ``bds`` may also be a
    :class:`Rollouts` (its ``.bds``). ``values`` (N,), e.g. novelty or fitness, colours the
    points and adds a colour bar labelled ``value_label``. ``labels`` writes the object and
    tile names; the legend shows the start and the BD marker.
    """
    _check_frame(frame)
    points = np.asarray(bds.bds if isinstance(bds, Rollouts) else bds, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise InputError(f"bds must be an (N, 2) array of final world positions, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError("bds contain NaN or infinite values")
    colors = None
    if values is not None:
        colors = np.asarray(values, dtype=np.float64).reshape(-1)
        if colors.shape[0] != points.shape[0]:
            raise InputError(f"values must have one entry per BD ({points.shape[0]}), got {colors.shape[0]}")
    _pyplot()
    from matplotlib.lines import Line2D

    fig, axes = _new_axes(ax)
    draw_maze(axes, layout, frame=frame, show_tiles=True, show_objects=show_objects, labels=labels)
    xy = to_frame(layout, points, frame)
    if colors is None:
        axes.scatter(xy[:, 0], xy[:, 1], s=10, color="#1f77b4", alpha=0.7, edgecolors="none", zorder=3)
    else:
        scatter = axes.scatter(
            xy[:, 0], xy[:, 1], s=10, c=colors, cmap="viridis", alpha=0.8, edgecolors="none", zorder=3
        )
        bar = fig.colorbar(scatter, ax=axes, shrink=0.8)
        bar.set_label(value_label or "value")
    legend = add_map_legend(axes, end=False)
    bd = Line2D([], [], linestyle="none", marker="o", markersize=4, color="#1f77b4", label="BD (final position)")
    axes.legend(handles=[*legend.legend_handles, bd], fontsize=8, framealpha=0.9, **_BELOW)
    axes.set_title(f"{layout.name}: {points.shape[0]} behaviour descriptors")
    return fig
