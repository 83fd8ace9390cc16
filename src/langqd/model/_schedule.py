"""The learning-rate schedule both trainers share: linear warm-up, then cosine decay to ``min_lr``."""

from __future__ import annotations

import math

import torch

from langqd.model._configs import Schedule

__all__ = ["lr_at", "set_lr"]


def lr_at(config: Schedule, step: int) -> float:
    """Learning rate of optimiser step ``step`` (0-based): linear warm-up, then cosine to ``min_lr``.

    Step ``s < warmup_steps`` uses ``lr * (s + 1) / warmup_steps`` (the first step is not
    wasted at lr 0); afterwards the cosine runs from ``lr`` at ``warmup_steps`` to ``min_lr``
    at ``max_steps``.
    """
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    span = max(1, config.max_steps - config.warmup_steps)
    progress = min(1.0, (step - config.warmup_steps) / span)
    return config.min_lr + 0.5 * (config.lr - config.min_lr) * (1.0 + math.cos(math.pi * progress))


def set_lr(optimizer: torch.optim.Optimizer, config: Schedule, step: int) -> float:
    """Set every parameter group's learning rate to :func:`lr_at` ``(config, step)``; return it."""
    lr = lr_at(config, step)
    for group in optimizer.param_groups:
        group["lr"] = lr
    return lr
