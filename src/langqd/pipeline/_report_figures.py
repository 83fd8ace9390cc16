"""The report stage's PNG figures: repertoire, training curve, galleries and judge agreement."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from langqd._core._jsonl import read_jsonl
from langqd.errors import ConfigError
from langqd.pipeline._annotate_stage import load_repertoire
from langqd.pipeline._deploy_stage import load_deployment
from langqd.pipeline._manifest import Manifest, find_upstream, read_manifest
from langqd.pipeline._world import same_world

if TYPE_CHECKING:
    from langqd.pipeline._report_stage import ReportStageConfig, _HumanAgreement

__all__ = ["draw_figures", "upstream_manifest"]


def _png(fig: Any, path: Path) -> str:
    from langqd.evaluate.plots import save_png

    return save_png(fig, path, dpi=110).name


def upstream_manifest(directory: Path, stage: str) -> Manifest | None:
    """The manifest of the ``stage`` directory that ``directory`` was made from (None: there is none)."""
    try:
        return read_manifest(find_upstream(directory, stage))
    except ConfigError:
        return None


def _training_curve(metrics: Path) -> tuple[list[int], list[float], list[int], list[float]]:
    """(steps, training loss, validation steps, validation values) of either trainer's metrics log.

    The transformer's rows hold ``train_loss`` / ``val_loss``; the steering trainer's ``loss``
    (action NLL) / ``val_mean_error`` (closed-loop mean BD error, a fraction of the diagonal).
    """
    by_step: dict[int, dict[str, Any]] = {}
    for row in read_jsonl(metrics, what="metrics log"):
        if "step" in row and ("train_loss" in row or "loss" in row):
            by_step[int(row["step"])] = row
    steps = sorted(by_step)
    train = [float(by_step[s]["train_loss"] if "train_loss" in by_step[s] else by_step[s]["loss"]) for s in steps]
    key = "val_loss" if any("val_loss" in by_step[s] for s in steps) else "val_mean_error"
    val_steps = [s for s in steps if by_step[s].get(key) is not None]
    return steps, train, val_steps, [float(by_step[s][key]) for s in val_steps]


def _repertoire_figures(rep_manifest: Manifest, layout: Any, figures: Path, seed: int) -> list[str]:
    """The repertoire's BDs, its archive fill and ``seed``-picked sample trajectories; their file names."""
    from langqd.envs.plots import plot_layout
    from langqd.qd.plots import plot_repertoire, plot_repertoire_coverage

    names: list[str] = []
    rep = load_repertoire(rep_manifest.directory)
    names.append(_png(plot_repertoire(rep, layout), figures / "repertoire_bds.png"))
    if len(rep):
        names.append(_png(plot_repertoire_coverage(rep, layout), figures / "coverage.png"))
    picks = np.random.default_rng(seed).choice(len(rep), size=min(12, len(rep)), replace=False)
    fig = plot_layout(layout, rep.select(np.sort(picks)).trajectories(), color_by="trajectory")
    fig.axes[0].set_title(f"{len(picks)} trajectories of the repertoire (one colour each)")
    names.append(_png(fig, figures / "trajectories.png"))
    return names


#: Below this many logged training points, the training curve marks every point and the title says how many.
_FEW_POINTS = 20


def _training_figure(train_manifest: Manifest, figures: Path) -> str | None:
    """The training curve (either trainer's, see :func:`_training_curve`); its file name, None without steps."""
    import matplotlib.pyplot as plt

    steps, train, val_steps, val = _training_curve(train_manifest.output("metrics"))
    if not steps:
        return None
    steering = train_manifest.summary.get("model") == "steering"
    total = int(train_manifest.summary.get("steps", steps[-1]))
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    # few logged points (a short run): a marker on each, so a reader sees how little there is
    few = len(steps) < _FEW_POINTS
    ax.plot(steps, train, "o-" if few else "-", ms=4, label=f"training loss ({len(steps)} logged points)")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("action NLL (nats)" if steering else "loss (focal + offset)")
    ax.set_title(f"Training: {total} optimiser steps" + (f", loss logged {len(steps)} times" if few else ""))
    evaluations = f"{len(val_steps)} evaluation{'s' if len(val_steps) != 1 else ''}"
    top = ax  # the axes the one legend goes on (drawn above both curves)
    if val and steering:  # another unit: its own axis
        top = ax.twinx()
        top.plot(val_steps, [100 * v for v in val], "o-", color="C1", label=f"closed-loop val BD error ({evaluations})")
        top.set_ylabel("mean BD error of one rollout (% of diagonal)")
    elif val:
        ax.plot(val_steps, val, "o-", label=f"validation criterion ({evaluations})")
    handles, names = ax.get_legend_handles_labels()
    if top is not ax:
        more, more_names = top.get_legend_handles_labels()
        handles, names = handles + more, names + more_names
    top.legend(handles, names, fontsize=8)
    return _png(fig, figures / "training_loss.png")


def draw_figures(
    config: ReportStageConfig,
    out: Path,
    evaluations: Sequence[Path],
    labels: Sequence[str],
    seed: int,
    human: _HumanAgreement | None = None,
) -> list[str]:
    """Draw the report's PNG figures into ``out/figures``; return their file names.

    Every map is in the world frame (that of ``langqd generate --target``: x right, y down,
    world units); the coverage curve is the quantity of the repertoire summary.
    """
    from langqd.evaluate.plots import plot_agreement, plot_gallery

    figures = out / "figures"
    names: list[str] = []
    layout = same_world(evaluations, what="the evaluations").layout  # the one layout of every input
    rep_manifest = upstream_manifest(evaluations[0], "repertoire")
    if rep_manifest is not None:
        names += _repertoire_figures(rep_manifest, layout, figures, seed)
    train_manifest = upstream_manifest(evaluations[0], "train")
    if train_manifest is not None:
        name = _training_figure(train_manifest, figures)
        if name is not None:
            names.append(name)
    if config.gallery:
        for directory, label in zip(evaluations, labels, strict=True):
            dep = load_deployment(find_upstream(directory, "deploy"))
            fig = plot_gallery(layout, dep, max_items=config.gallery, ncols=3)
            names.append(_png(fig, figures / f"gallery-{label}.png"))
    if human is not None and human.reports:
        fig = plot_agreement(human.reports, title=f"{human.label}: judges against {human.n_items} human-scored cases")
        names.append(_png(fig, figures / "agreement.png"))
    return names
