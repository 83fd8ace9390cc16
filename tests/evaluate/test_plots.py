"""Tests of langqd.evaluate.plots (Agg backend, figures closed)."""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from langqd.envs import MazeConfig, paper_layout  # noqa: E402
from langqd.errors import InputError  # noqa: E402
from langqd.evaluate import Deployment, EvalCase, RandomMLPPolicy, deploy  # noqa: E402
from langqd.evaluate.plots import (  # noqa: E402
    calibration_curve,
    plot_agreement,
    plot_bd_errors,
    plot_calibration,
    plot_gallery,
    plot_judge_scores,
    save_png,
)


@dataclass(frozen=True)
class Scored:
    score: float
    parsed: bool = True


@pytest.fixture(autouse=True)
def _close_figures() -> Iterator[None]:
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def deployment() -> Deployment:
    cases = [
        EvalCase(f"go to place {i} and then stop near the kitchen table", [300.0, 300.0], str(i)) for i in range(4)
    ]
    config = MazeConfig(episode_steps=15, backend="numpy")
    return deploy(RandomMLPPolicy(0), cases, n_rollouts=2, config=config, progress=False)


def test_judge_score_histogram() -> None:
    fig = plot_judge_scores([0.0, 0.5, 0.5, 1.0, 0.7])
    assert isinstance(fig, Figure)
    heights = [p.get_height() for p in fig.axes[0].patches]
    assert len(heights) == 11 and sum(heights) == pytest.approx(1.0) and heights[5] == pytest.approx(0.4)
    scores = {"a": [Scored(0.2), Scored(math.nan, parsed=False)], "b": np.array([0.9, 0.8])}
    fig = plot_judge_scores(scores, density=False)
    heights = [p.get_height() for p in fig.axes[0].patches]
    assert sum(heights) == 3  # the missing score is left out
    assert "1 missing" in fig.axes[0].get_legend().get_texts()[0].get_text()
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        plot_judge_scores([1.5])
    with pytest.raises(InputError, match="empty"):
        plot_judge_scores([])


def test_bd_error_histogram(deployment: Deployment) -> None:
    fig = plot_bd_errors(np.array([0.01, 0.05, 0.2]), np.array([0.01, 0.05, 0.2, 0.3]))
    assert isinstance(fig, Figure)
    assert len(fig.axes[0].get_legend().get_texts()) == 2
    fig = plot_bd_errors(deployment)
    assert "best of 2" in fig.axes[0].get_legend().get_texts()[0].get_text()
    with pytest.raises(InputError, match="non-negative"):
        plot_bd_errors(np.array([-0.1]))
    with pytest.raises(InputError, match="bins"):
        plot_bd_errors(np.array([0.1]), bins=0)


def test_calibration_curve_and_plot() -> None:
    judge = np.array([0.0, 0.0, 0.5, 0.5, 1.0, math.nan])
    human = np.array([0.1, 0.3, 0.4, 0.6, 0.9, 0.5])
    levels, means, stds, counts = calibration_curve(judge, human)
    np.testing.assert_allclose(levels, np.linspace(0.0, 1.0, 11))
    np.testing.assert_array_equal(counts, [2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(means[[0, 5, 10]], [0.2, 0.5, 0.9])
    np.testing.assert_allclose(stds[[0, 5, 10]], [0.1, 0.1, 0.0], atol=1e-12)
    assert np.isnan(means[1]) and np.isnan(stds[1])
    fig = plot_calibration(judge, human)
    assert isinstance(fig, Figure)
    assert "0.100" in fig.axes[0].get_title()  # mean |E - v| over the used levels: (0.2 + 0 + 0.1) / 3
    with pytest.raises(InputError, match="same pairs"):
        calibration_curve([0.5], [0.5, 0.4])


def test_gallery(deployment: Deployment) -> None:
    layout = paper_layout()
    fig = plot_gallery(layout, deployment, ncols=3)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 7  # 4 panels on a 2 x 3 grid, and the colour bar
    assert "BD error" in fig.axes[0].get_title() and "go to place 0" in fig.axes[0].get_title()
    trajectories = [r.trajectory for r in deployment.best()[:2]]
    fig = plot_gallery(layout, trajectories, ["one", "two"], frame="world", max_items=1)
    assert len(fig.axes) == 2 and fig.axes[0].get_title() == "one"
    with pytest.raises(InputError, match="prompts"):
        plot_gallery(layout, trajectories)
    with pytest.raises(InputError, match="one entry per trajectory"):
        plot_gallery(layout, trajectories, ["one"])
    with pytest.raises(InputError, match="nothing to draw"):
        plot_gallery(layout, [])
    with pytest.raises(InputError, match="ncols"):
        plot_gallery(layout, deployment, ncols=0)


def test_missing_matplotlib_gives_the_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(ImportError, match=r"pip install 'langqd\[plot\]'"):
        plot_judge_scores([0.5])


def test_gallery_panels_are_world_frame_maps_with_names_targets_a_legend_and_a_colour_bar(
    deployment: Deployment, tmp_path: Path
) -> None:
    layout = paper_layout()
    fig = plot_gallery(layout, deployment, ncols=2)
    panels, bar = fig.axes[:4], fig.axes[-1]
    for ax, result in zip(panels, deployment.best(), strict=True):
        assert ax.get_xlabel() == "x (world units)" and ax.get_ylabel() == "y (world units)"
        assert ax.yaxis_inverted() and ax.get_ylim() == (600.0, 0.0)
        assert {t.get_text() for t in ax.texts} == {o.name for o in layout.objects}  # the names, not the tiles
        (target,) = [line for line in ax.get_lines() if line.get_gid() == "target"]
        np.testing.assert_allclose(np.ravel(target.get_data()), result.case.target_bd)  # --target's frame
    assert bar.get_ylabel() == "time step (path colour)"
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["start", "target", "end"]
    path = save_png(fig, tmp_path / "gallery.png", dpi=40)
    image = plt.imread(path)[..., :3]
    assert float((np.abs(image - 1.0).max(axis=-1) > 0.05).mean()) > 0.2  # not blank


def test_agreement_figure_shows_every_metric_with_its_interval() -> None:
    from langqd.evaluate import agreement

    rng = np.random.default_rng(0)
    human = rng.uniform(0.0, 1.0, 40)
    reports = {
        "event": agreement(np.clip(np.round(human + rng.normal(0, 0.1, 40), 1), 0, 1), human, n_boot=200),
        "llm": agreement(np.clip(np.round(human + rng.normal(0, 0.4, 40), 1), 0, 1), human, n_boot=200),
    }
    fig = plot_agreement(reports, title="judges")
    cal, err, cor = fig.axes
    assert [t.get_text() for t in err.get_xticklabels()] == ["MSE", "MAE"]
    assert [t.get_text() for t in cor.get_xticklabels()] == ["Kendall tau-b", "Pearson r", "Spearman rho"]
    assert cal.get_xlabel() == "judge score S_judge" and "human" in cal.get_ylabel()
    for ax in (err, cor):
        assert [t.get_text() for t in ax.get_legend().get_texts()] == ["event", "llm"]
    # each point is the metric's value, its bar the bootstrap interval
    values = {float(t.get_text()) for t in cor.texts}
    assert round(reports["event"].pearson.value or 0.0, 2) in values
    bars = [c for c in err.collections if c.get_segments()]
    low, high = bars[0].get_segments()[0][:, 1]
    assert (low, high) == pytest.approx((reports["event"].mse.ci_low, reports["event"].mse.ci_high))
    with pytest.raises(InputError, match="AgreementReport"):
        plot_agreement({"x": 0.5})
    with pytest.raises(InputError, match="non-empty"):
        plot_agreement({})
