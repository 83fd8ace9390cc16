"""Private helpers of :mod:`langqd.evaluate.plots`: lazy pyplot, input checks, gallery and agreement panels."""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from langqd._core._deps import require
from langqd._core._types import Float64Array, FloatArray
from langqd.envs import MazeLayout, Rollouts, Trajectory
from langqd.envs.plots import _as_paths, plot_layout
from langqd.errors import InputError
from langqd.evaluate._cases import readable_prompt
from langqd.evaluate._deployment import Deployment, RolloutResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from langqd.evaluate.plots import GalleryItems, ScoresLike

__all__ = [
    "_LEVELS",
    "_MetricGroup",
    "_Panel",
    "_as_errors",
    "_as_scores",
    "_check_reports",
    "_gallery_entries",
    "_gallery_items",
    "_gallery_panel",
    "_new_axes",
    "_panel_steps",
    "_plot_judge",
    "_pyplot",
    "_style_calibration",
]

#: The judge's score levels 0.0, 0.1, ..., 1.0.
_LEVELS = np.round(np.linspace(0.0, 1.0, 11), 1)


def _pyplot() -> Any:
    """Import ``matplotlib.pyplot`` lazily, with an install hint when it is missing."""
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:
        raise ImportError(
            "langqd.evaluate.plots needs matplotlib, an optional extra: pip install 'langqd[plot]' "
            "(or call write_report(..., figures=False))"
        ) from err
    require("matplotlib")
    return plt


def _new_axes(ax: Axes | None, figsize: tuple[float, float] = (6.0, 4.0)) -> tuple[Figure, Axes]:
    """``ax`` and its root figure, or a fresh pyplot figure."""
    if ax is not None:
        return ax.figure.figure, ax
    fig, new_ax = _pyplot().subplots(figsize=figsize)
    return fig, new_ax


def _as_scores(values: ScoresLike, name: str) -> Float64Array:
    """Floats or objects with ``.score`` as an (N,) float64 array in [0, 1]; NaN marks a missing score.

    A record whose ``parsed`` attribute is False counts as missing whatever its score.
    """
    items = list(np.asarray(values).ravel()) if isinstance(values, np.ndarray) else list(values)
    try:
        out = np.array(
            [np.nan if getattr(v, "parsed", True) is False else getattr(v, "score", v) for v in items],
            dtype=np.float64,
        )
    except (TypeError, ValueError) as err:
        raise InputError(f"{name} must be numbers or records with a numeric .score") from err
    if out.size == 0:
        raise InputError(f"{name} is empty: pass at least one score")
    kept = out[~np.isnan(out)]
    if not np.all(np.isfinite(kept)) or (kept.size and (kept.min() < 0.0 or kept.max() > 1.0)):
        raise InputError(f"{name} must be scores in [0, 1] (NaN for a missing score)")
    return out


def _as_errors(values: FloatArray, name: str) -> Float64Array:
    """BD errors (fractions of the diagonal) as a finite, non-negative 1-d array."""
    out = np.asarray(values, dtype=np.float64).ravel()
    if out.size == 0:
        raise InputError(f"{name} is empty: pass at least one BD error")
    if not np.all(np.isfinite(out)) or out.min() < 0.0:
        raise InputError(f"{name} must be finite, non-negative BD errors (fractions of the maze diagonal)")
    return out


#: One gallery panel: (path, prompt, target or None, BD error or None); the path a Trajectory or (T, 2) world positions.
_Panel = tuple[Trajectory | FloatArray, str, FloatArray | None, float | None]


def _gallery_entries(items: GalleryItems) -> list[Any]:
    """The panels' items: a Deployment's best rollouts; arrays and Rollouts split into one (T, 2) path each."""
    if isinstance(items, Deployment):
        return list(items.best())
    if isinstance(items, Trajectory):
        return [items]
    if isinstance(items, (np.ndarray, Rollouts)):
        return list(_as_paths(items))
    entries: list[Any] = []
    for entry in items:
        entries.extend(_as_paths(entry) if isinstance(entry, (np.ndarray, Rollouts)) else [entry])
    return entries


def _gallery_items(items: GalleryItems, prompts: Sequence[str] | None) -> list[_Panel]:
    """(path, prompt, target or None, BD error or None) for every panel."""
    entries = _gallery_entries(items)
    if not entries:
        raise InputError("nothing to draw: pass a Deployment, RolloutResults, or trajectories with prompts")
    if prompts is not None and len(prompts) != len(entries):
        raise InputError(f"prompts must have one entry per trajectory ({len(entries)}), got {len(prompts)}")
    out: list[_Panel] = []
    for i, entry in enumerate(entries):
        if isinstance(entry, RolloutResult):
            prompt = entry.case.prompt if prompts is None else prompts[i]
            out.append((entry.trajectory, prompt, entry.case.target, entry.bd_error))
        elif isinstance(entry, (Trajectory, np.ndarray)):
            if prompts is None:
                raise InputError("trajectories need their prompts: pass prompts=[...] with one string each")
            out.append((entry, prompts[i], None, None))
        else:
            raise InputError(
                f"gallery item {i} is a {type(entry).__name__}; pass a Deployment, RolloutResults, Trajectories, "
                "a Rollouts or world-position arrays (T, 2) / (B, T, 2)"
            )
    return out


def _panel_steps(panel: _Panel) -> int:
    """The number of time steps of a panel's path."""
    path = panel[0]
    return len(path.positions) if isinstance(path, Trajectory) else len(path)


def _gallery_panel(
    ax: Axes,
    layout: MazeLayout,
    panel: _Panel,
    *,
    frame: Literal["annotation", "world"],
    wrap: int,
    labels: bool,
) -> None:
    """One panel of the gallery: the path on the maze, its target, and the prompt (and BD error) as title."""
    from langqd.envs.plots import mark_target

    trajectory, prompt, target, error = panel
    plot_layout(layout, trajectory, ax=ax, frame=frame, labels=labels, legend=False, colorbar=False)
    if labels:  # object names only: the tile colours are plain to see
        for text in list(ax.texts):
            if text.get_gid() != "object-name":
                text.remove()
    if target is not None:
        mark_target(ax, layout, target, frame=frame)
    title = textwrap.fill(readable_prompt(prompt, None if target is None else target.tolist()), width=wrap)
    if error is not None:
        title += f"\nBD error {100.0 * error:.1f} % of the diagonal"
    ax.set_title(title, fontsize=8)
    ax.xaxis.label.set_fontsize(8)
    ax.yaxis.label.set_fontsize(8)
    ax.tick_params(labelsize=7)


_MetricGroup = tuple["Axes", tuple[str, ...], tuple[str, ...], str]


def _check_reports(reports: Mapping[str, Any]) -> None:
    """:class:`InputError` unless ``reports`` is a non-empty mapping of :class:`AgreementReport` records."""
    from langqd.evaluate._agreement import AgreementReport

    if not isinstance(reports, Mapping) or not reports:
        raise InputError("reports must be a non-empty mapping judge name -> AgreementReport")
    for name, report in reports.items():
        if not isinstance(report, AgreementReport):
            raise InputError(f"reports[{name!r}] is a {type(report).__name__}, not an AgreementReport")


def _plot_judge(
    cal: Axes, groups: Sequence[_MetricGroup], name: str, report: Any, color: Any, *, offset: float
) -> None:
    """One judge: its calibration curve, and each metric as a point with its interval at ``offset``."""
    used = [b for b in report.calibration_bins if b.mean_human is not None]
    cal.plot(
        [b.value for b in used],
        [b.mean_human for b in used],
        "o-",
        color=color,
        label=f"{name} ({report.n} pairs)",
    )
    for axes, metrics, _, _ in groups:
        for m, metric in enumerate(metrics):
            est = report.metric(metric)
            if est.value is None:
                continue
            x = m + offset
            yerr = None
            if est.ci_low is not None and est.ci_high is not None:
                yerr = [[est.value - est.ci_low], [est.ci_high - est.value]]
            axes.errorbar(
                [x],
                [est.value],
                yerr=yerr,
                fmt="o",
                color=color,
                capsize=4,
                markersize=6,
                label=name if m == 0 else None,
            )
            axes.annotate(
                f"{est.value:.2f}",
                (x, est.value),
                xytext=(6, 0),
                textcoords="offset points",
                fontsize=7,
                va="center",
            )


def _style_calibration(cal: Axes) -> None:
    """Limits, ticks, labels, grid and legend of the calibration panel."""
    cal.set_xlim(-0.05, 1.05)
    cal.set_ylim(-0.05, 1.05)
    cal.set_aspect("equal")
    cal.set_xticks(_LEVELS[::2])
    cal.set_xlabel("judge score S_judge")
    cal.set_ylabel("mean human score E[S_human | S_judge]")
    cal.set_title("Calibration")
    cal.grid(True, alpha=0.3)
    cal.legend(fontsize=8, loc="upper left")
