"""Training the transformer policy: the trainer, its configuration and records, and the plumbing.

* :class:`Trainer`, :class:`TrainConfig` (presets ``paper`` and ``cpu``) -> :class:`TrainResult`
  (one :class:`TrainRecord` per logged step): training with exact resume; :class:`DDPJob`: a job
  for ``torchrun ... -m langqd.model._ddp`` (data-parallel on CPU).
* :func:`prepare_training` -> :class:`TrainingData`: split, tokenizer, codec and datasets from a
  described repertoire.
* :class:`RouteReaderTrainer`, :class:`RouteReaderTrainConfig` -> :class:`RouteReaderResult`:
  the learned route reader fitted on :class:`RouteExamples` (descriptions paired with the
  waypoints of the trajectories they describe), with the prompt-swap gap at every evaluation.
* :func:`latest_checkpoint`, :func:`read_metrics`: a run directory read back.
* :func:`lr_at`: the learning rate at an optimiser step (linear warm-up, cosine decay);
  :func:`weight_decay_groups`: the optimiser's parameter groups (weight matrices decay, the rest
  does not); :func:`physical_cores`: the physical CPU cores, the default thread count.

All but the route reader's trainer, :func:`lr_at`, :func:`weight_decay_groups` and
:func:`physical_cores` are also in :mod:`langqd.model`.
"""

from langqd.model._cpu import physical_cores
from langqd.model._optim import weight_decay_groups
from langqd.model._prepare import TrainingData, prepare_training
from langqd.model._route_reader_train import (
    RouteExamples,
    RouteReaderResult,
    RouteReaderTrainConfig,
    RouteReaderTrainer,
)
from langqd.model._run_dir import latest_checkpoint, read_metrics
from langqd.model._schedule import lr_at
from langqd.model._train import Trainer
from langqd.model._train_config import DDPJob, TrainConfig
from langqd.model._train_records import TrainRecord, TrainResult

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The trainer
    "Trainer",
    "TrainConfig",
    "TrainResult",
    "TrainRecord",
    "DDPJob",
    # Its inputs
    "prepare_training",
    "TrainingData",
    # The route reader's trainer
    "RouteReaderTrainer",
    "RouteReaderTrainConfig",
    "RouteReaderResult",
    "RouteExamples",
    # A run directory
    "latest_checkpoint",
    "read_metrics",
    # Plumbing
    "lr_at",
    "weight_decay_groups",
    "physical_cores",
]
