"""Training a :class:`SteeringModel`: i.i.d. hindsight batches, closed-loop validation, exact resume.

:class:`SteeringTrainer` minimises the negative log-likelihood of the repertoire's grid actions
given :func:`~langqd.model.goal_features` and the prompt, on batches that
:meth:`GoalDataset.batch` draws as a pure function of ``(seed, step)``: resuming from a
checkpoint needs no iterator state and, in fp32 with the same thread count, ends with the same
weights as an uninterrupted run.

Model selection is **closed loop**, on what a user sees: every ``eval_every`` steps the
current model drives one rollout per validation case (its description as the prompt, its final
position as the target) and the checkpoint with the lowest mean BD error over those rollouts is
kept in ``out_dir/best``. The action NLL on validation steps is logged beside it.

Files under ``out_dir``: ``metrics.jsonl`` (one JSON record per line), ``best/`` and ``final/``
(loadable with :func:`~langqd.model.load_steering_checkpoint`) and
``checkpoints/step-XXXXXXXX/`` (the model plus the optimiser state, safetensors + JSON).

Under an initialised ``torch.distributed`` process group (``langqd train --nproc N``, see
:mod:`langqd.pipeline._torchrun`) training is data-parallel, as the transformer's
:class:`~langqd.model.Trainer` is: the loss is computed under ``DistributedDataParallel``
(rank 0's initial weights are broadcast, the gradients averaged); rank ``r`` of ``N`` takes
the slots ``r, r + N, ...`` of every batch (``n_traj / N`` each: :meth:`GoalDataset.batch`
with ``shard``), so the ranks together train on the one-process batches; the closed-loop
validation runs on rank 0 and its numbers are broadcast, so every rank takes the same
best-checkpoint decision; rank 0 alone writes metrics and checkpoints (every rank's RNG
state is gathered into the resumable ones, and a resume needs the same number of processes).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from langqd._core._io import atomic_write_json, read_json
from langqd._core._progress import ProgressBar
from langqd.envs import BatchSimulator, MazeConfig, MazeLayout, layout_or_paper, rollout
from langqd.errors import ConfigError, FormatError
from langqd.model._checkpoint import save_tensors
from langqd.model._configs import SteeringTrainConfig
from langqd.model._cpu import torch_threads
from langqd.model._dist import (
    DistContext,
    all_gather_bytes,
    all_reduce_sum,
    barrier,
    broadcast_from_main,
    dist_context,
    replica_max_abs_diff,
)
from langqd.model._goal_dataset import GoalBatch, GoalDataset
from langqd.model._optim import adamw, optimizer_step, optimizer_to_files, restore_optimizer
from langqd.model._run_dir import (
    BEST_DIR,
    FINAL_DIR,
    STATE_JSON,
    append_metrics,
    changed_settings,
    latest_checkpoint,
    load_weights,
    prune_checkpoints,
    replace_dir,
    step_dir,
)
from langqd.model._schedule import lr_at, set_lr
from langqd.model._steering import SteeringModel, goal_features
from langqd.model._steering_checkpoint import save_steering_checkpoint
from langqd.model._steering_policy import SteeringConditioned, SteeringPolicy
from langqd.model._tokenizer import TextTokenizer

__all__ = ["SteeringTrainResult", "SteeringTrainer", "closed_loop_errors"]

_OPTIM = "optimizer.safetensors"
_STATE_FORMAT = "langqd.steering_train_state"
#: The closed-loop validation's numbers, in the order rank 0 broadcasts them.
_VAL_KEYS = ("val_nll", "val_mean_error", "val_median_error", "val_success")
_RESUMABLE = frozenset({"eval_every", "checkpoint_every", "log_every", "keep_checkpoints", "num_threads", "val_cases"})


@dataclass(frozen=True, slots=True)
class SteeringTrainResult:
    """What :meth:`SteeringTrainer.fit` returns: the best checkpoint (closed loop), the last, the history."""

    checkpoint: Path
    last_checkpoint: Path
    best_step: int
    best_val_error: float
    history: tuple[dict[str, Any], ...]
    resumed_from: int | None = None
    replica_max_abs_diff: float = 0.0  # largest |w_rank - w_0| at the end (0.0 in one process)


def closed_loop_errors(
    policy: SteeringPolicy, dataset: GoalDataset, examples: np.ndarray, *, seed: int = 0, maze: MazeConfig | None = None
) -> np.ndarray:
    """BD errors (fractions of the diagonal) of one rollout per validation example, prompt and final target as given."""
    ids = dataset.text_ids[examples]
    width = int(dataset.text_lengths[examples].max())
    ids = ids[:, :width]
    mask = np.arange(width)[None, :] < dataset.text_lengths[examples][:, None]
    goals = dataset.positions[dataset.example_rows[examples], -1].astype(np.float64)
    conditioned = SteeringConditioned(policy, ids, mask, goals, seed)
    settings = maze if maze is not None else policy.maze
    out = rollout(conditioned, BatchSimulator(policy.layout, settings, n=len(examples)), steps=dataset.steps)
    reached = out.poses[:, -1, :2]
    err: np.ndarray = np.linalg.norm(reached - goals, axis=1) / policy.layout.diagonal
    return err


def _batch_loss(model: SteeringModel, batch: GoalBatch, bf16: bool) -> torch.Tensor:
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        prompts = model.encode_text(batch.text_ids, batch.text_mask)
        features = goal_features(batch.observations, batch.poses, batch.goals, batch.steps_left, model.config)
        loss: torch.Tensor = model(features, prompts, batch.rows, batch.actions)
    return loss


class _BatchLoss(nn.Module):
    """The training loss of one batch as one module call, so that ``DistributedDataParallel`` wraps the whole step."""

    def __init__(self, model: SteeringModel, bf16: bool) -> None:
        super().__init__()
        self.model = model
        self.bf16 = bf16

    def forward(self, batch: GoalBatch) -> torch.Tensor:
        """The mean action NLL of ``batch``."""
        return _batch_loss(self.model, batch, self.bf16)


@dataclass(slots=True)
class _Progress:
    """What a resumable checkpoint saves: steps done, the best closed-loop error so far, the history."""

    step: int = 0
    best_val: float = math.inf
    best_step: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)


@dataclass(slots=True)
class _Run:
    """One call of :meth:`SteeringTrainer.fit`: what its phases share, and the progress they move."""

    model: SteeringModel
    net: nn.Module  # the batch loss of the model, or its DistributedDataParallel wrapper
    train: GoalDataset
    val: GoalDataset | None
    examples: np.ndarray | None  # the validation cases driven at each evaluation
    saving: _Saver
    optimizer: torch.optim.Optimizer
    state: _Progress
    ctx: DistContext
    resumed_from: int | None = None
    started: float = 0.0


class SteeringTrainer:
    """Trains a :class:`SteeringModel` on a :class:`GoalDataset`; see the module docstring."""

    def __init__(self, config: SteeringTrainConfig | None = None) -> None:
        self.config = config if config is not None else SteeringTrainConfig()

    def fit(
        self,
        model: SteeringModel,
        train: GoalDataset,
        val: GoalDataset | None,
        out_dir: str | os.PathLike[str],
        *,
        tokenizer: TextTokenizer,
        layout: MazeLayout | None = None,
        maze: MazeConfig | None = None,
        progress: bool = True,
        resume: bool = True,
    ) -> SteeringTrainResult:
        """Train ``model`` in place for ``config.max_steps`` steps; write everything under ``out_dir``.

        ``layout`` / ``maze``: the maze of the data (default: the paper's), recorded in every
        checkpoint and used by the closed-loop validation. An ``out_dir`` with checkpoints is
        resumed (``resume=False`` refuses to); the model and training settings must match.
        Under an initialised process group training is data-parallel (see the module
        docstring); ``n_traj`` must then be divisible by the number of processes.
        """
        cfg = self.config
        ctx = dist_context()
        if cfg.n_traj % ctx.world_size:
            raise ConfigError(
                f"n_traj {cfg.n_traj} is not divisible by the {ctx.world_size} processes; every process takes "
                "n_traj / processes slots of each batch: pick an n_traj that is a multiple of the process count"
            )
        layout = layout_or_paper(layout)
        maze = maze if maze is not None else MazeConfig(episode_steps=train.steps)
        if not tokenizer.fitted or tokenizer.vocab_size_ > model.config.vocab_size:
            raise ConfigError(
                "the tokenizer is unfitted or larger than the model's vocabulary; build the model from it"
            )
        out = Path(out_dir)
        if ctx.is_main:
            out.mkdir(parents=True, exist_ok=True)
        barrier(ctx)
        with torch_threads(cfg.num_threads, processes=ctx.local_world_size):
            saving = _Saver(out, model, tokenizer, layout, maze, cfg)
            run = self._start(model, train, val, saving, resume, ctx)
            self._loop(run, progress)
            return self._finish(run)

    # -- the phases ------------------------------------------------------------------------------------------
    def _start(
        self,
        model: SteeringModel,
        train: GoalDataset,
        val: GoalDataset | None,
        saving: _Saver,
        resume: bool,
        ctx: DistContext,
    ) -> _Run:
        """The optimiser; the state of the latest checkpoint when resuming; the first metrics line; the DDP wrap."""
        cfg, out = self.config, saving.out
        optimizer, _ = adamw(model, lr=lr_at(cfg, 0), betas=cfg.betas, weight_decay=cfg.weight_decay)
        run = _Run(model, _BatchLoss(model, cfg.bf16), train, val, None, saving, optimizer, _Progress(), ctx)
        found = latest_checkpoint(out)
        if found is not None:
            if not resume:
                raise ConfigError(
                    f"{out} already holds checkpoints ({found.name}); pass resume=True or a fresh out_dir"
                )
            run.state = saving.restore(found, optimizer, ctx)
            run.resumed_from = run.state.step
            if ctx.is_main:
                append_metrics(out, {"event": "resume", "step": run.resumed_from})
        elif ctx.is_main:
            append_metrics(
                out,
                {
                    "event": "start",
                    "train_config": cfg.model_dump(mode="json"),
                    "model_config": model.config.model_dump(mode="json"),
                    "parameters": model.num_parameters(),
                    "threads": torch.get_num_threads(),
                    "world_size": ctx.world_size,
                },
            )
        if ctx.distributed:  # the independent head leaves the left-wheel embedding out of the graph
            unused = model.config.head != "autoregressive"
            run.net = nn.parallel.DistributedDataParallel(run.net, find_unused_parameters=unused)
        if val is not None:
            run.examples = np.random.default_rng(cfg.seed).permutation(len(val))[: cfg.val_cases]
        model.train()
        run.started = time.perf_counter()
        return run

    def _loop(self, run: _Run, progress: bool) -> None:
        """Optimiser steps up to ``max_steps``; a record, a validation and a checkpoint when each is due."""
        cfg, state, ctx = self.config, run.state, run.ctx
        shard = (ctx.rank, ctx.world_size) if ctx.distributed else None
        losses: list[float] = []
        enabled = progress and ctx.is_main
        with ProgressBar(total=cfg.max_steps, initial=state.step, desc="train", enabled=enabled) as bar:
            while state.step < cfg.max_steps:
                lr = set_lr(run.optimizer, cfg, state.step)
                batch = run.train.batch(state.step, cfg.n_traj, cfg.steps_per_traj, shard=shard)
                loss = run.net(batch)
                optimizer_step(run.optimizer, run.model, loss, cfg.grad_clip)
                state.step += 1
                losses.append(float(loss.item()))
                bar.update(1, loss=f"{losses[-1]:.3f}", lr=f"{lr:.1e}")
                done = state.step == cfg.max_steps
                evaluate = run.examples is not None and (state.step % cfg.eval_every == 0 or done)
                if state.step % cfg.log_every == 0 or evaluate or done:
                    self._record(run, lr, float(np.mean(losses)), evaluate)
                    losses = []
                if state.step % cfg.checkpoint_every == 0 or done:
                    run.saving.resumable(run.optimizer, state, ctx)

    def _record(self, run: _Run, lr: float, loss: float, evaluate: bool) -> None:
        """Close a metrics record (validating first if ``evaluate``); keep the model in ``best/`` if it improved.

        With several processes the loss is the mean over the ranks' shares and the validation
        runs on rank 0, which broadcasts its numbers: every rank keeps the same record.
        """
        state, ctx = run.state, run.ctx
        if ctx.distributed:
            loss = float(all_reduce_sum(torch.tensor([loss], dtype=torch.float64), ctx)[0]) / ctx.world_size
        record: dict[str, Any] = {
            "step": state.step,
            "lr": lr,
            "loss": loss,
            "elapsed_s": time.perf_counter() - run.started,
        }
        if evaluate and run.val is not None and run.examples is not None:
            values = torch.zeros(len(_VAL_KEYS), dtype=torch.float64)
            if ctx.is_main:
                found = self._validate(run.model, run.saving, run.val, run.examples)
                values = torch.tensor([found[k] for k in _VAL_KEYS], dtype=torch.float64)
            broadcast_from_main(values, ctx)
            record.update(zip(_VAL_KEYS, values.tolist(), strict=True))
            if record["val_mean_error"] < state.best_val:
                state.best_val, state.best_step = record["val_mean_error"], state.step
                if ctx.is_main:
                    run.saving.model(BEST_DIR, state, kind="best")
                barrier(ctx)
        state.history.append(record)
        if ctx.is_main:
            append_metrics(run.saving.out, record)

    def _finish(self, run: _Run) -> SteeringTrainResult:
        """Write ``final/``, check the replicas agree, and say where the best checkpoint is."""
        state, out = run.state, run.saving.out
        if run.ctx.is_main:
            run.saving.model(FINAL_DIR, state, kind="final")
        barrier(run.ctx)
        diff = replica_max_abs_diff(run.model, run.ctx)
        best = out / BEST_DIR if math.isfinite(state.best_val) else out / FINAL_DIR
        return SteeringTrainResult(
            checkpoint=best,
            last_checkpoint=out / FINAL_DIR,
            best_step=state.best_step,
            best_val_error=state.best_val if math.isfinite(state.best_val) else math.nan,
            history=tuple(state.history),
            resumed_from=run.resumed_from,
            replica_max_abs_diff=diff,
        )

    def _validate(
        self, model: SteeringModel, saving: _Saver, val: GoalDataset, examples: np.ndarray
    ) -> dict[str, float]:
        model.eval()
        try:
            with torch.no_grad():
                nll = float(_batch_loss(model, val.batch(0, relabel=0.0, text_dropout=0.0, examples=examples), False))
            policy = SteeringPolicy(
                model, saving.tokenizer, layout=saving.layout, maze=saving.maze, seed=self.config.seed
            )
            errors = closed_loop_errors(policy, val, examples, seed=self.config.seed)
        finally:
            model.train()
        return {
            "val_nll": nll,
            "val_mean_error": float(errors.mean()),
            "val_median_error": float(np.median(errors)),
            "val_success": float((errors <= 0.05).mean()),
        }


@dataclass(frozen=True, slots=True)
class _Saver:
    """Writes the best / final model checkpoints and the resumable ones, and restores the latter."""

    out: Path
    net: SteeringModel
    tokenizer: TextTokenizer
    layout: MazeLayout
    maze: MazeConfig
    config: SteeringTrainConfig

    def _write_model(self, directory: Path, extra: dict[str, Any]) -> None:
        save_steering_checkpoint(
            directory,
            self.net,
            self.tokenizer,
            layout=self.layout,
            maze=self.maze.model_dump(mode="json"),
            extra=extra,
        )

    def model(self, name: str, state: _Progress, *, kind: str) -> None:
        best = state.best_val
        extra = {
            "kind": kind,
            "step": state.step,
            "val_mean_error": best if kind == "best" and math.isfinite(best) else None,
            "train_config": self.config.model_dump(mode="json"),
        }
        replace_dir(self.out / name, lambda tmp: self._write_model(tmp, extra))

    def resumable(self, optimizer: torch.optim.Optimizer, state: _Progress, ctx: DistContext) -> None:
        """Write the resumable checkpoint of ``state`` (rank 0; every rank's RNG state in it); every rank waits."""
        rng = all_gather_bytes(torch.get_rng_state(), ctx)

        def write(tmp: Path) -> None:
            self._write_model(tmp, {"kind": "resumable", "step": state.step})
            tensors, optim_meta = optimizer_to_files(optimizer)
            if ctx.distributed:
                tensors.update({f"rng.rank{r}": t for r, t in enumerate(rng)})
            else:
                tensors["rng"] = rng[0]
            sha = save_tensors(tmp / _OPTIM, tensors)
            best = state.best_val
            document = {
                "format": _STATE_FORMAT,
                "version": 1,
                "train_config": self.config.model_dump(mode="json"),
                "model_config": self.net.config.model_dump(mode="json"),
                "step": state.step,
                "best_val": best if math.isfinite(best) else None,
                "best_step": state.best_step,
                "history": state.history,
                "optimizer": optim_meta,
                "tensors_sha256": sha,
                "world_size": ctx.world_size,
            }
            atomic_write_json(tmp / STATE_JSON, document)  # last: marks a complete checkpoint

        if ctx.is_main:
            replace_dir(step_dir(self.out, state.step), write)
            prune_checkpoints(self.out, self.config.keep_checkpoints)
        barrier(ctx)

    def restore(self, directory: Path, optimizer: torch.optim.Optimizer, ctx: DistContext) -> _Progress:
        """The progress saved in ``directory``, with the weights, optimiser and this rank's RNG state loaded."""
        document = read_json(directory / STATE_JSON, what="training state")
        if not isinstance(document, dict) or document.get("format") != _STATE_FORMAT:
            raise FormatError(f"{directory / STATE_JSON} is not a steering training state; remove {directory}")
        if document.get("model_config") != self.net.config.model_dump(mode="json"):
            raise ConfigError(
                f"the checkpoint {directory} was trained with another SteeringConfig; resume with the same model "
                "configuration or use a fresh out_dir"
            )
        saved = dict(document.get("train_config", {}))
        changed_settings(directory, saved, self.config.model_dump(mode="json"), _RESUMABLE, "use a fresh out_dir")
        written = int(document.get("world_size", 1))
        if written != ctx.world_size:
            raise ConfigError(
                f"{directory} was written by a run with {written} processes, this one has {ctx.world_size}; "
                "resume with the same number of processes or use a fresh out_dir"
            )
        load_weights(self.net, directory)
        rng_key = f"rng.rank{ctx.rank}" if ctx.distributed else "rng"
        restore_optimizer(optimizer, directory / _OPTIM, document, rng_key=rng_key, source=directory)
        best = document.get("best_val")
        return _Progress(
            step=int(document["step"]),
            best_val=math.inf if best is None else float(best),
            best_step=int(document.get("best_step", 0)),
            history=list(document.get("history", [])),
        )
