"""The transformer trainer's settings (:class:`TrainConfig`) and a data-parallel job (:class:`DDPJob`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch.utils.data import Dataset

from langqd.model._action_codec import KMeansActionCodec
from langqd.model._configs import TrainConfig
from langqd.model._tokenizer import TextTokenizer
from langqd.model._transformer import LanguageBDTransformer

__all__ = ["DDPJob"]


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
