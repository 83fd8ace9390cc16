"""The transformer trainer's settings (:class:`TrainConfig`) and a data-parallel job (:class:`DDPJob`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch.utils.data import Dataset

from langqd.model._action_codec import KMeansActionCodec
from langqd.model._schedule import check_schedule
from langqd.model._tokenizer import TextTokenizer
from langqd.model._transformer import LanguageBDTransformer

__all__ = ["DDPJob", "TrainConfig"]


class TrainConfig(BaseModel):
    """Optimisation settings (frozen). Defaults and :meth:`paper` follow SPEC section 6; :meth:`cpu` is for laptops.

    ``num_threads=None`` means one torch thread per physical core (divided by the number of
    local processes under torchrun), decided when :meth:`Trainer.fit` starts.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    lr: float = Field(3e-5, gt=0, description="peak learning rate, reached at the end of the warm-up")
    min_lr: float = Field(3e-6, ge=0, description="learning rate at max_steps (end of the cosine)")
    warmup_steps: int = Field(2000, ge=0, description="optimiser steps of linear warm-up")
    max_steps: int = Field(40_000, ge=1, description="optimiser steps in total")
    batch_size: int = Field(30, ge=1, description="trajectories per optimiser step (global, over all processes)")
    weight_decay: float = Field(0.1, ge=0, description="AdamW decoupled weight decay on matrices")
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = Field(1e-8, gt=0)
    grad_clip: float | None = Field(1.0, gt=0, description="clip the global gradient norm to this (None: off)")
    bf16: bool = Field(False, description="bf16 autocast for forward and loss (CPU)")
    lam: float = Field(1.0, ge=0, description="weight of the offset loss against the focal loss")
    eval_every: int = Field(500, ge=1, description="validate every this many optimiser steps (and at the end)")
    checkpoint_every: int = Field(1000, ge=1, description="write a resumable checkpoint every this many steps")
    log_every: int = Field(50, ge=1, description="add a record to the history and metrics log this often")
    keep_checkpoints: int = Field(2, ge=1, description="resumable checkpoints kept in out_dir/checkpoints")
    num_threads: int | None = Field(None, ge=1, description="torch threads; None: physical cores")
    seed: int = Field(0, ge=0, description="seeds batch order and dropout")
    num_workers: int = Field(0, ge=0, description="DataLoader worker processes (0: load in the main process)")

    @model_validator(mode="after")
    def _check(self) -> TrainConfig:
        check_schedule(self)
        if not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"betas must lie in [0, 1), got {self.betas}")
        return self

    @classmethod
    def paper(cls, **overrides: Any) -> TrainConfig:
        """SPEC section 6: max lr 3e-5 after 2000 warm-up steps, cosine decay, batch 30, AdamW (0.9, 0.95), wd 0.1.

        The paper gives no number of steps or final lr; ``max_steps=40_000`` (75 epochs of
        16 000 trajectories) and ``min_lr = lr / 10`` are our choices.
        """
        values: dict[str, Any] = {"lr": 3e-5, "min_lr": 3e-6, "warmup_steps": 2000, "max_steps": 40_000}
        values.update(overrides)
        return cls(**values)

    @classmethod
    def cpu(cls, **overrides: Any) -> TrainConfig:
        """A short CPU run for the ``cpu`` model preset: lr 1e-3 after 100 warm-up steps, 2000 steps.

        bf16 stays off unless asked for (``bf16=True``): it is about 5x faster on CPUs with
        AMX (4th-generation Xeon and later) and slower on the others.
        """
        values: dict[str, Any] = {
            "lr": 1e-3,
            "min_lr": 1e-4,
            "warmup_steps": 100,
            "max_steps": 2000,
            "eval_every": 200,
            "checkpoint_every": 500,
            "log_every": 20,
        }
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True, slots=True)
class DDPJob:
    """What a ``--factory`` function returns: everything :meth:`Trainer.fit` needs except ``out_dir``.

    ``config`` overrides ``--preset`` when given. Build the model with an explicit seed: DDP
    broadcasts rank 0's initial weights, but the datasets must be identical on every rank.
    """

    model: LanguageBDTransformer
    train_dataset: Dataset[Any]
    val_dataset: Dataset[Any] | None
    tokenizer: TextTokenizer
    codec: KMeansActionCodec
    config: TrainConfig | None = None
