"""The language- and behaviour-conditioned transformer policy (stage 5).

* :class:`TextTokenizer`: a WordPiece tokenizer trained on the descriptions, ``<DESCRIPTOR>`` kept whole.
* :class:`KMeansActionCodec`: actions as k-means cluster ids plus offsets (per dimension or joint).
* :class:`DescribedDataset`, :class:`TrainingExample`, :func:`collate`: the (description,
  trajectory) pairs as a torch dataset (split the rows with :func:`langqd.qd.split_rows`); :class:`Normalisation` and
  :data:`NORMALISATION`, :func:`normalise_obs`, :func:`normalise_bd`, :func:`denormalise_bd`: the
  input scaling the policy must repeat.
* :class:`TransformerConfig` (presets ``paper`` and ``cpu``), :class:`LanguageBDTransformer`,
  :class:`ModelOutput`, :class:`KVCache`, :func:`lookup_centres`: the network, its per-head outputs
  and its incremental deployment state.
* :func:`action_loss`, :func:`validation_criterion`, :func:`focal_loss`, :class:`LossParts`: the
  training loss (focal + offset) and the model-selection score.
* :class:`TransformerPolicy`, :class:`ConditionedPolicy`: the trained model as an
  :class:`langqd.envs.Policy` for a batch of robots, with a KV cache.
* :class:`Trainer`, :class:`TrainConfig` (presets ``paper`` and ``cpu``), :class:`TrainResult`,
  :class:`TrainRecord`, :func:`latest_checkpoint`, :func:`read_metrics`: training with exact
  resume; :class:`DDPJob`: a job for
  ``torchrun ... -m langqd.model._ddp`` (data-parallel on CPU); :func:`prepare_training`,
  :class:`TrainingData`: split, tokenizer, codec and datasets from a described repertoire.
* :func:`save_checkpoint`, :func:`load_checkpoint`, :class:`LoadedCheckpoint`, :class:`CheckpointMeta`:
  checkpoints as safetensors + JSON, never pickle.
* :func:`load_pretrained`, :func:`pretrained_policy`, :func:`available_pretrained`,
  :func:`pretrained_path`: the checkpoints shipped in the package (``"paper-maze"``, the steering
  policy; ``"paper-maze-v1"``, the earlier transformer); :func:`load_policy`: the deployable
  policy of any checkpoint directory.
* The steering policy, which goes where it is told: :class:`SteeringConfig`, :class:`SteeringModel`
  (text prefix read through :class:`PromptMemory`, goal-aware closed-loop step, 0.1-grid action
  head), :class:`ActionGrid`,
  :func:`goal_features` (inputs from the policy's own history, the same in training and
  deployment), :class:`GoalDataset` / :class:`GoalBatch` (hindsight relabelling),
  :class:`SteeringTrainer`, :class:`SteeringTrainConfig`, :class:`SteeringTrainResult`,
  :class:`SteeringPolicy`, :class:`SteeringConditioned`, :func:`save_steering_checkpoint`,
  :func:`load_steering_checkpoint`, :class:`LoadedSteering`, :class:`SteeringMeta`.

:mod:`langqd.model.training` holds the training plumbing besides (the learning-rate schedule
:func:`~langqd.model.training.lr_at`, the optimiser's parameter groups, the physical core count).
Names that moved still resolve here for one release, with a :class:`DeprecationWarning`.

The names load lazily (PEP 562): ``import langqd.model`` checks the dependency versions and
imports nothing else; a name's module (and torch) is imported on first access. So
``import langqd.model._configs`` (the torch-free configurations) imports no torch.
"""

import importlib as _importlib
import typing as _typing

from langqd._core._deps import require as _require

# a clear error, before an import can fail on an untested major
_require("torch", "tokenizers", "scikit-learn", "safetensors")

from langqd._core._deprecation import moved_attribute as _moved_attribute

if _typing.TYPE_CHECKING:  # type checkers and IDEs see the names; at run time __getattr__ imports them
    from langqd.model._action_codec import KMeansActionCodec
    from langqd.model._checkpoint import (
        CheckpointMeta,
        LoadedCheckpoint,
        checkpoint_kind,
        checkpoint_world,
        load_checkpoint,
        save_checkpoint,
    )
    from langqd.model._configs import ActionGrid, SteeringConfig, SteeringTrainConfig, TrainConfig, TransformerConfig
    from langqd.model._dataset import DescribedDataset, TrainingExample, collate
    from langqd.model._goal_dataset import GoalBatch, GoalDataset
    from langqd.model._loss import LossParts, action_loss, focal_loss, validation_criterion
    from langqd.model._normalisation import NORMALISATION, Normalisation, denormalise_bd, normalise_bd, normalise_obs
    from langqd.model._outputs import KVCache, ModelOutput, lookup_centres
    from langqd.model._policy import ConditionedPolicy, TransformerPolicy
    from langqd.model._prepare import TrainingData, prepare_training
    from langqd.model._pretrained import (
        available_pretrained,
        load_policy,
        load_pretrained,
        pretrained_path,
        pretrained_policy,
        pretrained_reader,
    )
    from langqd.model._route_reader import (
        LoadedReader,
        ReadRoute,
        RouteReader,
        RouteReaderConfig,
        load_route_reader,
        save_route_reader,
    )
    from langqd.model._run_dir import latest_checkpoint, read_metrics
    from langqd.model._steering import PromptMemory, SteeringModel, goal_features
    from langqd.model._steering_checkpoint import (
        LoadedSteering,
        SteeringMeta,
        load_steering_checkpoint,
        save_steering_checkpoint,
    )
    from langqd.model._steering_policy import RouteConditioned, SteeringConditioned, SteeringPolicy
    from langqd.model._steering_train import SteeringTrainer, SteeringTrainResult
    from langqd.model._tokenizer import TextTokenizer
    from langqd.model._train_config import DDPJob
    from langqd.model._train_records import TrainRecord, TrainResult
    from langqd.model._transformer import LanguageBDTransformer
    from langqd.model.training import Trainer

__all__ = [
    "NORMALISATION",
    "ActionGrid",
    "CheckpointMeta",
    "ConditionedPolicy",
    "DDPJob",
    "DescribedDataset",
    "GoalBatch",
    "GoalDataset",
    "KMeansActionCodec",
    "KVCache",
    "LanguageBDTransformer",
    "LoadedCheckpoint",
    "LoadedReader",
    "LoadedSteering",
    "LossParts",
    "ModelOutput",
    "Normalisation",
    "PromptMemory",
    "ReadRoute",
    "RouteConditioned",
    "RouteReader",
    "RouteReaderConfig",
    "SteeringConditioned",
    "SteeringConfig",
    "SteeringMeta",
    "SteeringModel",
    "SteeringPolicy",
    "SteeringTrainConfig",
    "SteeringTrainResult",
    "SteeringTrainer",
    "TextTokenizer",
    "TrainConfig",
    "TrainRecord",
    "TrainResult",
    "Trainer",
    "TrainingData",
    "TrainingExample",
    "TransformerConfig",
    "TransformerPolicy",
    "action_loss",
    "available_pretrained",
    "checkpoint_kind",
    "checkpoint_world",
    "collate",
    "denormalise_bd",
    "focal_loss",
    "goal_features",
    "latest_checkpoint",
    "load_checkpoint",
    "load_policy",
    "load_pretrained",
    "load_route_reader",
    "load_steering_checkpoint",
    "lookup_centres",
    "normalise_bd",
    "normalise_obs",
    "prepare_training",
    "pretrained_path",
    "pretrained_policy",
    "pretrained_reader",
    "read_metrics",
    "save_checkpoint",
    "save_route_reader",
    "save_steering_checkpoint",
    "validation_criterion",
]

#: Every public name -> the module of this package that defines it, imported on first access (PEP 562).
_HOMES: dict[str, str] = {
    "KMeansActionCodec": "_action_codec",
    "CheckpointMeta": "_checkpoint",
    "LoadedCheckpoint": "_checkpoint",
    "checkpoint_kind": "_checkpoint",
    "checkpoint_world": "_checkpoint",
    "load_checkpoint": "_checkpoint",
    "save_checkpoint": "_checkpoint",
    "ActionGrid": "_configs",
    "SteeringConfig": "_configs",
    "SteeringTrainConfig": "_configs",
    "TrainConfig": "_configs",
    "TransformerConfig": "_configs",
    "DescribedDataset": "_dataset",
    "TrainingExample": "_dataset",
    "collate": "_dataset",
    "GoalBatch": "_goal_dataset",
    "GoalDataset": "_goal_dataset",
    "LossParts": "_loss",
    "action_loss": "_loss",
    "focal_loss": "_loss",
    "validation_criterion": "_loss",
    "NORMALISATION": "_normalisation",
    "Normalisation": "_normalisation",
    "denormalise_bd": "_normalisation",
    "normalise_bd": "_normalisation",
    "normalise_obs": "_normalisation",
    "KVCache": "_outputs",
    "ModelOutput": "_outputs",
    "lookup_centres": "_outputs",
    "ConditionedPolicy": "_policy",
    "TransformerPolicy": "_policy",
    "TrainingData": "_prepare",
    "prepare_training": "_prepare",
    "available_pretrained": "_pretrained",
    "load_policy": "_pretrained",
    "load_pretrained": "_pretrained",
    "pretrained_path": "_pretrained",
    "pretrained_policy": "_pretrained",
    "pretrained_reader": "_pretrained",
    "LoadedReader": "_route_reader",
    "ReadRoute": "_route_reader",
    "RouteReader": "_route_reader",
    "RouteReaderConfig": "_route_reader",
    "load_route_reader": "_route_reader",
    "save_route_reader": "_route_reader",
    "latest_checkpoint": "_run_dir",
    "read_metrics": "_run_dir",
    "PromptMemory": "_steering",
    "SteeringModel": "_steering",
    "goal_features": "_steering",
    "LoadedSteering": "_steering_checkpoint",
    "SteeringMeta": "_steering_checkpoint",
    "load_steering_checkpoint": "_steering_checkpoint",
    "save_steering_checkpoint": "_steering_checkpoint",
    "RouteConditioned": "_steering_policy",
    "SteeringConditioned": "_steering_policy",
    "SteeringPolicy": "_steering_policy",
    "SteeringTrainResult": "_steering_train",
    "SteeringTrainer": "_steering_train",
    "TextTokenizer": "_tokenizer",
    "DDPJob": "_train_config",
    "TrainRecord": "_train_records",
    "TrainResult": "_train_records",
    "LanguageBDTransformer": "_transformer",
    "Trainer": "training",
}

#: Names that moved in 0.1, by their new home: still importable from here, with a
#: DeprecationWarning, until the next release.
_MOVED: dict[str, str] = {
    "lr_at": "langqd.model.training",
    "physical_cores": "langqd.model.training",
    "weight_decay_groups": "langqd.model.training",
    "split_rows": "langqd.qd",
}


if not _typing.TYPE_CHECKING:  # type checkers see the imports above, and only the new homes of moved names

    def __getattr__(name: str) -> object:
        """Import a public name's module on first access (then cache the name here); resolve a name that moved.

        A moved name comes from its new home with a :class:`DeprecationWarning` (one release).
        """
        home = _HOMES.get(name)
        if home is None:
            return _moved_attribute(__name__, name, _MOVED)
        value = getattr(_importlib.import_module(f"{__name__}.{home}"), name)
        globals()[name] = value
        return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
