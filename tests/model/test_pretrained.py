"""The checkpoint shipped in the package loads with one call and drives the maze."""

from __future__ import annotations

import numpy as np
import pytest

from langqd.envs import BatchSimulator, rollout
from langqd.errors import ConfigError
from langqd.model import available_pretrained, load_pretrained, pretrained_path, pretrained_policy


def test_the_paper_maze_checkpoint_is_shipped_and_small() -> None:
    assert "paper-maze" in available_pretrained()
    size = sum(p.stat().st_size for p in pretrained_path("paper-maze").iterdir())
    assert size < 10 * 2**20, f"the shipped checkpoint is {size / 2**20:.1f} MiB, over the 10 MiB budget"


def test_load_pretrained_gives_a_model_its_tokenizer_and_codec() -> None:
    model, tokenizer, codec, meta = load_pretrained("paper-maze")
    assert not model.training
    assert model.config.vocab_size == tokenizer.vocab_size_
    assert model.config.head_bins == codec.n_bins
    assert meta.normalisation is not None
    assert "steps" in meta.extra.get("training", {}), "the checkpoint should say how it was trained"


def test_the_pretrained_policy_rolls_out_reproducibly() -> None:
    policy = pretrained_policy("paper-maze", sampling="sample", seed=3)
    prompts = ["Go to the sofa, then stop near the bed.", "Stop on the blue tile."]
    targets = np.array([[500.0, 100.0], [100.0, 450.0]])
    first = rollout(policy.condition(prompts, targets), BatchSimulator(n=2), steps=30)
    again = rollout(policy.condition(prompts, targets), BatchSimulator(n=2), steps=30)
    assert np.array_equal(first.actions, again.actions)
    assert np.abs(first.actions).max() > 0.1, "a trained policy moves the robot"


def test_an_unknown_name_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="available"):
        load_pretrained("no-such-model")


def test_from_checkpoint_uses_the_input_scaling_the_checkpoint_was_trained_with() -> None:
    from langqd.model import TransformerPolicy

    loaded = load_pretrained("paper-maze")
    policy = TransformerPolicy.from_checkpoint(loaded, sampling="argmax", seed=2)
    assert policy.normalisation == loaded.meta.normalisation
    assert policy.sampling == "argmax" and policy.model is loaded.model
