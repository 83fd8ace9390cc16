"""Stage ``train``: split the described repertoire, fit tokenizer and codec, train the transformer (SPEC section 6)."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from langqd._core._io import read_json
from langqd._core._options import Checkpoint
from langqd.errors import FormatError
from langqd.model._configs import SteeringTrainConfig, TrainConfig
from langqd.pipeline._annotate_stage import load_repertoire
from langqd.pipeline._manifest import require_stage
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._torchrun import stage_processes, write_rank_report
from langqd.pipeline._train_data import (
    StageData,
    descriptions_of,
    init_checkpoint,
    maze_of,
    prepare_data,
    stage_tokenizer,
    steering_data,
    train_inputs,
    write_split,
)
from langqd.pipeline._train_stage_config import TrainStageConfig
from langqd.pipeline._world import repertoire_files
from langqd.qd import split_rows

if TYPE_CHECKING:
    from langqd.model._dist import DistContext

__all__ = ["checkpoint_dir", "read_split", "run_train"]


def read_split(train_dir: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (train, validation, test) repertoire rows of a ``train`` stage directory (``split.json``)."""
    manifest = require_stage(train_dir, "train")
    data = read_json(manifest.output("split"), what="split file")
    try:
        return tuple(np.asarray(data[k], dtype=np.int64) for k in ("train", "val", "test"))  # type: ignore[return-value]
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"{manifest.output('split')} is not a langqd split file ({exc!r})") from None


def _run_summary(
    model: str, rows: tuple[np.ndarray, np.ndarray, np.ndarray], train_data: Any, val_data: Any, tokenizer: Any
) -> dict[str, Any]:
    """The summary fields both models' runs share: the split's sizes, the examples, the vocabulary."""
    train_rows, val_rows, test_rows = rows
    return {
        "model": model,
        "train_rows": len(train_rows),
        "val_rows": len(val_rows),
        "val_rows_used": 0 if val_data is None else val_data.n_trajectories,
        "test_rows": len(test_rows),
        "train_examples": len(train_data),
        "vocab_size": tokenizer.vocab_size_,
    }


def run_train(
    config: TrainStageConfig,
    descriptions: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    repertoire: str | os.PathLike[str] | None = None,
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Train the transformer on the ``describe`` stage directory's descriptions; return ``out``.

    ``repertoire`` is the ``repertoire`` stage directory (default: the one the descriptions
    were made from, found through the manifests). Writes ``split.json`` (the rows of each
    part), ``tokenizer.json`` and ``codec.json`` (fitted on the training part), ``run/`` (the
    :class:`~langqd.model.Trainer` output: ``best/`` and ``final/`` checkpoints, resumable
    ``checkpoints/`` and ``metrics.jsonl``) and ``manifest.json``. With ``resume`` an
    interrupted training continues from its last checkpoint and ends with the weights of an
    uninterrupted run. The model is trained for the maze the repertoire stage recorded (layout,
    sensors: the observation size comes from the data) and its checkpoints record it; a
    ``repertoire`` of another maze than the descriptions' is refused. An ``"incomplete"``
    describe directory (trajectories left undescribed) is refused with a :class:`ConfigError`
    unless ``config.allow_incomplete``.
    """
    describe_dir, rep_dir, world = train_inputs(config, Path(descriptions), repertoire)
    stage = StageRun.prepare(
        "train",
        config,
        out=out,
        seed=seed,
        resume=resume,
        inputs={
            "repertoire": StageInput(rep_dir, repertoire_files(rep_dir)),
            "descriptions": StageInput(describe_dir, ("descriptions.jsonl",)),
        },
    )
    if stage.done:
        return stage.out
    rep = load_repertoire(rep_dir)
    maze = maze_of(config, rep, rep_dir, world)
    texts = descriptions_of(describe_dir, config.valid_only)
    data = StageData(rep, texts, world.layout, maze, seed, seed if config.split_seed is None else config.split_seed)
    if config.init is not None:  # checked before anything is written: a wrong init leaves `out` untouched
        data = dataclasses.replace(data, start=init_checkpoint(config.init, data))
    ctx = stage_processes()  # data-parallel: every rank checked `out` above; rank 0 writes, the others read
    if ctx.is_main:
        stage.start()
    train = _train_steering if config.model == "steering" else _train_transformer
    outputs, summary = train(config, data, stage.out, progress, ctx)
    from langqd.model._dist import barrier

    if ctx.is_main:
        stage.complete(outputs, summary)
    barrier(ctx)  # every rank returns a complete stage
    return stage.out


def _train_transformer(
    config: TrainStageConfig, data: StageData, folder: Path, progress: bool, ctx: DistContext
) -> tuple[dict[str, str], dict[str, Any]]:
    """The transformer on the training rows (data-parallel under torchrun); the stage's outputs and summary."""
    from langqd.model import LanguageBDTransformer, Trainer

    prepared = prepare_data(config, data, folder, ctx)
    model = LanguageBDTransformer(prepared.model_config, seed=data.seed)
    trainer_config = TrainConfig(**{**config.trainer.model_dump(), "seed": data.seed})
    result = Trainer(trainer_config).fit(
        model,
        prepared.train,
        prepared.val,
        folder / "run",
        tokenizer=prepared.tokenizer,
        codec=prepared.codec,
        progress=progress,
        layout=data.layout,
        maze=data.maze,
    )
    last = result.history[-1] if result.history else None
    summary = {
        **_run_summary("transformer", prepared.rows, prepared.train, prepared.val, prepared.tokenizer),
        "head_bins": list(prepared.codec.n_bins),
        "parameters": model.num_parameters(),
        "steps": trainer_config.max_steps,
        "best_val_loss": None if math.isnan(result.best_val_loss) else result.best_val_loss,
        "best_step": result.best_step,
        "final_train_loss": None if last is None else last.train_loss,
        "resumed_from": result.resumed_from,
    }
    if ctx.distributed:  # every rank records its final weights; rank 0's summary says how far they differ
        digest = write_rank_report(folder, ctx, model, step=trainer_config.max_steps)
        summary.update(processes=ctx.world_size, replica_max_abs_diff=result.replica_max_abs_diff)
        summary["weights_sha256"] = digest
    outputs = {"split": "split.json", "tokenizer": "tokenizer.json", "codec": "codec.json"}
    return {**outputs, **_run_outputs(result, folder)}, summary


def _run_outputs(result: Any, folder: Path) -> dict[str, str]:
    """The outputs both models' runs share: the best and final checkpoints and the metrics log."""
    return {
        "checkpoint": os.path.relpath(result.checkpoint, folder),
        "final_checkpoint": os.path.relpath(result.last_checkpoint, folder),
        "metrics": "run/metrics.jsonl",
    }


def _train_steering(
    config: TrainStageConfig, data: StageData, folder: Path, progress: bool, ctx: DistContext
) -> tuple[dict[str, str], dict[str, Any]]:
    """The steering policy on the training rows (data-parallel under torchrun); the stage's outputs and summary.

    Rank 0 writes the split and fits and writes the tokenizer (unless ``folder`` holds it); the
    other ranks wait for it and load it.
    """
    from langqd.model import SteeringModel, SteeringTrainer
    from langqd.model._dist import barrier
    from langqd.model._prepare import fit_tokenizer

    rows = split_rows(len(data.rep), config.split, seed=data.split_seed)
    tok_path = folder / "tokenizer.json"
    start = data.start
    if not ctx.is_main:
        barrier(ctx)  # until rank 0 has written the split and the tokenizer
    if start is not None:  # the checkpoint's own tokenizer: its embeddings are indexed by it
        tokenizer = start.tokenizer
    else:
        tokenizer = fit_tokenizer(stage_tokenizer(config, tok_path, ctx), data.texts, rows[0])
    if ctx.is_main:
        write_split(folder, config, data, rows)
        if not tok_path.exists():
            tokenizer.save(tok_path)
        barrier(ctx)
    model_config, train_data, val_data = steering_data(config, data, tokenizer, rows)
    model = SteeringModel(model_config, seed=data.seed)
    if start is not None:
        model.load_state_dict({k: v.float() for k, v in start.model.state_dict().items()})
    trainer_config = SteeringTrainConfig(**{**config.steering_trainer.model_dump(), "seed": data.seed})
    result = SteeringTrainer(trainer_config).fit(
        model,
        train_data,
        val_data,
        folder / "run",
        tokenizer=tokenizer,
        layout=data.layout,
        maze=data.maze,
        progress=progress,
    )
    last = result.history[-1] if result.history else {}
    summary = {
        **_run_summary("steering", rows, train_data, val_data, tokenizer),
        "parameters": model.num_parameters(),
        "steps": trainer_config.max_steps,
        "best_val_loss": None,
        "best_val_error": None if math.isnan(result.best_val_error) else result.best_val_error,
        "best_step": result.best_step,
        "final_train_loss": last.get("loss"),
        "resumed_from": result.resumed_from,
        "init": None if start is None else str(config.init),
    }
    outputs = {"split": "split.json", "tokenizer": "tokenizer.json", **_run_outputs(result, folder)}
    if config.reader and ctx.is_main:
        from langqd.pipeline._train_reader import READER_DIR, train_reader

        summary.update(
            train_reader(
                folder,
                data.rep,
                data.texts,
                tokenizer,
                data.layout,
                rows[0],
                steps=config.reader_steps,
                width=config.reader_width,
                seed=data.seed,
                progress=progress,
            )
        )
        outputs["reader"] = READER_DIR
    if ctx.distributed:  # every rank records its final weights; rank 0's summary says how far they differ
        digest = write_rank_report(folder, ctx, model, step=trainer_config.max_steps)
        summary.update(processes=ctx.world_size, replica_max_abs_diff=result.replica_max_abs_diff)
        summary["weights_sha256"] = digest
    return outputs, summary


def checkpoint_dir(train_dir: str | os.PathLike[str], which: Checkpoint) -> Path:
    """The ``best`` or ``final`` checkpoint directory of a complete ``train`` stage."""
    manifest = require_stage(train_dir, "train")
    return manifest.output("checkpoint" if which == "best" else "final_checkpoint")
