"""Pretrained policies shipped inside the package: ``load_pretrained("paper-maze")``.

Each one is a checkpoint directory of :func:`~langqd.model.save_checkpoint` (safetensors
weights, JSON config, tokenizer and action codec; no pickle) under
``langqd/model/pretrained/<name>/``, so a user can deploy prompts without training.
How each was trained, and its measured results, are in ``docs/results.md``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from langqd.errors import ConfigError
from langqd.model._checkpoint import LoadedCheckpoint, load_checkpoint
from langqd.model._policy import TransformerPolicy

__all__ = ["available_pretrained", "load_pretrained", "pretrained_path", "pretrained_policy"]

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


def load_pretrained(name: str = "paper-maze") -> LoadedCheckpoint:
    """Load a checkpoint shipped in the package (model, tokenizer, codec, meta), ready to deploy.

    The model comes in ``eval()`` mode; ``meta.extra`` says how it was trained. Unpack it as
    ``model, tokenizer, codec, meta = load_pretrained("paper-maze")``.
    """
    loaded = load_checkpoint(pretrained_path(name))
    loaded.model.eval()
    return loaded


def pretrained_policy(name: str = "paper-maze", **policy_options: Any) -> TransformerPolicy:
    """A :class:`~langqd.model.TransformerPolicy` over ``load_pretrained(name)``, with its input scaling.

    ``policy_options`` go to the policy (``sampling``, ``temperature``, ``seed``, ``overflow``, ...).
    """
    return TransformerPolicy.from_checkpoint(load_pretrained(name), **policy_options)
