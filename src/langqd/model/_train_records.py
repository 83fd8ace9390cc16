"""What :meth:`Trainer.fit` records: one :class:`TrainRecord` per history row, and the :class:`TrainResult`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["TrainRecord", "TrainResult"]


@dataclass(frozen=True, slots=True)
class TrainRecord:
    """One row of the history: means of the training losses since the previous row, and the validation.

    ``step`` counts optimiser steps done; ``val_loss`` is None where no validation ran.
    """

    step: int
    epoch: int
    lr: float
    train_loss: float
    train_focal: float
    train_offset: float
    grad_norm: float
    val_loss: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The record as a JSON object."""
        return {
            "step": self.step,
            "epoch": self.epoch,
            "lr": self.lr,
            "train_loss": self.train_loss,
            "train_focal": self.train_focal,
            "train_offset": self.train_offset,
            "grad_norm": self.grad_norm,
            "val_loss": self.val_loss,
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> TrainRecord:
        """Inverse of :meth:`to_json`."""
        val = obj.get("val_loss")
        return cls(
            step=int(obj["step"]),
            epoch=int(obj["epoch"]),
            lr=float(obj["lr"]),
            train_loss=float(obj["train_loss"]),
            train_focal=float(obj["train_focal"]),
            train_offset=float(obj["train_offset"]),
            grad_norm=float(obj["grad_norm"]),
            val_loss=None if val is None else float(val),
        )


@dataclass(frozen=True, slots=True)
class TrainResult:
    """What :meth:`Trainer.fit` returns.

    ``checkpoint`` is the best checkpoint by the validation criterion (the last one without a
    validation set), loadable with :func:`~langqd.model.load_checkpoint`; ``last_checkpoint``
    holds the final weights. ``resumed_from`` is the step training resumed at (None: fresh).
    ``replica_max_abs_diff`` is the largest weight difference between processes at the end
    (0.0 in one process).
    """

    checkpoint: Path
    best_val_loss: float
    history: tuple[TrainRecord, ...]
    last_checkpoint: Path
    resumed_from: int | None = None
    replica_max_abs_diff: float = 0.0
    best_step: int = field(default=0)
