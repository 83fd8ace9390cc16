"""Tests of deploy, Deployment and the baselines on a small random repertoire (50-step episodes)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from langqd.envs import MazeConfig, Policy, Rollouts
from langqd.errors import ConfigError, InputError
from langqd.evaluate import (
    BDErrorSummary,
    Deployment,
    EvalCase,
    GenerativePolicy,
    RandomElitePolicy,
    RandomMLPPolicy,
    RetrievalPolicy,
    RolloutResult,
    deploy,
)
from langqd.evaluate.report import SUCCESS_RADIUS
from langqd.qd import MLPPolicy, Repertoire, evaluate_genomes, genome_size, uniform_genomes

CONFIG = MazeConfig(episode_steps=50, backend="numpy")


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    genomes = uniform_genomes(8, genome_size(), rng=0)
    rollouts = evaluate_genomes(genomes, config=CONFIG)
    return Repertoire.from_rollouts(genomes, rollouts, generation=0, novelty=0.0, algorithm="random")


@pytest.fixture(scope="module")
def cases(repertoire: Repertoire) -> tuple[EvalCase, ...]:
    return tuple(
        EvalCase(f"prompt {i}", repertoire.poses[i, -1, :2], f"c{i}", style="request" if i % 2 else "narrative")
        for i in range(len(repertoire))
    )


def test_baselines_are_generative_policies(repertoire: Repertoire) -> None:
    assert isinstance(RetrievalPolicy(repertoire), GenerativePolicy)
    assert isinstance(RandomMLPPolicy(0), GenerativePolicy)
    assert not isinstance(object(), GenerativePolicy)
    conditioned = RetrievalPolicy(repertoire).condition(["a", "b"], repertoire.poses[[2, 5], -1, :2])
    assert isinstance(conditioned, Policy) and isinstance(conditioned, MLPPolicy)
    np.testing.assert_array_equal(RetrievalPolicy(repertoire).nearest(repertoire.poses[:, -1, :2]), np.arange(8))


def test_retrieval_reaches_its_own_targets(repertoire: Repertoire, cases: tuple[EvalCase, ...]) -> None:
    dep = deploy(RetrievalPolicy(repertoire), cases, n_rollouts=2, config=CONFIG, progress=False)
    assert isinstance(dep, Deployment) and len(dep) == 8
    assert dep.bd_errors.shape == (8, 2) and dep.best_index.shape == (8,)
    np.testing.assert_allclose(dep.bd_errors, 0.0, atol=1e-12)
    assert not dep.seeded  # RetrievalPolicy.condition takes no seed
    np.testing.assert_array_equal(dep.poses[:, 0], repertoire.poses)  # replays the repertoire exactly
    summary = dep.summary()
    assert isinstance(summary, BDErrorSummary)
    assert summary.n_cases == 8 and summary.n_rollouts == 2
    assert summary.median_best == pytest.approx(0.0, abs=1e-12)
    assert set(summary.to_json_dict()) >= {"median_best", "mean_all", "std_all", "mean_case_std", "success_one"}
    assert summary.success_one == summary.success_best == 1.0


def test_success_counts_rollouts_within_five_percent_of_the_diagonal(cases: tuple[EvalCase, ...]) -> None:
    dep = deploy(RandomMLPPolicy(0), cases[:4], n_rollouts=3, seed=1, config=CONFIG, progress=False)
    summary = dep.summary()
    assert summary.success_one == pytest.approx(float((dep.bd_errors <= SUCCESS_RADIUS).mean()))
    assert summary.success_best == pytest.approx(float((dep.best_bd_errors <= 0.05).mean()))
    assert all((dep.best_bd_errors[c] <= 0.05) >= (dep.bd_errors[c] <= 0.05).any() for c in range(dep.n_cases))


def test_best_of_n_and_records(cases: tuple[EvalCase, ...]) -> None:
    dep = deploy(RandomMLPPolicy(0), cases[:3], n_rollouts=4, seed=5, config=CONFIG, progress=False)
    assert dep.seeded and dep.seed == 5
    assert dep.poses.shape == (3, 4, 50, 3) and dep.observations.shape == (3, 4, 50, 5)
    np.testing.assert_array_equal(dep.best_index, np.argmin(dep.bd_errors, axis=1))
    np.testing.assert_allclose(dep.best_bd_errors, dep.bd_errors.min(axis=1))
    np.testing.assert_allclose(dep.mean_bd_errors, dep.bd_errors.mean(axis=1))
    np.testing.assert_allclose(dep.std_bd_errors, dep.bd_errors.std(axis=1))
    assert np.all(dep.best_bd_errors <= dep.mean_bd_errors + 1e-15)
    assert not dep.poses.flags.writeable and not dep.bd_errors.flags.writeable
    best = dep.best()
    assert len(best) == 3 and all(isinstance(b, RolloutResult) for b in best)
    for c, result in enumerate(best):
        assert result.case is dep.cases[c] and result.rollout_index == dep.best_index[c]
        assert result.bd_error == pytest.approx(dep.bd_errors[c].min())
        np.testing.assert_array_equal(result.reached, dep.reached[c, result.rollout_index])
    grid = dep.rollouts
    assert len(grid) == 3 and all(len(row) == 4 for row in grid)
    assert isinstance(dep.case_rollouts(1), Rollouts) and len(dep.case_rollouts(1)) == 4
    summary = dep.summary()
    assert summary.mean_all == pytest.approx(dep.bd_errors.mean())
    assert summary.std_all == pytest.approx(dep.bd_errors.std())
    assert summary.median_best == pytest.approx(np.median(dep.best_bd_errors))
    with pytest.raises(InputError, match="no rollout"):
        dep.result(3, 0)
    assert "Deployment(cases=3" in repr(dep)


def test_same_seed_same_deployment(cases: tuple[EvalCase, ...]) -> None:
    def run(seed: int, batch_size: int | None = None) -> Deployment:
        policy = RandomMLPPolicy(99)
        return deploy(policy, cases[:3], n_rollouts=3, seed=seed, config=CONFIG, batch_size=batch_size, progress=False)

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.array_equal(a.poses, c.poses)
    chunked, chunked_again = run(1, batch_size=4), run(1, batch_size=4)
    np.testing.assert_array_equal(chunked.poses, chunked_again.poses)
    assert chunked.poses.shape == a.poses.shape


def test_batch_size_does_not_change_a_deterministic_policy(repertoire: Repertoire, cases: tuple[EvalCase, ...]) -> None:
    whole = deploy(RetrievalPolicy(repertoire), cases, n_rollouts=2, config=CONFIG, progress=False)
    chunks = deploy(RetrievalPolicy(repertoire), cases, n_rollouts=2, config=CONFIG, batch_size=3, progress=False)
    np.testing.assert_array_equal(whole.poses, chunks.poses)


class _Recorder:
    """A seedless generative policy recording what it was conditioned on."""

    def __init__(self, repertoire: Repertoire) -> None:
        self.inner = RetrievalPolicy(repertoire)
        self.calls: list[tuple[list[str], np.ndarray]] = []

    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> Policy:
        self.calls.append((list(prompts), np.array(target_bds)))
        return self.inner.condition(prompts, target_bds)


def test_chunks_are_case_major(repertoire: Repertoire, cases: tuple[EvalCase, ...]) -> None:
    recorder = _Recorder(repertoire)
    deploy(recorder, cases[:3], n_rollouts=2, config=CONFIG, batch_size=4, progress=False)
    assert [len(p) for p, _ in recorder.calls] == [4, 2]
    prompts = [p for call, _ in recorder.calls for p in call]
    assert prompts == ["prompt 0", "prompt 0", "prompt 1", "prompt 1", "prompt 2", "prompt 2"]
    np.testing.assert_array_equal(recorder.calls[1][1], np.repeat(cases[2].target_bd[None], 2, axis=0))


class _NotAPolicy:
    def condition(self, prompts: Sequence[str], target_bds: np.ndarray) -> object:
        return object()


def test_deploy_errors(repertoire: Repertoire, cases: tuple[EvalCase, ...]) -> None:
    policy = RetrievalPolicy(repertoire)
    with pytest.raises(InputError, match="condition"):
        deploy(object(), cases, progress=False)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="non-empty"):
        deploy(policy, [], progress=False)
    with pytest.raises(InputError, match="appears twice"):
        deploy(policy, [cases[0], cases[0]], config=CONFIG, progress=False)
    with pytest.raises(InputError, match="outside the world"):
        deploy(policy, [EvalCase("far", [900.0, 10.0], "far")], config=CONFIG, progress=False)
    with pytest.raises(ConfigError, match="n_rollouts"):
        deploy(policy, cases, n_rollouts=0, config=CONFIG, progress=False)
    with pytest.raises(ConfigError, match="batch_size"):
        deploy(policy, cases, batch_size=0, config=CONFIG, progress=False)
    with pytest.raises(InputError, match=r"not a langqd\.envs\.Policy"):
        deploy(_NotAPolicy(), cases[:1], config=CONFIG, progress=False)  # type: ignore[arg-type]


def test_random_elite_replays_repertoire_entries(repertoire: Repertoire, cases: tuple[EvalCase, ...]) -> None:
    assert isinstance(RandomElitePolicy(repertoire), GenerativePolicy)
    dep = deploy(RandomElitePolicy(repertoire), cases, n_rollouts=3, seed=4, config=CONFIG, progress=False)
    assert dep.seeded
    finals = dep.poses[:, :, -1, :2].reshape(-1, 2)
    stored = repertoire.poses[:, -1, :2]
    # every rollout ends exactly where some elite ends, whatever its case asked for
    gaps = np.linalg.norm(finals[:, None, :] - stored[None, :, :], axis=-1).min(axis=1)
    np.testing.assert_allclose(gaps, 0.0, atol=1e-9)
    again = deploy(RandomElitePolicy(repertoire), cases, n_rollouts=3, seed=4, config=CONFIG, progress=False)
    np.testing.assert_array_equal(dep.poses, again.poses)  # same seed, same draws
    other = deploy(RandomElitePolicy(repertoire), cases, n_rollouts=3, seed=5, config=CONFIG, progress=False)
    assert not np.array_equal(dep.poses, other.poses)
    a = RandomElitePolicy(repertoire).condition(["a", "b"], np.zeros((2, 2)), seed=3)
    b = RandomElitePolicy(repertoire, 9).condition(["c", "d"], np.ones((2, 2)), seed=3)
    np.testing.assert_array_equal(a.weights[0], b.weights[0])  # the prompt and target are ignored
    with pytest.raises(InputError, match="Repertoire"):
        RandomElitePolicy("nope")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="non-empty"):
        RandomElitePolicy(repertoire.select([]))


def test_baseline_argument_errors(repertoire: Repertoire) -> None:
    with pytest.raises(InputError, match="Repertoire"):
        RetrievalPolicy("nope")  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"shape \(2, 2\)"):
        RetrievalPolicy(repertoire).condition(["a", "b"], np.zeros((3, 2)))
    with pytest.raises(InputError, match="not one string"):
        RandomMLPPolicy().condition("ab", np.zeros((2, 2)))
    with pytest.raises(ConfigError, match="low < high"):
        RandomMLPPolicy(low=1.0, high=0.0)
    a = RandomMLPPolicy().condition(["a"], np.zeros((1, 2)), seed=3)
    b = RandomMLPPolicy(7).condition(["b"], np.ones((1, 2)), seed=3)
    np.testing.assert_array_equal(a.weights[0], b.weights[0])  # the prompt and target are ignored


def test_deployment_copies_writeable_inputs(cases: tuple[EvalCase, ...]) -> None:
    poses = np.zeros((1, 1, 2, 3))
    poses[0, 0, -1, :2] = cases[0].target_bd
    dep = Deployment(cases[:1], np.zeros((1, 1, 2, 5)), np.zeros((1, 1, 2, 2)), poses, diagonal=10.0)
    poses[0, 0, -1, 0] += 5.0  # the caller's array stays theirs
    assert dep.bd_errors[0, 0] == 0.0 and poses.flags.writeable
    with pytest.raises(InputError, match="4-d"):
        Deployment(cases[:1], np.zeros((1, 2, 5)), np.zeros((1, 2, 2)), np.zeros((1, 2, 3)), diagonal=10.0)


def test_prompt_only_cases_are_planned_and_record_the_plans_end(cases: tuple[EvalCase, ...]) -> None:
    from langqd.envs import paper_layout
    from langqd.plan import GroundingError, RulePlanner, route

    layout = paper_layout()
    only = [EvalCase("go to the couch", None, case_id="a"), EvalCase("stop on the green square", None, case_id="b")]
    deployment = deploy(RandomMLPPolicy(0), only, n_rollouts=2, seed=0, progress=False)
    for case, planned in zip(deployment.cases, only, strict=True):
        end = route(RulePlanner().plan(planned.prompt, layout), layout).points[-1]
        np.testing.assert_allclose(case.target, end)  # BD errors are to the plan's end
        assert case.prompt == planned.prompt and case.case_id == planned.case_id
    with pytest.raises(InputError, match="deploy prompt-only cases and targeted cases separately"):
        deploy(RandomMLPPolicy(0), [*only, cases[0]], n_rollouts=1, progress=False)
    with pytest.raises(GroundingError, match="names no place"):
        deploy(RandomMLPPolicy(0), [EvalCase("fly to the moon", None, case_id="m")], progress=False)
    with pytest.raises(InputError, match="has no target"):
        _ = only[0].target


def test_a_huge_n_rollouts_is_refused_with_the_estimated_memory(cases: tuple[EvalCase, ...]) -> None:
    with pytest.raises(ConfigError, match=r"n_rollouts = 1000000000 on 4 case\(s\) of 50 steps .* would need about"):
        deploy(RandomMLPPolicy(0), cases[:4], n_rollouts=10**9, config=CONFIG, progress=False)
