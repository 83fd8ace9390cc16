"""Matplotlib figures of repertoires: BDs on the maze, and coverage over generations.

:func:`plot_repertoire_coverage` draws the quantity the repertoire stage's summary reports
(:func:`~langqd.qd.coverage`: the reachable 20 x 20 cells holding a BD), generation by
generation, and labels it the same way; :func:`plot_coverage_history` draws any per-generation
series (e.g. the algorithms' own ``GenerationStats.fill``, the fraction of their stats grid).

Matplotlib is the optional extra ``plot`` (``pip install 'langqd[plot]'``); it is imported only
when a function here is called. The maze itself is drawn by :mod:`langqd.envs.plots`.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from langqd._core._deps import require
from langqd.envs import MazeLayout, layout_or_paper
from langqd.errors import ConfigError, InputError
from langqd.qd._repertoire import Repertoire

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["plot_coverage_history", "plot_repertoire", "plot_repertoire_coverage"]

_INSTALL_HINT = "langqd.qd.plots needs matplotlib, an optional extra: pip install 'langqd[plot]'"


def _pyplot() -> Any:
    """Import ``matplotlib.pyplot`` lazily, with an install hint when it is missing."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ImportError(_INSTALL_HINT) from err
    require("matplotlib")
    return plt


def _repertoire_maze(repertoire: Repertoire, layout: MazeLayout | None, caller: str) -> MazeLayout:
    """``layout`` (default: the paper's), checked to be ``repertoire``'s; ``caller`` names the function in errors."""
    if not isinstance(repertoire, Repertoire):
        raise InputError(f"{caller} takes a Repertoire, got {type(repertoire).__name__}")
    maze = layout_or_paper(layout)
    if maze.name != repertoire.layout_name:
        raise ConfigError(
            f"the repertoire was made on layout {repertoire.layout_name!r}, not {maze.name!r}; pass its MazeLayout"
        )
    return maze


def plot_repertoire(
    repertoire: Repertoire,
    layout: MazeLayout | None = None,
    *,
    ax: Axes | None = None,
    color_by: Literal["generation", "novelty", "source"] | None = "generation",
    frame: Literal["annotation", "world"] = "world",
) -> Figure:
    """Scatter a repertoire's BDs over its maze, coloured by ``color_by``; return the Figure.

    ``layout`` defaults to the paper's maze and must be the one the repertoire was made on
    (checked by name). ``color_by`` picks the column that colours the points (with a colour
    bar): ``"generation"`` shows how the search spread over time, ``"novelty"`` where the
    archive is sparse, ``"source"`` which merged run each elite came from; None draws one
    colour. ``frame`` is the drawing frame (world: the simulator's, y down).
    """
    _pyplot()
    from langqd.envs.plots import plot_bds

    maze = _repertoire_maze(repertoire, layout, "plot_repertoire")
    if color_by not in ("generation", "novelty", "source", None):
        raise ConfigError(f"color_by must be 'generation', 'novelty', 'source' or None, got {color_by!r}")
    values = None if color_by is None else np.asarray(getattr(repertoire, color_by), dtype=np.float64)
    label = {"generation": "generation found", "novelty": "novelty", "source": "run (source)"}.get(color_by or "")
    fig = plot_bds(maze, repertoire.bds, ax=ax, values=values, value_label=label, frame=frame)
    target = ax if ax is not None else fig.axes[0]
    what = f", colour: {color_by}" if color_by else ""
    target.set_title(f"{repertoire.algorithm}: {len(repertoire)} elites{what}")
    return fig


def _series(values: Any) -> np.ndarray:
    """One curve (T,) or several runs (R, T) of coverage values from the accepted inputs."""
    if isinstance(values, Sequence) and values and all(hasattr(v, "fill") for v in values):
        return np.array([float(v.fill) for v in values], dtype=np.float64)  # GenerationStats-like records
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError(
            "coverage history must be numbers (T,), runs x generations (R, T), records with a .fill, "
            f"or a mapping of label -> one of those; got {type(values).__name__}"
        ) from err
    if arr.ndim not in (1, 2) or arr.shape[-1] == 0:
        raise InputError(f"coverage history must be (T,) or (R, T) with T >= 1, got shape {arr.shape}")
    return arr


def plot_coverage_history(
    history_or_values: Any,
    ax: Axes | None = None,
    *,
    label: str | None = None,
    percent: bool = True,
    ylabel: str = "coverage",
) -> Figure:
    """Plot coverage over generations (as in the paper's figure 2); return the Figure.

    ``history_or_values`` is one curve of coverage values (one per generation), a (runs,
    generations) array (drawn as the mean with a min-max band), a sequence of
    ``GenerationStats``-like records (their ``.fill``), or a mapping ``label -> one of those``
    (one curve each, e.g. Novelty Search vs MAP-Elites). ``percent`` shows 0-100 instead of 0-1.
    ``ylabel`` names the quantity (``" (%)"`` is appended with ``percent``): say which, e.g.
    ``"archive fill (fraction of the 50x50 stats grid)"`` for ``GenerationStats.fill``.
    """
    plt = _pyplot()
    curves: list[tuple[str | None, np.ndarray]]
    if isinstance(history_or_values, Mapping):
        curves = [(str(k), _series(v)) for k, v in history_or_values.items()]
        if not curves:
            raise InputError("the coverage mapping is empty; give at least one label -> values")
    else:
        curves = [(label, _series(history_or_values))]
    if ax is not None:
        fig, axes = ax.figure.figure, ax
    else:
        fig, axes = plt.subplots(figsize=(6.0, 4.0))
    scale = 100.0 if percent else 1.0
    for name, arr in curves:
        runs = arr[None] if arr.ndim == 1 else arr
        generations = np.arange(1, runs.shape[1] + 1)
        with warnings.catch_warnings():  # generations where every run is NaN (not scored yet) stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(runs, axis=0) * scale
            lo, hi = np.nanmin(runs, axis=0) * scale, np.nanmax(runs, axis=0) * scale
        (line,) = axes.plot(generations, mean, label=name, linewidth=1.6)
        if runs.shape[0] > 1:
            axes.fill_between(generations, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    axes.set_xlabel("generation")
    axes.set_ylabel(f"{ylabel} (%)" if percent else ylabel)
    axes.set_ylim(0.0, 1.05 * scale)
    axes.grid(True, alpha=0.3)
    if any(name is not None for name, _ in curves):
        axes.legend()
    return fig


def plot_repertoire_coverage(
    repertoire: Repertoire,
    layout: MazeLayout | None = None,
    *,
    ax: Axes | None = None,
    cells: int | tuple[int, int] = (20, 20),
    robot_radius: float = 10.0,
) -> Figure:
    """Coverage of the reachable ``cells`` grid over the generations: the merged repertoire and each run.

    The curve is :func:`~langqd.qd.coverage_history`; its last point, written on the figure,
    is :func:`~langqd.qd.coverage` of the whole repertoire, the repertoire stage's
    ``coverage`` (with the same label, "coverage of reachable 20x20 cells"). ``layout``
    defaults to the paper's maze and must be the repertoire's. Returns the Figure.
    """
    from langqd.qd._coverage import coverage_history

    plt = _pyplot()
    maze = _repertoire_maze(repertoire, layout, "plot_repertoire_coverage")
    history = coverage_history(repertoire, maze, cells=cells, robot_radius=robot_radius)
    rows, cols = history.cells
    quantity = f"coverage of reachable {rows}x{cols} cells"
    if ax is not None:
        fig, axes = ax.figure.figure, ax
    else:
        fig, axes = plt.subplots(figsize=(6.4, 4.2))
    gens = history.generations
    if history.runs.shape[0] > 1:
        for r, run_curve in enumerate(history.runs):
            axes.plot(gens, 100.0 * run_curve, linewidth=1.0, alpha=0.8, label=f"run {r}")
    axes.plot(gens, 100.0 * history.coverage, color="black", linewidth=2.0, label="repertoire (all runs)")
    final = 100.0 * history.final
    axes.annotate(
        f"{final:.1f} %",
        (float(gens[-1]), final),
        xytext=(-4, 6),
        textcoords="offset points",
        ha="right",
        fontsize=9,
        gid="final-coverage",
    )
    axes.set_xlabel("generation")
    axes.set_ylabel(f"{quantity} (%)")
    axes.set_title(f"{repertoire.algorithm}: {quantity}")
    axes.set_ylim(0.0, 105.0)
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=8, loc="upper left")
    return fig
