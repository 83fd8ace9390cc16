"""Matplotlib figures of an evaluation: score and BD-error histograms, judge calibration, trajectory galleries.

* :func:`plot_judge_scores`: how often a judge gives each score 0.0, 0.1, ..., 1.0 (the
  paper's figure 6, left);
* :func:`plot_bd_errors`: the distribution of BD errors, best of n and over all rollouts
  (figure 6, right);
* :func:`plot_calibration`: ``E[S_human | S_judge = v]`` against ``v`` (figure 5);
* :func:`plot_gallery`: trajectories on the maze with their prompts (figures 3 and 4), in the
  world frame of the targets (x right, y down, world units) with the object names, a legend
  (start, target, end) and a colour bar of the time step;
* :func:`plot_agreement`: each judge against the human scores: calibration curves, MSE and
  MAE, Kendall, Pearson and Spearman correlations, with bootstrap intervals.

Matplotlib is the optional extra ``plot`` (``pip install 'langqd[plot]'``); it is imported
only when a function here is called.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from langqd._core._io import atomic_write_bytes
from langqd._core._types import Float64Array, FloatArray
from langqd._core._validate import is_int
from langqd.envs import MazeLayout, Trajectory
from langqd.envs.plots import TrajectoryLike
from langqd.errors import InputError
from langqd.evaluate._deployment import Deployment, RolloutResult
from langqd.evaluate._plot_parts import (
    _LEVELS,
    _as_errors,
    _as_scores,
    _check_reports,
    _gallery_items,
    _gallery_panel,
    _new_axes,
    _panel_steps,
    _plot_judge,
    _pyplot,
    _style_calibration,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "GalleryItems",
    "ScoresLike",
    "calibration_curve",
    "plot_agreement",
    "plot_bd_errors",
    "plot_calibration",
    "plot_gallery",
    "plot_judge_scores",
    "save_png",
]

#: What the score plots accept: floats, or records with a ``score`` attribute (judgements).
ScoresLike = Sequence[Any] | FloatArray


def save_png(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 120, tight: bool = True) -> Path:
    """Save ``fig`` as a PNG atomically (temp file + rename) and close it, even when saving fails.

    ``tight`` crops to the drawn content (``bbox_inches="tight"``). Returns the path.
    """
    plt = _pyplot()
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    finally:
        plt.close(fig)
    return atomic_write_bytes(path, buffer.getvalue())


def plot_judge_scores(
    scores: ScoresLike | Mapping[str, ScoresLike],
    *,
    ax: Axes | None = None,
    density: bool = True,
) -> Figure:
    """Bar chart of how often each score 0.0, 0.1, ..., 1.0 is given; one bar group per judge. Returns the Figure.

    ``scores`` is a sequence of floats or of judgements (anything with ``.score``), or a
    mapping judge name -> such a sequence. Scores are snapped to the nearest tenth; missing
    scores (NaN, or ``parsed=False``) are left out and counted in the legend. With ``density``
    the bars are fractions of the scores, else counts; a dashed line marks each judge's median.
    """
    groups = dict(scores) if isinstance(scores, Mapping) else {"judge": scores}
    if not groups:
        raise InputError("scores is an empty mapping: give at least one judge's scores")
    data = {str(name): _as_scores(values, f"scores of {name!r}") for name, values in groups.items()}
    plt = _pyplot()
    fig, axes = _new_axes(ax)
    width = 0.08 / len(data)
    cycle = plt.get_cmap("tab10")
    for k, (name, raw) in enumerate(data.items()):
        values = raw[~np.isnan(raw)]
        missing = raw.size - values.size
        label = name + (f", {missing} missing" if missing else "")
        color = cycle(k % 10)
        if values.size == 0:
            axes.bar([], [], width=width, color=color, label=f"{label} (no scores)")
            continue
        snapped = np.round(values * 10.0).astype(np.int64)
        counts = np.bincount(snapped, minlength=11).astype(np.float64)
        heights = counts / counts.sum() if density else counts
        offset = (k - (len(data) - 1) / 2.0) * width
        median = float(np.median(values))
        axes.bar(_LEVELS + offset, heights, width=width, color=color, label=f"{label} (median {median:.2f})")
        axes.axvline(median, color=color, linestyle="--", linewidth=1.0)
    axes.set_xticks(_LEVELS)
    axes.set_xlim(-0.06, 1.06)
    axes.set_xlabel("judge score")
    axes.set_ylabel("fraction of cases" if density else "cases")
    axes.set_title("Judge scores")
    axes.legend(fontsize=8)
    return fig


def plot_bd_errors(
    best: FloatArray | Deployment,
    all_rollouts: FloatArray | None = None,
    *,
    ax: Axes | None = None,
    bins: int = 20,
    density: bool = True,
) -> Figure:
    """Histogram of BD errors in % of the maze diagonal: the best of n, and optionally all rollouts. Returns the Figure.

    ``best`` is an array of BD errors (fractions of the diagonal) or a :class:`Deployment`,
    whose best-of-n and all-rollout errors are both drawn. Dashed lines mark the medians.
    """
    every: Float64Array | None
    if isinstance(best, Deployment):
        best_errors, every = best.best_bd_errors, best.bd_errors.ravel()
        n_rollouts: int | None = best.n_rollouts
    else:
        best_errors = _as_errors(best, "best")
        every = None if all_rollouts is None else _as_errors(all_rollouts, "all_rollouts")
        n_rollouts = None
    if not is_int(bins) or bins < 1:
        raise InputError(f"bins must be a positive int, got {bins!r}")
    _pyplot()
    fig, axes = _new_axes(ax)
    top = 100.0 * max(float(best_errors.max()), float(every.max()) if every is not None else 0.0)
    edges = np.linspace(0.0, max(top, 1e-9), bins + 1)
    label = f"best of {n_rollouts}" if n_rollouts else "best rollout"
    series = [(label, best_errors, "#1f77b4")] + ([("all rollouts", every, "#ff7f0e")] if every is not None else [])
    for name, values, color in series:
        median = 100.0 * float(np.median(values))
        axes.hist(
            100.0 * values,
            bins=edges.tolist(),
            density=density,
            alpha=0.55,
            color=color,
            label=f"{name} (median {median:.1f} %)",
        )
        axes.axvline(median, color=color, linestyle="--", linewidth=1.0)
    axes.set_xlabel("BD error (% of the maze diagonal)")
    axes.set_ylabel("density" if density else "rollouts")
    axes.set_title("BD errors")
    axes.legend(fontsize=8)
    return fig


def calibration_curve(
    judge_scores: ScoresLike, human_scores: FloatArray
) -> tuple[Float64Array, Float64Array, Float64Array, np.ndarray]:
    """``E[S_human | S_judge = v]`` for the 11 levels v = 0.0 ... 1.0: ``(levels, means, stds, counts)``.

    Judge scores are snapped to the nearest tenth; human scores are in [0, 1] (e.g. the
    mean of five raters' 0-10 marks divided by 10). Pairs where either score is missing (NaN)
    are left out. Levels the judge never gave have NaN mean and std and a count of 0.
    ``nanmean(|means - levels|)`` is the paper's calibration error.
    """
    judge = _as_scores(judge_scores, "judge_scores")
    human = _as_scores(human_scores, "human_scores")
    if judge.shape != human.shape:
        raise InputError(
            f"judge_scores ({judge.size}) and human_scores ({human.size}) must score the same pairs, one each"
        )
    keep = ~(np.isnan(judge) | np.isnan(human))
    if not keep.any():
        raise InputError("no pair has both a judge and a human score")
    judge, human = judge[keep], human[keep]
    snapped = np.round(judge * 10.0).astype(np.int64)
    counts = np.bincount(snapped, minlength=11)
    sums = np.bincount(snapped, weights=human, minlength=11)
    squares = np.bincount(snapped, weights=human * human, minlength=11)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        variance = np.where(counts > 0, squares / np.maximum(counts, 1) - means * means, np.nan)
    stds = np.sqrt(np.clip(variance, 0.0, None))
    return _LEVELS.copy(), means, stds, counts


def plot_calibration(judge_scores: ScoresLike, human_scores: FloatArray, *, ax: Axes | None = None) -> Figure:
    """Judge calibration: ``E[S_human | S_judge = v]`` (with one-std bars) against v, and the diagonal.

    A perfectly calibrated judge lies on the diagonal; the title gives the mean
    ``|E[S_human | S_judge = v] - v|`` over the levels the judge used, and each point is
    labelled with its number of pairs. Inputs as in :func:`calibration_curve`.
    """
    levels, means, stds, counts = calibration_curve(judge_scores, human_scores)
    _pyplot()
    fig, axes = _new_axes(ax, figsize=(5.0, 5.0))
    used = counts > 0
    axes.plot([0.0, 1.0], [0.0, 1.0], color="0.6", linestyle="--", linewidth=1.0, label="perfect calibration")
    axes.errorbar(
        levels[used], means[used], yerr=stds[used], marker="o", color="#1f77b4", capsize=3, label="E[S_human | S_judge]"
    )
    for v, m, c in zip(levels[used], means[used], counts[used], strict=True):
        axes.annotate(str(int(c)), (v, m), xytext=(4, -10), textcoords="offset points", fontsize=7, color="0.35")
    gap = float(np.mean(np.abs(means[used] - levels[used])))
    axes.set_xlim(-0.05, 1.05)
    axes.set_ylim(-0.05, 1.05)
    axes.set_aspect("equal")
    axes.set_xticks(levels)
    axes.set_xlabel("judge score S_judge")
    axes.set_ylabel("mean human score")
    axes.set_title(f"Judge calibration (mean |E[S_human | S_judge = v] - v| = {gap:.3f})")
    axes.legend(fontsize=8, loc="upper left")
    return fig


#: What :func:`plot_gallery` draws: a deployment, rollout results, trajectories or world-position arrays.
GalleryItems = Deployment | Sequence[RolloutResult] | Sequence[Trajectory] | TrajectoryLike


def plot_gallery(
    layout: MazeLayout,
    items: GalleryItems,
    prompts: Sequence[str] | None = None,
    *,
    ncols: int = 3,
    max_items: int | None = 9,
    frame: Literal["annotation", "world"] = "world",
    wrap: int = 48,
    labels: bool = True,
) -> Figure:
    """A grid of maze panels, one trajectory each, titled with its prompt (the paper's figures 3 and 4).

    ``items`` is a :class:`Deployment` (its best rollouts), a sequence of
    :class:`RolloutResult` (each drawn with its target as a red star and its BD error), or
    trajectories with one prompt each in ``prompts`` (which also overrides the results'
    prompts): :class:`~langqd.envs.Trajectory` objects, a :class:`~langqd.envs.Rollouts`, or
    arrays of world positions (T, 2) / (B, T, 2) as :func:`~langqd.envs.plots.plot_layout`
    takes them (one panel per path). A prompt's ``<DESCRIPTOR>`` is shown as "the target
    (x, y)" (or "the target" without one). At most ``max_items`` panels (None: all), ``ncols`` per row; prompts are
    wrapped at ``wrap`` characters. Every panel is drawn in ``frame`` (default the world frame
    of the targets, y down) with its axis labels and, with ``labels``, the object names; the
    paths are coloured by time step. One legend (start, target, end) and one colour bar (time
    step) serve all panels. Panels are drawn with :mod:`langqd.envs.plots`.
    """
    from langqd.envs.plots import add_map_legend, add_time_colorbar

    panels = _gallery_items(items, prompts)
    if not is_int(ncols) or ncols < 1:
        raise InputError(f"ncols must be a positive int, got {ncols!r}")
    if max_items is not None:
        if not is_int(max_items) or max_items < 1:
            raise InputError(f"max_items must be a positive int or None, got {max_items!r}")
        panels = panels[:max_items]
    plt = _pyplot()
    cols = min(ncols, len(panels))
    rows = -(-len(panels) // cols)
    fig: Figure
    fig, grid = plt.subplots(
        rows, cols, figsize=(4.2 * cols + 1.0, 4.7 * rows + 0.6), squeeze=False, layout="constrained"
    )
    n_steps = max(_panel_steps(p) for p in panels)
    drawn = []
    for k, ax in enumerate(grid.ravel()):
        if k >= len(panels):
            ax.set_axis_off()
            continue
        _gallery_panel(ax, layout, panels[k], frame=frame, wrap=wrap, labels=labels)
        drawn.append(ax)
    add_time_colorbar(fig, drawn, n_steps, shrink=0.6 if rows == 1 else 0.5)
    add_map_legend(fig, target=any(p[2] is not None for p in panels), loc="outside lower center", ncol=3, fontsize=9)
    figure: Figure = fig
    return figure


def plot_agreement(
    reports: Mapping[str, Any],
    *,
    title: str | None = None,
) -> Figure:
    """Judge-versus-human agreement: calibration curves, error metrics and correlations, with bootstrap intervals.

    ``reports`` maps a judge name to its :class:`~langqd.evaluate.AgreementReport` (from
    :func:`~langqd.evaluate.agreement` of that judge's scores against the human scores). Three
    panels: the calibration curve ``E[S_human | S_judge = v]`` of each judge against the
    diagonal; MSE and MAE (lower is better); Kendall tau-b, Pearson r and Spearman rho (higher
    is better). Each metric is a point with its bootstrap interval as a bar. Returns the Figure.
    """
    _check_reports(reports)
    plt = _pyplot()
    cycle = plt.get_cmap("tab10")
    fig: Figure
    fig, (cal, err, cor) = plt.subplots(
        1, 3, figsize=(14.0, 4.6), layout="constrained", gridspec_kw={"width_ratios": [1.15, 1.0, 1.2]}
    )
    cal.plot([0.0, 1.0], [0.0, 1.0], color="0.6", linestyle="--", linewidth=1.0, label="perfect calibration")
    groups = (
        (err, ("mse", "mae"), ("MSE", "MAE"), "error (lower is better)"),
        (
            cor,
            ("kendall_tau_b", "pearson", "spearman"),
            ("Kendall tau-b", "Pearson r", "Spearman rho"),
            "correlation (higher is better)",
        ),
    )
    n = len(reports)
    for k, (name, report) in enumerate(reports.items()):
        _plot_judge(cal, groups, name, report, cycle(k % 10), offset=(k - (n - 1) / 2.0) * (0.7 / n))
    _style_calibration(cal)
    first = next(iter(reports.values()))
    level = f"{first.confidence:.0%}"
    for axes, metrics, names, ylabel in groups:
        axes.set_xticks(range(len(metrics)))
        axes.set_xticklabels(names)
        axes.set_xlim(-0.6, len(metrics) - 0.4)
        axes.set_ylabel(ylabel)
        axes.grid(True, axis="y", alpha=0.3)
        axes.legend(fontsize=8, title=f"judge ({level} bootstrap CI)", title_fontsize=8)
    err.set_ylim(bottom=0.0)
    cor.axhline(0.0, color="0.5", linewidth=0.8)
    cor.set_ylim(-1.05, 1.05)
    err.set_title("Errors against the human scores")
    cor.set_title("Rank and linear correlation")
    if title:
        fig.suptitle(title)
    figure: Figure = fig
    return figure
