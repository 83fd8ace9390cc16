"""The steering model's checkpoints: :func:`save_checkpoint`'s files without the codec, the maze recorded whole."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

import torch
from pydantic import ValidationError

from langqd import __version__
from langqd._core._io import atomic_write_json
from langqd.envs import MazeLayout, layout_or_paper, layout_to_json
from langqd.errors import ConfigError, FormatError
from langqd.model._checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    MANIFEST,
    STEERING_CLASS,
    TOKENIZER,
    WEIGHTS,
    checked_file,
    load_state_into,
    load_tensors,
    read_manifest,
    recorded_layout,
    save_tensors,
    sha256_hex,
)
from langqd.model._configs import SteeringConfig
from langqd.model._steering import SteeringModel
from langqd.model._tokenizer import TextTokenizer

__all__ = ["LoadedSteering", "SteeringMeta", "load_steering_checkpoint", "save_steering_checkpoint"]


class LoadedSteering(NamedTuple):
    """The result of :func:`load_steering_checkpoint`; unpacks as ``model, tokenizer, meta``.

    ``meta.maze`` holds the :class:`~langqd.envs.MazeConfig` (as JSON) and ``meta.layout`` the
    layout the model was trained on (see :func:`save_steering_checkpoint`).
    """

    model: SteeringModel
    tokenizer: TextTokenizer
    meta: SteeringMeta


@dataclass(frozen=True, slots=True)
class SteeringMeta:
    """What a steering checkpoint's ``checkpoint.json`` says besides its files.

    ``layout`` is the maze the model was trained on (the paper's for a checkpoint that records
    none); None when the checkpoint records only the name ``layout_name`` of another layout
    (saved with ``layout="name"``: deploying it needs that layout).
    """

    path: Path
    version: int
    langqd_version: str
    model_config: SteeringConfig
    layout_name: str
    layout: MazeLayout | None
    maze: Mapping[str, Any]
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))
        object.__setattr__(self, "maze", MappingProxyType(dict(self.maze)))


def save_steering_checkpoint(
    directory: str | os.PathLike[str],
    model: SteeringModel,
    tokenizer: TextTokenizer,
    *,
    layout: MazeLayout | str,
    maze: Mapping[str, Any],
    extra: Mapping[str, Any] | None = None,
    weights_dtype: str = "float32",
) -> Path:
    """Write a loadable checkpoint of a :class:`~langqd.model.SteeringModel` and its tokenizer.

    ``layout`` is the layout it was trained on, recorded whole (a name alone is accepted for
    the paper's maze, ``"paper-maze"``, or for a layout the deployer will pass), ``maze`` the
    :class:`~langqd.envs.MazeConfig` as JSON (``config.model_dump(mode="json")``): the policy's
    odometry needs both, and a deployment on another maze is refused. Same file layout and
    atomicity as :func:`save_checkpoint`, without the codec. ``weights_dtype="bfloat16"`` stores
    the floating-point tensors in half the bytes (the shipped checkpoint); loading casts them
    back into the model's float32 parameters.
    """
    if weights_dtype not in ("float32", "bfloat16"):
        raise ConfigError(f"weights_dtype must be 'float32' or 'bfloat16', got {weights_dtype!r}")
    out = Path(directory)
    payload = dict(extra or {})
    try:
        json.dumps(payload, allow_nan=False)
        json.dumps(dict(maze))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"checkpoint extra and maze must be JSON-serialisable: {exc}") from exc
    out.mkdir(parents=True, exist_ok=True)
    state = model.state_dict()
    if weights_dtype == "bfloat16":
        state = {k: v.to(torch.bfloat16) if v.is_floating_point() else v for k, v in state.items()}
    weights_sha = save_tensors(out / WEIGHTS, state, metadata={"format": f"{CHECKPOINT_FORMAT}.weights"})
    tokenizer.save(out / TOKENIZER)
    manifest = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "langqd_version": __version__,
        "model_class": STEERING_CLASS,
        "weights_dtype": weights_dtype,
        "model_config": model.config.model_dump(mode="json"),
        "layout": layout_to_json(layout) if isinstance(layout, MazeLayout) else str(layout),
        "maze": dict(maze),
        "files": {
            "weights": {"name": WEIGHTS, "sha256": weights_sha},
            "tokenizer": {"name": TOKENIZER, "sha256": sha256_hex((out / TOKENIZER).read_bytes())},
        },
        "extra": payload,
    }
    atomic_write_json(out / MANIFEST, manifest)
    return out


def load_steering_checkpoint(directory: str | os.PathLike[str]) -> LoadedSteering:
    """Read a checkpoint of :func:`save_steering_checkpoint` back as ``(model, tokenizer, meta)`` (eval mode)."""
    source = Path(directory)
    manifest = read_manifest(source)
    if manifest.get("model_class") != STEERING_CLASS:
        raise FormatError(
            f"{source} holds a {manifest.get('model_class', 'LanguageBDTransformer')}, not a SteeringModel; load it "
            "with load_checkpoint(), or get a ready policy of either kind with load_policy()"
        )
    try:
        config = SteeringConfig.model_validate(dict(manifest["model_config"]))
    except ValidationError as exc:
        raise FormatError(
            f"{source / MANIFEST} holds a steering configuration this langqd cannot read: {exc.errors()[0]['msg']}"
        ) from exc
    files = manifest["files"]
    weights_path = source / str(files["weights"]["name"])
    tokenizer_path = checked_file(source, files["tokenizer"], "tokenizer file")
    tensors = load_tensors(weights_path, sha256=files["weights"].get("sha256"), what="weights file")
    model = SteeringModel(config, seed=None)
    load_state_into(model, tensors, weights_path)
    model.eval()
    maze = manifest.get("maze")
    extra = manifest.get("extra", {})
    meta = SteeringMeta(
        path=source,
        version=int(manifest["version"]),
        langqd_version=str(manifest.get("langqd_version", "unknown")),
        model_config=config,
        layout_name=_layout_name(manifest.get("layout")),
        layout=recorded_layout(manifest, source),
        maze=maze if isinstance(maze, dict) else {},
        extra=extra if isinstance(extra, dict) else {},
    )
    return LoadedSteering(model, TextTokenizer.load(tokenizer_path), meta)


def _layout_name(raw: Any) -> str:
    """The layout name a ``checkpoint.json`` records (whole layout or name; none: the paper's)."""
    if isinstance(raw, Mapping) and isinstance(raw.get("name"), str):
        return str(raw["name"])
    return str(raw) if isinstance(raw, str) else layout_or_paper(None).name
