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

:class:`Trainer` is defined here; it runs the loop of SPEC section 6 on CPU (or in several
processes, see :mod:`langqd.model._ddp`), and the pieces it is made of live beside it:

* **optimiser**: AdamW with betas (0.9, 0.95) and decoupled weight decay on the matrices
  only (:func:`weight_decay_groups` says which tensors and why; :mod:`langqd.model._optim`);
* **schedule**: linear warm-up to ``lr`` then cosine decay to ``min_lr`` at ``max_steps``,
  updated at **every optimiser step** (:func:`lr_at`; :mod:`langqd.model._schedule`);
* **step**: optional bf16 autocast (fast on CPUs with AMX), gradient-norm clipping; the loss of
  a batch and the validation criterion are :mod:`langqd.model._train_step`'s;
* **validation**: the validation criterion (SPEC section 6: the offset of the *predicted*
  cluster) over the whole validation set every ``eval_every`` steps; the best model is kept
  as a loadable checkpoint in ``out_dir/best``;
* **records**: ``out_dir/metrics.jsonl`` (append-only, one JSON object per line;
  :mod:`langqd.model._run_dir`), :class:`TrainRecord` rows (:mod:`langqd.model._train_records`)
  and a progress bar;
* **checkpoints** every ``checkpoint_every`` steps in ``out_dir/checkpoints/step-XXXXXXXX``:
  the model checkpoint of :mod:`langqd.model._checkpoint` plus the optimiser state
  (safetensors + JSON), the RNG states and the history. Calling :meth:`Trainer.fit` again
  with the same arguments resumes from the latest one and ends with the same weights as an
  uninterrupted run (same seed, same thread count, fp32).

Batches are drawn by a ``DistributedSampler`` (one replica in a single process) re-seeded
with ``seed + epoch`` at every epoch, so the batch order is a pure function of the seed and
the step: resuming needs no iterator state (:mod:`langqd.model._batches`). The settings are
:class:`TrainConfig` (:mod:`langqd.model._train_config`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import Dataset

from langqd._core._io import atomic_write_json, read_json
from langqd._core._progress import ProgressBar
from langqd.envs import MazeConfig, MazeLayout
from langqd.errors import ConfigError, FormatError
from langqd.model._action_codec import KMeansActionCodec
from langqd.model._batches import Batches
from langqd.model._checkpoint import config_differences, model_config_of, save_checkpoint, save_tensors
from langqd.model._configs import TrainConfig
from langqd.model._cpu import physical_cores, torch_threads
from langqd.model._dist import (
    DistContext,
    all_gather_bytes,
    all_reduce_sum,
    barrier,
    dist_context,
    replica_max_abs_diff,
)
from langqd.model._normalisation import Normalisation
from langqd.model._optim import adamw, optimizer_step, optimizer_to_files, restore_optimizer, weight_decay_groups
from langqd.model._prepare import TrainingData, prepare_training
from langqd.model._route_reader_train import (
    RouteExamples,
    RouteReaderResult,
    RouteReaderTrainConfig,
    RouteReaderTrainer,
)
from langqd.model._run_dir import (
    BEST_DIR,
    FINAL_DIR,
    STATE_JSON,
    append_metrics,
    changed_settings,
    latest_checkpoint,
    load_weights,
    prune_checkpoints,
    read_metrics,
    replace_dir,
    step_dir,
)
from langqd.model._schedule import lr_at, set_lr
from langqd.model._tokenizer import TextTokenizer
from langqd.model._train_config import DDPJob
from langqd.model._train_records import TrainRecord, TrainResult
from langqd.model._train_step import Losses, train_loss, validation_loss
from langqd.model._transformer import LanguageBDTransformer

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

_TRAIN_STATE_FORMAT = "langqd.train_state"
_TRAIN_STATE_VERSION = 1
_OPTIM_TENSORS = "optimizer.safetensors"

# Fields that only change how a run is carried out, never its numbers: a resumed run may change them.
_RESUMABLE_FIELDS = frozenset(
    {"eval_every", "checkpoint_every", "log_every", "keep_checkpoints", "num_workers", "num_threads"}
)


@dataclass(frozen=True, slots=True)
class _Assets:
    """What is saved beside every model checkpoint."""

    tokenizer: TextTokenizer
    codec: KMeansActionCodec
    normalisation: Normalisation | None
    layout: MazeLayout | None = None
    maze: MazeConfig | None = None

    def save(
        self,
        directory: Path,
        model: LanguageBDTransformer,
        extra: Mapping[str, Any],
    ) -> None:
        """Write the model checkpoint of ``model`` with these assets into ``directory``."""
        save_checkpoint(
            directory,
            model,
            self.tokenizer,
            self.codec,
            extra=dict(extra),
            normalisation=self.normalisation,
            layout=self.layout,
            maze=self.maze,
        )


# -- the trainer --------------------------------------------------------------------------------------------
@dataclass(slots=True)
class _RunState:
    """The progress a checkpoint saves: steps done, the best validation so far, the history."""

    step: int = 0
    best_val: float = math.inf
    best_step: int = 0
    history: list[TrainRecord] = field(default_factory=list)


@dataclass(slots=True)
class _Window:
    """Sums of the training loss, its parts and the gradient norm since the last record (float64)."""

    sums: torch.Tensor = field(default_factory=lambda: torch.zeros(4, dtype=torch.float64))
    count: int = 0

    def add(self, losses: Losses, grad_norm: float) -> None:
        """Add one optimiser step."""
        self.sums += torch.tensor(
            [losses.total.item(), losses.focal.item(), losses.offset.item(), grad_norm], dtype=torch.float64
        )
        self.count += 1

    def close(self) -> list[float]:
        """The means since the last record (loss, focal, offset, grad norm); start a new window."""
        mean: list[float] = (self.sums / max(self.count, 1)).tolist()
        self.sums.zero_()
        self.count = 0
        return mean


@dataclass(slots=True)
class _Run:
    """One call of :meth:`Trainer.fit`: what its phases share, and the progress (``state``) they move."""

    model: LanguageBDTransformer
    net: nn.Module  # the model, or its DistributedDataParallel wrapper
    batches: Batches
    val_dataset: Dataset[Any] | None
    out: Path
    assets: _Assets
    ctx: DistContext
    optimizer: torch.optim.Optimizer
    centres: torch.Tensor
    state: _RunState
    resumed_from: int | None = None
    started: float = 0.0


class Trainer:
    """Trains a :class:`~langqd.model.LanguageBDTransformer` on described trajectories; see the module docstring.

    The constructor only stores the configuration; :meth:`fit` does the work.
    """

    def __init__(self, config: TrainConfig | None = None) -> None:
        self.config = config if config is not None else TrainConfig()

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
        with torch_threads(self.config.num_threads, processes=ctx.local_world_size):
            assets = _Assets(tokenizer, codec, getattr(train_dataset, "normalisation", None), layout, maze)
            _check_assets(model, assets)
            run = self._start(model, train_dataset, val_dataset, out, assets, resume, ctx)
            self._loop(run, progress)
            return self._finish(run)

    # -- the phases ------------------------------------------------------------------------------------------
    def _start(
        self,
        model: LanguageBDTransformer,
        train_dataset: Dataset[Any],
        val_dataset: Dataset[Any] | None,
        out: Path,
        assets: _Assets,
        resume: bool,
        ctx: DistContext,
    ) -> _Run:
        """Batches, optimiser and seeds; the state of the latest checkpoint when resuming; the first metrics line."""
        cfg = self.config
        batches = Batches(train_dataset, cfg, ctx)
        centres = torch.from_numpy(assets.codec.centre_table())
        optimizer, groups = adamw(model, lr=lr_at(cfg, 0), betas=cfg.betas, weight_decay=cfg.weight_decay, eps=cfg.eps)
        torch.manual_seed(cfg.seed + ctx.rank)
        run = _Run(model, model, batches, val_dataset, out, assets, ctx, optimizer, centres, _RunState())
        found = latest_checkpoint(out)
        if found is not None:
            if not resume:
                raise ConfigError(
                    f"{out} already holds training checkpoints (latest {found.name}); pass resume=True to continue "
                    "that run or choose a fresh out_dir"
                )
            run.state = self._restore(found, model, optimizer, ctx)
            run.resumed_from = run.state.step
        if ctx.is_main:
            if run.resumed_from is None:
                append_metrics(out, self._start_event(groups, ctx))
            else:
                append_metrics(out, {"event": "resume", "step": run.resumed_from, "checkpoint": str(found)})
        if ctx.distributed:
            run.net = nn.parallel.DistributedDataParallel(model)
        model.train()
        run.started = time.perf_counter()
        return run

    def _loop(self, run: _Run, progress: bool) -> None:
        """Optimiser steps up to ``max_steps``; a record, a validation and a checkpoint when each is due."""
        cfg, state = self.config, run.state
        window = _Window()
        stream = run.batches.from_step(state.step)
        enabled = progress and run.ctx.is_main
        with ProgressBar(total=cfg.max_steps, initial=state.step, desc="train", enabled=enabled) as bar:
            while state.step < cfg.max_steps:
                epoch, batch = next(stream)
                lr = set_lr(run.optimizer, cfg, state.step)
                losses = train_loss(run.net, batch, run.centres, cfg)
                grad_norm = optimizer_step(run.optimizer, run.model, losses.total, cfg.grad_clip)
                state.step += 1
                window.add(losses, grad_norm)
                bar.update(1, loss=f"{losses.total.item():.4f}", lr=f"{lr:.2e}")
                last = state.step == cfg.max_steps
                checkpoint = state.step % cfg.checkpoint_every == 0 or last
                evaluate = run.val_dataset is not None and (state.step % cfg.eval_every == 0 or last)
                # a record closes at every checkpoint too, so a resumed run's history equals an uninterrupted one
                if state.step % cfg.log_every == 0 or evaluate or checkpoint:
                    self._record(run, window.close(), epoch, lr, evaluate)
                if checkpoint:
                    self._save_resumable(run)

    def _record(self, run: _Run, mean: list[float], epoch: int, lr: float, evaluate: bool) -> None:
        """Close a history row (validating first if ``evaluate``); keep the model in ``best/`` if it improved."""
        cfg, ctx, state = self.config, run.ctx, run.state
        val = (
            validation_loss(run.model, run.val_dataset, run.centres, cfg, ctx) if evaluate and run.val_dataset else None
        )
        if ctx.distributed:  # the training losses are per rank: report their mean over ranks
            reduced = all_reduce_sum(torch.tensor(mean[:3], dtype=torch.float64), ctx) / ctx.world_size
            mean[:3] = reduced.tolist()
        record = TrainRecord(state.step, epoch, lr, mean[0], mean[1], mean[2], mean[3], val)
        state.history.append(record)
        if ctx.is_main:
            append_metrics(run.out, {**record.to_json(), "elapsed_s": time.perf_counter() - run.started})
        if val is not None and val < state.best_val:
            state.best_val, state.best_step = val, state.step
            if ctx.is_main:
                self._save_model(run, BEST_DIR, kind="best")
            barrier(ctx)

    def _finish(self, run: _Run) -> TrainResult:
        """Write ``final/``, check the replicas agree, and say where the best checkpoint is."""
        if run.ctx.is_main:
            self._save_model(run, FINAL_DIR, kind="final")
        barrier(run.ctx)
        diff = replica_max_abs_diff(run.model, run.ctx)
        state, out = run.state, run.out
        best = out / BEST_DIR if math.isfinite(state.best_val) else out / FINAL_DIR
        return TrainResult(
            checkpoint=best,
            best_val_loss=state.best_val if math.isfinite(state.best_val) else math.nan,
            history=tuple(state.history),
            last_checkpoint=out / FINAL_DIR,
            resumed_from=run.resumed_from,
            replica_max_abs_diff=diff,
            best_step=state.best_step,
        )

    # -- files -----------------------------------------------------------------------------------------------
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
            "format": _TRAIN_STATE_FORMAT,
            "version": _TRAIN_STATE_VERSION,
            "train_config": self.config.model_dump(mode="json"),
            "model_config": model.config.model_dump(mode="json"),
            "step": state.step,
            "best_val_loss": state.best_val if math.isfinite(state.best_val) else None,
            "best_step": state.best_step,
            "history": [r.to_json() for r in state.history],
        }

    def _save_model(self, run: _Run, name: str, *, kind: str) -> None:
        extra = {
            "kind": kind,
            "step": run.state.step,
            "val_loss": run.state.best_val if kind == "best" else None,
            "train_config": self.config.model_dump(mode="json"),
        }
        replace_dir(run.out / name, lambda tmp: run.assets.save(tmp, run.model, extra))

    def _save_resumable(self, run: _Run) -> None:
        ctx, state = run.ctx, run.state
        rng = all_gather_bytes(torch.get_rng_state(), ctx)  # every rank's dropout stream
        if ctx.is_main:

            def write(tmp: Path) -> None:
                run.assets.save(tmp, run.model, {"kind": "resumable", "step": state.step})
                tensors, optim_meta = optimizer_to_files(run.optimizer)
                tensors.update({f"rng.rank{r}": t for r, t in enumerate(rng)})
                meta = {"format": f"{_TRAIN_STATE_FORMAT}.tensors"}
                sha = save_tensors(tmp / _OPTIM_TENSORS, tensors, metadata=meta)
                document = self._state_json(run.model, state)
                document.update({"optimizer": optim_meta, "tensors_sha256": sha, "world_size": ctx.world_size})
                # last: its presence marks a complete checkpoint
                atomic_write_json(tmp / STATE_JSON, document)

            replace_dir(step_dir(run.out, state.step), write)
            prune_checkpoints(run.out, self.config.keep_checkpoints)
        barrier(ctx)

    def _restore(
        self,
        directory: Path,
        model: LanguageBDTransformer,
        optimizer: torch.optim.Optimizer,
        ctx: DistContext,
    ) -> _RunState:
        document = self._resumable_state(directory, model, ctx)
        load_weights(model, directory)
        restore_optimizer(
            optimizer, directory / _OPTIM_TENSORS, document, rng_key=f"rng.rank{ctx.rank}", source=directory
        )
        best = document.get("best_val_loss")
        return _RunState(
            step=int(document["step"]),
            best_val=math.inf if best is None else float(best),
            best_step=int(document.get("best_step", 0)),
            history=[TrainRecord.from_json(r) for r in document.get("history", [])],
        )

    def _resumable_state(self, directory: Path, model: LanguageBDTransformer, ctx: DistContext) -> dict[str, Any]:
        """The checkpoint's training state, once its format, model, settings and process count match this run."""
        document = read_json(directory / STATE_JSON, what="training state")
        if not isinstance(document, dict) or document.get("format") != _TRAIN_STATE_FORMAT:
            raise FormatError(f"{directory / STATE_JSON} is not a langqd training state; remove {directory}")
        if document.get("version") != _TRAIN_STATE_VERSION:
            raise FormatError(
                f"{directory / STATE_JSON} has training-state version {document.get('version')!r}; "
                f"this langqd reads {_TRAIN_STATE_VERSION}. Resume with the langqd that wrote it or start afresh"
            )
        stored = model_config_of(directory)
        if stored != model.config:
            diff = "; ".join(config_differences(stored, model.config))
            raise ConfigError(
                f"the checkpoint {directory} was trained with another model configuration ({diff}); "
                "resume with the same model configuration or use a fresh out_dir"
            )
        saved = dict(document.get("train_config", {}))
        mine = self.config.model_dump(mode="json")
        advice = "resume with the original TrainConfig or use a fresh out_dir"
        changed_settings(directory, saved, mine, _RESUMABLE_FIELDS, advice)
        if int(document.get("world_size", 1)) != ctx.world_size:
            raise ConfigError(
                f"{directory} was written by a run with {document.get('world_size')} processes, this one has "
                f"{ctx.world_size}; resume with the same number of processes or use a fresh out_dir"
            )
        return document


def _check_assets(model: LanguageBDTransformer, assets: _Assets) -> None:
    """Refuse a codec or tokenizer that does not fit the model's heads or embedding."""
    codec, tokenizer = assets.codec, assets.tokenizer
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
