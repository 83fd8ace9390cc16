"""The ``train`` stage's data: its inputs checked, the split, tokenizer, codec and the steering datasets."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from langqd._core._io import atomic_write_json
from langqd.errors import ConfigError
from langqd.llm import Description, read_descriptions
from langqd.model._configs import SteeringConfig
from langqd.pipeline._manifest import find_upstream, require_stage
from langqd.pipeline._train_stage_config import _FROM_DATA, TrainStageConfig
from langqd.pipeline._world import RunWorld, same_world
from langqd.qd import Repertoire

if TYPE_CHECKING:
    from langqd.envs import MazeConfig, MazeLayout
    from langqd.model import GoalDataset, LoadedSteering, TextTokenizer
    from langqd.model._dist import DistContext
    from langqd.model._prepare import TrainingData

__all__ = [
    "StageData",
    "data_inputs",
    "descriptions_of",
    "init_checkpoint",
    "maze_of",
    "prepare_data",
    "stage_tokenizer",
    "steering_data",
    "train_inputs",
    "write_split",
]


@dataclass(frozen=True, slots=True)
class StageData:
    """What both models train on: the repertoire, its descriptions, its maze and the seeds."""

    rep: Repertoire
    texts: list[Description]
    layout: MazeLayout
    maze: MazeConfig
    seed: int
    split_seed: int
    start: LoadedSteering | None = None  # the checkpoint of ``[train] init``, checked against the maze


def train_inputs(
    config: TrainStageConfig, describe_dir: Path, repertoire: str | os.PathLike[str] | None
) -> tuple[Path, Path, RunWorld]:
    """The describe and repertoire stage directories, checked, and the maze they share."""
    described = require_stage(describe_dir, "describe", what="the descriptions input", allow_incomplete=True)
    if described.incomplete and not config.allow_incomplete:
        reason = described.summary.get("incomplete") or "some trajectories have no description"
        raise ConfigError(
            f"the descriptions input {describe_dir} is an incomplete describe stage ({reason}); run "
            "`langqd describe ... --resume` with the same settings to ask again for them, or set "
            "[train] allow_incomplete = true to train on the described ones only"
        )
    rep_dir = Path(repertoire) if repertoire is not None else find_upstream(describe_dir, "repertoire")
    require_stage(rep_dir, "repertoire", what="the repertoire input")
    world = same_world([describe_dir, rep_dir], what="the descriptions and the repertoire")
    return describe_dir, rep_dir, world


def maze_of(config: TrainStageConfig, rep: Repertoire, rep_dir: Path, world: RunWorld) -> MazeConfig:
    """The recorded maze settings with the repertoire's episode length; refuse data that does not fit them."""
    maze = world.maze.model_copy(update={"episode_steps": rep.steps})
    if maze.obs_dim != rep.obs_dim:
        raise ConfigError(
            f"the repertoire {rep_dir} has {rep.obs_dim} observation channels, its recorded [env] settings "
            f"{maze.obs_dim} ({maze.n_lasers} lasers + 2 bumpers); re-run the repertoire stage"
        )
    max_steps = config.transformer.max_steps if config.model == "transformer" else rep.steps
    if rep.steps > max_steps:
        raise ConfigError(
            f"[train] transformer.max_steps = {max_steps} is shorter than the repertoire's {rep.steps}-step "
            f"episodes; set transformer.max_steps >= {rep.steps}"
        )
    return maze


def write_split(
    folder: Path, config: TrainStageConfig, data: StageData, rows: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> None:
    """``split.json``: the fractions, the seed and the rows of each part."""
    train_rows, val_rows, test_rows = rows
    atomic_write_json(
        folder / "split.json",
        {
            "fractions": list(config.split),
            "seed": data.split_seed,
            "n_rows": len(data.rep),
            "train": train_rows.tolist(),
            "val": val_rows.tolist(),
            "test": test_rows.tolist(),
        },
    )


def stage_tokenizer(config: TrainStageConfig, path: Path, ctx: DistContext) -> TextTokenizer:
    """The stage's tokenizer: loaded if ``path`` exists or on a rank other than 0 (rank 0's file), else unfitted.

    Every rank uses rank 0's files: a tokenizer fitted in each process may break frequency ties differently.
    """
    from langqd.model import TextTokenizer

    if path.exists() or not ctx.is_main:
        return TextTokenizer.load(path)
    max_text = (config.transformer if config.model == "transformer" else config.steering).max_text
    return TextTokenizer(
        vocab_size=config.vocab_size, min_frequency=config.min_frequency, max_length=max_text, overflow="truncate"
    )


def prepare_data(config: TrainStageConfig, data: StageData, folder: Path, ctx: DistContext) -> TrainingData:
    """Split, tokenizer, codec and datasets (:func:`~langqd.model.prepare_training`); rank 0 writes the files.

    Rank 0 fits what ``folder`` does not hold yet (a resumed stage reloads it) and writes it; the
    other ranks wait for those files and load them.
    """
    from langqd.model import KMeansActionCodec, prepare_training
    from langqd.model._dist import barrier

    tok_path, codec_path = folder / "tokenizer.json", folder / "codec.json"
    if not ctx.is_main:
        barrier(ctx)  # until rank 0 has written split, tokenizer and codec
    if codec_path.exists() or not ctx.is_main:
        codec = KMeansActionCodec.load(codec_path)
    else:
        clusters: int | tuple[int, ...] = config.clusters[0] if config.codec_mode == "joint" else config.clusters
        codec = KMeansActionCodec(mode=config.codec_mode, clusters=clusters, seed=data.seed)
    prepared = prepare_training(
        data.rep,
        data.texts,
        config.split,
        seed=data.seed,
        split_seed=data.split_seed,
        tokenizer=stage_tokenizer(config, tok_path, ctx),
        codec=codec,
        preset=config.preset,
        transformer=config.transformer.model_dump(exclude=set(_FROM_DATA)),
        layout=data.layout,
        maze=data.maze,
        start_fraction=config.start_fraction,
        max_val_rows=config.max_val_rows,
    )
    if ctx.is_main:
        write_split(folder, config, data, prepared.rows)
        for path, fitted in ((tok_path, prepared.tokenizer), (codec_path, prepared.codec)):
            if not path.exists():
                fitted.save(path)
        barrier(ctx)
    return prepared


def data_inputs(data: StageData) -> dict[str, Any]:
    """The SteeringConfig fields the maze of the data sets (the tokenizer sets ``vocab_size``)."""
    maze = data.maze
    return {
        "obs_scale": (float(maze.laser_range),) * maze.n_lasers + (1.0, 1.0),
        "world_size": data.layout.world_size,
        "horizon": data.rep.steps,
        "max_speed": maze.max_wheel_speed,
    }


def init_checkpoint(spec: str, data: StageData) -> LoadedSteering:
    """The steering checkpoint ``[train] init`` names, loaded and checked against the data's maze.

    ``"pretrained"`` / ``"pretrained:NAME"``: a checkpoint shipped in the package; anything
    else: a checkpoint directory. Raises :class:`~langqd.errors.ConfigError` for a missing or
    non-steering checkpoint, or one made for other maze inputs (world size, horizon, wheel
    limit, sensors), naming the field and both values.
    """
    from langqd.model import checkpoint_kind, load_steering_checkpoint, pretrained_path

    if spec == "pretrained" or spec.startswith("pretrained:"):
        directory = pretrained_path(spec.partition(":")[2] or "paper-maze")
    else:
        directory = Path(spec)
        if not (directory / "checkpoint.json").is_file():
            raise ConfigError(
                f"[train] init = {spec!r}: no checkpoint there (a directory holding checkpoint.json, "
                "e.g. runs/x/train/run/best), nor 'pretrained' or 'pretrained:NAME'"
            )
    if checkpoint_kind(directory) != "steering":
        raise ConfigError(f"[train] init = {spec!r} holds a transformer; init fine-tunes a steering checkpoint")
    loaded = load_steering_checkpoint(directory)
    have = loaded.model.config
    for field, value in data_inputs(data).items():
        theirs = getattr(have, field)
        if (tuple(theirs) if isinstance(theirs, tuple) else theirs) != value:
            raise ConfigError(
                f"[train] init = {spec!r} was trained with {field} = {theirs!r}, but this data's maze gives "
                f"{value!r}: it cannot be fine-tuned here; leave init out to train from scratch"
            )
    return loaded


def steering_data(
    config: TrainStageConfig,
    data: StageData,
    tokenizer: TextTokenizer,
    rows: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[SteeringConfig, GoalDataset, GoalDataset | None]:
    """The steering model's configuration (from the tokenizer and the maze, or the init checkpoint's) and datasets."""
    from langqd.model import GoalDataset

    train_rows, val_rows, _ = rows
    rep, layout, maze = data.rep, data.layout, data.maze
    if data.start is not None:  # a checkpoint to fine-tune: its sizes and vocabulary (its inputs were checked)
        model_config = data.start.model.config
    else:
        model_config = SteeringConfig(
            **{**config.steering.model_dump(), "vocab_size": tokenizer.vocab_size_, **data_inputs(data)}
        )
    train_data = GoalDataset.build(
        rep,
        data.texts,
        tokenizer,
        model_config,
        rows=train_rows,
        layout=layout,
        maze=maze,
        seed=data.seed,
        relabel=config.relabel,
        text_dropout=config.text_dropout,
        relabel_text=config.relabel_text,
        goal_noise=config.goal_noise,
    )
    val_part = val_rows if config.max_val_rows is None else val_rows[: config.max_val_rows]
    val_data = None
    if len(val_part) and any(d.trajectory_index in set(val_part.tolist()) for d in data.texts):
        val_data = GoalDataset.build(
            rep, data.texts, tokenizer, model_config, rows=val_part, layout=layout, maze=maze, seed=data.seed + 1
        )
    return model_config, train_data, val_data


def descriptions_of(describe_dir: Path, valid_only: bool) -> list[Description]:
    # the train stage already accepted (or refused) an incomplete describe input
    manifest = require_stage(describe_dir, "describe", allow_incomplete=True)
    return read_descriptions(manifest.output("descriptions"), drop_invalid=valid_only)
