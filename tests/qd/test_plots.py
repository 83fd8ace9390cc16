from __future__ import annotations

import sys
from collections.abc import Iterator

import matplotlib.pyplot as plt
import numpy as np
import pytest

from langqd.envs import MazeConfig, paper_layout
from langqd.errors import ConfigError, InputError
from langqd.qd import GenerationStats, Repertoire, coverage, evaluate_genomes, genome_size, merge
from langqd.qd._coverage import coverage_history
from langqd.qd.plots import plot_coverage_history, plot_repertoire, plot_repertoire_coverage

plt.switch_backend("Agg")


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    genomes = np.random.default_rng(0).uniform(-1.0, 1.0, (8, genome_size()))
    rollouts = evaluate_genomes(genomes, config=MazeConfig(episode_steps=30))
    return Repertoire.from_rollouts(
        genomes, rollouts, generation=np.arange(8), novelty=np.linspace(0, 1, 8), algorithm="novelty_search"
    )


@pytest.fixture(autouse=True)
def _close_figures() -> Iterator[None]:
    yield
    plt.close("all")


@pytest.mark.parametrize("color_by", ["generation", "novelty", "source", None])
def test_plot_repertoire(repertoire: Repertoire, color_by: str | None) -> None:
    fig = plot_repertoire(merge([repertoire]), color_by=color_by)  # type: ignore[arg-type]
    ax = fig.axes[0]
    offsets = ax.collections[-1].get_offsets()
    assert len(offsets) == 8
    np.testing.assert_allclose(np.asarray(offsets), repertoire.bds)  # world frame by default
    assert len(fig.axes) == (1 if color_by is None else 2)  # a colour bar when coloured
    assert "8 elites" in ax.get_title()
    fig.canvas.draw()


def test_plot_repertoire_into_given_axes(repertoire: Repertoire) -> None:
    fig, (_, right) = plt.subplots(1, 2)
    out = plot_repertoire(repertoire, ax=right, frame="annotation")
    assert out is fig and right.get_title().startswith("novelty_search")
    offsets = np.asarray(right.collections[-1].get_offsets())
    np.testing.assert_allclose(offsets[:, 0], repertoire.bds[:, 0] / 3.0)


def test_plot_repertoire_rejects_bad_arguments(repertoire: Repertoire) -> None:
    with pytest.raises(ConfigError, match="color_by"):
        plot_repertoire(repertoire, color_by="fitness")  # type: ignore[arg-type]
    from langqd.envs import generate_maze

    with pytest.raises(ConfigError, match="made on layout"):
        plot_repertoire(repertoire, generate_maze(seed=0))
    with pytest.raises(InputError, match="Repertoire"):
        plot_repertoire(repertoire.bds)  # type: ignore[arg-type]


def test_plot_coverage_history_forms() -> None:
    fig = plot_coverage_history([0.1, 0.2, 0.4])
    line = fig.axes[0].lines[0]
    np.testing.assert_allclose(line.get_xdata(), [1, 2, 3])
    np.testing.assert_allclose(line.get_ydata(), [10.0, 20.0, 40.0])
    assert fig.axes[0].get_ylabel() == "coverage (%)"

    runs = np.array([[0.1, 0.3], [0.3, 0.5]])
    fig = plot_coverage_history({"NS": runs, "ME": [0.05, 0.1]}, percent=False)
    ax = fig.axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [0.2, 0.4])  # mean over runs
    assert len(ax.collections) == 1  # one min-max band, for the curve with several runs
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["NS", "ME"]


def test_plot_coverage_history_from_generation_stats() -> None:
    nan = float("nan")
    stats = [GenerationStats(g, 10 * g, fill, nan, nan, 50 * g) for g, fill in [(1, 0.1), (2, 0.25)]]
    fig, ax = plt.subplots()
    assert plot_coverage_history(stats, ax, label="run 0") is fig
    np.testing.assert_allclose(ax.lines[0].get_ydata(), [10.0, 25.0])
    plot_coverage_history(np.full((2, 3), nan), ax)  # nothing scored yet: no warnings


def test_plot_coverage_history_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="coverage history"):
        plot_coverage_history("abc")
    with pytest.raises(InputError, match="shape"):
        plot_coverage_history(np.zeros((2, 2, 2)))
    with pytest.raises(InputError, match="empty"):
        plot_coverage_history({})


def test_missing_matplotlib_gives_install_hint(monkeypatch: pytest.MonkeyPatch, repertoire: Repertoire) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(ImportError, match=r"pip install 'langqd\[plot\]'"):
        plot_coverage_history([0.1])
    with pytest.raises(ImportError, match=r"pip install 'langqd\[plot\]'"):
        plot_repertoire(repertoire)


def test_coverage_history_ends_at_the_coverage_of_the_repertoire(repertoire: Repertoire) -> None:
    layout = paper_layout()
    two = merge([repertoire, repertoire.select(np.arange(4))], dedupe="none")
    history = coverage_history(two, layout)
    assert history.generations.tolist() == list(range(8))
    assert history.final == coverage(two, layout)  # the repertoire summary's number
    assert np.all(np.diff(history.coverage) >= 0)  # elites found by g: a growing set
    assert history.runs.shape == (2, 8)
    assert history.runs[0, -1] == coverage(repertoire, layout)
    assert history.runs[1, 3] == coverage(repertoire.select(np.arange(4)), layout)
    assert history.coverage[0] == coverage(repertoire.select(np.array([0])), layout)


def test_the_coverage_figure_shows_the_summary_quantity_with_its_label(repertoire: Repertoire) -> None:
    layout = paper_layout()
    two = merge([repertoire, repertoire.select(np.arange(4))], dedupe="none")
    fig = plot_repertoire_coverage(two, layout)
    ax = fig.axes[0]
    assert ax.get_ylabel() == "coverage of reachable 20x20 cells (%)"  # the report's summary row, in %
    assert ax.get_xlabel() == "generation"
    (final,) = [t for t in ax.texts if t.get_gid() == "final-coverage"]
    assert final.get_text() == f"{100 * coverage(two, layout):.1f} %"
    merged = ax.get_lines()[-1]
    assert merged.get_label() == "repertoire (all runs)"
    assert merged.get_ydata()[-1] == pytest.approx(100 * coverage(two, layout))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["run 0", "run 1", "repertoire (all runs)"]
    with pytest.raises(InputError, match="Repertoire"):
        plot_repertoire_coverage(np.zeros((3, 2)))  # type: ignore[arg-type]


def test_coverage_history_ylabel_names_the_quantity() -> None:
    fig = plot_coverage_history([0.1, 0.2], ylabel="archive fill (fraction of the 50x50 stats grid)")
    assert fig.axes[0].get_ylabel() == "archive fill (fraction of the 50x50 stats grid) (%)"
