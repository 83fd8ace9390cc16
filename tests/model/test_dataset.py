from __future__ import annotations

import logging
from typing import Literal

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from langqd.envs import MazeConfig
from langqd.errors import ConfigError, InputError
from langqd.llm import Description
from langqd.model import (
    NORMALISATION,
    DescribedDataset,
    KMeansActionCodec,
    Normalisation,
    TextTokenizer,
    TrainingExample,
    collate,
    denormalise_bd,
    normalise_bd,
    normalise_obs,
)
from langqd.qd import Repertoire, split_rows
from langqd.qd._split import split  # deprecated as langqd.qd.split

N, T = 5, 8
LAYERS = (5, 2)  # 12 genes: a tiny MLP keeps the hand-made repertoire small


def _repertoire() -> Repertoire:
    rng = np.random.default_rng(0)
    obs = np.zeros((N, T, 5), dtype=np.float32)
    obs[:, :, :3] = 50.0  # lasers half way to their range
    obs[:, :, 3] = 1.0  # left bumper pressed
    obs[0, 0, :3] = [100.0, 25.0, 0.0]
    poses = np.zeros((N, T, 3))
    poses[:, :, :2] = rng.uniform(0, 600, size=(N, T, 2))
    poses[0, -1, :2] = [300.0, 150.0]
    actions = np.round(rng.uniform(-4, 4, size=(N, T, 2)), 1).astype(np.float32)
    return Repertoire(
        genomes=rng.uniform(-1, 1, size=(N, 12)),
        observations=obs,
        actions=actions,
        poses=poses,
        generation=np.zeros(N, dtype=np.int64),
        novelty=np.ones(N),
        layer_sizes=LAYERS,
        algorithm="test",
        config_json="{}",
        seed=0,
        layout_name="paper",
    )


def _description(
    index: int, text: str, style: Literal["request", "instruction", "narrative"] = "request"
) -> Description:
    return Description(
        trajectory_index=index,
        style=style,
        text=text,
        backend="t",
        model="m",
        prompt_hash="h",
        seed=0,
    )


REP = _repertoire()
TEXTS = {0: "go to the sofa", 2: "go to the fridge then the red tile", 3: "reach <DESCRIPTOR>"}
TOKENIZER = TextTokenizer(vocab_size=200, min_frequency=1).fit(list(TEXTS.values()))
CODEC = KMeansActionCodec(seed=0).fit(REP.actions.reshape(-1, 2))


def test_normalisation_constants_and_helpers() -> None:
    assert NORMALISATION.obs_scale == (100.0, 100.0, 100.0, 1.0, 1.0)
    assert NORMALISATION.bd_low == (0.0, 0.0) and NORMALISATION.bd_high == (600.0, 600.0)
    np.testing.assert_allclose(normalise_obs([[100.0, 50.0, 0.0, 1.0, 0.0]]), [[1.0, 0.5, 0.0, 1.0, 0.0]])
    np.testing.assert_allclose(normalise_bd([300.0, 600.0]), [0.5, 1.0])
    bds = np.array([[12.5, 590.0], [0.0, 600.0]])
    np.testing.assert_allclose(denormalise_bd(normalise_bd(bds)), bds, atol=1e-4)
    custom = Normalisation.from_env(config=MazeConfig(laser_range=50.0))
    assert custom.obs_scale[:3] == (50.0, 50.0, 50.0)
    assert Normalisation.from_json(custom.to_json()) == custom
    with pytest.raises(InputError, match=r"shape \(\.\.\., 5\)"):
        normalise_obs(np.zeros((2, 4)))
    with pytest.raises(ConfigError, match="high > low"):
        Normalisation((1.0,), (0.0, 0.0), (0.0, 1.0))


def test_build_shapes_values_and_missing_count(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="langqd.model._dataset"):
        ds = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC)
    assert len(ds) == 3 and ds.n_trajectories == 3 and ds.n_missing == 2 and ds.n_truncated == 0
    assert any("no description" in r.getMessage() for r in caplog.records)
    item = ds[0]
    assert set(item) == {"text_ids", "bd", "observations", "actions", "action_ids", "offsets", "t0", "trajectory_index"}
    assert item["observations"].shape == (T, 5) and item["observations"].dtype == torch.float32
    assert item["actions"].shape == (T, 2) and item["action_ids"].shape == (T, 2)
    assert item["action_ids"].dtype == torch.int64 and item["offsets"].dtype == torch.float32
    assert item["text_ids"].tolist() == TOKENIZER.encode(TEXTS[0]).tolist()
    np.testing.assert_allclose(item["bd"], [0.5, 0.25])
    np.testing.assert_allclose(item["observations"][0], [1.0, 0.25, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(item["observations"][1], [0.5, 0.5, 0.5, 1.0, 0.0])
    np.testing.assert_array_equal(item["actions"], REP.actions[0])
    np.testing.assert_allclose(
        CODEC.decode(item["action_ids"].numpy(), item["offsets"].numpy()), REP.actions[0], atol=1e-6
    )
    assert int(item["t0"]) == 0
    assert [int(ds[i]["trajectory_index"]) for i in range(3)] == [0, 2, 3]
    ex = ds.example(1)
    assert isinstance(ex, TrainingExample) and ex.trajectory_index == 2 and ex.style == ""
    assert not ex.observations.flags.writeable
    assert "TrainingExample(trajectory_index=2" in repr(ex)


def test_descriptions_records_with_paraphrases_and_rows() -> None:
    descs = [
        _description(3, "reach <DESCRIPTOR>", "instruction"),
        _description(1, "go to the sofa"),
        _description(1, "go to the red tile", "narrative"),
    ]
    ds = DescribedDataset.build(REP, descs, TOKENIZER, CODEC)
    assert len(ds) == 3 and ds.n_trajectories == 2 and ds.n_missing == 3
    assert [ds.example(i).style for i in range(3)] == ["request", "narrative", "instruction"]
    np.testing.assert_array_equal(ds[0]["observations"], ds[1]["observations"])  # one trajectory, two texts
    part = DescribedDataset.build(REP, descs, TOKENIZER, CODEC, rows=[1, 2])
    assert len(part) == 2 and part.n_missing == 1
    with pytest.raises(InputError, match="refers to trajectory 7"):
        DescribedDataset.build(REP, {7: "go"}, TOKENIZER, CODEC)
    with pytest.raises(InputError, match="duplicates"):
        DescribedDataset.build(REP, descs, TOKENIZER, CODEC, rows=[1, 1])


def test_collate_pads_text_and_masks() -> None:
    ds = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC)
    items = [ds[i] for i in range(3)]
    lengths = [len(TOKENIZER.encode(TEXTS[k])) for k in (0, 2, 3)]
    batch = ds.collate(items)
    assert batch["text_ids"].shape == (3, max(lengths)) and batch["text_mask"].dtype == torch.bool
    assert batch["text_mask"].sum(1).tolist() == lengths
    assert (batch["text_ids"][~batch["text_mask"]] == TOKENIZER.pad_id).all()
    assert batch["observations"].shape == (3, T, 5) and batch["t0"].shape == (3,)
    assert collate(items, pad_to=20)["text_ids"].shape == (3, 20)
    with pytest.raises(InputError, match="pad_to"):
        collate(items, pad_to=2)
    with pytest.raises(InputError, match="at least one"):
        collate([])
    loaded = next(iter(DataLoader(ds, batch_size=2, collate_fn=ds.collate)))
    assert loaded["text_ids"].shape[0] == 2


def test_windows_are_seeded_and_absolute() -> None:
    a = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=3, seed=5)
    b = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=3, seed=5)
    starts = [a.window_start(i) for i in range(len(a))]
    assert starts == [b.window_start(i) for i in range(len(b))]
    for i, t0 in enumerate(starts):
        item = a[i]
        assert int(item["t0"]) == t0 and 0 <= t0 <= T - 3
        row = int(item["trajectory_index"])
        np.testing.assert_array_equal(item["actions"], REP.actions[row, t0 : t0 + 3])
    epochs = set()
    for epoch in range(6):
        a.set_epoch(epoch)
        epochs.add(tuple(a.window_start(i) for i in range(len(a))))
    assert len(epochs) > 1  # new crops every epoch
    assert DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=T).window_start(0) == 0
    with pytest.raises(ConfigError, match="window"):
        DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=T + 1)


def test_start_fraction_makes_crops_begin_at_the_episode_start() -> None:
    always = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=3, seed=5, start_fraction=1.0)
    assert all(always.window_start(i) == 0 for i in range(len(always)))
    assert int(always[0]["t0"]) == 0
    half = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=2, seed=5, start_fraction=0.5)
    starts = []
    for epoch in range(40):
        half.set_epoch(epoch)
        starts += [half.window_start(i) for i in range(len(half))]
    at_zero = np.mean(np.asarray(starts) == 0)
    uniform = 1 / (T - 2 + 1)  # chance of t0 = 0 without it
    assert 0.5 + 0.5 * uniform - 0.15 < at_zero < 0.5 + 0.5 * uniform + 0.15
    assert len(set(starts)) > 1  # the other half still starts anywhere
    plain = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=3, seed=5)
    zero = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=3, seed=5, start_fraction=0.0)
    assert [plain.window_start(i) for i in range(len(plain))] == [zero.window_start(i) for i in range(len(zero))]
    for bad in (-0.1, 1.5, True):
        with pytest.raises(ConfigError, match="start_fraction"):
            DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, window=3, start_fraction=bad)


def test_build_is_deterministic() -> None:
    a = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC)
    b = DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC)
    for i in range(len(a)):
        for key, value in a[i].items():
            assert torch.equal(value, b[i][key]), key


def test_split_rows_matches_qd_split() -> None:
    train, val, test = split_rows(N, (0.6, 0.2, 0.2), seed=3)
    assert sorted(np.concatenate([train, val, test]).tolist()) == list(range(N))
    for rows, part in zip((train, val, test), split(REP, (0.6, 0.2, 0.2), seed=3), strict=True):
        np.testing.assert_array_equal(REP.genomes[rows], part.genomes)
    assert [p.size for p in split_rows(10, (5, 3, 2), seed=0)] == [5, 3, 2]
    with pytest.raises(ConfigError, match="sum to 1"):
        split_rows(10, (0.5, 0.5, 0.5), seed=0)


def test_build_rejects_unfitted_parts() -> None:
    with pytest.raises(InputError, match="fitted TextTokenizer"):
        DescribedDataset.build(REP, TEXTS, TextTokenizer(), CODEC)
    with pytest.raises(InputError, match="fitted KMeansActionCodec"):
        DescribedDataset.build(REP, TEXTS, TOKENIZER, KMeansActionCodec())
    with pytest.raises(InputError, match="observation channels"):
        DescribedDataset.build(REP, TEXTS, TOKENIZER, CODEC, config=MazeConfig(laser_angles_deg=(0.0,)))
    with pytest.raises(InputError, match=r"expected langqd\.llm\.Description"):
        DescribedDataset.build(REP, ["go"], TOKENIZER, CODEC)  # type: ignore[list-item]


def test_truncated_texts_are_counted() -> None:
    short = TextTokenizer(vocab_size=200, min_frequency=1, max_length=4, overflow="truncate").fit(TEXTS.values())
    ds = DescribedDataset.build(REP, TEXTS, short, CODEC)
    assert ds.n_truncated == 2 and "truncated=2" in repr(ds)
    strict = TextTokenizer(vocab_size=200, min_frequency=1, max_length=4).fit(TEXTS.values())
    with pytest.raises(InputError, match="max_length is 4"):
        DescribedDataset.build(REP, TEXTS, strict, CODEC)
