"""The parts the built-in algorithms compose: descriptor function, archive and emitter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from langqd.envs import Rollouts
from langqd.errors import FormatError, InputError
from langqd.qd import (
    MapElites,
    MapElitesConfig,
    NoveltySearch,
    NoveltySearchConfig,
    novelty,
    route_descriptors,
    run,
)
from langqd.qd._archives import GridArchive, NoveltyArchive, novelty_or_zero
from langqd.qd._descriptors import FinalPosition, RoutePositions, descriptor_function
from langqd.qd._emitters import MutationEmitter
from langqd.qd._store import ColumnStore


def fake_rollouts(bds: np.ndarray, steps: int = 3) -> Rollouts:
    bds = np.asarray(bds, dtype=np.float64)
    n = len(bds)
    poses = np.zeros((n, steps, 3))
    poses[:, :, :2] = bds[:, None, :]
    poses[:, 0, :2] = 0.0  # every robot starts at the origin
    return Rollouts(np.zeros((n, steps, 5), np.float32), np.zeros((n, steps, 2), np.float32), poses)


def genome_bds(genomes: np.ndarray) -> Rollouts:
    """A deterministic stand-in for the maze: the BD is the first two genes mapped to [0, 600]."""
    return fake_rollouts((np.asarray(genomes)[:, :2] + 1.0) * 300.0)


def store_of(bds: list[list[float]], generation: int = 0) -> ColumnStore:
    if not bds:
        return ColumnStore(302, 3, 5)
    arr = np.asarray(bds, dtype=np.float64)
    genomes = np.tile(np.arange(len(arr), dtype=np.float64)[:, None], (1, 302))
    return ColumnStore.from_rollouts(genomes, fake_rollouts(arr), generation)


def final(store: ColumnStore) -> np.ndarray:
    return FinalPosition()(store.column("poses"))


# -- descriptor functions ------------------------------------------------------------------------


def test_the_builtin_descriptor_functions_are_the_configs_descriptors() -> None:
    poses = np.random.default_rng(0).uniform(0, 600, size=(4, 9, 3))
    np.testing.assert_array_equal(FinalPosition()(poses), poses[:, -1, :2])
    np.testing.assert_array_equal(RoutePositions(3)(poses), route_descriptors(poses, 3))
    assert isinstance(descriptor_function("final", 5), FinalPosition)
    route = descriptor_function("route", 5)
    assert isinstance(route, RoutePositions) and route.route_points == 5
    with pytest.raises(InputError, match="descriptor must be one of"):
        descriptor_function("path", 3)  # type: ignore[arg-type]
    assert repr(route) == "RoutePositions(route_points=5)"
    assert NoveltySearch(NoveltySearchConfig(descriptor="route", route_points=3)).descriptor_fn.route_points == 3  # type: ignore[attr-defined]


def start_x(poses: np.ndarray) -> np.ndarray:
    """A custom descriptor: the x of the pose one step in (1-d)."""
    return poses[:, 1, :1]


def test_a_custom_descriptor_function_is_what_novelty_search_compares() -> None:
    cfg = NoveltySearchConfig(pop_size=6, offspring=6, k=3, archive_add=2)
    ns = NoveltySearch(cfg, seed=0, descriptor_fn=start_x)
    assert ns.descriptor_fn is start_x
    genomes = ns.ask()
    rollouts = genome_bds(genomes)
    ns.tell(genomes, rollouts)
    expected = novelty(start_x(rollouts.poses), start_x(rollouts.poses), 3, exclude_self=True)
    order = np.argsort(-expected, kind="stable")
    assert len(ns.repertoire()) == 0  # generation 1 adds nobody to the archive
    bds = rollouts.poses[:, -1, :2]
    assert not np.array_equal(order, np.argsort(-novelty(bds, bds, 3, exclude_self=True), kind="stable"))
    pop_genomes, _ = ns.population
    np.testing.assert_array_equal(pop_genomes, genomes[order])


def test_a_custom_descriptor_function_sets_map_elites_cells() -> None:
    cfg = MapElitesConfig(cells=(4,), batch_size=8, initial_size=8)
    me = MapElites(cfg, seed=1, bd_low=[0.0], bd_high=[600.0], descriptor_fn=start_x)
    for _ in range(3):
        genomes = me.ask()
        me.tell(genomes, genome_bds(genomes))
    rep = me.repertoire()
    cells = me.cell_index(start_x(rep.poses))
    assert len(np.unique(cells)) == len(rep)  # one elite per cell of the 1-d grid over start_x
    with pytest.raises(InputError, match="bds must have shape"):  # the default (2-d) descriptor does not fit
        bad = MapElites(cfg, seed=1, bd_low=[0.0], bd_high=[600.0])
        genomes = bad.ask()
        bad.tell(genomes, genome_bds(genomes))


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (lambda poses: poses[:, -1, 0], r"\(n, d\) array"),
        (lambda poses: poses[:2, -1, :2], r"\(n, d\) array"),
        (lambda poses: np.full((len(poses), 2), np.nan), "NaN"),
        (lambda poses: [["a", "b"]] * len(poses), "numeric"),
    ],
)
def test_a_broken_descriptor_function_is_named(bad: object, message: str) -> None:
    ns = NoveltySearch(NoveltySearchConfig(pop_size=4, offspring=4, k=2, archive_add=1), seed=0, descriptor_fn=bad)  # type: ignore[arg-type]
    genomes = ns.ask()
    with pytest.raises(InputError, match=message):
        ns.tell(genomes, genome_bds(genomes))
    with pytest.raises(InputError, match="must be a callable"):
        NoveltySearch(descriptor_fn=3)  # type: ignore[arg-type]


def test_a_custom_descriptor_function_is_passed_again_on_load_and_by_run(tmp_path: Path) -> None:
    cfg = NoveltySearchConfig(pop_size=5, offspring=5, k=2, archive_add=2)
    ns = NoveltySearch(cfg, seed=2, descriptor_fn=start_x)
    for _ in range(2):
        genomes = ns.ask()
        ns.tell(genomes, genome_bds(genomes))
    ns.save(tmp_path / "ns")
    with pytest.raises(InputError, match="custom descriptor function"):
        NoveltySearch.load(tmp_path / "ns")
    back = NoveltySearch.load(tmp_path / "ns", descriptor_fn=start_x)
    for alg in (ns, back):
        genomes = alg.ask()
        alg.tell(genomes, genome_bds(genomes))
    np.testing.assert_array_equal(ns.repertoire().novelty, back.repertoire().novelty)
    plain = NoveltySearch(cfg, seed=2)
    plain.save(tmp_path / "plain")
    with pytest.raises(InputError, match="config's descriptor"):
        NoveltySearch.load(tmp_path / "plain", descriptor_fn=start_x)
    # qd.run resumes with the descriptor function of the algorithm it is given
    whole = run(NoveltySearch(cfg, seed=3, descriptor_fn=start_x), generations=4, evaluate=genome_bds, progress=False)
    folder = tmp_path / "run"
    run(
        NoveltySearch(cfg, seed=3, descriptor_fn=start_x),
        generations=2,
        evaluate=genome_bds,
        checkpoint_dir=folder,
        progress=False,
    )
    resumed = run(
        NoveltySearch(cfg, seed=3, descriptor_fn=start_x),
        generations=4,
        evaluate=genome_bds,
        checkpoint_dir=folder,
        progress=False,
    )
    assert resumed.resumed_from == 2
    np.testing.assert_array_equal(resumed.repertoire.genomes, whole.repertoire.genomes)
    np.testing.assert_array_equal(resumed.repertoire.novelty, whole.repertoire.novelty)


# -- archives -----------------------------------------------------------------------------------


def novelty_archive(**overrides: object) -> NoveltyArchive:
    settings: dict[str, object] = {
        "k": 2,
        "exclude_self": True,
        "add_count": 2,
        "add_mode": "most_novel",
        "threshold": 0.0,
        "capacity": 3,
        "removal": "oldest",
    }
    settings.update(overrides)
    return NoveltyArchive(**settings)  # type: ignore[arg-type]


def test_novelty_archive_scores_against_candidates_and_archive_and_inserts_the_most_novel() -> None:
    archive = novelty_archive()
    archive.store = store_of([[100.0, 0.0]])
    candidates = store_of([[0.0, 0.0], [1.0, 0.0], [50.0, 0.0]], generation=1)
    scores = archive.novelty(final(candidates), final)
    reference = np.array([[0.0, 0.0], [1.0, 0.0], [50.0, 0.0], [100.0, 0.0]])
    np.testing.assert_array_equal(scores, novelty(reference[:3], reference, 2, exclude_self=True))
    archive.add(candidates, scores, np.random.default_rng(0))
    assert len(archive) == 3  # the two most novel join
    np.testing.assert_array_equal(final(archive.store)[:, 0], [100.0, 50.0, 0.0])  # [50, 0] then a tie: first wins
    archive.add(store_of([[300.0, 0.0], [400.0, 0.0]]), np.array([5.0, 9.0]), np.random.default_rng(0))
    np.testing.assert_array_equal(final(archive.store)[:, 0], [0.0, 400.0, 300.0])  # cut back: the oldest go


def test_novelty_archive_threshold_and_random_removal() -> None:
    archive = novelty_archive(threshold=4.0, add_mode="random", add_count=3, removal="random", capacity=2)
    archive.store = store_of([])
    archive.add(store_of([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), np.array([1.0, 5.0, 6.0]), np.random.default_rng(0))
    np.testing.assert_array_equal(np.sort(final(archive.store)[:, 0]), [1.0, 2.0])  # only novelty above 4
    archive.add(store_of([[7.0, 0.0], [8.0, 0.0], [9.0, 0.0]]), np.full(3, 7.0), np.random.default_rng(0))
    assert len(archive) == 2
    with pytest.raises(InputError, match="not open"):
        novelty_archive().add(store_of([[0.0, 0.0]]), np.zeros(1), np.random.default_rng(0))


def test_novelty_is_zero_with_nobody_to_compare_with() -> None:
    one = np.array([[1.0, 2.0]])
    np.testing.assert_array_equal(novelty_or_zero(one, one, 3, True), [0.0])
    assert novelty_or_zero(one, one, 3, False)[0] == 0.0  # itself, at distance 0


def test_grid_archive_keeps_the_first_occupant_or_the_most_novel() -> None:
    low, high = np.zeros(2), np.full(2, 100.0)
    first = GridArchive((2, 2), low, high, fitness=None, k=1, exclude_self=True)
    first.store = store_of([])
    batch = store_of([[10.0, 10.0], [20.0, 20.0], [90.0, 90.0]])
    first.insert(batch, final)
    assert len(first) == 2 and first.fill == 0.5
    np.testing.assert_array_equal(first.cell_of_row, [0, 3])
    np.testing.assert_array_equal(final(first.store)[:, 0], [10.0, 90.0])  # the cell keeps its first newcomer
    first.insert(store_of([[5.0, 5.0]], generation=1), final)
    np.testing.assert_array_equal(final(first.store)[:, 0], [10.0, 90.0])  # an occupied cell never changes

    novel = GridArchive((2, 2), low, high, fitness="novelty", k=1, exclude_self=True)
    novel.store = store_of([[10.0, 10.0], [90.0, 90.0]])
    novel.cell_of_row = np.array([0, 3])
    novel.row_of_cell[[0, 3]] = [0, 1]
    scores = novel.insert(store_of([[0.0, 0.0], [30.0, 30.0]], generation=1), final)
    assert scores.shape == (2,)
    assert final(novel.store)[0, 0] == 30.0  # the more novel newcomer replaced the occupant of cell 0
    np.testing.assert_array_equal(novel.cell_index([[0.0, 0.0], [50.0, 0.0], [100.0, 100.0]]), [0, 2, 3])


def test_grid_archive_restore_checks_the_cells() -> None:
    grid = GridArchive((2, 2), np.zeros(2), np.ones(2), fitness=None, k=1, exclude_self=True)
    grid.restore(store_of([[0.0, 0.0], [1.0, 1.0]]), np.array([0, 3]))
    np.testing.assert_array_equal(grid.row_of_cell, [0, -1, -1, 1])
    with pytest.raises(FormatError, match="cell_of_row"):
        grid.restore(store_of([[0.0, 0.0]]), np.array([7]))


# -- emitter ------------------------------------------------------------------------------------


def test_emitter_is_deterministic_with_a_seed_and_starts_random() -> None:
    emitter = MutationEmitter(302, genome_bounds=(-1.0, 1.0), eta=5.0, mutation_prob=0.5, initial_size=4, batch_size=6)
    start = emitter.ask(None, np.random.default_rng(7))
    assert start.shape == (4, 302) and np.all((start >= -1.0) & (start < 1.0))
    np.testing.assert_array_equal(start, emitter.ask(store_of([]), np.random.default_rng(7)))  # empty: random too
    parents = store_of([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    a = emitter.ask(parents, np.random.default_rng(3))
    b = emitter.ask(parents, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (6, 302) and np.all(np.abs(a) <= 1.0)
    assert not np.array_equal(a, emitter.ask(parents, np.random.default_rng(4)))
    # a child is a mutant of a parent: genes it keeps equal that parent's (a parent's genes: its row, clipped)
    rows = np.random.default_rng(3).integers(0, 3, size=6)
    kept = a == np.clip(rows, -1, 1)[:, None].astype(np.float64)
    assert kept.any(axis=1).all()


def test_the_algorithms_ask_what_their_emitter_asks() -> None:
    cfg = MapElitesConfig(batch_size=5, initial_size=7)
    me = MapElites(cfg, seed=11)
    emitter = MutationEmitter(
        me.genome_size, genome_bounds=(-1.0, 1.0), eta=5.0, mutation_prob=0.1, initial_size=7, batch_size=5
    )
    np.testing.assert_array_equal(me.ask(), emitter.ask(None, np.random.default_rng(11)))
