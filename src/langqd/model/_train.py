"""Training the transformer: AdamW, warm-up + cosine schedule, validation, checkpoints and exact resume.

:class:`Trainer` runs the loop of SPEC section 6 on CPU (or in several processes, see
:mod:`langqd.model._ddp`):

* **optimiser**: AdamW with betas (0.9, 0.95) and decoupled weight decay on the matrices
  only (:func:`weight_decay_groups` says which tensors and why);
* **schedule**: linear warm-up to ``lr`` then cosine decay to ``min_lr`` at ``max_steps``,
  updated at **every optimiser step** (:func:`lr_at`);
* **step**: optional bf16 autocast (fast on CPUs with AMX), gradient-norm clipping;
* **validation**: the validation criterion (SPEC section 6: the offset of the *predicted*
  cluster) over the whole validation set every ``eval_every`` steps; the best model is kept
  as a loadable checkpoint in ``out_dir/best``;
* **records**: ``out_dir/metrics.jsonl`` (append-only, one JSON object per line) and a
  progress bar;
* **checkpoints** every ``checkpoint_every`` steps in ``out_dir/checkpoints/step-XXXXXXXX``:
  the model checkpoint of :mod:`langqd.model._checkpoint` plus the optimiser state
  (safetensors + JSON), the RNG states and the history. Calling :meth:`Trainer.fit` again
  with the same arguments resumes from the latest one and ends with the same weights as an
  uninterrupted run (same seed, same thread count, fp32).

Batches are drawn by a ``DistributedSampler`` (one replica in a single process) re-seeded
with ``seed + epoch`` at every epoch, so the batch order is a pure function of the seed and
the step: resuming needs no iterator state.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import torch
import torch.distributed as dist
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from langqd._core._io import atomic_write_json, read_json
from langqd._core._progress import ProgressBar
from langqd.envs import MazeConfig, MazeLayout
from langqd.errors import ConfigError, FormatError
from langqd.model._action_codec import KMeansActionCodec
from langqd.model._checkpoint import (
    config_differences,
    load_state_into,
    load_tensors,
    model_config_of,
    save_checkpoint,
    save_tensors,
)
from langqd.model._dataset import Normalisation
from langqd.model._dataset import collate as default_collate
from langqd.model._loss import action_loss, validation_criterion
from langqd.model._tokenizer import TextTokenizer
from langqd.model._transformer import LanguageBDTransformer

__all__ = [
    "DDPJob",
    "DistContext",
    "TrainConfig",
    "TrainRecord",
    "TrainResult",
    "Trainer",
    "dist_context",
    "latest_checkpoint",
    "lr_at",
    "physical_cores",
    "read_metrics",
    "weight_decay_groups",
]

TRAIN_STATE_FORMAT = "langqd.train_state"
TRAIN_STATE_VERSION = 1
_STATE_JSON = "train_state.json"
_OPTIM_TENSORS = "optimizer.safetensors"
_METRICS = "metrics.jsonl"
_CKPT_DIR = "checkpoints"
_BEST_DIR = "best"
_FINAL_DIR = "final"

# Fields that only change how a run is carried out, never its numbers: a resumed run may change them.
_RESUMABLE_FIELDS = frozenset(
    {"eval_every", "checkpoint_every", "log_every", "keep_checkpoints", "num_workers", "num_threads"}
)


# -- processes (one, or several under torchrun) -------------------------------------------------------
@dataclass(frozen=True, slots=True)
class DistContext:
    """Where this process stands in a job: ``rank`` of ``world_size`` (``world_size == 1``: one process)."""

    rank: int = 0
    world_size: int = 1
    local_world_size: int = 1

    @property
    def distributed(self) -> bool:
        """True when a process group with more than one member drives this process."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on rank 0, the process that writes files and shows progress."""
        return self.rank == 0


def dist_context() -> DistContext:
    """The current process group as a :class:`DistContext` (rank 0 of 1 when none is initialised)."""
    if not (dist.is_available() and dist.is_initialized()):
        return DistContext()
    world = dist.get_world_size()
    local = int(os.environ.get("LOCAL_WORLD_SIZE", world))
    return DistContext(rank=dist.get_rank(), world_size=world, local_world_size=local)


def all_reduce_sum(values: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Sum ``values`` (float64 recommended) over all ranks; the identity in one process."""
    if ctx.distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def all_gather_bytes(payload: torch.Tensor, ctx: DistContext) -> list[torch.Tensor]:
    """Gather one equal-sized uint8 tensor from every rank (no pickle, unlike ``all_gather_object``)."""
    if not ctx.distributed:
        return [payload.clone()]
    out = [torch.empty_like(payload) for _ in range(ctx.world_size)]
    dist.all_gather(out, payload.contiguous())
    return out


def barrier(ctx: DistContext) -> None:
    """Wait for every rank (no-op in one process)."""
    if ctx.distributed:
        dist.barrier()


def replica_max_abs_diff(model: torch.nn.Module, ctx: DistContext) -> float:
    """Largest ``|w_rank - w_0|`` over all parameters (0.0 in one process); every rank gets the maximum."""
    if not ctx.distributed:
        return 0.0
    with torch.no_grad():
        flat = torch.cat([p.detach().reshape(-1).to(torch.float64) for p in model.parameters()])
        reference = flat.clone()
        dist.broadcast(reference, src=0)
        diff = (flat - reference).abs().max().reshape(1)
        dist.all_reduce(diff, op=dist.ReduceOp.MAX)
    return float(diff.item())


# -- configuration ------------------------------------------------------------------------------
def physical_cores() -> int:
    """Physical CPU cores this process may run on (hyper-threads counted once).

    Reads Linux's CPU topology for the CPUs in the process's affinity mask; elsewhere falls
    back to the number of usable logical CPUs. One compute thread per physical core is the
    usual sweet spot for matmul-bound work: a second thread on a hyper-thread sibling shares
    the same vector units and mostly adds contention.
    """
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)
    cores: set[tuple[str, str]] = set()
    for cpu in cpus:
        topo = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            cores.add(((topo / "physical_package_id").read_text().strip(), (topo / "core_id").read_text().strip()))
        except OSError:
            cores.add((f"cpu{cpu}", ""))
    return max(1, len(cores) or len(cpus))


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
        if self.min_lr > self.lr:
            raise ValueError(f"min_lr ({self.min_lr}) must not exceed lr ({self.lr})")
        if self.warmup_steps > self.max_steps:
            raise ValueError(f"warmup_steps ({self.warmup_steps}) must not exceed max_steps ({self.max_steps})")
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


class Schedule(Protocol):
    """What :func:`lr_at` reads: any config with these four fields (:class:`TrainConfig`, ``SteeringTrainConfig``)."""

    @property
    def lr(self) -> float: ...
    @property
    def min_lr(self) -> float: ...
    @property
    def warmup_steps(self) -> int: ...
    @property
    def max_steps(self) -> int: ...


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


_NO_DECAY_MODULES: tuple[type[nn.Module], ...] = (
    nn.Embedding,
    nn.LayerNorm,
    nn.GroupNorm,
    nn.BatchNorm1d,
    nn.BatchNorm2d,
    *((nn.RMSNorm,) if hasattr(nn, "RMSNorm") else ()),
)


def weight_decay_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """AdamW parameter groups: decay on the weight matrices, none on biases, norms and embeddings.

    * **decayed**: every parameter with two or more dimensions that is not owned by an
      embedding or normalisation layer, i.e. the weights of the linear maps (attention, MLPs,
      modality encoders, heads). Shrinking them is the regulariser weight decay is meant to be.
    * **not decayed**: biases and other vectors (they shift, not scale; decaying them only
      biases the model towards zero outputs), LayerNorm gains (decay would pull them to 0,
      i.e. towards switching the normalised signal off) and embedding tables (token,
      position and timestep lookups: each row is updated only when its id occurs, so decay
      would erase rare tokens and late timesteps between their updates).

    This is minGPT's rule, which the paper's code inherits; SPEC section 6 says "weight decay
    on non-bias weights". Each group carries ``"names"`` (for logging) besides ``"params"``.
    """
    decay: dict[str, nn.Parameter] = {}
    no_decay: dict[str, nn.Parameter] = {}
    seen: set[int] = set()
    for module_name, module in model.named_modules():
        for param_name, param in module.named_parameters(recurse=False):
            if id(param) in seen or not param.requires_grad:
                continue
            seen.add(id(param))
            full = f"{module_name}.{param_name}" if module_name else param_name
            if param.ndim >= 2 and not isinstance(module, _NO_DECAY_MODULES):
                decay[full] = param
            else:
                no_decay[full] = param
    return [
        {"params": list(decay.values()), "names": list(decay), "weight_decay": weight_decay},
        {"params": list(no_decay.values()), "names": list(no_decay), "weight_decay": 0.0},
    ]


# -- records --------------------------------------------------------------------------------------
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


def read_metrics(out_dir: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Every JSON object of ``out_dir/metrics.jsonl`` in order (a line cut by a crash is skipped).

    The log is append-only: after a resume it holds the lines of the crashed run past the
    checkpoint too, followed by a ``{"event": "resume", "step": s}`` line; keep the last line
    of each step when plotting.
    """
    path = Path(out_dir) / _METRICS
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            obj = json.loads(line)
            if isinstance(obj, dict):
                rows.append(obj)
    return rows


def _append_metrics(out_dir: Path, obj: Mapping[str, Any]) -> None:
    with open(out_dir / _METRICS, "a", encoding="utf-8") as handle:
        handle.write(json.dumps(dict(obj), sort_keys=True, allow_nan=True) + "\n")
        handle.flush()


def _step_dir(out_dir: Path, step: int) -> Path:
    return out_dir / _CKPT_DIR / f"step-{step:08d}"


def latest_checkpoint(out_dir: str | os.PathLike[str]) -> Path | None:
    """The newest complete resumable checkpoint in ``out_dir/checkpoints`` (None if there is none)."""
    root = Path(out_dir) / _CKPT_DIR
    if not root.is_dir():
        return None
    done = [p for p in root.glob("step-*") if p.is_dir() and (p / _STATE_JSON).is_file() and p.name[5:].isdigit()]
    return max(done, key=lambda p: int(p.name[5:]), default=None)


# -- batches -----------------------------------------------------------------------------------------
def _collate_of(dataset: Dataset[Any]) -> Callable[[list[Any]], dict[str, torch.Tensor]]:
    fn = getattr(dataset, "collate", None)
    if callable(fn):
        return cast(Callable[[list[Any]], dict[str, torch.Tensor]], fn)
    return default_collate


def _dataset_len(dataset: Dataset[Any], what: str) -> int:
    try:
        n = len(dataset)  # type: ignore[arg-type]
    except TypeError as exc:
        raise ConfigError(f"the {what} dataset must have a length (a map-style torch Dataset)") from exc
    return int(n)


class _Batches:
    """The batch order: epoch e is a DistributedSampler permutation seeded with seed + e, cut into batches."""

    def __init__(self, dataset: Dataset[Any], config: TrainConfig, ctx: DistContext) -> None:
        n = _dataset_len(dataset, "training")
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
        self.collate = _collate_of(dataset)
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


# -- the model calls (the one place that knows the model's and the loss's signatures) ----------------
@dataclass(frozen=True, slots=True)
class _Losses:
    total: torch.Tensor
    focal: torch.Tensor
    offset: torch.Tensor


def _forward(model: nn.Module, batch: Mapping[str, torch.Tensor]) -> Any:
    return model(
        text_ids=batch["text_ids"],
        text_mask=batch["text_mask"],
        bd=batch["bd"],
        obs=batch["observations"],
        actions=batch["actions"],
        t0=batch["t0"],
    )


def _train_loss(
    model: nn.Module, batch: Mapping[str, torch.Tensor], centres: torch.Tensor, config: TrainConfig
) -> _Losses:
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
        output = _forward(model, batch)
        parts = action_loss(
            output, batch["action_ids"], batch["actions"], centres, lam=config.lam, mask=batch.get("step_mask")
        )
    return _Losses(parts.total, parts.focal, parts.offset)


def _val_sums(
    model: nn.Module, dataset: Dataset[Any], centres: torch.Tensor, config: TrainConfig, ctx: DistContext
) -> float:
    """The validation criterion over the whole set (sharded over ranks), weighted by batch size."""
    n = _dataset_len(dataset, "validation")
    if n == 0:
        raise ConfigError("the validation dataset is empty; pass val_dataset=None to train without validation")
    collate = _collate_of(dataset)
    mine = list(range(ctx.rank, n, ctx.world_size))
    total = torch.zeros(2, dtype=torch.float64)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
            for i in range(0, len(mine), config.batch_size):
                indices = mine[i : i + config.batch_size]
                batch = collate([dataset[j] for j in indices])
                output = _forward(model, batch)
                value = validation_criterion(
                    output, batch["action_ids"], batch["actions"], centres, lam=config.lam, mask=batch.get("step_mask")
                )
                total[0] += float(value.total) * len(indices)
                total[1] += len(indices)
    finally:
        model.train(was_training)
    all_reduce_sum(total, ctx)
    return float(total[0] / total[1])


# -- optimiser state as safetensors + JSON ---------------------------------------------------------------
def _optimizer_to_files(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{index}.{key}"] = value
            else:
                scalars.setdefault(str(index), {})[key] = value
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in state["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars}


def _optimizer_from_files(
    optimizer: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any], source: Path
) -> None:
    try:
        groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in meta["param_groups"]]
        state: dict[int, dict[str, Any]] = {}
        for name, value in tensors.items():
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = value
        for index, entry in meta.get("scalars", {}).items():
            state.setdefault(int(index), {}).update(entry)
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise FormatError(
            f"the optimiser state in {source} does not fit this model's optimiser ({exc}); "
            "it belongs to another model: resume with the same model or start in a fresh out_dir"
        ) from exc


def _replace_dir(target: Path, write: Callable[[Path], object]) -> None:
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


@dataclass(frozen=True, slots=True)
class _Assets:
    """What is saved beside every model checkpoint."""

    tokenizer: TextTokenizer
    codec: KMeansActionCodec
    normalisation: Normalisation | None
    layout: MazeLayout | None = None
    maze: MazeConfig | None = None


# -- the trainer --------------------------------------------------------------------------------------------
@dataclass(slots=True)
class _RunState:
    step: int = 0
    best_val: float = math.inf
    best_step: int = 0
    history: list[TrainRecord] = field(default_factory=list)


class Trainer:
    """Trains a :class:`LanguageBDTransformer` on described trajectories; see the module docstring.

    The constructor only stores the configuration; :meth:`fit` does the work.
    """

    def __init__(self, config: TrainConfig | None = None) -> None:
        self.config = config if config is not None else TrainConfig()

    def _threads(self, ctx: DistContext) -> int:
        if self.config.num_threads is not None:
            return self.config.num_threads
        return max(1, physical_cores() // max(1, ctx.local_world_size))

    def fit(
        self,
        model: LanguageBDTransformer,
        train_dataset: Dataset[Any],
        val_dataset: Dataset[Any] | None,
        out_dir: str | os.PathLike[str],
        *,
        tokenizer: TextTokenizer,
        codec: KMeansActionCodec,
        progress: bool = True,
        resume: bool = True,
        layout: MazeLayout | None = None,
        maze: MazeConfig | None = None,
    ) -> TrainResult:
        """Train ``model`` in place for ``config.max_steps`` optimiser steps; write everything under ``out_dir``.

        If ``out_dir`` holds a resumable checkpoint, training continues from the latest one
        (``resume=False`` refuses to, to protect a finished run). The model's configuration
        and the numeric training settings must match the checkpoint's (:class:`ConfigError`
        otherwise). Under an initialised ``torch.distributed`` process group, training is
        data-parallel (see :mod:`langqd.model._ddp`). ``layout`` and ``maze``: the maze of the
        data, recorded in every checkpoint (:func:`~langqd.model.save_checkpoint`).
        """
        ctx = dist_context()
        out = Path(out_dir)
        if ctx.is_main:
            out.mkdir(parents=True, exist_ok=True)
        barrier(ctx)
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(self._threads(ctx))
        try:
            assets = _Assets(tokenizer, codec, getattr(train_dataset, "normalisation", None), layout, maze)
            return self._fit(model, train_dataset, val_dataset, out, assets, progress, resume, ctx)
        finally:
            torch.set_num_threads(previous_threads)

    def _fit(
        self,
        model: LanguageBDTransformer,
        train_dataset: Dataset[Any],
        val_dataset: Dataset[Any] | None,
        out: Path,
        assets: _Assets,
        progress: bool,
        resume: bool,
        ctx: DistContext,
    ) -> TrainResult:
        cfg = self.config
        tokenizer, codec = assets.tokenizer, assets.codec
        if not codec.fitted or codec.n_bins != model.config.head_bins:
            raise ConfigError(
                f"the codec has bins {codec.n_bins if codec.fitted else '(unfitted)'} but the model's heads are "
                f"{model.config.head_bins}; build the model with head_bins=codec.n_bins from the codec of the dataset"
            )
        if not tokenizer.fitted or tokenizer.vocab_size_ > model.config.vocab_size:
            raise ConfigError(
                "the tokenizer is unfitted or has more tokens than the model embeds "
                f"(vocab_size={model.config.vocab_size}); build the model with vocab_size=tokenizer.vocab_size_"
            )
        batches = _Batches(train_dataset, cfg, ctx)
        centres = torch.from_numpy(codec.centre_table())
        groups = weight_decay_groups(model, cfg.weight_decay)
        optimizer = torch.optim.AdamW(
            [{"params": g["params"], "weight_decay": g["weight_decay"]} for g in groups],
            lr=lr_at(cfg, 0),
            betas=cfg.betas,
            eps=cfg.eps,
            weight_decay=cfg.weight_decay,
            foreach=False,
        )
        torch.manual_seed(cfg.seed + ctx.rank)
        state = _RunState()
        found = latest_checkpoint(out)
        resumed_from: int | None = None
        if found is not None:
            if not resume:
                raise ConfigError(
                    f"{out} already holds training checkpoints (latest {found.name}); pass resume=True to continue "
                    "that run or choose a fresh out_dir"
                )
            state = self._restore(found, model, optimizer, ctx)
            resumed_from = state.step
        if ctx.is_main:
            if resumed_from is None:
                _append_metrics(out, self._start_event(groups, ctx))
            else:
                _append_metrics(out, {"event": "resume", "step": resumed_from, "checkpoint": str(found)})
        net: nn.Module = model
        if ctx.distributed:
            net = nn.parallel.DistributedDataParallel(model)
        model.train()
        sums = torch.zeros(4, dtype=torch.float64)  # loss, focal, offset, grad norm since the last record
        count = 0
        started = time.perf_counter()
        stream = batches.from_step(state.step)
        with ProgressBar(
            total=cfg.max_steps, initial=state.step, desc="train", enabled=progress and ctx.is_main
        ) as bar:
            while state.step < cfg.max_steps:
                epoch, batch = next(stream)
                lr = lr_at(cfg, state.step)
                for group in optimizer.param_groups:
                    group["lr"] = lr
                losses = _train_loss(net, batch, centres, cfg)
                optimizer.zero_grad(set_to_none=True)
                losses.total.backward()  # type: ignore[no-untyped-call]
                # with max_norm=inf the norm is measured and the gradients are left as they are
                clip = cfg.grad_clip if cfg.grad_clip is not None else math.inf
                grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), clip))
                optimizer.step()
                state.step += 1
                sums += torch.tensor(
                    [losses.total.item(), losses.focal.item(), losses.offset.item(), grad_norm], dtype=torch.float64
                )
                count += 1
                bar.update(1, loss=f"{losses.total.item():.4f}", lr=f"{lr:.2e}")
                last = state.step == cfg.max_steps
                checkpoint = state.step % cfg.checkpoint_every == 0 or last
                evaluate = val_dataset is not None and (state.step % cfg.eval_every == 0 or last)
                # a record closes at every checkpoint too, so a resumed run's history equals an uninterrupted one
                if state.step % cfg.log_every == 0 or evaluate or checkpoint:
                    val = _val_sums(model, val_dataset, centres, cfg, ctx) if evaluate and val_dataset else None
                    mean = (sums / max(count, 1)).tolist()
                    if ctx.distributed:  # the training losses are per rank: report their mean over ranks
                        reduced = all_reduce_sum(torch.tensor(mean[:3], dtype=torch.float64), ctx) / ctx.world_size
                        mean[:3] = reduced.tolist()
                    record = TrainRecord(state.step, epoch, lr, mean[0], mean[1], mean[2], mean[3], val)
                    state.history.append(record)
                    sums.zero_()
                    count = 0
                    if ctx.is_main:
                        _append_metrics(out, {**record.to_json(), "elapsed_s": time.perf_counter() - started})
                    if val is not None and val < state.best_val:
                        state.best_val, state.best_step = val, state.step
                        if ctx.is_main:
                            self._save_model(out / _BEST_DIR, model, assets, state, kind="best")
                        barrier(ctx)
                if checkpoint:
                    self._save_resumable(out, model, optimizer, assets, state, ctx)
        if ctx.is_main:
            self._save_model(out / _FINAL_DIR, model, assets, state, kind="final")
        barrier(ctx)
        diff = replica_max_abs_diff(model, ctx)
        best = out / _BEST_DIR if math.isfinite(state.best_val) else out / _FINAL_DIR
        return TrainResult(
            checkpoint=best,
            best_val_loss=state.best_val if math.isfinite(state.best_val) else math.nan,
            history=tuple(state.history),
            last_checkpoint=out / _FINAL_DIR,
            resumed_from=resumed_from,
            replica_max_abs_diff=diff,
            best_step=state.best_step,
        )

    # -- helpers ---------------------------------------------------------------------------------------------
    def _start_event(self, groups: Sequence[Mapping[str, Any]], ctx: DistContext) -> dict[str, Any]:
        return {
            "event": "start",
            "train_config": self.config.model_dump(mode="json"),
            "world_size": ctx.world_size,
            "threads": torch.get_num_threads(),
            "decay": list(groups[0]["names"]),
            "no_decay": list(groups[1]["names"]),
        }

    def _state_json(self, model: LanguageBDTransformer, state: _RunState) -> dict[str, Any]:
        return {
            "format": TRAIN_STATE_FORMAT,
            "version": TRAIN_STATE_VERSION,
            "train_config": self.config.model_dump(mode="json"),
            "model_config": model.config.model_dump(mode="json"),
            "step": state.step,
            "best_val_loss": state.best_val if math.isfinite(state.best_val) else None,
            "best_step": state.best_step,
            "history": [r.to_json() for r in state.history],
        }

    def _save_model(
        self, directory: Path, model: LanguageBDTransformer, assets: _Assets, state: _RunState, *, kind: str
    ) -> None:
        extra = {
            "kind": kind,
            "step": state.step,
            "val_loss": state.best_val if kind == "best" else None,
            "train_config": self.config.model_dump(mode="json"),
        }
        _replace_dir(
            directory,
            lambda tmp: save_checkpoint(
                tmp,
                model,
                assets.tokenizer,
                assets.codec,
                extra=extra,
                normalisation=assets.normalisation,
                layout=assets.layout,
                maze=assets.maze,
            ),
        )

    def _save_resumable(
        self,
        out: Path,
        model: LanguageBDTransformer,
        optimizer: torch.optim.Optimizer,
        assets: _Assets,
        state: _RunState,
        ctx: DistContext,
    ) -> None:
        rng = all_gather_bytes(torch.get_rng_state(), ctx)  # every rank's dropout stream
        if ctx.is_main:

            def write(tmp: Path) -> None:
                save_checkpoint(
                    tmp,
                    model,
                    assets.tokenizer,
                    assets.codec,
                    extra={"kind": "resumable", "step": state.step},
                    normalisation=assets.normalisation,
                    layout=assets.layout,
                    maze=assets.maze,
                )
                tensors, optim_meta = _optimizer_to_files(optimizer)
                tensors.update({f"rng.rank{r}": t for r, t in enumerate(rng)})
                meta = {"format": f"{TRAIN_STATE_FORMAT}.tensors"}
                sha = save_tensors(tmp / _OPTIM_TENSORS, tensors, metadata=meta)
                document = self._state_json(model, state)
                document.update({"optimizer": optim_meta, "tensors_sha256": sha, "world_size": ctx.world_size})
                atomic_write_json(tmp / _STATE_JSON, document)  # last: its presence marks a complete checkpoint

            target = _step_dir(out, state.step)
            _replace_dir(target, write)
            kept = sorted((p for p in target.parent.glob("step-*") if p.name[5:].isdigit()), key=lambda p: p.name)
            for old in kept[: -self.config.keep_checkpoints]:
                shutil.rmtree(old, ignore_errors=True)
        barrier(ctx)

    def _restore(
        self, directory: Path, model: LanguageBDTransformer, optimizer: torch.optim.Optimizer, ctx: DistContext
    ) -> _RunState:
        document = read_json(directory / _STATE_JSON, what="training state")
        if not isinstance(document, dict) or document.get("format") != TRAIN_STATE_FORMAT:
            raise FormatError(f"{directory / _STATE_JSON} is not a langqd training state; remove {directory}")
        if document.get("version") != TRAIN_STATE_VERSION:
            raise FormatError(
                f"{directory / _STATE_JSON} has training-state version {document.get('version')!r}; "
                f"this langqd reads {TRAIN_STATE_VERSION}. Resume with the langqd that wrote it or start afresh"
            )
        stored = model_config_of(directory)
        if stored != model.config:
            diff = "; ".join(config_differences(stored, model.config))
            raise ConfigError(
                f"the checkpoint {directory} was trained with another model configuration ({diff}); "
                "resume with the same model configuration or use a fresh out_dir"
            )
        saved_cfg = dict(document.get("train_config", {}))
        mine = self.config.model_dump(mode="json")
        changed = sorted(k for k in mine if k not in _RESUMABLE_FIELDS and saved_cfg.get(k) != mine[k])
        if changed:
            detail = ", ".join(f"{k}: {saved_cfg.get(k)!r} -> {mine[k]!r}" for k in changed)
            raise ConfigError(
                f"cannot resume {directory}: the training settings changed ({detail}); "
                "resume with the original TrainConfig or use a fresh out_dir"
            )
        if int(document.get("world_size", 1)) != ctx.world_size:
            raise ConfigError(
                f"{directory} was written by a run with {document.get('world_size')} processes, this one has "
                f"{ctx.world_size}; resume with the same number of processes or use a fresh out_dir"
            )
        from langqd.model._checkpoint import read_manifest

        manifest = read_manifest(directory)
        weights = load_tensors(
            directory / manifest["files"]["weights"]["name"],
            sha256=manifest["files"]["weights"].get("sha256"),
            what="weights file",
        )
        load_state_into(model, weights, directory)
        tensors = load_tensors(
            directory / _OPTIM_TENSORS, sha256=document.get("tensors_sha256"), what="optimiser state file"
        )
        rng = tensors.pop(f"rng.rank{ctx.rank}", None)
        for key in [k for k in tensors if k.startswith("rng.")]:
            tensors.pop(key)
        _optimizer_from_files(optimizer, tensors, document.get("optimizer", {}), directory)
        if rng is not None:
            torch.set_rng_state(rng)
        best = document.get("best_val_loss")
        return _RunState(
            step=int(document["step"]),
            best_val=math.inf if best is None else float(best),
            best_step=int(document.get("best_step", 0)),
            history=[TrainRecord.from_json(r) for r in document.get("history", [])],
        )
