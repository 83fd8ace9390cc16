"""The checkpoints shipped in the package load with one call and drive the maze."""

from __future__ import annotations

import numpy as np
import pytest

from langqd.envs import BatchSimulator, layout_to_json, paper_layout, rollout
from langqd.errors import ConfigError
from langqd.evaluate import EvalCase, deploy
from langqd.model import (
    LoadedCheckpoint,
    LoadedSteering,
    SteeringPolicy,
    TransformerPolicy,
    available_pretrained,
    load_pretrained,
    pretrained_path,
    pretrained_policy,
)


@pytest.mark.parametrize("name", ["paper-maze", "paper-maze-v1"])
def test_the_paper_maze_checkpoints_are_shipped_and_small(name: str) -> None:
    assert name in available_pretrained()
    size = sum(p.stat().st_size for p in pretrained_path(name).iterdir())
    assert size < 10 * 2**20, f"the shipped checkpoint is {size / 2**20:.1f} MiB, over the 10 MiB budget"


def test_paper_maze_is_the_steering_policy_of_the_paper_maze() -> None:
    loaded = load_pretrained("paper-maze")
    assert isinstance(loaded, LoadedSteering)
    model, tokenizer, meta = loaded
    assert not model.training and model.config.vocab_size == tokenizer.vocab_size_
    assert meta.layout_name == paper_layout().name and layout_to_json(meta.layout) == layout_to_json(paper_layout())
    assert "steps" in meta.extra.get("training", {}), "the checkpoint should say how it was trained"
    assert isinstance(pretrained_policy("paper-maze"), SteeringPolicy)


def test_the_earlier_transformer_stays_loadable_as_v1() -> None:
    loaded = load_pretrained("paper-maze-v1")
    assert isinstance(loaded, LoadedCheckpoint)
    model, _tokenizer, codec, meta = loaded
    assert model.config.head_bins == codec.n_bins and meta.normalisation is not None
    policy = TransformerPolicy.from_checkpoint(loaded, sampling="argmax", seed=2)
    assert policy.normalisation == meta.normalisation and policy.model is model
    assert isinstance(pretrained_policy("paper-maze-v1"), TransformerPolicy)


@pytest.mark.parametrize("name", ["paper-maze", "paper-maze-v1"])
def test_the_pretrained_policies_roll_out_reproducibly(name: str) -> None:
    policy = pretrained_policy(name, sampling="sample", seed=3)
    prompts = ["Go to the sofa, then stop near the bed.", "Stop on the blue tile."]
    targets = np.array([[500.0, 100.0], [100.0, 450.0]])
    first = rollout(policy.condition(prompts, targets), BatchSimulator(n=2), steps=30)
    again = rollout(policy.condition(prompts, targets), BatchSimulator(n=2), steps=30)
    assert np.array_equal(first.actions, again.actions)
    assert np.abs(first.actions).max() > 0.1, "a trained policy moves the robot"


def test_the_shipped_policy_goes_where_it_is_told_in_one_rollout() -> None:
    # three targets in three different parts of the maze, the README's prompt style; one
    # rollout each, 4 seeds: most rollouts must end within 5 % of the diagonal (42 units)
    policy = pretrained_policy("paper-maze")
    cases = [
        EvalCase("Go to the sofa, then stop on the blue tile.", [500.0, 100.0], case_id="sofa"),
        EvalCase("Head to the fridge and stop there.", [70.0, 520.0], case_id="fridge"),
        EvalCase("Go past the statue and finish on the orange tile.", [330.0, 290.0], case_id="statue"),
    ]
    errors = np.concatenate([deploy(policy, cases, n_rollouts=1, seed=s, progress=False).bd_errors for s in range(4)])
    assert (errors <= 0.05).mean() >= 0.75, errors.ravel()


def test_an_unknown_name_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="available"):
        load_pretrained("no-such-model")
