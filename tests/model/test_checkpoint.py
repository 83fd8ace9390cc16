"""Checkpoints: safetensors + JSON round trip, and a clear error for every kind of bad checkpoint."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from langqd.errors import ConfigError, FormatError
from langqd.model import (
    CheckpointMeta,
    LanguageBDTransformer,
    LoadedCheckpoint,
    load_checkpoint,
    save_checkpoint,
)
from langqd.model._checkpoint import load_tensors, save_tensors
from tests.model.test_train import tiny_model_config, tiny_setup


@pytest.fixture(scope="module")
def parts() -> Any:
    train, _, tok, codec = tiny_setup()
    model = LanguageBDTransformer(tiny_model_config(tok), seed=3)
    return model, tok, codec, train


@pytest.fixture
def saved(parts: Any, tmp_path: Path) -> Path:
    model, tok, codec, train = parts
    return save_checkpoint(
        tmp_path / "ckpt", model, tok, codec, extra={"step": 7, "note": "hi"}, normalisation=train.normalisation
    )


def _rewrite_manifest(directory: Path, **changes: Any) -> None:
    path = directory / "checkpoint.json"
    manifest = json.loads(path.read_text())
    manifest.update(changes)
    path.write_text(json.dumps(manifest))


def test_round_trip_restores_model_tokenizer_codec_and_meta(parts: Any, saved: Path) -> None:
    model, tok, codec, train = parts
    loaded = load_checkpoint(saved)
    assert isinstance(loaded, LoadedCheckpoint) and isinstance(loaded.meta, CheckpointMeta)
    back, tok2, codec2, meta = loaded  # unpacks as a tuple
    assert not back.training
    assert back.config == model.config
    for name, value in model.state_dict().items():
        assert torch.equal(back.state_dict()[name], value)
    assert tok2 == tok
    assert all(np.array_equal(a, b) for a, b in zip(codec2.centres_ or (), codec.centres_ or (), strict=True))
    assert meta.extra == {"step": 7, "note": "hi"} and meta.version == 1 and meta.path == saved
    assert meta.normalisation == train.normalisation and meta.model_config == model.config
    batch = train.collate([train[0], train[1]])
    model.eval()
    with torch.no_grad():
        a = model(batch["text_ids"], batch["text_mask"], batch["bd"], batch["observations"], batch["actions"])
        b = back(batch["text_ids"], batch["text_mask"], batch["bd"], batch["observations"], batch["actions"])
    assert all(torch.equal(x, y) for x, y in zip(a.logits, b.logits, strict=True))
    # the same config is accepted explicitly
    assert load_checkpoint(saved, config=model.config).model.config == model.config


def test_files_are_plain_data(saved: Path) -> None:
    assert sorted(p.name for p in saved.iterdir()) == [
        "checkpoint.json",
        "codec.json",
        "model.safetensors",
        "tokenizer.json",
    ]
    manifest = json.loads((saved / "checkpoint.json").read_text())
    assert manifest["format"] == "langqd.checkpoint" and manifest["files"]["weights"]["name"] == "model.safetensors"
    raw = (saved / "model.safetensors").read_bytes()
    header_len = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + header_len])
    assert header["__metadata__"]["format"] == "langqd.checkpoint.weights"
    assert b"\x80\x04" not in raw[:2]  # no pickle protocol marker at the start


def test_another_config_is_a_config_error(parts: Any, saved: Path) -> None:
    _, tok, _, _ = parts
    other = tiny_model_config(tok, n_embd=32)
    with pytest.raises(ConfigError, match=r"n_embd: 16 != 32"):
        load_checkpoint(saved, config=other)


def test_weights_of_another_model_are_a_format_error(parts: Any, saved: Path, tmp_path: Path) -> None:
    _, tok, codec, _ = parts
    other = save_checkpoint(tmp_path / "other", LanguageBDTransformer(tiny_model_config(tok, n_embd=32)), tok, codec)
    shutil.copy(other / "model.safetensors", saved / "model.safetensors")
    with pytest.raises(FormatError, match="checksum"):
        load_checkpoint(saved)
    manifest = json.loads((other / "checkpoint.json").read_text())
    files = json.loads((saved / "checkpoint.json").read_text())["files"]
    files["weights"] = manifest["files"]["weights"]
    _rewrite_manifest(saved, files=files)  # consistent checksum, wrong shapes
    with pytest.raises(FormatError, match="do not fit the model configuration"):
        load_checkpoint(saved)


@pytest.mark.parametrize("name", ["model.safetensors", "tokenizer.json", "codec.json", "checkpoint.json"])
def test_a_missing_file_is_a_format_error(saved: Path, name: str) -> None:
    (saved / name).unlink()
    with pytest.raises(FormatError, match=r"missing|not found|incomplete"):
        load_checkpoint(saved)


def test_missing_directory_is_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not found"):
        load_checkpoint(tmp_path / "nowhere")


def test_truncated_or_corrupted_weights_are_a_format_error(saved: Path) -> None:
    path = saved / "model.safetensors"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="checksum"):
        load_checkpoint(saved)
    # without a checksum, safetensors itself refuses: a clear FormatError, not a library error
    for broken in (data[: len(data) // 2], data[:5], b"not a safetensors file at all"):
        path.write_bytes(broken)
        with pytest.raises(FormatError, match="not a readable safetensors file"):
            load_tensors(path)
    flipped = bytearray(data)
    flipped[-3] ^= 0xFF
    path.write_bytes(bytes(flipped))
    with pytest.raises(FormatError, match="checksum"):
        load_checkpoint(saved)


def test_truncated_or_foreign_manifest_is_a_format_error(saved: Path) -> None:
    path = saved / "checkpoint.json"
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    with pytest.raises(FormatError, match="not valid JSON"):
        load_checkpoint(saved)
    path.write_text(text)
    _rewrite_manifest(saved, format="something.else")
    with pytest.raises(FormatError, match="not a langqd"):
        load_checkpoint(saved)
    _rewrite_manifest(saved, format="langqd.checkpoint", version=99)
    with pytest.raises(FormatError, match="version 99"):
        load_checkpoint(saved)
    _rewrite_manifest(saved, version=1, model_config={"vocab_size": 10, "n_embd": 16, "from_the_future": 1})
    with pytest.raises(FormatError, match="model configuration"):
        load_checkpoint(saved)
    files = json.loads(path.read_text())["files"]
    _rewrite_manifest(saved, files={**files, "codec": {"name": "../elsewhere/codec.json"}})
    with pytest.raises(FormatError, match="files"):
        load_checkpoint(saved)
    _rewrite_manifest(saved, files={})
    with pytest.raises(FormatError, match="files"):
        load_checkpoint(saved)


def test_corrupted_tokenizer_is_a_format_error(saved: Path) -> None:
    (saved / "tokenizer.json").write_text("{}")
    with pytest.raises(FormatError, match="checksum"):
        load_checkpoint(saved)


def test_extra_must_be_json(parts: Any, tmp_path: Path) -> None:
    model, tok, codec, _ = parts
    with pytest.raises(ConfigError, match="JSON"):
        save_checkpoint(tmp_path / "x", model, tok, codec, extra={"bad": object()})


def test_save_tensors_copies_shared_and_strided_tensors(tmp_path: Path) -> None:
    base = torch.arange(12.0).reshape(3, 4)
    sha = save_tensors(tmp_path / "t.safetensors", {"a": base, "b": base, "c": base.t()})
    back = load_tensors(tmp_path / "t.safetensors", sha256=sha)
    assert torch.equal(back["a"], base) and torch.equal(back["c"], base.t())


def test_checkpoints_from_before_the_conditioning_options_load_with_the_papers_choices(parts: Any, saved: Path) -> None:
    # a manifest written before action_inputs / bd_frequencies existed has neither field
    manifest = json.loads((saved / "checkpoint.json").read_text())
    config = {k: v for k, v in manifest["model_config"].items() if k not in ("action_inputs", "bd_frequencies")}
    _rewrite_manifest(saved, model_config=config)
    back = load_checkpoint(saved).model
    assert back.config.action_inputs is True and back.config.bd_frequencies == 0
    assert back.config == parts[0].config


def test_conditioning_options_round_trip(parts: Any, tmp_path: Path) -> None:
    _, tok, codec, train = parts
    config = parts[0].config.model_copy(update={"action_inputs": False, "bd_frequencies": 4})
    model = LanguageBDTransformer(config, seed=1)
    back = load_checkpoint(save_checkpoint(tmp_path / "c", model, tok, codec, normalisation=train.normalisation))
    assert back.model.config.action_inputs is False and back.model.config.bd_frequencies == 4
    assert back.model.bd_embedding.fc1.in_features == 2 * 9


def test_an_unknown_model_class_is_named_with_the_known_ones(saved: Path) -> None:
    from langqd.model import checkpoint_kind

    _rewrite_manifest(saved, model_class="GPT5")
    for read in (load_checkpoint, checkpoint_kind):
        with pytest.raises(FormatError, match=r"unknown model_class 'GPT5'.*'LanguageBDTransformer', 'SteeringModel'"):
            read(saved)


def test_a_checkpoint_recording_huge_episodes_is_refused_with_the_estimated_memory(parts: Any, tmp_path: Path) -> None:
    from langqd.envs import MazeConfig
    from langqd.model import checkpoint_world

    model, tok, codec, _ = parts
    saved = save_checkpoint(tmp_path / "c", model, tok, codec, maze=MazeConfig())
    manifest = json.loads((saved / "checkpoint.json").read_text())
    manifest["maze"]["episode_steps"] = 1e12
    (saved / "checkpoint.json").write_text(json.dumps(manifest))
    with pytest.raises(FormatError, match=r"episode_steps = 1000000000000 would need about [\d.]+ TiB of memory"):
        checkpoint_world(saved)


def test_huge_models_are_refused_before_they_are_built() -> None:
    from langqd.errors import ConfigError
    from langqd.model import SteeringConfig, TransformerConfig
    from langqd.pipeline import TrainStageConfig

    with pytest.raises(ValueError, match=r"a model of hidden = 1000000000 .* would need about [\d.]+ PiB of memory"):
        SteeringConfig(vocab_size=100, hidden=10**9)
    with pytest.raises(ValueError, match=r"a model of n_embd = 10000000 .* would need about"):
        TransformerConfig(vocab_size=100, n_embd=10**7, n_head=1)
    with pytest.raises(ConfigError, match=r"hidden = 1000000000 .* of memory"):
        TrainStageConfig.from_toml({"train": {"model": "steering", "steering": {"hidden": 1e9}}})
    assert SteeringConfig(vocab_size=1500).parameter_estimate() > 3_000_000  # the shipped size passes
