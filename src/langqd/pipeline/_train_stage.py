"""Stage ``train``: split the described repertoire, fit tokenizer and codec, train the transformer (SPEC section 6)."""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import BaseModel, Field, SerializerFunctionWrapHandler, ValidationError, field_serializer, model_validator

from langqd._core._io import atomic_write_json, read_json
from langqd._core._options import Checkpoint, CodecMode, RelabelText
from langqd._model_configs import SteeringConfig, SteeringTrainConfig, TrainConfig, TransformerConfig
from langqd.errors import ConfigError, FormatError
from langqd.llm import Description, read_descriptions
from langqd.pipeline._annotate_stage import load_repertoire
from langqd.pipeline._manifest import StageInput, StageRun, find_upstream, require_stage
from langqd.pipeline._stage_config import PRESETS, Preset, StageConfig
from langqd.pipeline._torchrun import stage_processes, write_rank_report
from langqd.pipeline._world import RunWorld, repertoire_files, same_world
from langqd.qd import Repertoire, split_rows

if TYPE_CHECKING:
    from langqd.envs import MazeConfig, MazeLayout
    from langqd.model import GoalDataset, LoadedSteering, TextTokenizer
    from langqd.model._dist import DistContext
    from langqd.model._prepare import TrainingData

__all__ = ["TrainStageConfig", "read_split", "run_train"]

#: TransformerConfig fields that come from the fitted tokenizer and codec, never from the configuration.
_FROM_DATA = ("vocab_size", "head_bins", "obs_dim")
#: SteeringConfig fields that come from the tokenizer and the maze of the data.
_STEERING_FROM_DATA = ("vocab_size", "obs_scale", "world_size", "horizon", "max_speed")
_M = TypeVar("_M", bound=BaseModel)


def _transformer_defaults(preset: Preset) -> dict[str, Any]:
    config = TransformerConfig.paper(1500) if preset == "paper" else TransformerConfig.cpu(1500)
    return {k: v for k, v in config.model_dump(mode="json").items() if k not in _FROM_DATA}


def _trainer_defaults(preset: Preset) -> dict[str, Any]:
    config = TrainConfig.paper() if preset == "paper" else TrainConfig.cpu()
    return {k: v for k, v in config.model_dump(mode="json").items() if k != "seed"}


def _steering_defaults(preset: Preset) -> dict[str, Any]:
    config = SteeringConfig(vocab_size=1500)
    return {k: v for k, v in config.model_dump(mode="json").items() if k not in _STEERING_FROM_DATA}


def _steering_trainer_defaults(preset: Preset) -> dict[str, Any]:
    return {k: v for k, v in SteeringTrainConfig().model_dump(mode="json").items() if k != "seed"}


#: Each library config the stage holds: its field, the preset's defaults, the fields the stage sets
#: itself (from the data or the stage seed: left out of the TOML and the manifest) and the
#: placeholder values of those fields until the data is known.
_TABLES: dict[str, tuple[type[BaseModel], Callable[[Preset], dict[str, Any]], tuple[str, ...], dict[str, Any]]] = {
    "transformer": (TransformerConfig, _transformer_defaults, _FROM_DATA, {"vocab_size": 1500, "head_bins": (4, 4)}),
    "trainer": (TrainConfig, _trainer_defaults, ("seed",), {}),
    "steering": (SteeringConfig, _steering_defaults, _STEERING_FROM_DATA, {"vocab_size": 1500}),
    "steering_trainer": (SteeringTrainConfig, _steering_trainer_defaults, ("seed",), {}),
}


#: The policy each library-config table configures: a table of the other policy would be ignored.
_TABLE_MODEL: dict[str, str] = {
    "transformer": "transformer",
    "trainer": "transformer",
    "steering": "steering",
    "steering_trainer": "steering",
}


def _refuse_unused_table(key: str, given: Mapping[str, Any], table: BaseModel, default: BaseModel, chosen: str) -> None:
    """Refuse a ``[train.key]`` that sets values (other than the preset's) for the policy not trained."""
    changed = [name for name in given if getattr(table, name, None) != getattr(default, name, None)]
    if changed:
        wanted = _TABLE_MODEL[key]
        raise ValueError(
            f"[train.{key}] sets {', '.join(changed[:4])}, but model = {chosen!r} trains the {chosen} policy "
            f"(the cpu preset's model is 'steering', the paper's 'transformer'), so the table would be ignored; "
            f'set model = "{wanted}" in [train] to train the {wanted} policy, or remove [train.{key}]'
        )


def _refuse_with_init(init: Any, changed: list[str]) -> None:
    """Refuse settings that ``init`` overrides (the checkpoint's sizes and tokenizer), naming them."""
    if changed:
        names = ", ".join(f"steering.{k}" if k not in ("vocab_size", "min_frequency") else k for k in changed[:4])
        raise ValueError(
            f"init = {init!r} takes the model's sizes and tokenizer from its checkpoint, so {names} would be "
            "ignored: remove it, or leave init out to train from scratch"
        )


def _paper_table(key: str) -> Any:
    """The paper preset's config of field ``key`` (the data's fields at their placeholders)."""
    model, defaults, _, extra = _TABLES[key]
    return model(**extra, **defaults("paper"))


def _check_table(name: str, values: Mapping[str, Any], model: type[_M], fixed: tuple[str, ...], **extra: Any) -> _M:
    """``values`` validated by pydantic ``model`` (``extra`` filling what the data sets); errors name ``name.field``."""
    wrong = [k for k in values if k in fixed]
    if wrong:
        raise ValueError(
            f"{name}.{wrong[0]} cannot be set: it comes from "
            + ("the stage seed" if wrong[0] == "seed" else "the fitted tokenizer and codec, or the maze of the data")
        )
    unknown = sorted(set(values) - set(model.model_fields))
    if unknown:
        allowed = sorted(set(model.model_fields) - set(fixed))
        raise ValueError(f"{name}.{unknown[0]}: unknown field; allowed fields are {allowed}")
    try:
        return model(**extra, **values)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            loc = ".".join(str(p) for p in err["loc"])
            msg = str(err["msg"]).removeprefix("Value error, ")
            problems.append(f"{name}.{loc} = {err['input']!r}: {msg}" if loc else f"{name}: {msg}")
        raise ValueError("; ".join(problems)) from None


class TrainStageConfig(StageConfig):
    """Settings of the ``train`` stage.

    * ``preset``: the preset the other fields start from, the same as ``--preset`` (``"paper"``:
      SPEC section 6, the 8.36 M-parameter transformer; ``"cpu"``: every value of
      :meth:`cpu`, the steering policy, and a ~1 M-parameter transformer with a 64-step window
      for ``model = "transformer"``); a field given explicitly (``model``) overrides it;
    * ``transformer``: the :class:`~langqd.model.TransformerConfig`, filled from the preset;
      TOML table ``[train.transformer]``, where any field overrides the preset, but
      ``vocab_size``, ``head_bins`` and ``obs_dim`` (they come from the tokenizer, the codec and
      the data: placeholders here, left out of the TOML and the manifest);
    * ``trainer``: the :class:`~langqd.model.TrainConfig`, filled from the preset, but ``seed``
      (the stage seed); TOML table ``[train.trainer]``;
    * ``split``: train / validation / test fractions of the repertoire rows (the paper: about
      16 000 / 900 / 900), ``split_seed`` (None: the stage seed);
    * ``vocab_size``, ``min_frequency``: the WordPiece tokenizer fitted on the training descriptions;
    * ``codec_mode``, ``clusters``: the k-means action codec fitted on the training actions;
    * ``max_val_rows``: validate on at most this many validation rows (None: all);
    * ``valid_only``: train only on descriptions the validator accepted;
    * ``allow_incomplete``: accept a ``describe`` directory whose status is ``"incomplete"``
      (some trajectories have no description) and train on the described ones; by default
      such an input is refused, so a model never silently trains on fewer trajectories;
    * ``start_fraction``: with an attention window, the share of training crops that start at
      step 0 (``cpu()``: 0.5; see :meth:`langqd.model.DescribedDataset.build`);
    * ``model``: ``"transformer"`` (the paper's :class:`~langqd.model.LanguageBDTransformer`, the
      ``paper`` preset) or ``"steering"`` (:class:`~langqd.model.SteeringModel`, the ``cpu``
      preset: the policy that goes where it is told);
    * ``steering``: the :class:`~langqd.model.SteeringConfig`, but the fields that come from the
      tokenizer and the maze, TOML ``[train.steering]``; ``steering_trainer``: the
      :class:`~langqd.model.SteeringTrainConfig`, but ``seed``, ``[train.steering_trainer]``;
      a table of the policy that ``model`` does not train (``[train.transformer]`` or
      ``[train.trainer]`` with the steering policy, and vice versa) is refused unless it only
      repeats the preset's values (as ``langqd config show`` prints it);
    * ``relabel``, ``text_dropout``, ``relabel_text``, ``goal_noise``: the hindsight batches of
      :meth:`langqd.model.GoalDataset.build`;
    * ``reader``, ``reader_steps``, ``reader_width``: with the steering policy, also fit a
      :class:`~langqd.model.RouteReader` (the words of a prompt -> the waypoints to pass) on the
      same training rows, written to ``reader/`` (``[deploy] reader = true`` uses it);
    * ``init``: with the steering policy, start from a trained steering checkpoint instead of
      random weights (fine-tuning): ``"pretrained"`` (the shipped ``paper-maze`` policy),
      ``"pretrained:NAME"`` (another shipped one) or a checkpoint directory. The model's sizes
      and the tokenizer are then the checkpoint's (``[train.steering]``, ``vocab_size`` and
      ``min_frequency`` may not be set), and its maze inputs (world size, horizon, wheel limit,
      sensors) must match the data's. The shipped policy transfers to other mazes (its inputs are
      the lasers, the dead-reckoned pose and the goal), so a few hundred steps on a new maze's
      repertoire give a policy that a from-scratch run of the ``cpu`` preset needs far longer for.
    """

    stage: ClassVar[str] = "train"
    CPU_PRESET: ClassVar[dict[str, Any]] = {"preset": "cpu", "start_fraction": 0.5, "model": "steering"}

    preset: Preset = Field("paper", description="model and optimiser preset: paper or cpu")
    transformer: TransformerConfig = Field(
        default_factory=lambda: _paper_table("transformer"),
        description="TransformerConfig fields ([train.transformer])",
    )
    trainer: TrainConfig = Field(
        default_factory=lambda: _paper_table("trainer"), description="TrainConfig fields ([train.trainer])"
    )
    split: tuple[float, float, float] = Field((0.9, 0.05, 0.05), description="train / validation / test fractions")
    split_seed: int | None = Field(None, ge=0, description="seed of the split (None: the stage seed)")
    vocab_size: int = Field(1500, ge=8, description="tokenizer vocabulary size")
    min_frequency: int = Field(2, ge=1, description="tokenizer: minimum count of a learned word")
    codec_mode: CodecMode = Field("per_dim", description="k-means per action dimension or joint")
    clusters: tuple[int, ...] = Field((4, 4), min_length=1, description="k-means clusters (per dimension, or one K)")
    max_val_rows: int | None = Field(None, ge=1, description="validate on at most this many rows (None: all)")
    valid_only: bool = Field(False, description="train only on descriptions the validator accepted")
    allow_incomplete: bool = Field(
        False, description="train on an incomplete describe stage (trajectories left undescribed)"
    )
    start_fraction: float = Field(0.0, ge=0, le=1, description="windowed training: crops that start at step 0")
    model: Literal["transformer", "steering"] = Field("transformer", description="which policy to train")
    steering: SteeringConfig = Field(
        default_factory=lambda: _paper_table("steering"), description="SteeringConfig fields ([train.steering])"
    )
    steering_trainer: SteeringTrainConfig = Field(
        default_factory=lambda: _paper_table("steering_trainer"),
        description="SteeringTrainConfig fields ([train.steering_trainer])",
    )
    relabel: float = Field(0.5, ge=0, le=1, description="steering: share of hindsight-relabelled goals")
    text_dropout: float = Field(0.1, ge=0, le=1, description="steering: final goals trained without their prompt")
    relabel_text: RelabelText = Field("drop", description="steering: the prompt of hindsight goals")
    goal_noise: float = Field(0.0, ge=0, description="steering: noise (world units) on prompted final goals")
    reader: bool = Field(False, description="steering: also fit the learned route reader (reader/)")
    reader_steps: int = Field(2000, ge=1, description="steering: optimiser steps of the route reader")
    reader_width: int = Field(96, ge=16, description="steering: width (d_model) of the route reader")
    init: str | None = Field(
        None, min_length=1, description="steering: fine-tune from 'pretrained', 'pretrained:NAME' or a checkpoint dir"
    )

    @model_validator(mode="before")
    @classmethod
    def _fill_presets(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        values = dict(data)
        preset = values.get("preset", "paper")
        if preset in PRESETS:  # `preset` means the whole preset, its model too: the same as --preset
            for name, value in (cls.CPU_PRESET if preset == "cpu" else cls.PAPER_PRESET).items():
                values.setdefault(name, value)
        chosen = values.get("model", "transformer")
        for key, (model, defaults, fixed, extra) in _TABLES.items():
            if preset not in PRESETS:  # the field validator reports it; the tables wait for a valid preset
                values[key] = _paper_table(key)
                continue
            given = values.get(key, {})
            if isinstance(given, model):  # a library config: the fields the data sets are the stage's
                given = {k: v for k, v in given.model_dump(mode="json").items() if k not in fixed}
            if not isinstance(given, Mapping):
                raise ValueError(f"{key} must be a table of {model.__name__} fields, got {type(given).__name__}")
            values[key] = _check_table(key, {**defaults(preset), **given}, model, fixed, **extra)
            if given and chosen in _TABLE_MODEL.values() and _TABLE_MODEL[key] != chosen:
                default = _check_table(key, defaults(preset), model, fixed, **extra)
                _refuse_unused_table(key, given, values[key], default, str(chosen))
            if key == "steering" and given and values.get("init") is not None:
                default = _check_table(key, defaults(preset), model, fixed, **extra)
                _refuse_with_init(values["init"], [k for k in given if getattr(values[key], k) != getattr(default, k)])
        if values.get("init") is not None:
            tokenizer_fields = {k: cls.model_fields[k].default for k in ("vocab_size", "min_frequency")}
            _refuse_with_init(values["init"], [k for k, d in tokenizer_fields.items() if values.get(k, d) != d])
        return values

    @field_serializer("transformer", "trainer", "steering", "steering_trainer", mode="wrap")
    def _without_data_fields(self, value: BaseModel, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The TOML table (and manifest record) of a library config: the fields the data and the seed set left out."""
        name = next(key for key, table in _TABLES.items() if isinstance(value, table[0]))
        dumped: dict[str, Any] = handler(value)
        return {k: v for k, v in dumped.items() if k not in _TABLES[name][2]}

    @model_validator(mode="after")
    def _check(self) -> TrainStageConfig:
        if not math.isclose(sum(self.split), 1.0, abs_tol=1e-9) or any(f < 0 for f in self.split):
            raise ValueError(f"split fractions must be >= 0 and sum to 1, got {list(self.split)}")
        if self.split[0] <= 0:
            raise ValueError(f"split must give the training part a positive fraction, got {list(self.split)}")
        if self.codec_mode == "joint" and len(self.clusters) != 1:
            raise ValueError(f"codec_mode = 'joint' takes one number of clusters, got clusters = {list(self.clusters)}")
        if any(c < 1 for c in self.clusters):
            raise ValueError(f"clusters must be >= 1, got {list(self.clusters)}")
        if self.reader and self.model != "steering":
            raise ValueError(
                "reader = true needs model = 'steering' (the route reader sets the steering policy's goals)"
            )
        if self.init is not None and self.model != "steering":
            raise ValueError(f"init = {self.init!r} needs model = 'steering' (it fine-tunes a steering checkpoint)")
        if self.reader_width % 4:  # the route reader's 4 attention heads must divide it (else: after the training)
            raise ValueError(
                f"reader_width must be a multiple of 4 (the route reader's heads), got {self.reader_width}"
            )
        return self


def read_split(train_dir: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (train, validation, test) repertoire rows of a ``train`` stage directory (``split.json``)."""
    manifest = require_stage(train_dir, "train")
    data = read_json(manifest.output("split"), what="split file")
    try:
        return tuple(np.asarray(data[k], dtype=np.int64) for k in ("train", "val", "test"))  # type: ignore[return-value]
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"{manifest.output('split')} is not a langqd split file ({exc!r})") from None


def _descriptions(describe_dir: Path, valid_only: bool) -> list[Description]:
    # the train stage already accepted (or refused) an incomplete describe input
    manifest = require_stage(describe_dir, "describe", allow_incomplete=True)
    return read_descriptions(manifest.output("descriptions"), drop_invalid=valid_only)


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
    describe_dir, rep_dir, world = _inputs(config, Path(descriptions), repertoire)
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
    maze = _maze_of(config, rep, rep_dir, world)
    texts = _descriptions(describe_dir, config.valid_only)
    data = _Data(rep, texts, world.layout, maze, seed, seed if config.split_seed is None else config.split_seed)
    if config.init is not None:  # checked before anything is written: a wrong init leaves `out` untouched
        data = dataclasses.replace(data, start=_init_checkpoint(config.init, data))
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


@dataclass(frozen=True, slots=True)
class _Data:
    """What both models train on: the repertoire, its descriptions, its maze and the seeds."""

    rep: Repertoire
    texts: list[Description]
    layout: MazeLayout
    maze: MazeConfig
    seed: int
    split_seed: int
    start: LoadedSteering | None = None  # the checkpoint of ``[train] init``, checked against the maze


def _inputs(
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


def _maze_of(config: TrainStageConfig, rep: Repertoire, rep_dir: Path, world: RunWorld) -> MazeConfig:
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


def _write_split(
    folder: Path, config: TrainStageConfig, data: _Data, rows: tuple[np.ndarray, np.ndarray, np.ndarray]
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


def _tokenizer(config: TrainStageConfig, path: Path, ctx: DistContext) -> TextTokenizer:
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


def _prepare(config: TrainStageConfig, data: _Data, folder: Path, ctx: DistContext) -> TrainingData:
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
        tokenizer=_tokenizer(config, tok_path, ctx),
        codec=codec,
        preset=config.preset,
        transformer=config.transformer.model_dump(exclude=set(_FROM_DATA)),
        layout=data.layout,
        maze=data.maze,
        start_fraction=config.start_fraction,
        max_val_rows=config.max_val_rows,
    )
    if ctx.is_main:
        _write_split(folder, config, data, prepared.rows)
        for path, fitted in ((tok_path, prepared.tokenizer), (codec_path, prepared.codec)):
            if not path.exists():
                fitted.save(path)
        barrier(ctx)
    return prepared


def _train_transformer(
    config: TrainStageConfig, data: _Data, folder: Path, progress: bool, ctx: DistContext
) -> tuple[dict[str, str], dict[str, Any]]:
    """The transformer on the training rows (data-parallel under torchrun); the stage's outputs and summary."""
    from langqd.model import LanguageBDTransformer, Trainer

    prepared = _prepare(config, data, folder, ctx)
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
    config: TrainStageConfig, data: _Data, folder: Path, progress: bool, ctx: DistContext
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
        tokenizer = fit_tokenizer(_tokenizer(config, tok_path, ctx), data.texts, rows[0])
    if ctx.is_main:
        _write_split(folder, config, data, rows)
        if not tok_path.exists():
            tokenizer.save(tok_path)
        barrier(ctx)
    model_config, train_data, val_data = _steering_data(config, data, tokenizer, rows)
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


def _data_inputs(data: _Data) -> dict[str, Any]:
    """The SteeringConfig fields the maze of the data sets (the tokenizer sets ``vocab_size``)."""
    maze = data.maze
    return {
        "obs_scale": (float(maze.laser_range),) * maze.n_lasers + (1.0, 1.0),
        "world_size": data.layout.world_size,
        "horizon": data.rep.steps,
        "max_speed": maze.max_wheel_speed,
    }


def _init_checkpoint(spec: str, data: _Data) -> LoadedSteering:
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
    for field, value in _data_inputs(data).items():
        theirs = getattr(have, field)
        if (tuple(theirs) if isinstance(theirs, tuple) else theirs) != value:
            raise ConfigError(
                f"[train] init = {spec!r} was trained with {field} = {theirs!r}, but this data's maze gives "
                f"{value!r}: it cannot be fine-tuned here; leave init out to train from scratch"
            )
    return loaded


def _steering_data(
    config: TrainStageConfig,
    data: _Data,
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
            **{**config.steering.model_dump(), "vocab_size": tokenizer.vocab_size_, **_data_inputs(data)}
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


def checkpoint_dir(train_dir: str | os.PathLike[str], which: Checkpoint) -> Path:
    """The ``best`` or ``final`` checkpoint directory of a complete ``train`` stage."""
    manifest = require_stage(train_dir, "train")
    return manifest.output("checkpoint" if which == "best" else "final_checkpoint")
