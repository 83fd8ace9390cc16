"""SteeringTrainer: an honest learning test (the TARGET decides where the robot ends), resume, checkpoints.

Data: trajectories in the real paper maze made by a scripted controller with noisy wheels that
steers from the start pose to a random point of the start room and stops there. Every episode
starts from the same pose with the same observation and the prompt is the same for all, so
only the target can tell the trained policy where to go. A small :class:`SteeringModel` trains
for a few hundred CPU steps and then drives to *new* targets; it must end much closer to them
than the same policy sent to somebody else's target.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from langqd.envs import BatchSimulator, Rollouts, rollout, wrap_angle
from langqd.errors import ConfigError, InputError
from langqd.model import (
    GoalDataset,
    SteeringConditioned,
    SteeringConfig,
    SteeringModel,
    SteeringPolicy,
    SteeringTrainConfig,
    SteeringTrainer,
    TextTokenizer,
    load_policy,
    read_metrics,
)
from langqd.model import _steering_train as steering_train
from langqd.model._steering_train import closed_loop_errors
from langqd.qd import Repertoire, genome_size

STEPS = 40
PROMPT = "drive somewhere in the start room"


def scripted(targets: np.ndarray, rng: np.random.Generator) -> Rollouts:
    """Steer each robot to its target point (privileged pose feedback), noisy wheels, on the 0.1 grid."""
    n = len(targets)
    sim = BatchSimulator(n=n)
    obs = sim.reset()
    observations = np.empty((n, STEPS, 5), np.float32)
    actions = np.empty((n, STEPS, 2), np.float32)
    poses = np.empty((n, STEPS, 3))
    for t in range(STEPS):
        pose = sim.poses
        delta = targets - pose[:, :2]
        distance = np.hypot(delta[:, 0], delta[:, 1])
        error = wrap_angle(np.arctan2(delta[:, 1], delta[:, 0]) - pose[:, 2])
        speed = np.clip(distance / 4.0, 0.0, 3.0) * np.clip(1.0 - np.abs(error) / 1.5, 0.0, 1.0)
        turn = np.clip(4.0 * error, -1.5, 1.5)
        wheels = np.stack([speed - turn, speed + turn], axis=1) + rng.normal(0.0, 0.2, (n, 2))
        action = np.round(np.clip(wheels, -4.0, 4.0), 1).astype(np.float32)
        observations[:, t] = obs
        actions[:, t] = action
        obs = sim.step(action)
        poses[:, t] = sim.poses
    return Rollouts(observations, actions, poses)


def room_targets(n: int, rng: np.random.Generator) -> np.ndarray:
    return np.stack([rng.uniform(45, 110, n), rng.uniform(400, 530, n)], axis=1)


@pytest.fixture(scope="module")
def data() -> tuple[Repertoire, TextTokenizer, SteeringConfig]:
    rng = np.random.default_rng(0)
    runs = scripted(room_targets(300, rng), rng)
    repertoire = Repertoire.from_rollouts(
        np.zeros((300, genome_size())), runs, generation=0, novelty=0.0, algorithm="scripted"
    )
    tokenizer = TextTokenizer(vocab_size=100, min_frequency=1).fit([PROMPT] * 3)
    config = SteeringConfig(
        vocab_size=tokenizer.vocab_size_,
        max_text=16,
        text_embd=32,
        text_layers=1,
        hidden=96,
        n_block=2,
        cross_at=(0,),
        frequencies=3,
        horizon=STEPS,
    )
    return repertoire, tokenizer, config


def _fit(
    data: tuple[Repertoire, TextTokenizer, SteeringConfig], out: Path, **train: object
) -> tuple[SteeringModel, GoalDataset]:
    repertoire, tokenizer, config = data
    texts = {i: PROMPT for i in range(len(repertoire))}
    dataset = GoalDataset.build(repertoire, texts, tokenizer, config, rows=range(250), relabel=0.5, seed=1)
    val = GoalDataset.build(repertoire, texts, tokenizer, config, rows=range(250, 300), seed=2)
    settings: dict[str, object] = {
        "max_steps": 400,
        "warmup_steps": 20,
        "lr": 3e-3,
        "min_lr": 1e-4,
        "n_traj": 32,
        "steps_per_traj": 8,
        "eval_every": 200,
        "val_cases": 50,
        "checkpoint_every": 200,
        "num_threads": 2,
    }
    settings.update(train)
    model = SteeringModel(config, seed=0)
    SteeringTrainer(SteeringTrainConfig(**settings)).fit(model, dataset, val, out, tokenizer=tokenizer, progress=False)
    return model, val


def _reached(policy: SteeringPolicy, val: GoalDataset, goals: np.ndarray) -> np.ndarray:
    """Final positions of one rollout per validation prompt, each told to go to ``goals[i]``."""
    n = len(val)
    ids = val.text_ids[:, : int(val.text_lengths.max())]
    mask = np.arange(ids.shape[1])[None, :] < val.text_lengths[:, None]
    conditioned = SteeringConditioned(policy, ids, mask, goals, 0)
    return rollout(conditioned, BatchSimulator(n=n), steps=STEPS).poses[:, -1, :2]


def test_the_target_decides_where_the_trained_policy_ends(
    data: tuple[Repertoire, TextTokenizer, SteeringConfig], tmp_path: Path
) -> None:
    model, val = _fit(data, tmp_path / "run")
    _, tokenizer, _ = data
    policy = SteeringPolicy(model, tokenizer, seed=0)
    own = val.positions[val.example_rows, -1].astype(np.float64)
    other = own[np.roll(np.arange(len(own)), 7)]
    assert np.median(np.linalg.norm(own - other, axis=1)) > 30  # the targets are far apart
    asked = np.linalg.norm(_reached(policy, val, own) - own, axis=1)
    misled = np.linalg.norm(_reached(policy, val, other) - own, axis=1)
    assert np.median(asked) < 15.0  # world units, on targets it never saw
    assert np.median(asked) < 0.4 * np.median(misled)  # a policy ignoring its target would score the same
    errors = closed_loop_errors(policy, val, np.arange(len(val)))
    assert np.allclose(errors, asked / 848.528137423857)
    metrics = [r for r in read_metrics(tmp_path / "run") if "val_mean_error" in r]
    assert [r["step"] for r in metrics] == [200, 400]
    assert isinstance(load_policy(tmp_path / "run" / "best"), SteeringPolicy)


def test_resumed_training_ends_with_the_same_weights(
    data: tuple[Repertoire, TextTokenizer, SteeringConfig], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    quick = {"max_steps": 6, "checkpoint_every": 3, "eval_every": 3, "val_cases": 4, "warmup_steps": 2}
    straight, _ = _fit(data, tmp_path / "a", **quick)
    real = steering_train._batch_loss
    calls = {"n": 0}

    def crash_at_step_5(*args: object, **kwargs: object) -> torch.Tensor:
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt("killed")
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(steering_train, "_batch_loss", crash_at_step_5)
    with pytest.raises(KeyboardInterrupt):
        _fit(data, tmp_path / "b", **quick)
    monkeypatch.setattr(steering_train, "_batch_loss", real)
    resumed, _ = _fit(data, tmp_path / "b", **quick)  # continues from the step-3 checkpoint
    for (name, a), b in zip(straight.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    events = [r.get("event") for r in read_metrics(tmp_path / "b") if "event" in r]
    assert events == ["start", "resume"]


def test_resume_refuses_changed_settings(
    data: tuple[Repertoire, TextTokenizer, SteeringConfig], tmp_path: Path
) -> None:
    quick = {"max_steps": 3, "checkpoint_every": 3, "eval_every": 3, "val_cases": 4, "warmup_steps": 1}
    _fit(data, tmp_path / "c", **quick)
    with pytest.raises(ConfigError, match="lr"):
        _fit(data, tmp_path / "c", **{**quick, "max_steps": 6, "lr": 1e-2})


def test_shards_of_a_batch_are_the_batch(data: tuple[Repertoire, TextTokenizer, SteeringConfig]) -> None:
    """``shard=(r, n)``: slots r, r + n, ... of the one-process batch, every draw (goal noise too) included."""
    repertoire, tokenizer, config = data
    texts = {i: PROMPT for i in range(len(repertoire))}
    dataset = GoalDataset.build(
        repertoire, texts, tokenizer, config, rows=range(250), relabel=0.5, text_dropout=0.3, goal_noise=2.0, seed=1
    )
    whole = dataset.batch(7, 12, 3)
    for rank in range(3):
        part = dataset.batch(7, 12, 3, shard=(rank, 3))
        keep = np.arange(rank, 12, 3)
        steps = (keep[:, None] * 3 + np.arange(3)).reshape(-1)
        for name in ("observations", "poses", "goals", "steps_left", "actions", "relabelled"):
            assert torch.equal(getattr(part, name), getattr(whole, name)[steps]), name
        width = part.text_ids.shape[1]
        assert torch.equal(part.text_ids, whole.text_ids[keep, :width])
        assert torch.equal(part.text_mask, whole.text_mask[keep, :width]) and not whole.text_mask[keep, width:].any()
        assert torch.equal(part.rows, torch.arange(4).repeat_interleave(3))
    with pytest.raises(InputError, match="evenly"):
        dataset.batch(0, 10, 2, shard=(0, 3))
    with pytest.raises(InputError, match="rank"):
        dataset.batch(0, 12, 2, shard=(3, 3))


def test_train_config_validates() -> None:
    with pytest.raises(ValueError, match="min_lr"):
        SteeringTrainConfig(lr=1e-4, min_lr=1e-3)
    with pytest.raises(ValueError, match="warmup_steps"):
        SteeringTrainConfig(max_steps=10, warmup_steps=20)
