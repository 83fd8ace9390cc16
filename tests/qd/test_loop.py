from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from langqd.envs import Rollouts
from langqd.errors import ConfigError, InputError
from langqd.qd import (
    GenerationStats,
    MapElites,
    MapElitesConfig,
    NoveltySearch,
    NoveltySearchConfig,
    QDAlgorithm,
    Repertoire,
    RunResult,
    check_qd_algorithm,
    run,
)


def fake_rollouts(bds: np.ndarray, steps: int = 3) -> Rollouts:
    bds = np.asarray(bds, dtype=np.float64)
    n = len(bds)
    poses = np.zeros((n, steps, 3))
    poses[:, :, :2] = bds[:, None, :]
    return Rollouts(np.zeros((n, steps, 5), np.float32), np.zeros((n, steps, 2), np.float32), poses)


def genome_bds(genomes: np.ndarray) -> Rollouts:
    """A deterministic stand-in for the maze: the BD is the first two genes mapped to [0, 600]."""
    return fake_rollouts((np.asarray(genomes)[:, :2] + 1.0) * 300.0)


CFG = NoveltySearchConfig(pop_size=6, offspring=6, k=3, archive_add=2, generations=5)


def same(a: Repertoire, b: Repertoire) -> None:
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.genomes, b.genomes)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.novelty, b.novelty)
    np.testing.assert_array_equal(a.generation, b.generation)


class Crash(RuntimeError):
    pass


def test_run_returns_repertoire_history_and_calls_callbacks() -> None:
    seen: list[tuple[int, GenerationStats]] = []
    result = run(
        NoveltySearch(CFG, seed=0),
        generations=4,
        evaluate=genome_bds,
        callbacks=[lambda g, s: seen.append((g, s))],
        progress=False,
    )
    assert isinstance(result, RunResult) and result.resumed_from is None
    assert [h.generation for h in result.history] == [1, 2, 3, 4]
    assert [g for g, _ in seen] == [1, 2, 3, 4]
    assert [s for _, s in seen] == list(result.history)
    assert result.history[-1].evaluations == 6 * 4
    # at most 2 per round after the first; duplicated BDs (novelty 0) stay out
    assert len(result.repertoire) == result.history[-1].archive_size <= 6
    assert isinstance(result.algorithm, NoveltySearch) and result.algorithm.generation == 4


def test_default_generations_and_default_evaluation_on_the_maze() -> None:
    cfg = NoveltySearchConfig(pop_size=3, offspring=3, k=2, archive_add=1, generations=2)
    result = run(NoveltySearch(cfg, seed=0), progress=True)  # evaluate_genomes, 400 steps
    assert result.history[-1].generation == 2
    assert result.repertoire.steps == 400 and len(result.repertoire) == 1


def test_same_seed_same_result() -> None:
    a = run(NoveltySearch(CFG, seed=9), generations=5, evaluate=genome_bds, progress=False)
    b = run(NoveltySearch(CFG, seed=9), generations=5, evaluate=genome_bds, progress=False)
    same(a.repertoire, b.repertoire)
    assert a.history == b.history


def make_ns() -> QDAlgorithm:
    return NoveltySearch(CFG, seed=4)


def make_me() -> QDAlgorithm:
    return MapElites(MapElitesConfig(cells=(6, 6), initial_size=6, batch_size=6, fitness="novelty"), seed=4)


def go(make: Callable[[], QDAlgorithm], generations: int, **kwargs: Any) -> RunResult:
    return run(make(), generations=generations, evaluate=genome_bds, progress=False, **kwargs)


@pytest.mark.parametrize("make", [make_ns, make_me], ids=["novelty_search", "map_elites"])
def test_crash_and_resume_equals_an_uninterrupted_run(tmp_path: Path, make: Callable[[], QDAlgorithm]) -> None:
    straight = go(make, 9)

    def crash_at_7(generation: int, stats: GenerationStats) -> None:
        if generation == 7:
            raise Crash("simulated crash")

    with pytest.raises(Crash):
        go(make, 9, checkpoint_dir=tmp_path, checkpoint_every=3, callbacks=[crash_at_7])
    assert json.loads((tmp_path / "run.json").read_text())["generation"] == 6
    seen: list[int] = []
    resumed = go(make, 9, checkpoint_dir=tmp_path, checkpoint_every=3, callbacks=[lambda g, s: seen.append(g)])
    assert resumed.resumed_from == 6 and seen == [7, 8, 9]
    same(straight.repertoire, resumed.repertoire)
    assert straight.history == resumed.history
    # running again with the finished checkpoint does nothing more
    again = go(make, 9, checkpoint_dir=tmp_path)
    assert again.resumed_from == 9 and len(again.history) == 9
    same(straight.repertoire, again.repertoire)
    # and asking for more continues where it stopped
    longer = go(make, 11, checkpoint_dir=tmp_path)
    assert [h.generation for h in longer.history] == list(range(1, 12))


def test_crash_while_saving_the_algorithm(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    straight = run(NoveltySearch(CFG, seed=2), generations=6, evaluate=genome_bds, progress=False)
    real_save = NoveltySearch.save
    calls = {"n": 0}

    def flaky_save(self: NoveltySearch, directory: str | Path) -> None:
        calls["n"] += 1
        if calls["n"] == 2:  # run.json (history up to 4) is written, the algorithm state is not
            raise Crash("power cut")
        real_save(self, directory)

    monkeypatch.setattr(NoveltySearch, "save", flaky_save)
    with pytest.raises(Crash):
        go(lambda: NoveltySearch(CFG, seed=2), 6, checkpoint_dir=tmp_path, checkpoint_every=2)
    monkeypatch.setattr(NoveltySearch, "save", real_save)
    resumed = go(lambda: NoveltySearch(CFG, seed=2), 6, checkpoint_dir=tmp_path, checkpoint_every=2)
    assert resumed.resumed_from == 2
    same(straight.repertoire, resumed.repertoire)
    assert straight.history == resumed.history


@pytest.mark.parametrize("left", [None, "arrays-000002-deadbeef.npz", ".arrays-000002-deadbeef.npz.k3j.tmp"])
def test_crash_during_the_first_save_starts_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, left: str | None
) -> None:
    straight = run(NoveltySearch(CFG, seed=2), generations=6, evaluate=genome_bds, progress=False)
    real_save = NoveltySearch.save

    def cut_save(self: NoveltySearch, directory: str | Path) -> None:
        if left is not None:  # the arrays (or their temporary file) reached the disk, state.json did not
            Path(directory).mkdir(parents=True, exist_ok=True)
            (Path(directory) / left).write_bytes(b"")
        raise Crash("power cut")

    monkeypatch.setattr(NoveltySearch, "save", cut_save)
    with pytest.raises(Crash):
        go(lambda: NoveltySearch(CFG, seed=2), 6, checkpoint_dir=tmp_path, checkpoint_every=2)
    assert (tmp_path / "run.json").is_file()  # written before the algorithm
    monkeypatch.setattr(NoveltySearch, "save", real_save)
    resumed = go(lambda: NoveltySearch(CFG, seed=2), 6, checkpoint_dir=tmp_path, checkpoint_every=2)
    assert resumed.resumed_from is None
    same(straight.repertoire, resumed.repertoire)
    assert straight.history == resumed.history


def test_resume_refuses_another_configuration_or_algorithm(tmp_path: Path) -> None:
    run(NoveltySearch(CFG, seed=0), generations=2, evaluate=genome_bds, checkpoint_dir=tmp_path, progress=False)
    other = NoveltySearchConfig(pop_size=6, offspring=6, k=4, archive_add=2)
    with pytest.raises(ConfigError, match="configuration"):
        run(NoveltySearch(other, seed=0), generations=3, evaluate=genome_bds, checkpoint_dir=tmp_path, progress=False)
    with pytest.raises(ConfigError, match="NoveltySearch run"):
        run(MapElites(seed=0), generations=3, evaluate=genome_bds, checkpoint_dir=tmp_path, progress=False)


def test_argument_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="QDAlgorithm"):
        run(object(), generations=1, progress=False)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="generations"):
        run(NoveltySearch(CFG, seed=0), generations=0, progress=False)
    with pytest.raises(ConfigError, match="checkpoint_every"):
        run(NoveltySearch(CFG, seed=0), generations=1, checkpoint_every=0, progress=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="is a file"):
        run(NoveltySearch(CFG, seed=0), generations=1, checkpoint_dir=tmp_path / "file", progress=False)


# -- check_qd_algorithm catches broken algorithms ---------------------------------------------------


class NoAlternation(NoveltySearch):
    def ask(self) -> np.ndarray:
        self._pending = None  # forgets the pending ask: a second ask() no longer raises
        return super().ask()


class IgnoresSeed(NoveltySearch):
    def __init__(self, config: NoveltySearchConfig, seed: int | None = None) -> None:
        super().__init__(config, seed=None)


class ForgetsRng(NoveltySearch):
    @classmethod
    def load(cls, directory: str | Path) -> ForgetsRng:
        loaded = super().load(directory)
        loaded._rng = np.random.default_rng()
        return loaded


class NotAnAlgorithm:
    def ask(self) -> np.ndarray:
        return np.zeros((1, 302))


@pytest.mark.parametrize(
    ("cls", "message"),
    [
        (NoAlternation, "second ask"),
        (IgnoresSeed, "same seed"),
        (ForgetsRng, "after save"),
    ],
)
def test_check_qd_algorithm_rejects_broken_algorithms(cls: type[NoveltySearch], message: str) -> None:
    with pytest.raises(InputError, match=message):
        check_qd_algorithm(lambda seed: cls(CFG, seed=seed), evaluate=genome_bds, generations=2)


def test_check_qd_algorithm_rejects_non_algorithms() -> None:
    with pytest.raises(InputError, match="lacks"):
        check_qd_algorithm(lambda seed: NotAnAlgorithm(), evaluate=genome_bds)  # type: ignore[arg-type,return-value]
    check_qd_algorithm(lambda seed: NoveltySearch(CFG, seed=seed), generations=2, steps=5)  # default evaluation
