from __future__ import annotations

import functools
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from langqd.envs import MazeConfig, Rollouts
from langqd.errors import FormatError, InputError
from langqd.qd import (
    MapElites,
    NoveltySearch,
    NoveltySearchConfig,
    Repertoire,
    check_qd_algorithm,
    evaluate_genomes,
)

TINY = MazeConfig(episode_steps=10)


def fake_rollouts(bds: np.ndarray, steps: int = 3) -> Rollouts:
    """Rollouts whose final positions are exactly ``bds`` (a straight path from (50, 50))."""
    bds = np.asarray(bds, dtype=np.float64)
    n = len(bds)
    frac = np.linspace(0.0, 1.0, steps)[None, :, None]
    start = np.array([50.0, 50.0])
    poses = np.zeros((n, steps, 3))
    poses[:, :, :2] = start + frac * (bds[:, None, :] - start)
    return Rollouts(np.zeros((n, steps, 5), np.float32), np.zeros((n, steps, 2), np.float32), poses)


def genome_bds(genomes: np.ndarray) -> Rollouts:
    """A deterministic stand-in for the maze: the BD is the first two genes mapped to [0, 600]."""
    return fake_rollouts((np.asarray(genomes)[:, :2] + 1.0) * 300.0)


def scripted(batches: list[list[list[float]]]) -> Iterator[Rollouts]:
    for b in batches:
        yield fake_rollouts(np.array(b))


def small(**overrides: object) -> NoveltySearchConfig:
    base: dict[str, object] = {"pop_size": 6, "offspring": 6, "k": 3, "archive_add": 2}
    base.update(overrides)
    return NoveltySearchConfig.model_validate(base)


def step(ns: NoveltySearch, evaluate: object = genome_bds) -> np.ndarray:
    g = ns.ask()
    ns.tell(g, evaluate(g))  # type: ignore[operator]
    return g


def test_config_defaults_are_the_original_settings() -> None:
    cfg = NoveltySearchConfig()
    assert (cfg.pop_size, cfg.offspring, cfg.k, cfg.archive_add, cfg.archive_max) == (50, 50, 15, 6, 10_000)
    assert (cfg.archive_add_mode, cfg.archive_removal, cfg.generations) == ("random", "random", 1000)
    assert (cfg.eta, cfg.mutation_prob, cfg.genome_bounds) == (5.0, 0.1, (-1.0, 1.0))
    assert cfg.layer_sizes == (5, 10, 10, 10, 2) and cfg.round_actions and cfg.exclude_self
    with pytest.raises(ValueError, match="archive_add"):
        NoveltySearchConfig(pop_size=2, offspring=2, archive_add=5)
    with pytest.raises(ValueError, match="2 units"):
        NoveltySearchConfig(layer_sizes=(5, 3))
    with pytest.raises(ValueError):
        NoveltySearchConfig(bogus=1)  # type: ignore[call-arg]


def test_ask_shapes_and_bounds() -> None:
    ns = NoveltySearch(small(), seed=0)
    first = ns.ask()
    assert first.shape == (6, 302) and first.dtype == np.float64
    assert first.min() >= -1.0 and first.max() <= 1.0
    ns.tell(first, genome_bds(first))
    children = ns.ask()
    assert children.shape == (6, 302)
    assert children.min() >= -1.0 and children.max() <= 1.0


def test_ask_and_tell_must_alternate() -> None:
    ns = NoveltySearch(small(), seed=0)
    with pytest.raises(InputError, match="without a pending ask"):
        ns.tell(np.zeros((6, 302)), fake_rollouts(np.zeros((6, 2))))
    g = ns.ask()
    with pytest.raises(InputError, match="twice"):
        ns.ask()
    with pytest.raises(InputError, match="unchanged"):
        ns.tell(g + 0.1, genome_bds(g))
    with pytest.raises(InputError, match="rollouts for 6 genomes"):
        ns.tell(g, genome_bds(g[:3]))
    ns.tell(g, genome_bds(g))
    g = ns.ask()
    with pytest.raises(InputError, match="same maze settings"):
        ns.tell(g, fake_rollouts(np.zeros((6, 2)), steps=4))
    with pytest.raises(InputError, match="NaN"):
        ns.tell(g, fake_rollouts(np.full((6, 2), np.nan)))
    ns.tell(g, genome_bds(g))  # the failed tells changed nothing
    assert ns.stats().generation == 2 and len(ns.population[0]) == 6


def test_selection_keeps_the_most_novel() -> None:
    cfg = NoveltySearchConfig(pop_size=2, offspring=2, k=1, archive_add=1, archive_add_mode="most_novel")
    ns = NoveltySearch(cfg, seed=0)
    batches = scripted([[[0.0, 0.0], [1.0, 0.0]], [[100.0, 0.0], [0.5, 0.0]]])
    step(ns, lambda g: next(batches))
    assert len(ns.repertoire()) == 0  # the random first generation does not enter the archive
    step(ns, lambda g: next(batches))
    # parents + children: (0,0), (1,0), (100,0), (0.5,0); nearest-other distances 0.5, 0.5, 99, 0.5
    _, bds = ns.population
    np.testing.assert_array_equal(bds, [[100.0, 0.0], [0.0, 0.0]])  # ties: parents first
    rep = ns.repertoire()
    np.testing.assert_array_equal(rep.bds, [[100.0, 0.0]])
    assert rep.novelty[0] == pytest.approx(99.0)
    assert rep.generation[0] == 1  # evaluated in the second ask/tell round (index 1)
    stats = ns.stats()
    assert stats.generation == 2 and stats.archive_size == 1 and stats.evaluations == 4
    assert stats.max_novelty == pytest.approx(99.0)
    assert stats.mean_novelty == pytest.approx((0.5 * 3 + 99.0) / 4)


def test_novelty_threshold_filters_archive_candidates() -> None:
    cfg = NoveltySearchConfig(
        pop_size=2, offspring=2, k=1, archive_add=4, archive_add_mode="most_novel", novelty_threshold=1.0
    )
    ns = NoveltySearch(cfg, seed=0)
    batches = scripted([[[0.0, 0.0], [1.0, 0.0]], [[100.0, 0.0], [0.5, 0.0]]])
    step(ns, lambda g: next(batches))
    step(ns, lambda g: next(batches))
    np.testing.assert_array_equal(ns.repertoire().bds, [[100.0, 0.0]])


def test_archive_is_scored_with_the_population() -> None:
    # the archive is part of the novelty reference: a child sitting on an archived BD is not novel
    cfg = NoveltySearchConfig(pop_size=2, offspring=2, k=1, archive_add=1, archive_add_mode="most_novel")
    ns = NoveltySearch(cfg, seed=0)
    batches = scripted([[[0.0, 0.0], [1.0, 0.0]], [[100.0, 0.0], [0.5, 0.0]], [[100.0, 0.0], [300.0, 0.0]]])
    for _ in range(3):
        step(ns, lambda g: next(batches))
    # third round: parents (100,0) (0,0); children (100,0) (300,0); archive (100,0)
    _, bds = ns.population
    np.testing.assert_array_equal(bds[0], [300.0, 0.0])


@pytest.mark.parametrize("removal", ["oldest", "random"])
def test_archive_is_capped(removal: str) -> None:
    # one parent, one child per round; the child always beats its parent, whose BD is archived
    cfg = NoveltySearchConfig(
        pop_size=1,
        offspring=1,
        k=1,
        archive_add=1,
        archive_add_mode="most_novel",
        archive_max=2,
        archive_removal=removal,
    )
    ns = NoveltySearch(cfg, seed=0)
    batches = scripted([[[0.0, 0.0]], [[100.0, 0.0]], [[250.0, 0.0]], [[450.0, 0.0]], [[700.0, 0.0]]])
    for _ in range(5):
        step(ns, lambda g: next(batches))
    # uncapped, the archive would be (0,0) [tie in round 1: the parent], (250,0), (450,0), (700,0)
    rep = ns.repertoire()
    assert len(rep) == 2 and ns.stats().archive_size == 2
    if removal == "oldest":
        np.testing.assert_array_equal(rep.bds, [[450.0, 0.0], [700.0, 0.0]])
    else:
        assert [700.0, 0.0] in rep.bds.tolist()
        assert all(x in (0.0, 250.0, 450.0, 700.0) for x in rep.bds[:, 0])
    big = NoveltySearch(small(archive_max=7, archive_add=4, archive_removal=removal), seed=1)
    for _ in range(6):
        step(big)
    assert len(big.repertoire()) == 7


def test_fill_counts_cells_of_the_reporting_grid() -> None:
    cfg = NoveltySearchConfig(pop_size=2, offspring=2, k=1, archive_add=2, stats_cells=(2, 2))
    ns = NoveltySearch(cfg, seed=0)
    batches = scripted([[[10.0, 10.0], [20.0, 10.0]], [[500.0, 10.0], [510.0, 10.0]]])
    step(ns, lambda g: next(batches))
    step(ns, lambda g: next(batches))
    assert len(ns.repertoire()) == 2
    cells = {(x >= 300, y >= 300) for x, y in ns.repertoire().bds}
    assert ns.stats().fill == pytest.approx(len(cells) / 4)


def test_same_seed_same_repertoire_on_the_maze() -> None:
    ev = functools.partial(evaluate_genomes, config=TINY)
    reps = []
    for _ in range(2):
        ns = NoveltySearch(small(), seed=42)
        for _ in range(3):
            step(ns, ev)
        reps.append(ns.repertoire())
    a, b = reps
    assert len(a) > 0
    np.testing.assert_array_equal(a.genomes, b.genomes)
    np.testing.assert_array_equal(a.poses, b.poses)
    other = NoveltySearch(small(), seed=43)
    for _ in range(3):
        step(other, ev)
    assert not np.array_equal(other.repertoire().genomes, a.genomes)


def test_repertoire_provenance() -> None:
    ns = NoveltySearch(small(), seed=7)
    with pytest.raises(InputError, match="first tell"):
        ns.repertoire()
    for _ in range(3):
        step(ns)
    rep = ns.repertoire()
    assert isinstance(rep, Repertoire)
    assert rep.algorithm == "novelty_search" and rep.seed == 7
    assert NoveltySearchConfig.model_validate_json(rep.config_json) == ns.config
    assert not rep.genomes.flags.writeable


def test_save_load_resume_is_exact(tmp_path: Path) -> None:
    cfg = small(archive_max=8)
    straight = NoveltySearch(cfg, seed=3)
    for _ in range(8):
        step(straight)
    resumed = NoveltySearch(cfg, seed=3)
    for _ in range(4):
        step(resumed)
    resumed.save(tmp_path / "ckpt")
    resumed.save(tmp_path / "ckpt")  # saving again replaces the previous checkpoint
    assert len(list((tmp_path / "ckpt").glob("arrays-*.npz"))) == 1
    resumed = NoveltySearch.load(tmp_path / "ckpt")
    assert resumed.generation == 4
    for _ in range(4):
        step(resumed)
    a, b = straight.repertoire(), resumed.repertoire()
    np.testing.assert_array_equal(a.genomes, b.genomes)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.novelty, b.novelty)
    assert straight.stats() == resumed.stats()


def test_save_between_ask_and_tell(tmp_path: Path) -> None:
    ns = NoveltySearch(small(), seed=3)
    step(ns)
    pending = ns.ask()
    ns.save(tmp_path)
    loaded = NoveltySearch.load(tmp_path)
    assert loaded.awaiting_tell
    with pytest.raises(InputError, match="twice"):
        loaded.ask()
    loaded.tell(pending, genome_bds(pending))
    ns.tell(pending, genome_bds(pending))
    np.testing.assert_array_equal(ns.ask(), loaded.ask())


def test_load_errors(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not found"):
        NoveltySearch.load(tmp_path / "nothing")
    me = MapElites(seed=0)
    g = me.ask()
    me.tell(g, genome_bds(g))
    me.save(tmp_path / "me")
    with pytest.raises(FormatError, match="not a langqd"):
        NoveltySearch.load(tmp_path / "me")
    ns = NoveltySearch(small(), seed=0)
    step(ns)
    ns.save(tmp_path / "ns")
    state = json.loads((tmp_path / "ns" / "state.json").read_text())
    state["version"] = 99
    (tmp_path / "ns" / "state.json").write_text(json.dumps(state))
    with pytest.raises(FormatError, match="version"):
        NoveltySearch.load(tmp_path / "ns")
    (tmp_path / "ns" / "state.json").write_text("{trunc")
    with pytest.raises(FormatError, match="JSON"):
        NoveltySearch.load(tmp_path / "ns")


def test_generator_seed_and_bad_bounds() -> None:
    ns = NoveltySearch(small(), seed=np.random.default_rng(0))
    step(ns)
    assert ns.repertoire().seed is None
    with pytest.raises(InputError, match="bd_low"):
        NoveltySearch(small(), seed=0, bd_low=(0.0,), bd_high=(1.0,))


def test_conforms_to_the_protocol() -> None:
    check_qd_algorithm(lambda seed: NoveltySearch(small(), seed=seed), evaluate=genome_bds)


def test_a_huge_population_is_refused_with_the_estimated_memory() -> None:
    from langqd.errors import ConfigError
    from langqd.pipeline import RepertoireStageConfig

    with pytest.raises(ValueError, match=r"pop_size = 100000000000 .* would need about [\d.]+ TiB of memory"):
        NoveltySearchConfig(pop_size=10**11)
    with pytest.raises(ConfigError, match=r"invalid \[repertoire\] config: pop_size = 100000000000 .* TiB of memory"):
        RepertoireStageConfig.from_toml({"repertoire": {"pop_size": 1e11}})
    # the stored trajectories count too: a huge archive of long episodes
    with pytest.raises(ConfigError, match=r"a novelty-search run with .*archive_max = 100000000.* would need about"):
        RepertoireStageConfig.from_toml(
            {"repertoire": {"archive_max": 10**8, "archive_add": 100, "generations": 10**6, "episode_steps": 4000}}
        )


def test_the_stats_grid_takes_the_layouts_bounds() -> None:
    from langqd.envs import generate_maze

    layout = generate_maze(3, 3, seed=0, world_size=300.0, objects=4)
    ns = NoveltySearch(NoveltySearchConfig(), seed=0, layout=layout)
    assert ns.bd_bounds[1].tolist() == np.asarray(layout.bd_bounds[1]).tolist()
    assert NoveltySearch(seed=0).bd_bounds[1].tolist() == [600.0, 600.0]
