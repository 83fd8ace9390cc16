"""Trainer: configuration, schedule, weight-decay groups, validation, records, checkpoints and exact resume."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from pydantic import ValidationError
from torch.utils.data import Dataset

from langqd.envs import BatchSimulator, rollout
from langqd.errors import ConfigError
from langqd.model import (
    DescribedDataset,
    KMeansActionCodec,
    LanguageBDTransformer,
    TextTokenizer,
    TrainConfig,
    Trainer,
    TransformerConfig,
    latest_checkpoint,
    load_checkpoint,
    read_metrics,
)
from langqd.model.training import lr_at, physical_cores, weight_decay_groups
from langqd.qd import Repertoire

STEPS = 12  # trajectory length of the synthetic data


class _ConstantWheels:
    """Each robot keeps its own wheel speeds: arcs of different curvature."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = actions

    def reset(self, n: int) -> None:
        pass

    def act(self, observations: np.ndarray) -> np.ndarray:
        return self.actions


def tiny_repertoire(n: int = 24, steps: int = STEPS, seed: int = 0) -> tuple[Repertoire, dict[int, str]]:
    """n arcs in the paper maze, described by their turning direction."""
    rng = np.random.default_rng(seed)
    wheels = rng.uniform(-4, 4, size=(n, 2)).astype(np.float32)
    rollouts = rollout(_ConstantWheels(wheels), BatchSimulator(n=n), steps=steps)
    repertoire = Repertoire.from_rollouts(
        np.zeros((n, 302)), rollouts, generation=0, novelty=0.0, algorithm="synthetic"
    )
    texts = {i: ("turn left" if wheels[i, 0] < wheels[i, 1] else "turn right") + " and keep going" for i in range(n)}
    return repertoire, texts


def tiny_setup(
    *, window: int | None = None, tokenizer: TextTokenizer | None = None, codec: KMeansActionCodec | None = None
) -> tuple[DescribedDataset, DescribedDataset, TextTokenizer, KMeansActionCodec]:
    """(train, val, tokenizer, codec) on a 24-trajectory synthetic repertoire (18 train, 6 val rows)."""
    repertoire, texts = tiny_repertoire()
    tok = tokenizer if tokenizer is not None else TextTokenizer(vocab_size=40, min_frequency=1).fit(texts.values())
    cod = codec if codec is not None else KMeansActionCodec(n_init=1, seed=0).fit(repertoire.actions.reshape(-1, 2))
    train = DescribedDataset.build(repertoire, texts, tok, cod, rows=np.arange(18), window=window, seed=0)
    val = DescribedDataset.build(repertoire, texts, tok, cod, rows=np.arange(18, 24), window=window, seed=1)
    return train, val, tok, cod


def tiny_model_config(tokenizer: TextTokenizer, *, dropout: float = 0.1, **overrides: Any) -> TransformerConfig:
    values: dict[str, Any] = {
        "vocab_size": tokenizer.vocab_size_,
        "n_embd": 16,
        "n_layer": 1,
        "n_head": 2,
        "max_text": 16,
        "max_steps": STEPS,
        "cls_hidden": 8,
        "offset_hidden": 16,
        "dropout": dropout,
    }
    values.update(overrides)
    return TransformerConfig(**values)


def tiny_train_config(**overrides: Any) -> TrainConfig:
    values: dict[str, Any] = {
        "lr": 3e-3,
        "min_lr": 3e-4,
        "warmup_steps": 3,
        "max_steps": 12,
        "batch_size": 6,
        "eval_every": 4,
        "checkpoint_every": 6,
        "log_every": 2,
        "num_threads": 1,
        "seed": 0,
    }
    values.update(overrides)
    return TrainConfig(**values)


def weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


@pytest.fixture(scope="module")
def data() -> tuple[DescribedDataset, DescribedDataset, TextTokenizer, KMeansActionCodec]:
    return tiny_setup(window=8)


class _Crashing(Dataset[dict[str, torch.Tensor]]):
    """Wraps a dataset and raises after ``limit`` item reads: a crash in the middle of training."""

    def __init__(self, inner: DescribedDataset, limit: int) -> None:
        self.inner = inner
        self.limit = limit
        self.reads = 0
        self.normalisation = inner.normalisation

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        self.reads += 1
        if self.reads > self.limit:
            raise RuntimeError("simulated crash")
        return self.inner[index]

    def set_epoch(self, epoch: int) -> None:
        self.inner.set_epoch(epoch)

    def collate(self, items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        return self.inner.collate(items)


# -- configuration -------------------------------------------------------------------------------------------------
def test_presets_follow_the_spec() -> None:
    paper = TrainConfig.paper()
    assert (paper.lr, paper.warmup_steps, paper.batch_size) == (3e-5, 2000, 30)
    assert paper.betas == (0.9, 0.95) and paper.weight_decay == 0.1 and paper.grad_clip == 1.0
    cpu = TrainConfig.cpu()
    assert (cpu.lr, cpu.warmup_steps, cpu.batch_size) == (1e-3, 100, 30)
    assert TrainConfig.cpu(max_steps=10, warmup_steps=2).max_steps == 10
    assert TrainConfig() == TrainConfig.paper()


def test_config_is_frozen_and_validated() -> None:
    cfg = TrainConfig.cpu()
    with pytest.raises(ValidationError):
        cfg.lr = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="min_lr"):
        TrainConfig(lr=1e-4, min_lr=1e-3)
    with pytest.raises(ValueError, match="warmup_steps"):
        TrainConfig(warmup_steps=10, max_steps=5)
    with pytest.raises(ValueError, match="betas"):
        TrainConfig(betas=(0.9, 1.0))
    with pytest.raises(ValueError):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError):
        TrainConfig(unknown=1)  # type: ignore[call-arg]


def test_lr_warms_up_then_decays_by_cosine() -> None:
    cfg = TrainConfig(lr=1e-3, min_lr=1e-4, warmup_steps=10, max_steps=110)
    lrs = [lr_at(cfg, s) for s in range(111)]
    assert lrs[0] == pytest.approx(1e-4) and lrs[9] == pytest.approx(1e-3)
    assert all(a < b for a, b in itertools.pairwise(lrs[:10]))
    assert lrs[10] == pytest.approx(1e-3)
    assert lrs[60] == pytest.approx(0.5 * (1e-3 + 1e-4))
    assert lrs[110] == pytest.approx(1e-4) and lr_at(cfg, 500) == pytest.approx(1e-4)
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))
    no_warmup = TrainConfig(lr=1e-3, min_lr=0.0, warmup_steps=0, max_steps=10)
    assert lr_at(no_warmup, 0) == pytest.approx(1e-3)


def test_weight_decay_groups_split_matrices_from_the_rest(data: Any) -> None:
    _, _, tok, _ = data
    model = LanguageBDTransformer(tiny_model_config(tok))
    decay, no_decay = weight_decay_groups(model, 0.1)
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    names = dict(model.named_parameters())
    assert sorted(decay["names"] + no_decay["names"]) == sorted(names)
    assert all(names[n].ndim >= 2 for n in decay["names"])
    assert "blocks.0.attn.qkv.weight" in decay["names"] and "offset_head.fc1.weight" in decay["names"]
    for name in ("token_embedding.weight", "timestep_embedding.weight", "blocks.0.ln_1.weight", "offset_head.fc1.bias"):
        assert name in no_decay["names"]
    assert {id(p) for p in decay["params"]} | {id(p) for p in no_decay["params"]} == {id(p) for p in names.values()}


def test_physical_cores_is_positive() -> None:
    assert 1 <= physical_cores() <= (torch.get_num_threads() + 64)


# -- training ------------------------------------------------------------------------------------------------------
def test_fit_trains_validates_and_writes_everything(data: Any, tmp_path: Path) -> None:
    train, val, tok, codec = data
    model = LanguageBDTransformer(tiny_model_config(tok), seed=0)
    threads = torch.get_num_threads()
    cfg = tiny_train_config()
    result = Trainer(cfg).fit(model, train, val, tmp_path, tokenizer=tok, codec=codec, progress=False)
    assert torch.get_num_threads() == threads  # restored
    assert [r.step for r in result.history] == [2, 4, 6, 8, 10, 12]
    assert [r.lr for r in result.history] == [lr_at(cfg, r.step - 1) for r in result.history]  # per optimiser step
    vals = [r.val_loss for r in result.history]
    assert [v is not None for v in vals] == [False, True, False, True, False, True]
    assert result.best_val_loss == min(v for v in vals if v is not None)
    assert all(math.isfinite(r.train_loss) and r.grad_norm > 0 for r in result.history)
    assert result.resumed_from is None and result.replica_max_abs_diff == 0.0
    # best and final checkpoints load back
    best = load_checkpoint(result.checkpoint)
    assert best.meta.extra["kind"] == "best" and best.meta.extra["step"] == result.best_step
    assert best.meta.extra["val_loss"] == result.best_val_loss
    assert best.meta.normalisation == train.normalisation
    final = load_checkpoint(result.last_checkpoint)
    for name, value in model.state_dict().items():
        assert torch.equal(final.model.state_dict()[name], value)
    # resumable checkpoints: the newest keep_checkpoints (2) of steps 6 and 12
    assert latest_checkpoint(tmp_path) == tmp_path / "checkpoints" / "step-00000012"
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["step-00000006", "step-00000012"]
    # the metrics log: a start event, then one line per record
    rows = read_metrics(tmp_path)
    assert rows[0]["event"] == "start" and rows[0]["threads"] == 1 and rows[0]["world_size"] == 1
    assert "token_embedding.weight" in rows[0]["no_decay"]
    assert [r["step"] for r in rows[1:]] == [2, 4, 6, 8, 10, 12]
    assert all(r["elapsed_s"] >= 0 for r in rows[1:])


def test_same_seed_same_weights_other_seed_other_weights(data: Any, tmp_path: Path) -> None:
    train, _, tok, codec = data
    out = []
    for k, seed in enumerate((0, 0, 1)):
        model = LanguageBDTransformer(tiny_model_config(tok), seed=0)
        cfg = tiny_train_config(max_steps=4, seed=seed)
        Trainer(cfg).fit(model, train, None, tmp_path / str(k), tokenizer=tok, codec=codec, progress=False)
        out.append(weights(model))
    assert all(torch.equal(out[0][k], out[1][k]) for k in out[0])
    assert not all(torch.equal(out[0][k], out[2][k]) for k in out[0])


def test_resume_after_a_crash_gives_the_uninterrupted_result(data: Any, tmp_path: Path) -> None:
    """2N steps in one go vs a crash after N + 2 steps, then a resume from the step-N checkpoint."""
    train, val, tok, codec = data
    cfg = tiny_train_config(max_steps=12, checkpoint_every=6)  # dropout 0.1 and random windows: RNG state matters
    reference = LanguageBDTransformer(tiny_model_config(tok), seed=0)
    straight = Trainer(cfg).fit(reference, train, val, tmp_path / "a", tokenizer=tok, codec=codec, progress=False)

    crashing = _Crashing(train, limit=8 * cfg.batch_size)  # dies during step 9, after the step-6 checkpoint
    model = LanguageBDTransformer(tiny_model_config(tok), seed=0)
    with pytest.raises(RuntimeError, match="simulated crash"):
        Trainer(cfg).fit(model, crashing, val, tmp_path / "b", tokenizer=tok, codec=codec, progress=False)
    assert latest_checkpoint(tmp_path / "b") == tmp_path / "b" / "checkpoints" / "step-00000006"

    fresh = LanguageBDTransformer(tiny_model_config(tok), seed=123)  # other initial weights: all come from the file
    resumed = Trainer(cfg).fit(fresh, train, val, tmp_path / "b", tokenizer=tok, codec=codec, progress=False)
    assert resumed.resumed_from == 6
    for name, value in reference.state_dict().items():
        assert torch.equal(fresh.state_dict()[name], value), name
    assert resumed.history == straight.history
    assert resumed.best_val_loss == straight.best_val_loss and resumed.best_step == straight.best_step
    events = [r.get("event") for r in read_metrics(tmp_path / "b")]
    assert events.count("start") == 1 and events.count("resume") == 1
    # a finished run resumes to itself: nothing left to do
    again = Trainer(cfg).fit(fresh, train, val, tmp_path / "b", tokenizer=tok, codec=codec, progress=False)
    assert again.resumed_from == 12 and again.history == straight.history


def test_resume_refuses_changed_settings(data: Any, tmp_path: Path) -> None:
    train, _, tok, codec = data
    cfg = tiny_train_config(max_steps=6, checkpoint_every=6)
    model = LanguageBDTransformer(tiny_model_config(tok))
    Trainer(cfg).fit(model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False)
    with pytest.raises(ConfigError, match="resume=True"):
        Trainer(cfg).fit(model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False, resume=False)
    with pytest.raises(ConfigError, match="lr"):
        Trainer(cfg.model_copy(update={"lr": 1e-2})).fit(
            model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False
        )
    other = LanguageBDTransformer(tiny_model_config(tok, n_embd=32))
    with pytest.raises(ConfigError, match="n_embd"):
        Trainer(cfg).fit(other, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False)
    # settings that do not change the numbers may change
    more_often = cfg.model_copy(update={"eval_every": 1, "log_every": 3})
    assert Trainer(more_often).fit(model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False)


def test_bf16_autocast_trains(data: Any, tmp_path: Path) -> None:
    train, val, tok, codec = data
    model = LanguageBDTransformer(tiny_model_config(tok, dropout=0.0))
    cfg = tiny_train_config(max_steps=4, bf16=True, eval_every=4)
    result = Trainer(cfg).fit(model, train, val, tmp_path, tokenizer=tok, codec=codec, progress=False)
    assert all(math.isfinite(r.train_loss) for r in result.history)
    assert result.best_val_loss == pytest.approx(result.history[-1].val_loss)
    assert all(p.dtype == torch.float32 for p in model.parameters())  # weights stay fp32


def test_grad_clip_off_still_records_the_norm(data: Any, tmp_path: Path) -> None:
    train, _, tok, codec = data
    model = LanguageBDTransformer(tiny_model_config(tok))
    cfg = tiny_train_config(max_steps=2, warmup_steps=1, grad_clip=None)
    result = Trainer(cfg).fit(model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False)
    assert result.history[-1].grad_norm > 0
    assert math.isnan(result.best_val_loss) and result.checkpoint == result.last_checkpoint


def test_dataloader_workers_give_the_same_batches(data: Any, tmp_path: Path) -> None:
    train, _, tok, codec = data
    out = []
    for workers in (0, 1):
        model = LanguageBDTransformer(tiny_model_config(tok, dropout=0.0), seed=0)
        cfg = tiny_train_config(max_steps=3, num_workers=workers)
        Trainer(cfg).fit(model, train, None, tmp_path / str(workers), tokenizer=tok, codec=codec, progress=False)
        out.append(weights(model))
    assert all(torch.equal(out[0][k], out[1][k]) for k in out[0])


def test_too_small_a_dataset_is_a_clear_error(data: Any, tmp_path: Path) -> None:
    train, _, tok, codec = data
    model = LanguageBDTransformer(tiny_model_config(tok))
    with pytest.raises(ConfigError, match="batch_size"):
        Trainer(tiny_train_config(batch_size=100)).fit(
            model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False
        )


def test_codec_or_tokenizer_that_do_not_fit_the_model(data: Any, tmp_path: Path) -> None:
    train, _, tok, codec = data
    model = LanguageBDTransformer(tiny_model_config(tok, head_bins=(2, 2)))
    with pytest.raises(ConfigError, match=r"head_bins=codec\.n_bins"):
        Trainer(tiny_train_config()).fit(model, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False)
    small = LanguageBDTransformer(tiny_model_config(tok, vocab_size=tok.vocab_size_ - 1))
    with pytest.raises(ConfigError, match="vocab_size"):
        Trainer(tiny_train_config()).fit(small, train, None, tmp_path, tokenizer=tok, codec=codec, progress=False)


def test_metrics_reader_skips_a_cut_last_line(tmp_path: Path) -> None:
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"step": 1}) + "\n" + '{"step": 2, "lo', encoding="utf-8")
    assert read_metrics(tmp_path) == [{"step": 1}]
    assert read_metrics(tmp_path / "missing") == []


def test_metrics_lines_are_standard_json_even_with_a_nan_loss(tmp_path: Path) -> None:
    import json as _json
    import math as _math

    from langqd.model._run_dir import append_metrics, read_metrics

    append_metrics(tmp_path, {"step": 1, "loss": _math.nan, "parts": [1.0, _math.inf]})
    line = (tmp_path / "metrics.jsonl").read_text().strip()
    _json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))  # no NaN/Infinity tokens
    assert read_metrics(tmp_path) == [{"step": 1, "loss": None, "parts": [1.0, None]}]
