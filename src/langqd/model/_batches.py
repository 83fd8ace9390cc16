"""The transformer trainer's batch order: a pure function of the seed and the step, so resuming needs no state.

Epoch ``e`` is a ``DistributedSampler`` permutation (one replica in a single process) seeded
with ``seed + e``, cut into global batches of ``batch_size``; each rank takes its share.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, cast

import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from langqd.errors import ConfigError
from langqd.model._configs import TrainConfig
from langqd.model._dataset import collate as default_collate
from langqd.model._dist import DistContext

__all__ = ["Batches", "collate_of", "dataset_len"]


def collate_of(dataset: Dataset[Any]) -> Callable[[list[Any]], dict[str, torch.Tensor]]:
    """The dataset's own ``collate`` if it has one, else :func:`langqd.model.collate`."""
    fn = getattr(dataset, "collate", None)
    if callable(fn):
        return cast(Callable[[list[Any]], dict[str, torch.Tensor]], fn)
    return default_collate


def dataset_len(dataset: Dataset[Any], what: str) -> int:
    """``len(dataset)``, or a :class:`ConfigError` naming the ``what`` dataset if it has none."""
    try:
        n = len(dataset)  # type: ignore[arg-type]
    except TypeError as exc:
        raise ConfigError(f"the {what} dataset must have a length (a map-style torch Dataset)") from exc
    return int(n)


class Batches:
    """The batch order: epoch e is a DistributedSampler permutation seeded with seed + e, cut into batches."""

    def __init__(self, dataset: Dataset[Any], config: TrainConfig, ctx: DistContext) -> None:
        n = dataset_len(dataset, "training")
        if config.batch_size % ctx.world_size:
            raise ConfigError(
                f"batch_size {config.batch_size} is not divisible by the {ctx.world_size} processes; "
                "pick a batch size that is a multiple of --nproc_per_node"
            )
        self.local_batch = config.batch_size // ctx.world_size
        self.steps_per_epoch = n // config.batch_size
        if self.steps_per_epoch < 1:
            raise ConfigError(
                f"the training set has {n} examples, fewer than batch_size={config.batch_size}; "
                "lower batch_size or add data"
            )
        self.sampler: DistributedSampler[Any] = DistributedSampler(
            dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=config.seed, drop_last=True
        )
        self.dataset = dataset
        self.collate = collate_of(dataset)
        self.num_workers = config.num_workers

    def from_step(self, step: int) -> Iterator[tuple[int, dict[str, torch.Tensor]]]:
        """Yield ``(epoch, batch)`` for the global steps ``step, step + 1, ...`` forever."""
        epoch, skip = divmod(step, self.steps_per_epoch)
        while True:
            self.sampler.set_epoch(epoch)
            set_epoch = getattr(self.dataset, "set_epoch", None)
            if callable(set_epoch):  # new random windows per epoch, a pure function of (seed, epoch, index)
                set_epoch(epoch)
            order = list(self.sampler)
            batches = [
                order[i * self.local_batch : (i + 1) * self.local_batch] for i in range(skip, self.steps_per_epoch)
            ]
            if self.num_workers:
                loader: DataLoader[Any] = DataLoader(
                    self.dataset, batch_sampler=batches, collate_fn=self.collate, num_workers=self.num_workers
                )
                for batch in loader:
                    yield epoch, batch
            else:
                for indices in batches:
                    yield epoch, self.collate([self.dataset[i] for i in indices])
            epoch, skip = epoch + 1, 0
