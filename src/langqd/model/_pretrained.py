"""Pretrained policies shipped inside the package: ``load_pretrained("paper-maze")``.

Each one is a checkpoint directory of :func:`~langqd.model.save_checkpoint` (safetensors
weights, JSON config, tokenizer and action codec; no pickle) under
``langqd/model/pretrained/<name>/``, so a user can deploy prompts without training.
How each was trained, and its measured results, are in ``docs/results.md``.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any

from langqd.envs import MazeLayout
from langqd.errors import ConfigError
from langqd.model._checkpoint import LoadedCheckpoint, checkpoint_kind, load_checkpoint
from langqd.model._policy import Overflow, TransformerPolicy
from langqd.model._route_reader import LoadedReader, load_route_reader
from langqd.model._steering_checkpoint import LoadedSteering, load_steering_checkpoint
from langqd.model._steering_policy import SteeringPolicy

__all__ = [
    "available_pretrained",
    "load_policy",
    "load_pretrained",
    "pretrained_path",
    "pretrained_policy",
    "pretrained_reader",
]

_ROOT = "pretrained"


def _root() -> Path:
    return Path(str(resources.files("langqd.model"))) / _ROOT


def available_pretrained() -> tuple[str, ...]:
    """Names of the pretrained checkpoints in this installation, sorted (e.g. ``("paper-maze",)``)."""
    root = _root()
    if not root.is_dir():
        return ()
    return tuple(sorted(p.name for p in root.iterdir() if (p / "checkpoint.json").is_file()))


def pretrained_path(name: str = "paper-maze") -> Path:
    """The directory of the pretrained checkpoint ``name``; :class:`~langqd.errors.ConfigError` if unknown."""
    names = available_pretrained()
    if name not in names:
        raise ConfigError(f"no pretrained checkpoint named {name!r}; available: {list(names)}")
    return _root() / name


def load_pretrained(name: str = "paper-maze") -> LoadedCheckpoint | LoadedSteering:
    """Load a checkpoint shipped in the package, ready to deploy (model in ``eval()`` mode).

    ``"paper-maze"`` is the steering policy (:class:`~langqd.model.LoadedSteering`: ``model,
    tokenizer, meta``); ``"paper-maze-v1"`` the earlier transformer (:class:`LoadedCheckpoint`:
    ``model, tokenizer, codec, meta``). ``meta.extra`` says how each was trained.
    """
    path = pretrained_path(name)
    loaded: LoadedCheckpoint | LoadedSteering
    loaded = load_steering_checkpoint(path) if checkpoint_kind(path) == "steering" else load_checkpoint(path)
    loaded.model.eval()
    return loaded


def load_policy(
    directory: str | os.PathLike[str],
    *,
    sampling: str = "sample",
    temperature: float = 1.0,
    top_p: float = 0.9,
    seed: int = 0,
    device: str = "cpu",
    overflow: Overflow = "error",
    layout: MazeLayout | None = None,
    bf16: bool = False,
    any_layout: bool = False,
) -> TransformerPolicy | SteeringPolicy:
    """The deployable policy of any checkpoint directory: a :class:`SteeringPolicy` or a :class:`TransformerPolicy`.

    The options mean the same for both (``top_p`` is the transformer's nucleus mass; the
    steering policy takes ``"sample"`` or ``"argmax"`` and deploys on ``layout``, by default the
    one it was trained on, and runs under bf16 autocast with ``bf16=True``; another ``layout``
    than its own needs ``any_layout=True``, zero-shot transfer). A transformer checkpoint keeps
    its own input scaling.
    """
    shared: dict[str, Any] = {
        "sampling": sampling,
        "temperature": temperature,
        "seed": seed,
        "device": device,
        "overflow": overflow,
    }
    if checkpoint_kind(directory) == "steering":
        return SteeringPolicy.from_checkpoint(
            load_steering_checkpoint(directory), **shared, layout=layout, bf16=bf16, any_layout=any_layout
        )
    return TransformerPolicy.from_checkpoint(load_checkpoint(directory), **shared, top_p=top_p)


def pretrained_policy(name: str = "paper-maze", **policy_options: Any) -> TransformerPolicy | SteeringPolicy:
    """The deployable policy of ``load_pretrained(name)``, with its input scaling and maze.

    ``policy_options`` are :func:`load_policy`'s (``seed``, ``sampling``, ``temperature``, ...).
    """
    return load_policy(pretrained_path(name), **policy_options)


def pretrained_reader(name: str = "paper-maze") -> LoadedReader:
    """The learned :class:`~langqd.model.RouteReader` shipped for the pretrained policy ``name``.

    It lives in ``pretrained/<name>-reader/``; pass it to ``SteeringPolicy.condition(...,
    reader=)`` so that the words of a prompt set the route. How it was trained, and what it
    measured, are in its ``extra`` and in ``docs/results.md``.
    """
    path = _root() / f"{name}-reader"
    if not path.is_dir():
        readers = sorted(p.name.removesuffix("-reader") for p in _root().iterdir() if p.name.endswith("-reader"))
        raise ConfigError(f"no pretrained route reader for {name!r}; shipped for: {readers}")
    return load_route_reader(path)
