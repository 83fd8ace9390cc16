"""Model checkpoints as plain data: safetensors weights, JSON config, tokenizer and codec beside them.

A checkpoint is a **directory**; :func:`save_checkpoint` writes, in this order,

* ``model.safetensors``: every tensor of the model's ``state_dict`` (no pickle);
* ``tokenizer.json`` and ``codec.json``: the text tokenizer and the action codec, in their own formats;
* ``checkpoint.json`` last: format name and version, the model configuration, the SHA-256 of each
  file above and the caller's ``extra`` JSON (the trainer stores its step and metrics there).

Each file is written atomically and ``checkpoint.json`` only once the others are complete, so a
crash leaves either a loadable checkpoint or one that :func:`load_checkpoint` refuses with a
:class:`~langqd.errors.FormatError` (never a half-loaded model). The checksums turn a truncated or
overwritten weights file into the same clear error. The steering model's checkpoints (the same
files, without the codec) are written and read by :mod:`langqd.model._steering_checkpoint`.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

import torch
from pydantic import ValidationError
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from langqd import __version__
from langqd._core._io import atomic_write_bytes, atomic_write_json, read_versioned_json
from langqd.envs import MazeConfig, MazeLayout, layout_from_json, layout_or_paper, layout_to_json
from langqd.errors import ConfigError, FormatError, LangQDError
from langqd.model._action_codec import KMeansActionCodec
from langqd.model._configs import TransformerConfig
from langqd.model._normalisation import Normalisation
from langqd.model._tokenizer import TextTokenizer
from langqd.model._transformer import LanguageBDTransformer

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointMeta",
    "LoadedCheckpoint",
    "checkpoint_kind",
    "checkpoint_world",
    "load_checkpoint",
    "load_tensors",
    "save_checkpoint",
    "save_tensors",
]

#: Format name and version of ``checkpoint.json``.
CHECKPOINT_FORMAT = "langqd.checkpoint"
CHECKPOINT_VERSION = 1

MANIFEST = "checkpoint.json"
WEIGHTS = "model.safetensors"
TOKENIZER = "tokenizer.json"
CODEC = "codec.json"
#: ``model_class`` of a :class:`~langqd.model.SteeringModel` checkpoint (no codec: its head is the action grid).
STEERING_CLASS = "SteeringModel"
#: ``model_class`` of a :class:`~langqd.model.LanguageBDTransformer` checkpoint.
TRANSFORMER_CLASS = "LanguageBDTransformer"
#: Every ``model_class`` a checkpoint may name.
MODEL_CLASSES: tuple[str, ...] = (TRANSFORMER_CLASS, STEERING_CLASS)


@dataclass(frozen=True, slots=True)
class CheckpointMeta:
    """What ``checkpoint.json`` says besides the files: where, versions, model config, input scaling, ``extra``.

    ``normalisation`` is the input scaling the model was trained with (pass it to
    :class:`~langqd.model.TransformerPolicy`); None when the checkpoint was saved without one.
    ``layout`` is the maze it was trained on (a checkpoint saved without one: the paper's) and
    ``maze`` its :class:`~langqd.envs.MazeConfig` as JSON (empty when not recorded).
    """

    path: Path
    version: int
    langqd_version: str
    model_config: TransformerConfig
    normalisation: Normalisation | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    layout: MazeLayout = field(default_factory=lambda: layout_or_paper(None))
    maze: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))
        object.__setattr__(self, "maze", MappingProxyType(dict(self.maze)))


class LoadedCheckpoint(NamedTuple):
    """The result of :func:`load_checkpoint`; unpacks as ``model, tokenizer, codec, meta``."""

    model: LanguageBDTransformer
    tokenizer: TextTokenizer
    codec: KMeansActionCodec
    meta: CheckpointMeta


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def save_tensors(
    path: str | os.PathLike[str], tensors: Mapping[str, torch.Tensor], *, metadata: Mapping[str, str] | None = None
) -> str:
    """Write ``tensors`` as one safetensors file, atomically; returns the file's SHA-256.

    Tensors are detached, copied to the CPU and made contiguous first, so tied or strided
    tensors are stored as plain copies (safetensors refuses shared memory).
    """
    plain = {name: t.detach().to("cpu").clone().contiguous() for name, t in tensors.items()}
    data = st_save(plain, metadata=dict(metadata) if metadata else None)
    atomic_write_bytes(path, data)
    return sha256_hex(data)


def load_tensors(
    path: str | os.PathLike[str], *, sha256: str | None = None, what: str = "tensor file"
) -> dict[str, torch.Tensor]:
    """Read a safetensors file; a missing, truncated, corrupted or foreign file raises :class:`FormatError`.

    With ``sha256``, the bytes must also match that checksum (as recorded by :func:`save_tensors`).
    """
    source = Path(path)
    if not source.is_file():
        raise FormatError(f"{what} not found: {source}; the checkpoint is incomplete, copy the whole directory")
    data = source.read_bytes()
    if sha256 is not None and sha256_hex(data) != sha256:
        raise FormatError(
            f"{what} {source} does not match the checksum recorded beside it (truncated or overwritten); "
            "restore the file from a good copy of the checkpoint or use an earlier checkpoint"
        )
    try:
        return dict(st_load(data))
    except (SafetensorError, ValueError, RuntimeError, OSError) as exc:
        raise FormatError(f"{what} {source} is not a readable safetensors file (truncated or foreign?): {exc}") from exc


def save_checkpoint(
    directory: str | os.PathLike[str],
    model: LanguageBDTransformer,
    tokenizer: TextTokenizer,
    codec: KMeansActionCodec,
    *,
    extra: Mapping[str, Any] | None = None,
    normalisation: Normalisation | None = None,
    layout: MazeLayout | None = None,
    maze: MazeConfig | None = None,
) -> Path:
    """Write a loadable checkpoint of ``model`` with its tokenizer and codec into ``directory``.

    ``extra`` is any JSON-serialisable mapping (stored verbatim in ``checkpoint.json``);
    ``normalisation`` the input scaling of the training data (``dataset.normalisation``), which
    the policy must repeat; ``layout`` and ``maze`` the maze of the training data, recorded
    whole (:func:`~langqd.envs.layout_to_json`; None: not recorded, read back as the paper's
    maze) so that ``langqd generate`` deploys the model where it was trained.
    Returns the directory. Existing files of an earlier checkpoint in the same directory are
    replaced file by file; ``checkpoint.json`` is replaced last.
    """
    out = Path(directory)
    payload = dict(extra or {})
    try:
        json.dumps(payload, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"checkpoint extra must be JSON-serialisable (str keys, plain values): {exc}") from exc
    out.mkdir(parents=True, exist_ok=True)
    weights_sha = save_tensors(out / WEIGHTS, model.state_dict(), metadata={"format": f"{CHECKPOINT_FORMAT}.weights"})
    tokenizer.save(out / TOKENIZER)
    codec.save(out / CODEC)
    manifest = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "langqd_version": __version__,
        "model_class": type(model).__name__,
        "model_config": model.config.model_dump(mode="json"),
        "normalisation": None if normalisation is None else normalisation.to_json(),
        "layout": None if layout is None else layout_to_json(layout),
        "maze": None if maze is None else maze.model_dump(mode="json"),
        "files": {
            "weights": {"name": WEIGHTS, "sha256": weights_sha},
            "tokenizer": {"name": TOKENIZER, "sha256": sha256_hex((out / TOKENIZER).read_bytes())},
            "codec": {"name": CODEC, "sha256": sha256_hex((out / CODEC).read_bytes())},
        },
        "extra": payload,
    }
    atomic_write_json(out / MANIFEST, manifest)
    return out


def read_manifest(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check ``checkpoint.json`` of ``directory`` (header, files table); internal helper."""
    source = Path(directory)
    if not source.is_dir():
        raise FormatError(f"checkpoint directory not found: {source}; pass the directory save_checkpoint wrote")
    manifest = read_versioned_json(
        source / MANIFEST, kind=CHECKPOINT_FORMAT, versions=(CHECKPOINT_VERSION,), what="checkpoint manifest"
    )
    model_class = manifest.get("model_class", TRANSFORMER_CLASS)  # checkpoints of the first format name none
    if model_class not in MODEL_CLASSES:
        raise FormatError(
            f"{source / MANIFEST} names an unknown model_class {model_class!r}; this langqd loads "
            f"{', '.join(repr(c) for c in MODEL_CLASSES)} (a checkpoint of another program or a newer langqd?)"
        )
    files = manifest.get("files")
    needed = (
        ("weights", "tokenizer") if manifest.get("model_class") == STEERING_CLASS else ("weights", "tokenizer", "codec")
    )
    if not isinstance(files, dict) or not all(
        isinstance(files.get(k), dict)
        and isinstance(files[k].get("name"), str)
        and Path(files[k]["name"]).name == files[k]["name"]  # a plain file name, never a path elsewhere
        for k in needed
    ):
        raise FormatError(f"{source / MANIFEST} lacks its 'files' table; re-save the checkpoint")
    if not isinstance(manifest.get("model_config"), dict):
        raise FormatError(f"{source / MANIFEST} lacks the model configuration; re-save the checkpoint")
    return manifest


def checked_file(directory: Path, entry: Mapping[str, Any], what: str) -> Path:
    path = directory / str(entry["name"])
    if not path.is_file():
        raise FormatError(f"{what} {path} is missing; the checkpoint is incomplete, copy the whole directory")
    expected = entry.get("sha256")
    if isinstance(expected, str) and sha256_hex(path.read_bytes()) != expected:
        raise FormatError(f"{what} {path} does not match the checksum in {MANIFEST} (corrupted or replaced)")
    return path


def model_config_of(directory: str | os.PathLike[str]) -> TransformerConfig:
    """The model configuration a checkpoint was saved with (without reading its weights)."""
    manifest = read_manifest(directory)
    return _parse_config(manifest["model_config"], Path(directory))


def _parse_config(raw: Mapping[str, Any], source: Path) -> TransformerConfig:
    try:
        return TransformerConfig.model_validate(dict(raw))
    except ValidationError as exc:
        raise FormatError(
            f"{source / MANIFEST} holds a model configuration this langqd cannot read "
            f"(written by another version?): {exc.errors()[0]['msg']}"
        ) from exc


def config_differences(a: TransformerConfig, b: TransformerConfig) -> list[str]:
    """``["field: a != b", ...]`` for every field where two model configurations differ."""
    da, db = a.model_dump(), b.model_dump()
    return [f"{k}: {da.get(k)!r} != {db.get(k)!r}" for k in sorted(set(da) | set(db)) if da.get(k) != db.get(k)]


def load_state_into(model: torch.nn.Module, tensors: Mapping[str, torch.Tensor], source: Path) -> None:
    """Copy ``tensors`` into ``model`` after checking names and shapes (a clear FormatError otherwise)."""
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = sorted(k for k in set(expected) & set(tensors) if tuple(expected[k].shape) != tuple(tensors[k].shape))
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing {missing[:3]}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:3]}")
        if wrong:
            k = wrong[0]
            parts.append(f"shape of {k}: stored {tuple(tensors[k].shape)}, model {tuple(expected[k].shape)}")
        raise FormatError(
            f"the weights in {source} do not fit the model configuration ({'; '.join(parts)}); the weights file "
            "comes from another model: re-save the checkpoint or load it with its own configuration"
        )
    model.load_state_dict(dict(tensors), strict=True)


def load_checkpoint(directory: str | os.PathLike[str], *, config: TransformerConfig | None = None) -> LoadedCheckpoint:
    """Read a checkpoint written by :func:`save_checkpoint` back as ``(model, tokenizer, codec, meta)``.

    The model is rebuilt from the stored configuration and returned in ``eval()`` mode. With
    ``config``, the stored configuration must equal it (a :class:`ConfigError` names the fields
    that differ). A missing directory or file, a truncated or corrupted file, or a manifest of
    another format raises :class:`FormatError`. Nothing is unpickled.
    """
    source = Path(directory)
    manifest = read_manifest(source)
    if manifest.get("model_class") == STEERING_CLASS:
        raise FormatError(
            f"{source} holds a SteeringModel, not a LanguageBDTransformer; load it with "
            "load_steering_checkpoint(), or get a ready policy of either kind with load_policy()"
        )
    stored = _parse_config(manifest["model_config"], source)
    if config is not None and stored != config:
        diff = "; ".join(config_differences(stored, config))
        raise ConfigError(
            f"checkpoint {source} was saved with another model configuration ({diff}); "
            "load it without config= to get its own model, or pick a checkpoint of this configuration"
        )
    files = manifest["files"]
    weights_path = source / str(files["weights"]["name"])
    tokenizer_path = checked_file(source, files["tokenizer"], "tokenizer file")
    codec_path = checked_file(source, files["codec"], "codec file")
    tensors = load_tensors(weights_path, sha256=files["weights"].get("sha256"), what="weights file")
    model = LanguageBDTransformer(stored)
    load_state_into(model, tensors, weights_path)
    model.eval()
    tokenizer = TextTokenizer.load(tokenizer_path)
    codec = KMeansActionCodec.load(codec_path)
    extra = manifest.get("extra", {})
    raw_norm = manifest.get("normalisation")
    try:
        norm = None if raw_norm is None else Normalisation.from_json(raw_norm)
    except ConfigError as exc:
        raise FormatError(f"{source / MANIFEST} holds an invalid normalisation: {exc}; re-save the checkpoint") from exc
    meta = CheckpointMeta(
        path=source,
        version=int(manifest["version"]),
        langqd_version=str(manifest.get("langqd_version", "unknown")),
        model_config=stored,
        normalisation=norm,
        extra=extra if isinstance(extra, dict) else {},
        layout=layout_or_paper(recorded_layout(manifest, source)),
        maze=manifest["maze"] if isinstance(manifest.get("maze"), dict) else {},
    )
    return LoadedCheckpoint(model, tokenizer, codec, meta)


def recorded_layout(manifest: Mapping[str, Any], source: Path) -> MazeLayout | None:
    """The layout ``checkpoint.json`` records: the whole layout, or the paper's for none or the paper's name.

    None when only another layout's name is recorded (a steering checkpoint saved with
    ``layout="name"``): the caller must then be given that layout.
    """
    raw = manifest.get("layout")
    if raw is None or raw == layout_or_paper(None).name:
        return layout_or_paper(None)
    if isinstance(raw, str):
        return None
    try:
        return layout_from_json(raw, source=f"{source / MANIFEST} layout")
    except LangQDError as exc:
        raise FormatError(f"{source / MANIFEST} records a layout this langqd cannot read: {exc}") from None


def checkpoint_world(directory: str | os.PathLike[str]) -> tuple[MazeLayout | None, MazeConfig | None]:
    """``(layout, maze)`` a checkpoint was trained on, without loading its weights.

    ``layout``: the recorded layout (the paper's for a checkpoint that records none or the
    paper's name; None when it records only another layout's name); ``maze``: the recorded
    :class:`~langqd.envs.MazeConfig` (None when not recorded).
    """
    source = Path(directory)
    manifest = read_manifest(source)
    raw = manifest.get("maze")
    try:
        maze = MazeConfig.model_validate(raw) if isinstance(raw, dict) and raw else None
    except ValueError as exc:
        problem = (
            "; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())
            if isinstance(exc, ValidationError)
            else str(exc)
        )
        raise FormatError(f"{source / MANIFEST} records maze settings this langqd cannot read: {problem}") from None
    return recorded_layout(manifest, source), maze


def checkpoint_kind(directory: str | os.PathLike[str]) -> str:
    """``"steering"`` or ``"transformer"``: which model a checkpoint directory holds."""
    return "steering" if read_manifest(directory).get("model_class") == STEERING_CLASS else "transformer"
