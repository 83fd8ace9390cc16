"""The layout of a trainer's ``out_dir``, shared by both trainers, and the file operations on it.

* ``metrics.jsonl``: append-only, one JSON object per line (:func:`append_metrics`, :func:`read_metrics`);
* ``best/``, ``final/``: model checkpoints, swapped in whole (:func:`replace_dir`);
* ``checkpoints/step-XXXXXXXX/``: resumable checkpoints, complete once ``train_state.json``
  is written (:func:`latest_checkpoint`); the newest few are kept (:func:`prune_checkpoints`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

from torch import nn

from langqd.errors import ConfigError
from langqd.model._checkpoint import load_state_into, load_tensors, read_manifest

__all__ = [
    "BEST_DIR",
    "FINAL_DIR",
    "STATE_JSON",
    "append_metrics",
    "changed_settings",
    "latest_checkpoint",
    "load_weights",
    "prune_checkpoints",
    "read_metrics",
    "replace_dir",
    "step_dir",
]

STATE_JSON = "train_state.json"
METRICS = "metrics.jsonl"
CKPT_DIR = "checkpoints"
BEST_DIR = "best"
FINAL_DIR = "final"


def read_metrics(out_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every JSON object of ``out_dir/metrics.jsonl`` in order (a line cut by a crash is skipped).

    The log is append-only: after a resume it holds the lines of the crashed run past the
    checkpoint too, followed by a ``{"event": "resume", "step": s}`` line; keep the last line
    of each step when plotting.
    """
    path = Path(out_dir) / METRICS
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            obj = json.loads(line)
            if isinstance(obj, dict):
                rows.append(obj)
    return rows


def _strict(value: Any) -> Any:
    """``value`` with every non-finite float (a NaN loss, say) as None, so each line is standard JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def append_metrics(out_dir: Path, obj: Mapping[str, Any]) -> None:
    """Append ``obj`` as one line of ``out_dir/metrics.jsonl`` (flushed); non-finite numbers are written as null."""
    with open(out_dir / METRICS, "a", encoding="utf-8") as handle:
        handle.write(json.dumps(_strict(dict(obj)), sort_keys=True, allow_nan=False) + "\n")
        handle.flush()


def step_dir(out_dir: Path, step: int) -> Path:
    """Where the resumable checkpoint of ``step`` lives."""
    return out_dir / CKPT_DIR / f"step-{step:08d}"


def latest_checkpoint(out_dir: str | os.PathLike[str]) -> Path | None:
    """The newest complete resumable checkpoint in ``out_dir/checkpoints`` (None if there is none)."""
    root = Path(out_dir) / CKPT_DIR
    if not root.is_dir():
        return None
    done = [p for p in root.glob("step-*") if p.is_dir() and (p / STATE_JSON).is_file() and p.name[5:].isdigit()]
    return max(done, key=lambda p: int(p.name[5:]), default=None)


def prune_checkpoints(out_dir: Path, keep: int) -> None:
    """Remove all but the ``keep`` newest resumable checkpoints."""
    root = out_dir / CKPT_DIR
    kept = sorted((p for p in root.glob("step-*") if p.name[5:].isdigit()), key=lambda p: p.name)
    for old in kept[:-keep]:
        shutil.rmtree(old, ignore_errors=True)


def replace_dir(target: Path, write: Callable[[Path], object]) -> None:
    """Fill a fresh sibling directory with ``write(tmp)``, then swap it in for ``target`` by renames.

    Readers see the old directory or the new one; a crash while writing leaves only a
    ``.tmp`` sibling, which the next write removes.
    """
    tmp = target.with_name(f".{target.name}.tmp")
    old = target.with_name(f".{target.name}.old")
    for leftover in (tmp, old):
        shutil.rmtree(leftover, ignore_errors=True)
    tmp.mkdir(parents=True)
    write(tmp)
    if target.exists():
        os.replace(target, old)
    os.replace(tmp, target)
    shutil.rmtree(old, ignore_errors=True)


def load_weights(model: nn.Module, directory: Path) -> None:
    """Load the weights of the checkpoint ``directory`` into ``model`` (checked against the manifest's SHA-256)."""
    weights = read_manifest(directory)["files"]["weights"]
    load_state_into(
        model, load_tensors(directory / weights["name"], sha256=weights.get("sha256"), what="weights file"), directory
    )


def changed_settings(
    directory: Path, saved: Mapping[str, Any], mine: Mapping[str, Any], resumable: Collection[str], advice: str
) -> None:
    """Refuse to resume ``directory`` if a setting outside ``resumable`` differs between ``saved`` and ``mine``."""
    changed = sorted(k for k in mine if k not in resumable and saved.get(k) != mine[k])
    if changed:
        detail = ", ".join(f"{k}: {saved.get(k)!r} -> {mine[k]!r}" for k in changed)
        raise ConfigError(f"cannot resume {directory}: the training settings changed ({detail}); {advice}")
