"""Behaviour descriptors: the final position (the paper's BD) or positions along the route, in both searches."""

from __future__ import annotations

import functools
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from langqd.envs import MazeConfig, Rollouts
from langqd.errors import ConfigError, InputError
from langqd.pipeline import RepertoireStageConfig
from langqd.qd import (
    MapElites,
    MapElitesConfig,
    NoveltySearch,
    NoveltySearchConfig,
    evaluate_genomes,
    novelty,
    route_descriptors,
    route_timesteps,
)
from langqd.qd._descriptors import descriptor_size

SHORT = MazeConfig(episode_steps=40)
maze = functools.partial(evaluate_genomes, config=SHORT)
#: Where 40-step rollouts from the paper maze's start (60, 450) go: MAP-Elites grids this box.
NEAR_START = ((0.0, 350.0), (150.0, 500.0))


def ns_config(descriptor: str = "route", **overrides: object) -> NoveltySearchConfig:
    base: dict[str, object] = {"pop_size": 8, "offspring": 8, "k": 3, "archive_add": 3, "descriptor": descriptor}
    base.update(overrides)
    return NoveltySearchConfig.model_validate(base)


def me_config(descriptor: str = "route", **overrides: object) -> MapElitesConfig:
    base: dict[str, object] = {
        "cells": (5, 5),
        "route_points": 3,
        "route_cells": 2,
        "initial_size": 8,
        "batch_size": 8,
        "descriptor": descriptor,
        "bd_bounds": NEAR_START,
    }
    base.update(overrides)
    return MapElitesConfig.model_validate(base)


def step(algo: NoveltySearch | MapElites, evaluate: object = maze) -> tuple[np.ndarray, Rollouts]:
    genomes = algo.ask()
    rollouts = evaluate(genomes)  # type: ignore[operator]
    algo.tell(genomes, rollouts)
    return genomes, rollouts


def rollouts_of(poses: np.ndarray) -> Rollouts:
    """Rollouts with the given (n, T, 2) positions (heading 0, observations and actions zero)."""
    poses = np.asarray(poses, dtype=np.float64)
    n, t, _ = poses.shape
    full = np.concatenate([poses, np.zeros((n, t, 1))], axis=2)
    return Rollouts(np.zeros((n, t, 5), np.float32), np.zeros((n, t, 2), np.float32), full)


def same_end_different_middles(n: int) -> Rollouts:
    """``n`` rollouts of 4 steps that all end at (300, 300) but stand at different places at steps 1 and 2."""
    poses = np.zeros((n, 4, 2))
    poses[:, 0] = 300.0
    poses[:, 1] = poses[:, 2] = np.stack([np.linspace(10.0, 590.0, n), np.linspace(590.0, 10.0, n)], axis=1)
    poses[:, 3] = 300.0
    return rollouts_of(poses)


# -- route_timesteps ---------------------------------------------------------------------------
@settings(max_examples=300, deadline=None)
@given(steps=st.integers(1, 2000), points=st.integers(1, 16))
def test_route_timesteps_are_evenly_spaced_and_end_at_the_last_pose(steps: int, points: int) -> None:
    t = route_timesteps(steps, points)
    assert t.shape == (points,) and t.dtype == np.int64
    assert t[-1] == steps - 1  # the last route point is the final position, the paper's BD
    assert t.min() >= 0 and t.max() < steps
    assert np.all(np.diff(t) >= 0)
    if steps >= points:
        assert np.all(np.diff(t) > 0)  # no pose read twice when there are enough of them
        ideal = np.arange(1, points + 1) * steps / points - 1  # one interval in, then every interval
        assert np.all(np.abs(t - ideal) <= 0.5 + 1e-9)


def test_route_timesteps_examples_and_bad_arguments() -> None:
    assert route_timesteps(400, 4).tolist() == [99, 199, 299, 399]
    assert route_timesteps(40, 2).tolist() == [19, 39]
    assert route_timesteps(1, 3).tolist() == [0, 0, 0]
    for steps, points in [(0, 4), (10, 0), (-1, 2)]:
        with pytest.raises(InputError, match="steps >= 1 and route_points >= 1"):
            route_timesteps(steps, points)


# -- route_descriptors -------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 6),
    steps=st.integers(1, 60),
    width=st.sampled_from([2, 3]),
    points=st.integers(1, 8),
    seed=st.integers(0, 2**32 - 1),
)
def test_route_descriptors_read_the_positions_at_the_route_timesteps(
    n: int, steps: int, width: int, points: int, seed: int
) -> None:
    poses = np.random.default_rng(seed).uniform(-50.0, 650.0, size=(n, steps, width))
    described = route_descriptors(poses, points)
    assert described.shape == (n, 2 * points) and described.dtype == np.float64
    np.testing.assert_array_equal(described[:, -2:], poses[:, -1, :2])  # the final position
    for i, t in enumerate(route_timesteps(steps, points)):
        np.testing.assert_array_equal(described[:, 2 * i : 2 * i + 2], poses[:, t, :2])
    assert descriptor_size("route", points) == described.shape[1]


def test_route_descriptors_refuse_bad_shapes() -> None:
    for bad in [np.zeros((4, 10)), np.zeros((4, 10, 1)), np.zeros(10), np.zeros((2, 3, 4, 2))]:
        with pytest.raises(InputError, match=r"poses must have shape \(n, T, 2 or 3\)"):
            route_descriptors(bad, 3)
    with pytest.raises(InputError, match="steps >= 1"):
        route_descriptors(np.zeros((2, 0, 3)), 3)  # no poses at all
    assert descriptor_size("final", 7) == 2
    with pytest.raises(InputError, match="descriptor must be one of"):
        descriptor_size("path", 3)  # type: ignore[arg-type]


# -- configs -----------------------------------------------------------------------------------
@pytest.mark.parametrize("config", [NoveltySearchConfig, MapElitesConfig])
def test_the_default_descriptor_is_the_papers_final_position(config: type[NoveltySearchConfig]) -> None:
    assert config().descriptor == "final" and config().route_points == 4
    assert config(descriptor="route", route_points=2).route_points == 2
    assert config(route_points=16).route_points == 16
    for bad in (1, 17, 0):
        with pytest.raises(ValidationError, match="route_points"):
            config(route_points=bad)
    with pytest.raises(ValidationError, match="descriptor"):
        config(descriptor="path")  # type: ignore[arg-type]


def test_a_route_grid_needs_a_two_dimensional_final_grid() -> None:
    for cells in [(5, 5, 5), (5,)]:
        with pytest.raises(ValidationError, match=r"descriptor='route' grids the final position with cells"):
            MapElitesConfig(descriptor="route", cells=cells)
    assert MapElitesConfig(descriptor="final", cells=(5, 5, 5)).grid_shape == (5, 5, 5)  # a final grid may be 3-D


@settings(max_examples=60, deadline=None)
@given(
    points=st.integers(2, 5),
    route_cells=st.integers(1, 3),
    cells=st.tuples(st.integers(1, 6), st.integers(1, 6)),
)
def test_grid_shape_prepends_the_earlier_route_points(points: int, route_cells: int, cells: tuple[int, int]) -> None:
    route = MapElitesConfig(descriptor="route", route_points=points, route_cells=route_cells, cells=cells)
    assert route.grid_shape == (route_cells,) * (2 * (points - 1)) + cells
    final = MapElitesConfig(descriptor="final", route_points=points, route_cells=route_cells, cells=cells)
    assert final.grid_shape == cells


def test_an_oversized_route_grid_is_refused_with_the_estimated_memory() -> None:
    # 4^30 x 50 x 50 cells: far beyond any machine
    with pytest.raises(ValidationError, match=r"a grid of cells = \(4, 4, [4, ]*50, 50\) would need about .* memory"):
        MapElitesConfig(descriptor="route", route_points=16)
    assert MapElitesConfig(descriptor="final", route_points=16).grid_shape == (50, 50)  # the route grid is not built


# -- Novelty Search ----------------------------------------------------------------------------
def test_route_novelty_search_is_deterministic_for_a_seed() -> None:
    reps = []
    for _ in range(2):
        ns = NoveltySearch(ns_config(), seed=11)
        for _ in range(3):
            step(ns)
        reps.append(ns.repertoire())
    a, b = reps
    assert len(a) > 0
    np.testing.assert_array_equal(a.genomes, b.genomes)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.novelty, b.novelty)


def test_route_novelty_is_the_novelty_of_the_route_descriptors() -> None:
    cfg = ns_config()
    ns = NoveltySearch(cfg, seed=5)
    step(ns)
    survivors, _ = ns.population  # generation 1: all 8 random genomes, sorted by novelty
    children, child_rollouts = step(ns)  # generation 2: scored against parents + children (empty archive)
    poses = np.concatenate([maze(survivors).poses, child_rollouts.poses])
    genomes = np.concatenate([survivors, children])
    described = route_descriptors(poses, cfg.route_points)
    expected = novelty(described, described, cfg.k, exclude_self=True)
    on_final = novelty(poses[:, -1, :2], poses[:, -1, :2], cfg.k, exclude_self=True)
    rep = ns.repertoire()
    assert len(rep) > 0
    rows = [int(np.flatnonzero((genomes == g).all(axis=1))[0]) for g in rep.genomes]
    np.testing.assert_allclose(rep.novelty, expected[rows])
    assert not np.allclose(rep.novelty, on_final[rows])  # the final position alone gives other scores


def test_route_and_final_novelty_search_differ_with_the_same_seed() -> None:
    reps = {}
    for descriptor in ("final", "route"):
        ns = NoveltySearch(ns_config(descriptor), seed=3)
        for _ in range(4):
            step(ns)
        reps[descriptor] = ns.repertoire()
    final, route = reps["final"], reps["route"]
    assert not (final.novelty.shape == route.novelty.shape and np.allclose(final.novelty, route.novelty))


def test_same_end_by_different_ways_is_novel_only_under_route() -> None:
    scores = {}
    for descriptor in ("final", "route"):
        ns = NoveltySearch(ns_config(descriptor, pop_size=6, offspring=6, route_points=2), seed=0)
        genomes = ns.ask()
        ns.tell(genomes, same_end_different_middles(len(genomes)))
        scores[descriptor] = ns.stats().max_novelty
    assert scores["final"] == 0.0  # every rollout ends at (300, 300): nothing is new
    assert scores["route"] > 100.0  # but they got there by different ways


@pytest.mark.parametrize("algorithm", ["novelty_search", "map_elites"])
def test_route_save_load_continue_equals_an_uninterrupted_run(tmp_path: Path, algorithm: str) -> None:
    def make() -> NoveltySearch | MapElites:
        return NoveltySearch(ns_config(), seed=8) if algorithm == "novelty_search" else MapElites(me_config(), seed=8)

    straight = make()
    for _ in range(6):
        step(straight)
    half = make()
    for _ in range(3):
        step(half)
    half.save(tmp_path / "ckpt")
    resumed = type(half).load(tmp_path / "ckpt")
    assert resumed.config == half.config and resumed.config.descriptor == "route"
    for _ in range(3):
        step(resumed)
    a, b = straight.repertoire(), resumed.repertoire()
    assert len(a) > 0
    np.testing.assert_array_equal(a.genomes, b.genomes)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.novelty, b.novelty)
    np.testing.assert_array_equal(a.generation, b.generation)
    assert straight.stats() == resumed.stats()


# -- MAP-Elites --------------------------------------------------------------------------------
def test_route_cells_split_one_end_cell_by_the_way_there() -> None:
    cfg = MapElitesConfig(descriptor="route", cells=(4, 4), route_points=2, route_cells=2)
    me = MapElites(cfg, seed=0, bd_low=(0.0, 0.0), bd_high=(4.0, 4.0))
    assert cfg.grid_shape == (2, 2, 4, 4)
    # same end (3.5, 3.5), first route point in the lower-left or the upper-right quarter
    got = me.cell_index([[0.5, 0.5, 3.5, 3.5], [3.5, 3.5, 3.5, 3.5], [0.5, 3.5, 3.5, 3.5], [0.5, 0.5, 0.5, 0.5]])
    # flat = ((ix1 * 2 + iy1) * 4 + ix) * 4 + iy
    assert got.tolist() == [15, 63, 31, 0]
    final = MapElites(MapElitesConfig(cells=(4, 4)), seed=0, bd_low=(0.0, 0.0), bd_high=(4.0, 4.0))
    assert final.cell_index([[3.5, 3.5], [3.5, 3.5]]).tolist() == [15, 15]
    with pytest.raises(InputError, match=r"\(n, 4\)"):
        me.cell_index([[3.5, 3.5]])  # a final position is not a route descriptor


def test_same_end_by_different_ways_fills_several_cells_only_under_route() -> None:
    elites = {}
    for descriptor in ("final", "route"):
        me = MapElites(me_config(descriptor, route_points=2, route_cells=4, initial_size=4, bd_bounds=None), seed=0)
        genomes = me.ask()
        me.tell(genomes, same_end_different_middles(4))
        elites[descriptor] = len(me.repertoire())
    assert elites == {"final": 1, "route": 4}


def test_route_map_elites_places_each_individual_in_the_cell_of_its_route() -> None:
    cfg = me_config()
    me = MapElites(cfg, seed=2)
    genomes, rollouts = step(me)
    cells = me.cell_index(route_descriptors(rollouts.poses, cfg.route_points))
    _, first = np.unique(cells, return_index=True)
    np.testing.assert_array_equal(me.repertoire().genomes, genomes[np.sort(first)])  # first occupant of each cell
    for _ in range(3):
        step(me)
    rep = me.repertoire()
    held = me.cell_index(route_descriptors(rep.poses, cfg.route_points))
    assert len(np.unique(held)) == len(rep) > len(first)  # one elite per cell
    assert me.stats().fill == pytest.approx(len(rep) / math.prod(cfg.grid_shape))
    assert me.stats().archive_size == len(rep)


def test_the_repertoire_bd_stays_the_final_position_under_route() -> None:
    ns = NoveltySearch(ns_config(stats_cells=(6, 6)), seed=1)
    me = MapElites(me_config(), seed=1)
    for _ in range(3):
        step(ns)
        step(me)
    for rep in (ns.repertoire(), me.repertoire()):
        assert rep.bds.shape == (len(rep), 2)
        np.testing.assert_array_equal(rep.bds, rep.poses[:, -1, :2])
    assert ns.population[1].shape == (8, 2)
    # the archive's fill is still counted on the final positions
    final_cells = {tuple(c) for c in np.clip((ns.repertoire().bds // 100).astype(int), 0, 5)}
    assert ns.stats().fill == pytest.approx(len(final_cells) / 36)


# -- the repertoire stage ----------------------------------------------------------------------
def test_the_repertoire_table_sets_the_descriptor_of_both_algorithms() -> None:
    config = RepertoireStageConfig.from_toml({"repertoire": {"descriptor": "route", "route_points": 3}})
    assert config.novelty_search().descriptor == "route" and config.novelty_search().route_points == 3
    assert config.map_elites.descriptor == "route" and config.map_elites.route_points == 3
    me = RepertoireStageConfig.from_toml(
        {"repertoire": {"descriptor": "route", "algorithm": "map-elites"}, "map-elites": {"cells": [5, 5]}}
    )
    algorithm = me.qd_algorithm(seed=0)
    assert isinstance(algorithm, MapElites) and algorithm.config.grid_shape == (4,) * 6 + (5, 5)
    assert isinstance(config.qd_algorithm(seed=0), NoveltySearch)
    assert config.qd_algorithm(seed=0).config.descriptor == "route"
    # the TOML round trip keeps it, written once, in [repertoire]
    text = config.to_toml()
    assert text.count("descriptor = ") == 1
    assert RepertoireStageConfig.from_toml(tomllib.loads(text)) == config
    # the same value in [map-elites] is accepted, a different one refused
    agreed = {"repertoire": {"descriptor": "route"}, "map-elites": {"descriptor": "route"}}
    assert RepertoireStageConfig.from_toml(agreed).map_elites.descriptor == "route"
    with pytest.raises(ConfigError, match=r"\[map-elites\] descriptor = 'final' differs from the \[repertoire\]"):
        RepertoireStageConfig.from_toml({"repertoire": {"descriptor": "route"}, "map-elites": {"descriptor": "final"}})
    with pytest.raises(ConfigError, match=r"\[map-elites\] route_points = 5 differs"):
        RepertoireStageConfig.from_toml({"map-elites": {"route_points": 5}})


def test_the_stage_memory_estimate_counts_the_route_grid() -> None:
    values: dict[str, object] = {
        "algorithm": "map-elites",
        "generations": 100,
        "map_elites": {"cells": [2, 2], "initial_size": 10, "batch_size": 10},
    }
    final = RepertoireStageConfig.cpu(**values)
    route = RepertoireStageConfig.cpu(**values, descriptor="route")
    assert route.map_elites.grid_shape == (4,) * 6 + (2, 2)
    # 4 final cells hold at most 4 elites, the route grid's 16384 cells all 1000 individuals of the run,
    # as many as a final grid of 40 x 40 cells
    assert route.memory_estimate() > final.memory_estimate()
    roomy = RepertoireStageConfig.cpu(**{**values, "map_elites": {**values["map_elites"], "cells": [40, 40]}})
    assert route.memory_estimate() == roomy.memory_estimate()


def test_a_bad_descriptor_in_toml_is_one_line_exit_2_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from langqd.cli import main

    config = tmp_path / "bad.toml"
    config.write_text('[repertoire]\ndescriptor = "path"\n', encoding="utf-8")
    assert main(["repertoire", "--config", str(config), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert "repertoire.descriptor = 'path'" in err and "'final' or 'route'" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "rep").exists()
