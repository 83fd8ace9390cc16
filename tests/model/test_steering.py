"""The steering policy: action grid, goal features, network, hindsight dataset, deployment, checkpoints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.envs import (
    BatchSimulator,
    MazeConfig,
    MazeLayout,
    Perturbation,
    dead_reckon,
    generate_maze,
    layout_to_json,
    paper_layout,
    rollout,
)
from langqd.errors import ConfigError, FormatError, InputError
from langqd.model import (
    ActionGrid,
    GoalDataset,
    PromptMemory,
    SteeringConfig,
    SteeringModel,
    SteeringPolicy,
    TextTokenizer,
    checkpoint_kind,
    goal_features,
    load_checkpoint,
    load_policy,
    load_steering_checkpoint,
    save_steering_checkpoint,
)
from langqd.qd import MLPPolicy, Repertoire, genome_size

torch.set_num_threads(2)

PROMPTS = ["go to the fridge", "stay near the starting point", "visit the red tile then stop at the sofa"]
TARGETS = np.array([[66.0, 516.0], [60.0, 450.0], [500.0, 100.0]])


@pytest.fixture(scope="module")
def tokenizer() -> TextTokenizer:
    return TextTokenizer(vocab_size=200, min_frequency=1).fit(PROMPTS * 2)


def small_config(tokenizer: TextTokenizer, **overrides: Any) -> SteeringConfig:
    values: dict[str, Any] = {
        "vocab_size": tokenizer.vocab_size_,
        "max_text": 24,
        "text_embd": 32,
        "text_layers": 1,
        "hidden": 48,
        "n_block": 2,
        "cross_at": (0,),
        "frequencies": 2,
    }
    values.update(overrides)
    return SteeringConfig(**values)


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    genomes = np.random.default_rng(0).uniform(-1, 1, (24, genome_size()))
    runs = rollout(MLPPolicy(genomes), BatchSimulator(n=24), steps=60)
    return Repertoire.from_rollouts(genomes, runs, generation=0, novelty=0.0, algorithm="test")


# -- the action grid ------------------------------------------------------------------------------
@given(st.lists(st.integers(-40, 40), min_size=2, max_size=20).filter(lambda v: len(v) % 2 == 0))
def test_grid_round_trips_every_grid_action(values: list[int]) -> None:
    grid = ActionGrid()
    actions = (np.asarray(values, dtype=np.float32) / 10).reshape(-1, 2)
    idx = grid.encode(actions)
    assert idx.min() >= 0 and idx.max() < grid.size == 81
    assert np.array_equal(grid.decode(idx), actions)


@given(st.floats(-50, 50, allow_nan=False), st.floats(-50, 50, allow_nan=False))
def test_grid_clips_like_the_simulator_and_rounds_to_the_nearest_value(a: float, b: float) -> None:
    grid = ActionGrid()
    decoded = grid.decode(grid.encode(np.array([[a, b]])))[0]
    clipped = np.clip([a, b], -4, 4)
    assert np.all(np.abs(decoded - clipped) <= 0.05 + 1e-6)


def test_grid_refuses_a_limit_that_is_not_a_multiple_of_its_step() -> None:
    with pytest.raises(InputError, match="multiple"):
        ActionGrid(limit=1.0, step=0.3)


# -- configuration and features -------------------------------------------------------------------
def test_config_validates(tokenizer: TextTokenizer) -> None:
    with pytest.raises(ValueError, match="cross_at"):
        small_config(tokenizer, cross_at=(5,))
    with pytest.raises(ValueError, match="divide"):
        small_config(tokenizer, text_embd=30)
    with pytest.raises(ValueError, match="obs_scale"):
        small_config(tokenizer, obs_scale=(100.0, 0.0))
    assert small_config(tokenizer).n_features == 5 + 16 + 16


def test_goal_features_put_the_goal_in_the_robots_frame(tokenizer: TextTokenizer) -> None:
    cfg = small_config(tokenizer)
    obs = torch.zeros(4, 5)
    # heading +x (0), +y (pi/2 i.e. down on screen), and a goal straight ahead or on the left
    poses = torch.tensor([[100.0, 100.0, 0.0], [100.0, 100.0, np.pi / 2], [100.0, 100.0, 0.0], [100.0, 100.0, 0.0]])
    goals = torch.tensor([[160.0, 100.0], [100.0, 160.0], [100.0, 160.0], [100.0, 100.0]])
    left = torch.tensor([300.0, 300.0, 300.0, 0.0])
    f = goal_features(obs, poses, goals, left, cfg)
    assert f.shape == (4, cfg.n_features) and f.dtype == torch.float32
    fwd, side = f[:, 5 + 6], f[:, 5 + 7]
    assert fwd[0] > 0 and abs(side[0]) < 1e-6  # straight ahead
    assert torch.allclose(f[0, 5 + 6 : 5 + 13], f[1, 5 + 6 : 5 + 13], atol=1e-6)  # same relation, rotated frame
    assert side[2] > 0 and abs(fwd[2]) < 1e-6  # +y of a robot heading +x is its positive side
    assert f[3, 5 + 15] == 1.0 and f[0, 5 + 15] == 0.0  # no steps left
    assert torch.isfinite(f).all()


# -- the network ------------------------------------------------------------------------------------
@pytest.mark.parametrize("head", ["autoregressive", "independent"])
def test_the_head_is_a_distribution_over_the_whole_grid(tokenizer: TextTokenizer, head: str) -> None:
    model = SteeringModel(small_config(tokenizer, head=head)).eval()
    ids, mask = tokenizer.encode_batch(PROMPTS[:1])
    prompts = model.encode_text(torch.from_numpy(ids), torch.from_numpy(mask))
    features = torch.randn(1, model.config.n_features)
    h = model.hidden(features, prompts)
    n = model.n_actions
    pairs = torch.cartesian_prod(torch.arange(n), torch.arange(n))
    with torch.no_grad():
        lp = model.log_likelihood(h.expand(len(pairs), -1), pairs)
    assert float(lp.exp().sum()) == pytest.approx(1.0, abs=1e-4)


def test_rows_gather_equals_one_prompt_per_step(tokenizer: TextTokenizer) -> None:
    model = SteeringModel(small_config(tokenizer)).eval()
    ids, mask = tokenizer.encode_batch(PROMPTS)
    prompts = model.encode_text(torch.from_numpy(ids), torch.from_numpy(mask))
    rows = torch.tensor([2, 0, 0, 1, 2])
    features = torch.randn(5, model.config.n_features)
    with torch.no_grad():
        a = model.hidden(features, prompts, rows)
        b = model.hidden(features, PromptMemory(tuple(kv[rows] for kv in prompts.kv), prompts.mask[rows]))
    assert torch.allclose(a, b, atol=1e-6)


def test_padding_does_not_change_a_prompts_encoding(tokenizer: TextTokenizer) -> None:
    model = SteeringModel(small_config(tokenizer)).eval()
    alone = tokenizer.encode_batch(PROMPTS[1:2])
    batch = tokenizer.encode_batch(PROMPTS)  # padded to the longest
    features = torch.randn(1, model.config.n_features)
    with torch.no_grad():
        p1 = model.encode_text(torch.from_numpy(alone[0]), torch.from_numpy(alone[1]))
        p3 = model.encode_text(torch.from_numpy(batch[0]), torch.from_numpy(batch[1]))
        h1 = model.hidden(features, p1)
        h3 = model.hidden(features, p3, torch.tensor([1]))
    assert torch.allclose(h1, h3, atol=1e-5)


def test_sampling_is_seeded_and_argmax_is_deterministic(tokenizer: TextTokenizer) -> None:
    model = SteeringModel(small_config(tokenizer)).eval()
    h = torch.randn(64, model.config.hidden)
    draws = [model.sample(h, generator=torch.Generator().manual_seed(s)) for s in (1, 1, 2)]
    assert torch.equal(draws[0], draws[1]) and not torch.equal(draws[0], draws[2])
    assert torch.equal(model.sample(h, greedy=True), model.sample(h, greedy=True))


def test_text_longer_than_the_budget_is_refused(tokenizer: TextTokenizer) -> None:
    model = SteeringModel(small_config(tokenizer, max_text=4))
    ids, mask = tokenizer.encode_batch(PROMPTS)
    with pytest.raises(InputError, match="max_text"):
        model.encode_text(torch.from_numpy(ids), torch.from_numpy(mask))


# -- the hindsight dataset ----------------------------------------------------------------------------
def test_dataset_batches_are_a_pure_function_of_seed_and_step(repertoire: Repertoire, tokenizer: TextTokenizer) -> None:
    texts = {i: PROMPTS[i % 3] for i in range(len(repertoire))}
    cfg = small_config(tokenizer)
    a = GoalDataset.build(repertoire, texts, tokenizer, cfg, seed=5)
    b = GoalDataset.build(repertoire, texts, tokenizer, cfg, seed=5)
    x, y, z = a.batch(3, 8, 4), b.batch(3, 8, 4), a.batch(4, 8, 4)
    assert len(x) == 32
    assert torch.equal(x.goals, y.goals) and torch.equal(x.actions, y.actions)
    assert not torch.equal(x.goals, z.goals)


def test_final_goals_carry_the_text_and_hindsight_goals_do_not(
    repertoire: Repertoire, tokenizer: TextTokenizer
) -> None:
    texts = {i: PROMPTS[i % 3] for i in range(len(repertoire))}
    ds = GoalDataset.build(repertoire, texts, tokenizer, small_config(tokenizer), relabel=0.5, text_dropout=0.0)
    batch = ds.batch(0, 64, 4)
    relabelled = batch.relabelled.numpy()
    assert 0 < relabelled.mean() < 1
    lengths = batch.text_mask.sum(1).numpy()[batch.rows.numpy()]
    assert np.all(lengths[relabelled] == 2)  # [CLS] [SEP]: the empty prompt
    assert np.all(lengths[~relabelled] > 2)
    final = ds.batch(1, 64, 4, relabel=0.0)
    steps = ds.steps
    # final goals are the trajectories' BDs, with T - t steps left
    bds = repertoire.bds.astype(np.float32)
    assert np.all(np.isin(final.goals.numpy()[:, 0], bds[:, 0]))
    hind = ds.batch(2, 64, 4, relabel=1.0)
    left = hind.steps_left.numpy()
    assert left.min() >= 1 and left.max() <= steps
    assert np.all(final.steps_left.numpy() >= 1)


def test_dataset_poses_are_the_dead_reckoned_ones_and_actions_the_clipped_grid(
    repertoire: Repertoire, tokenizer: TextTokenizer
) -> None:
    texts = {i: PROMPTS[0] for i in range(len(repertoire))}
    ds = GoalDataset.build(repertoire, texts, tokenizer, small_config(tokenizer))
    expected = dead_reckon(repertoire.actions, repertoire.observations).astype(np.float32)
    assert np.array_equal(ds.poses, expected)
    decoded = ActionGrid().decode(ds.actions.astype(np.int64))
    assert np.allclose(decoded, np.clip(repertoire.actions, -4, 4), atol=1e-6)


def test_dataset_refuses_bad_input(repertoire: Repertoire, tokenizer: TextTokenizer) -> None:
    texts = {0: PROMPTS[0], 1: PROMPTS[1]}
    cfg = small_config(tokenizer)
    ds = GoalDataset.build(repertoire, texts, tokenizer, cfg, rows=[0, 1, 2])
    assert ds.n_missing == 1 and len(ds) == 2
    with pytest.raises(InputError, match="rows must lie"):
        GoalDataset.build(repertoire, texts, tokenizer, cfg, rows=[99])
    with pytest.raises(ConfigError, match="relabel"):
        GoalDataset.build(repertoire, texts, tokenizer, cfg, relabel=1.5)
    with pytest.raises(InputError, match="observation channels"):
        GoalDataset.build(repertoire, texts, tokenizer, small_config(tokenizer, obs_scale=(100.0,) * 7 + (1.0, 1.0)))
    with pytest.raises(InputError, match="no trajectory"):
        GoalDataset.build(repertoire, {}, tokenizer, cfg)


# -- deployment ------------------------------------------------------------------------------------
def test_policy_believes_the_true_pose_without_reading_it(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(small_config(tokenizer)), tokenizer, seed=3)
    conditioned = policy.condition(PROMPTS, TARGETS)
    sim = BatchSimulator(n=3)
    obs = sim.reset()
    conditioned.reset(3)
    for _ in range(80):
        action = conditioned.act(obs)
        assert action.shape == (3, 2) and action.dtype == np.float32
        assert np.allclose(np.round(action * 10), action * 10, atol=1e-4)  # on the 0.1 grid
        obs = sim.step(action)
    conditioned.act(obs)  # folds the last move into the estimate
    assert np.allclose(conditioned.estimated_poses, sim.poses)


def test_a_push_leaves_the_policys_belief_behind(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(small_config(tokenizer)), tokenizer, seed=3)
    conditioned = policy.condition(PROMPTS, TARGETS)
    sim = BatchSimulator(config=MazeConfig(perturbation=Perturbation(step=5, distance=20.0)), n=3)
    obs = sim.reset()
    conditioned.reset(3)
    for _ in range(6):
        obs = sim.step(conditioned.act(obs))
    conditioned.act(obs)
    gap = np.linalg.norm(conditioned.estimated_poses[:, :2] - sim.poses[:, :2], axis=1)
    assert np.all(gap > 5.0)


def test_policy_rollouts_are_seeded(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(small_config(tokenizer)), tokenizer)

    def run(seed: int) -> np.ndarray:
        return rollout(policy.condition(PROMPTS, TARGETS, seed=seed), BatchSimulator(n=3), steps=30).actions

    assert np.array_equal(run(1), run(1)) and not np.array_equal(run(1), run(2))
    greedy = SteeringPolicy(policy.model, tokenizer, sampling="argmax")
    a = rollout(greedy.condition(PROMPTS, TARGETS, seed=1), BatchSimulator(n=3), steps=30).actions
    b = rollout(greedy.condition(PROMPTS, TARGETS, seed=2), BatchSimulator(n=3), steps=30).actions
    assert np.array_equal(a, b)


def test_bf16_deployment_is_seeded_and_on_the_grid(tokenizer: TextTokenizer) -> None:
    policy = SteeringPolicy(SteeringModel(small_config(tokenizer)), tokenizer, bf16=True)
    a = rollout(policy.condition(PROMPTS, TARGETS, seed=4), BatchSimulator(n=3), steps=20).actions
    b = rollout(policy.condition(PROMPTS, TARGETS, seed=4), BatchSimulator(n=3), steps=20).actions
    assert np.array_equal(a, b) and np.allclose(np.round(a * 10), a * 10, atol=1e-4)


def test_policy_refuses_bad_input(tokenizer: TextTokenizer) -> None:
    model = SteeringModel(small_config(tokenizer))
    policy = SteeringPolicy(model, tokenizer)
    with pytest.raises(InputError, match="outside the world"):
        policy.condition(PROMPTS[:1], [[700.0, 10.0]])
    with pytest.raises(InputError, match=r"shape \(3, 2\)"):
        policy.condition(PROMPTS, TARGETS[:2])
    with pytest.raises(InputError, match="single str"):
        policy.condition("go", TARGETS[:1])
    conditioned = policy.condition(PROMPTS, TARGETS)
    with pytest.raises(InputError, match="reset"):
        conditioned.act(np.zeros((3, 5)))
    with pytest.raises(InputError, match="3 prompts"):
        conditioned.reset(2)
    with pytest.raises(ConfigError, match="sampling"):
        SteeringPolicy(model, tokenizer, sampling="nucleus")
    with pytest.raises(ConfigError, match="observation channels"):
        SteeringPolicy(model, tokenizer, maze=MazeConfig(laser_angles_deg=(0.0,)))
    with pytest.raises(InputError, match="text budget"):
        SteeringPolicy(SteeringModel(small_config(tokenizer, max_text=4)), tokenizer).condition(PROMPTS, TARGETS)


# -- checkpoints --------------------------------------------------------------------------------------
def test_checkpoint_round_trip_and_dispatch(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    model = SteeringModel(small_config(tokenizer), seed=4)
    save_steering_checkpoint(tmp_path / "ck", model, tokenizer, layout="paper-maze", maze=MazeConfig().model_dump())
    assert checkpoint_kind(tmp_path / "ck") == "steering"
    loaded_model, loaded_tok, meta = load_steering_checkpoint(tmp_path / "ck")
    assert loaded_tok.encode(PROMPTS[2]).tolist() == tokenizer.encode(PROMPTS[2]).tolist()
    assert meta.layout_name == "paper-maze" and meta.layout == paper_layout() and meta.model_config == model.config
    for a, b in zip(model.state_dict().values(), loaded_model.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    policy = load_policy(tmp_path / "ck", seed=2)
    assert isinstance(policy, SteeringPolicy)
    direct = SteeringPolicy(model, tokenizer, seed=2)
    a = rollout(policy.condition(PROMPTS, TARGETS), BatchSimulator(n=3), steps=20).actions
    b = rollout(direct.condition(PROMPTS, TARGETS), BatchSimulator(n=3), steps=20).actions
    assert np.array_equal(a, b)
    with pytest.raises(FormatError, match="load_steering_checkpoint"):
        load_checkpoint(tmp_path / "ck")


def test_bf16_storage_halves_the_weights_and_loads_back_close(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    model = SteeringModel(small_config(tokenizer), seed=1)
    maze = MazeConfig().model_dump()
    save_steering_checkpoint(tmp_path / "f32", model, tokenizer, layout="paper-maze", maze=maze)
    save_steering_checkpoint(
        tmp_path / "bf16", model, tokenizer, layout="paper-maze", maze=maze, weights_dtype="bfloat16"
    )
    big = (tmp_path / "f32" / "model.safetensors").stat().st_size
    small = (tmp_path / "bf16" / "model.safetensors").stat().st_size
    assert small < 0.55 * big
    loaded = load_steering_checkpoint(tmp_path / "bf16").model
    for (name, a), b in zip(model.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert b.dtype == a.dtype and torch.allclose(a, b, rtol=1e-2, atol=1e-2), name
    with pytest.raises(ConfigError, match="weights_dtype"):
        save_steering_checkpoint(tmp_path / "x", model, tokenizer, layout="p", maze=maze, weights_dtype="int8")


def test_a_checkpoint_refuses_another_layout(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    model = SteeringModel(small_config(tokenizer))
    save_steering_checkpoint(tmp_path / "ck", model, tokenizer, layout="paper-maze", maze=MazeConfig().model_dump())
    other = generate_maze(seed=1)
    with pytest.raises(ConfigError, match=r"trained on layout 'paper-maze'.* differs from it \(name, start, walls"):
        load_policy(tmp_path / "ck", layout=other)
    save_steering_checkpoint(tmp_path / "ck2", model, tokenizer, layout=other.name, maze=MazeConfig().model_dump())
    with pytest.raises(ConfigError, match="pass that layout"):
        load_policy(tmp_path / "ck2")
    assert load_policy(tmp_path / "ck2", layout=other).layout is other


def test_a_checkpoint_compares_whole_layouts(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    """A layout of the same name with other walls is refused; without layout= the recorded one is used."""
    model = SteeringModel(small_config(tokenizer))
    other = generate_maze(seed=1)
    save_steering_checkpoint(tmp_path / "ck", model, tokenizer, layout=other, maze=MazeConfig().model_dump())
    assert layout_to_json(load_policy(tmp_path / "ck").layout) == layout_to_json(other)
    twin = MazeLayout(other.name, generate_maze(seed=2).walls, other.start, other.tiles, other.objects)
    with pytest.raises(ConfigError, match="differs from it \\(walls"):
        load_policy(tmp_path / "ck", layout=twin)


def test_a_corrupted_steering_checkpoint_is_refused(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    model = SteeringModel(small_config(tokenizer))
    save_steering_checkpoint(tmp_path / "ck", model, tokenizer, layout="paper-maze", maze={})
    weights = tmp_path / "ck" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(FormatError, match="checksum"):
        load_steering_checkpoint(tmp_path / "ck")


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_models_of_the_same_seed_are_identical(seed: int) -> None:
    tok = TextTokenizer(vocab_size=200, min_frequency=1).fit(PROMPTS * 2)
    cfg = small_config(tok)
    a, b = SteeringModel(cfg, seed=seed), SteeringModel(cfg, seed=seed)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))
