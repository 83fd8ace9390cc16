"""Tests of the matplotlib figures in langqd.envs.plots (Agg backend, figures closed)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from langqd.envs import BatchSimulator, Rollouts, generate_maze, paper_layout, rollout  # noqa: E402
from langqd.envs.plots import plot_bds, plot_layout  # noqa: E402
from langqd.errors import ConfigError, InputError  # noqa: E402


class ConstantPolicy:
    """Drives every robot with its own fixed wheel speeds."""

    def __init__(self, speeds: np.ndarray) -> None:
        self.speeds = speeds

    def reset(self, n: int) -> None:
        assert n == len(self.speeds)

    def act(self, observations: np.ndarray) -> np.ndarray:
        return self.speeds


@pytest.fixture(autouse=True)
def _close_figures() -> Iterator[None]:
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def rollouts() -> Rollouts:
    layout = generate_maze(seed=3, loops=2)
    speeds = np.array([[4.0, 3.0], [3.0, 4.0], [4.0, 4.0]])
    return rollout(ConstantPolicy(speeds), BatchSimulator(layout, n=3), steps=60)


def non_background_fraction(fig: Figure, path: Path) -> float:
    fig.savefig(path, dpi=50)
    image = plt.imread(path)[..., :3]
    return float((np.abs(image - 1.0).max(axis=-1) > 0.05).mean())


def test_plot_layout_returns_figure_and_draws(tmp_path: Path) -> None:
    fig = plot_layout(paper_layout())
    assert isinstance(fig, Figure)
    assert non_background_fraction(fig, tmp_path / "layout.png") > 0.2


@pytest.mark.parametrize("frame", ["annotation", "world"])
@pytest.mark.parametrize("color_by", ["time", "trajectory", "crimson"])
def test_plot_layout_with_rollouts(rollouts: Rollouts, tmp_path: Path, frame: str, color_by: str) -> None:
    layout = generate_maze(seed=3, loops=2)
    fig = plot_layout(layout, rollouts, frame=frame, color_by=color_by)  # type: ignore[arg-type]
    ax = fig.axes[0]
    if frame == "world":
        assert ax.get_ylim() == (600.0, 0.0)  # y down
    else:
        assert ax.get_ylim() == (0.0, 200.0)
    assert non_background_fraction(fig, tmp_path / "traj.png") > 0.2


def test_plot_layout_accepts_every_trajectory_form(rollouts: Rollouts) -> None:
    layout = generate_maze(seed=3, loops=2)
    world = rollouts.poses[:, :, :2]
    forms: list[object] = [
        rollouts[0],
        rollouts,
        [rollouts[0], rollouts[1]],
        [rollouts, rollouts[2]],
        world[0],
        world,
        rollouts.poses,
        [world[0], world[1]],
        world[0].tolist(),
    ]
    for form in forms:
        fig = plot_layout(layout, form, labels=False)  # type: ignore[arg-type]
        assert isinstance(fig, Figure)


def test_plot_layout_into_existing_axes() -> None:
    fig, axes = plt.subplots(1, 2)
    out = plot_layout(paper_layout(), ax=axes[1], show_tiles=False, show_objects=False)
    assert out is fig
    assert axes[1].patches  # the walls were drawn there
    assert not axes[0].patches


def test_plot_layout_rejects_bad_input() -> None:
    layout = paper_layout()
    with pytest.raises(ConfigError, match="frame"):
        plot_layout(layout, frame="pixels")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="color_by"):
        plot_layout(layout, color_by="not-a-colour")
    with pytest.raises(InputError, match=r"\(T, 2\)"):
        plot_layout(layout, np.zeros((4, 5)))
    with pytest.raises(InputError, match="sequence"):
        plot_layout(layout, 3.0)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="NaN"):
        plot_layout(layout, np.full((3, 2), np.nan))


def test_plot_bds(rollouts: Rollouts, tmp_path: Path) -> None:
    layout = paper_layout()
    rng = np.random.default_rng(0)
    bds = rng.uniform(40.0, 560.0, size=(50, 2))
    fig = plot_bds(layout, bds)
    assert isinstance(fig, Figure)
    assert non_background_fraction(fig, tmp_path / "bds.png") > 0.2
    fig = plot_bds(layout, bds, values=np.arange(50.0), frame="world")
    assert len(fig.axes) == 2  # the colour bar
    assert isinstance(plot_bds(generate_maze(seed=3, loops=2), rollouts), Figure)
    with pytest.raises(InputError, match=r"\(N, 2\)"):
        plot_bds(layout, np.zeros(5))
    with pytest.raises(InputError, match="one entry per BD"):
        plot_bds(layout, bds, values=np.zeros(3))


def test_missing_matplotlib_gives_install_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(ImportError, match=r"pip install 'langqd\[plot\]'"):
        plot_layout(paper_layout())


def _legend_labels(legend: object) -> list[str]:
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]  # type: ignore[attr-defined]


def test_maps_are_in_the_world_frame_with_labels_names_legend_and_time_colourbar(
    rollouts: Rollouts, tmp_path: Path
) -> None:
    layout = generate_maze(seed=3, loops=2)
    fig = plot_layout(layout, rollouts)  # the defaults: world frame, colour = time
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x (world units)" and ax.get_ylabel() == "y (world units)"
    assert ax.yaxis_inverted() and ax.get_ylim() == (layout.world_size, 0.0)  # y down, as --target
    names = {t.get_text() for t in ax.texts if t.get_gid() == "object-name"}
    assert names == {o.name for o in layout.objects} and names
    assert _legend_labels(ax.get_legend()) == ["start", "end"]
    assert len(fig.axes) == 2 and fig.axes[1].get_ylabel() == "time step (path colour)"
    assert fig.axes[1].get_ylim()[1] == pytest.approx(rollouts.poses.shape[1] - 1)  # the colour bar spans the steps
    # the start marker sits on the layout's start, in world units
    (start,) = [line for line in ax.get_lines() if line.get_gid() == "start"]
    assert tuple(np.ravel(start.get_data())) == (layout.start.x, layout.start.y)
    # an end cross per trajectory, at its last world position
    ends = np.array([np.ravel(line.get_data()) for line in ax.get_lines() if line.get_gid() == "end"])
    np.testing.assert_allclose(ends, rollouts.poses[:, -1, :2])
    assert non_background_fraction(fig, tmp_path / "world.png") > 0.2
    plt.close(fig)
    # colour by trajectory: no colour bar; the annotation frame is labelled as such
    fig = plot_layout(layout, rollouts, color_by="trajectory", frame="annotation")
    assert len(fig.axes) == 1 and not fig.axes[0].yaxis_inverted()
    assert fig.axes[0].get_xlabel() == "x (annotation frame)"


def test_map_helpers_mark_the_target_and_label_the_legend() -> None:
    from langqd.envs.plots import add_map_legend, draw_maze, mark_target

    layout = paper_layout()
    _, ax = plt.subplots()
    draw_maze(ax, layout, labels=False)
    assert not ax.texts  # no names without labels
    mark_target(ax, layout, np.array([500.0, 100.0]))
    (target,) = [line for line in ax.get_lines() if line.get_gid() == "target"]
    assert tuple(np.ravel(target.get_data())) == (500.0, 100.0)
    assert _legend_labels(add_map_legend(ax, target=True, objects=True)) == ["start", "target", "end", "object"]


def test_plot_bds_colour_bar_is_labelled(tmp_path: Path) -> None:
    layout = paper_layout()
    bds = np.random.default_rng(1).uniform(40.0, 560.0, size=(20, 2))
    fig = plot_bds(layout, bds, values=np.arange(20.0), value_label="novelty")
    ax, bar = fig.axes
    assert bar.get_ylabel() == "novelty"
    assert ax.get_xlabel() == "x (world units)" and ax.yaxis_inverted()
    assert _legend_labels(ax.get_legend()) == ["start", "BD (final position)"]
    assert any(t.get_gid() == "object-name" for t in ax.texts)
