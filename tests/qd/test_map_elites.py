from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from langqd.envs import Rollouts
from langqd.errors import InputError
from langqd.qd import MapElites, MapElitesConfig, check_qd_algorithm


def fake_rollouts(bds: np.ndarray, steps: int = 3) -> Rollouts:
    """Rollouts whose final positions are exactly ``bds``."""
    bds = np.asarray(bds, dtype=np.float64)
    n = len(bds)
    poses = np.zeros((n, steps, 3))
    poses[:, :, :2] = bds[:, None, :]
    return Rollouts(np.zeros((n, steps, 5), np.float32), np.zeros((n, steps, 2), np.float32), poses)


def genome_bds(genomes: np.ndarray) -> Rollouts:
    return fake_rollouts((np.asarray(genomes)[:, :2] + 1.0) * 300.0)


def scripted(batches: list[list[list[float]]]) -> Iterator[Rollouts]:
    for b in batches:
        yield fake_rollouts(np.array(b))


def step(me: MapElites, evaluate: object = genome_bds) -> np.ndarray:
    g = me.ask()
    me.tell(g, evaluate(g))  # type: ignore[operator]
    return g


def test_config_defaults() -> None:
    cfg = MapElitesConfig()
    assert cfg.cells == (50, 50) and cfg.fitness is None and cfg.batch_size == 50
    assert (cfg.eta, cfg.mutation_prob, cfg.genome_bounds) == (5.0, 0.1, (-1.0, 1.0))
    with pytest.raises(ValueError, match="cells"):
        MapElitesConfig(cells=(0, 4))
    with pytest.raises(ValueError):
        MapElitesConfig(fitness="speed")


def test_grid_indexing_at_cell_borders() -> None:
    me = MapElites(MapElitesConfig(cells=(4, 4)), seed=0, bd_low=(0.0, 0.0), bd_high=(4.0, 4.0))
    # flat index = 4 * ix + iy (row-major over the (x, y) cell indices)
    got = me.cell_index([[0.0, 0.0], [1.0, 0.0], [np.nextafter(1.0, 0.0), 0.0], [0.0, 1.0], [4.0, 4.0], [3.5, 2.0]])
    assert got.tolist() == [0, 4, 0, 1, 15, 14]
    # outside the bounds: clipped into the border cells
    assert me.cell_index([[-5.0, 9.0], [9.0, -1.0]]).tolist() == [3, 12]
    # the paper grid: 50 cells of 12 units over [0, 600]; every inner border opens the upper cell
    paper = MapElites(seed=0)
    borders = np.arange(51) * 12.0
    ix = paper.cell_index(np.stack([borders, np.zeros(51)], axis=1)) // 50
    assert ix.tolist() == [*range(50), 49]
    below = paper.cell_index(np.stack([np.nextafter(borders[1:], 0.0), np.zeros(50)], axis=1)) // 50
    assert below.tolist() == list(range(50))
    with pytest.raises(InputError, match=r"\(n, 2\)"):
        paper.cell_index([[1.0, 2.0, 3.0]])


def test_first_occupant_is_kept_without_fitness() -> None:
    me = MapElites(MapElitesConfig(cells=(10, 10), initial_size=3, batch_size=2), seed=0)
    batches = scripted([[[10.0, 10.0], [15.0, 20.0], [300.0, 300.0]], [[11.0, 11.0], [590.0, 5.0]]])
    step(me, lambda g: next(batches))
    rep = me.repertoire()
    np.testing.assert_array_equal(rep.bds, [[10.0, 10.0], [300.0, 300.0]])  # (15, 20) shares the first cell
    step(me, lambda g: next(batches))
    rep = me.repertoire()
    np.testing.assert_array_equal(rep.bds, [[10.0, 10.0], [300.0, 300.0], [590.0, 5.0]])
    np.testing.assert_array_equal(rep.generation, [0, 0, 1])
    stats = me.stats()
    assert stats.archive_size == 3 and stats.fill == pytest.approx(3 / 100) and stats.generation == 2


def test_novelty_fitness_replaces_a_less_novel_occupant() -> None:
    cfg = MapElitesConfig(cells=(10, 10), initial_size=3, batch_size=2, fitness="novelty", k=2)
    me = MapElites(cfg, seed=0)
    batches = scripted(
        [
            [[30.0, 30.0], [50.0, 50.0], [300.0, 300.0]],  # first two share cell (0, 0)
            [[5.0, 5.0], [450.0, 300.0]],  # (5, 5) is further from the others than (30, 30)
        ]
    )
    step(me, lambda g: next(batches))
    rep = me.repertoire()
    # cell (0, 0): (30, 30) is further from (50, 50) and (300, 300) on average than (50, 50) is
    np.testing.assert_array_equal(rep.bds, [[30.0, 30.0], [300.0, 300.0]])
    step(me, lambda g: next(batches))
    rep = me.repertoire()
    np.testing.assert_array_equal(rep.bds[0], [5.0, 5.0])  # replaced in place
    # its 2 nearest others when it entered: (30, 30) and (300, 300)
    assert rep.novelty[0] == pytest.approx((np.hypot(25.0, 25.0) + np.hypot(295.0, 295.0)) / 2)
    assert len(rep) == 3  # (450, 300) is a new cell; (300, 300) stays


def test_children_come_from_elites() -> None:
    me = MapElites(MapElitesConfig(initial_size=4, batch_size=6, mutation_prob=0.0), seed=1)
    first = step(me)
    kids = me.ask()
    assert kids.shape == (6, 302)
    elites = me.repertoire().genomes
    assert all(any(np.array_equal(k, e) for e in elites) for k in kids)  # no mutation: copies
    assert all(any(np.array_equal(e, f) for f in first) for e in elites)


def test_same_seed_and_exact_resume(tmp_path: Path) -> None:
    cfg = MapElitesConfig(cells=(8, 8), initial_size=6, batch_size=6, fitness="novelty")
    straight = MapElites(cfg, seed=5)
    for _ in range(6):
        step(straight)
    half = MapElites(cfg, seed=5)
    for _ in range(3):
        step(half)
    half.save(tmp_path)
    resumed = MapElites.load(tmp_path)
    assert resumed.bd_bounds[1].tolist() == [600.0, 600.0]
    for _ in range(3):
        step(resumed)
    a, b = straight.repertoire(), resumed.repertoire()
    np.testing.assert_array_equal(a.genomes, b.genomes)
    np.testing.assert_array_equal(a.bds, b.bds)
    assert straight.stats() == resumed.stats()
    assert a.algorithm == "map_elites"


@pytest.mark.parametrize("fitness", [None, "novelty"])
def test_conforms_to_the_protocol(fitness: Literal["novelty"] | None) -> None:
    cfg = MapElitesConfig(cells=(6, 6), initial_size=5, batch_size=5, fitness=fitness)
    check_qd_algorithm(lambda seed: MapElites(cfg, seed=seed), evaluate=genome_bds)


def test_the_bounds_come_from_the_layout_the_config_or_the_arguments(tmp_path: Path) -> None:
    from langqd.envs import generate_maze

    layout = generate_maze(3, 3, seed=0, world_size=300.0, objects=4)
    low, high = (np.asarray(b, dtype=np.float64) for b in layout.bd_bounds)
    from_layout = MapElites(MapElitesConfig(), seed=0, layout=layout)
    assert all(np.array_equal(a, b) for a, b in zip(from_layout.bd_bounds, (low, high), strict=True))
    assert MapElites(seed=0).bd_bounds[1].tolist() == [600.0, 600.0]  # no layout: the paper maze's
    configured = MapElitesConfig(bd_bounds=((0.0, 0.0), (100.0, 50.0)))
    assert MapElites(configured, seed=0, layout=layout).bd_bounds[1].tolist() == [100.0, 50.0]  # set: it wins
    assert MapElites(seed=0, bd_low=(1, 2), bd_high=(3, 4)).bd_bounds[0].tolist() == [1.0, 2.0]
    with pytest.raises(InputError, match="differ from the config's bd_bounds"):
        MapElites(configured, seed=0, bd_low=(0, 0), bd_high=(600, 600))
    with pytest.raises(ValueError, match="bd_bounds must be finite"):
        MapElitesConfig(bd_bounds=((0.0, 0.0), (0.0, 50.0)))
    # the bounds travel with the checkpoint
    from_layout.save(tmp_path / "me")
    assert MapElites.load(tmp_path / "me").bd_bounds[1].tolist() == high.tolist()


def test_huge_sizes_are_refused_with_the_estimated_memory() -> None:
    with pytest.raises(ValueError, match=r"a grid of cells = \(10000000, 10000000\) would need about 1\.\d PiB"):
        MapElitesConfig(cells=(10**7, 10**7))
    with pytest.raises(ValueError, match=r"initial_size = 100000000000 .* would need about [\d.]+ TiB of memory"):
        MapElitesConfig(initial_size=10**11)
