"""The ``train`` stage's settings: :class:`TrainStageConfig` and its library-config sub-tables."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, ClassVar, Literal, TypeVar

from pydantic import BaseModel, Field, SerializerFunctionWrapHandler, ValidationError, field_serializer, model_validator

from langqd._core._options import CodecMode, RelabelText
from langqd.model._configs import SteeringConfig, SteeringTrainConfig, TrainConfig, TransformerConfig
from langqd.pipeline._stage_config import PRESETS, Preset, StageConfig

__all__ = ["TrainStageConfig"]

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
