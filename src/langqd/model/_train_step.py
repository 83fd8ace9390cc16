"""The transformer trainer's model calls: the loss of a batch and the validation criterion of a whole set."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.utils.data import Dataset

from langqd.errors import ConfigError
from langqd.model._batches import collate_of, dataset_len
from langqd.model._configs import TrainConfig
from langqd.model._dist import DistContext, all_reduce_sum
from langqd.model._loss import action_loss, validation_criterion

__all__ = ["Losses", "forward", "train_loss", "validation_loss"]


# The one place that knows the model's and the loss's signatures.
@dataclass(frozen=True, slots=True)
class Losses:
    """The training loss of one batch and its two parts."""

    total: torch.Tensor
    focal: torch.Tensor
    offset: torch.Tensor


def forward(model: nn.Module, batch: Mapping[str, torch.Tensor]) -> Any:
    """The model's output on a collated batch."""
    return model(
        text_ids=batch["text_ids"],
        text_mask=batch["text_mask"],
        bd=batch["bd"],
        obs=batch["observations"],
        actions=batch["actions"],
        t0=batch["t0"],
    )


def train_loss(
    model: nn.Module, batch: Mapping[str, torch.Tensor], centres: torch.Tensor, config: TrainConfig
) -> Losses:
    """Focal + offset loss of one batch (bf16 autocast if configured)."""
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
        output = forward(model, batch)
        parts = action_loss(
            output, batch["action_ids"], batch["actions"], centres, lam=config.lam, mask=batch.get("step_mask")
        )
    return Losses(parts.total, parts.focal, parts.offset)


def validation_loss(
    model: nn.Module, dataset: Dataset[Any], centres: torch.Tensor, config: TrainConfig, ctx: DistContext
) -> float:
    """The validation criterion over the whole set (sharded over ranks), weighted by batch size."""
    n = dataset_len(dataset, "validation")
    if n == 0:
        raise ConfigError("the validation dataset is empty; pass val_dataset=None to train without validation")
    collate = collate_of(dataset)
    mine = list(range(ctx.rank, n, ctx.world_size))
    total = torch.zeros(2, dtype=torch.float64)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
            for i in range(0, len(mine), config.batch_size):
                indices = mine[i : i + config.batch_size]
                batch = collate([dataset[j] for j in indices])
                output = forward(model, batch)
                value = validation_criterion(
                    output, batch["action_ids"], batch["actions"], centres, lam=config.lam, mask=batch.get("step_mask")
                )
                total[0] += float(value.total) * len(indices)
                total[1] += len(indices)
    finally:
        model.train(was_training)
    all_reduce_sum(total, ctx)
    return float(total[0] / total[1])
