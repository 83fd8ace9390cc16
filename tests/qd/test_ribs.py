"""pyribs interop against the real pyribs: a scheduler builds a langqd repertoire, a repertoire becomes an archive."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.envs import MazeConfig, generate_maze, paper_layout
from langqd.errors import InputError
from langqd.qd import (
    NoveltySearch,
    NoveltySearchConfig,
    coverage_grid,
    genome_size,
    qd_score,
    repertoire_from_ribs,
    ribs_evaluate,
    ribs_search,
    run,
    to_ribs_archive,
)

ribs = pytest.importorskip("ribs")  # the dev extra installs it; `langqd[ribs]` for users
from ribs.archives import GridArchive  # noqa: E402
from ribs.emitters import GaussianEmitter  # noqa: E402
from ribs.schedulers import Scheduler  # noqa: E402

CONFIG = MazeConfig(episode_steps=80)
G = genome_size()


def _scheduler(seed: int = 0) -> Scheduler:
    low, high = paper_layout().bd_bounds
    archive = GridArchive(solution_dim=G, dims=(10, 10), ranges=[(low[0], high[0]), (low[1], high[1])], seed=seed)
    emitter = GaussianEmitter(archive, sigma=0.5, x0=np.zeros(G), bounds=[(-5.0, 5.0)] * G, batch_size=16, seed=seed)
    return Scheduler(archive, [emitter])


@pytest.fixture(scope="module")
def searched() -> tuple[Scheduler, object]:
    scheduler = _scheduler()
    repertoire = ribs_search(scheduler, 4, config=CONFIG, progress=False, seed=0)
    return scheduler, repertoire


def test_a_pyribs_scheduler_builds_a_langqd_repertoire(searched) -> None:  # type: ignore[no-untyped-def]
    scheduler, repertoire = searched
    data = scheduler.archive.data()
    assert len(repertoire) == len(data["solution"]) == len(scheduler.archive) > 1
    # each elite's trajectory ends where the archive says it ended (its measures), in cell order
    order = np.argsort(data["index"])
    np.testing.assert_allclose(repertoire.bds, data["measures"][order], atol=1e-6)
    np.testing.assert_array_equal(repertoire.genomes, data["solution"][order])
    assert repertoire.steps == CONFIG.episode_steps and repertoire.algorithm == "pyribs"
    assert repertoire.layout_name == "paper-maze"


def test_the_same_seed_gives_the_same_repertoire(searched) -> None:  # type: ignore[no-untyped-def]
    _, first = searched
    again = ribs_search(_scheduler(), 4, config=CONFIG, progress=False)
    np.testing.assert_array_equal(first.genomes, again.genomes)
    np.testing.assert_array_equal(first.poses, again.poses)


def test_a_hand_written_pyribs_loop_and_ribs_search_agree(searched) -> None:  # type: ignore[no-untyped-def]
    _, repertoire = searched
    scheduler = _scheduler()
    for _ in range(4):
        solutions = scheduler.ask()
        objective, measures, rollouts = ribs_evaluate(solutions, config=CONFIG)
        assert objective.shape == (len(solutions),) and np.all(objective == 1.0)
        np.testing.assert_array_equal(measures, rollouts.bds)
        scheduler.tell(objective, measures)
    np.testing.assert_array_equal(repertoire_from_ribs(scheduler.archive, config=CONFIG).genomes, repertoire.genomes)


def test_an_objective_reaches_the_archive() -> None:
    scheduler = _scheduler(seed=1)
    # prefer robots that travelled far: the objective is the path length
    repertoire = ribs_search(
        scheduler,
        2,
        config=CONFIG,
        progress=False,
        objective=lambda r: np.linalg.norm(np.diff(r.poses[:, :, :2], axis=1), axis=-1).sum(axis=1),
    )
    data = scheduler.archive.data()
    np.testing.assert_allclose(np.sort(repertoire.novelty), np.sort(data["objective"]))
    assert repertoire.novelty.max() > 0


def test_export_keeps_one_elite_per_cell_and_the_qd_score(searched) -> None:  # type: ignore[no-untyped-def]
    _, repertoire = searched
    layout = paper_layout()
    archive = to_ribs_archive(repertoire, layout, cells=(10, 10))
    filled = int((coverage_grid(repertoire, layout, cells=(10, 10)).counts > 0).sum())
    assert len(archive) == filled
    assert archive.stats.qd_score == pytest.approx(qd_score(repertoire, layout, cells=(10, 10))) == filled
    rows = archive.data()["row"]
    np.testing.assert_array_equal(archive.data()["solution"], repertoire.genomes[rows])


def test_export_of_a_novelty_search_repertoire_on_a_generated_maze() -> None:
    layout = generate_maze(seed=2)
    algorithm = NoveltySearch(NoveltySearchConfig(pop_size=16, offspring=16, archive_add=6), layout=layout, seed=0)
    repertoire = run(algorithm, generations=3, progress=False).repertoire
    objective = -np.linalg.norm(repertoire.bds - [300.0, 300.0], axis=1)  # nearer the centre is better
    archive = to_ribs_archive(repertoire, layout, cells=(8, 8), objective=objective, qd_score_offset=-900.0)
    assert archive.stats.qd_score == pytest.approx(
        qd_score(repertoire, layout, cells=(8, 8), objective=objective, offset=-900.0)
    )
    # the archive kept, in each cell, the elite nearest the centre
    data = archive.data()
    for row, value in zip(data["row"], data["objective"], strict=True):
        same_cell = archive.index_of(repertoire.bds[[row]])[0] == archive.index_of(repertoire.bds)
        assert value == pytest.approx(objective[same_cell].max())


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0, 600), st.floats(0, 600), st.floats(-10, 10)), min_size=1, max_size=30),
    st.integers(1, 6),
    st.integers(1, 6),
)
def test_qd_score_matches_pyribs_on_any_points(points: list[tuple[float, float, float]], rows: int, cols: int) -> None:
    bds = np.array([p[:2] for p in points])
    objective = np.array([p[2] for p in points])
    layout = paper_layout()
    low, high = layout.bd_bounds
    archive = GridArchive(solution_dim=1, dims=(cols, rows), ranges=[(low[0], high[0]), (low[1], high[1])], epsilon=0)
    archive.add(np.zeros((len(bds), 1)), objective, bds)
    ours = qd_score(bds, layout, cells=(rows, cols), objective=objective, offset=-20.0)
    theirs = float(archive.stats.qd_score) + len(archive) * 20.0  # pyribs' offset 0 here: shift it the same
    assert ours == pytest.approx(theirs, abs=1e-9)


def test_clear_errors() -> None:
    with pytest.raises(InputError, match=r"\(N, 302\) genomes"):
        ribs_evaluate(np.zeros((2, 7)))
    wrong = _scheduler()
    solutions = wrong.ask()
    wrong.tell(np.ones(len(solutions)), np.full((len(solutions), 2), 300.0))  # measures no rollout gives
    with pytest.raises(InputError, match="not the final positions"):
        repertoire_from_ribs(wrong, config=CONFIG)
    empty = _scheduler()
    with pytest.raises(InputError, match="holds no elite"):
        repertoire_from_ribs(empty.archive)
    with pytest.raises(InputError, match="one per BD"):
        qd_score([[1.0, 1.0]], paper_layout(), objective=[1.0, 2.0])
