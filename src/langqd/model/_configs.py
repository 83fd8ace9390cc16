"""The settings of the models and their trainers, as pydantic models that import neither torch nor the networks.

:class:`TransformerConfig`, :class:`TrainConfig`, :class:`SteeringConfig` and
:class:`SteeringTrainConfig` are declared here once: :mod:`langqd.model` re-exports them beside
the networks and trainers they configure, and the ``train`` stage's configuration
(:class:`langqd.pipeline.TrainStageConfig`) holds them, so ``import langqd.pipeline`` stays free
of torch. :class:`ActionGrid` (the steering head's action alphabet, NumPy only) is here too, so
that :meth:`SteeringConfig.grid` needs no torch. The package's ``__init__`` loads its modules lazily
(PEP 562), so importing this one imports no torch; it imports nothing of langqd but ``_core`` and
``errors``.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from langqd._core._validate import check_memory
from langqd.errors import InputError

__all__ = [
    "ActionGrid",
    "Head",
    "Schedule",
    "SteeringConfig",
    "SteeringTrainConfig",
    "TrainConfig",
    "TransformerConfig",
    "check_grid",
    "check_schedule",
]

Head = Literal["autoregressive", "independent"]


def check_grid(limit: float, step: float) -> None:
    """Raise :class:`~langqd.errors.InputError` unless ``limit`` is a positive multiple of the positive ``step``."""
    if not (limit > 0 and step > 0) or abs(round(limit / step) - limit / step) > 1e-6:
        raise InputError(f"the grid limit must be a positive multiple of its step, got {limit} and {step}")


class ActionGrid:
    """Wheel displacements on a regular grid: ``-limit, -limit + step, ..., +limit`` (81 values by default).

    ``encode`` clips to the limit (as the simulator does) and rounds to the nearest grid value,
    so the index of an action the simulator applies is exact.
    """

    def __init__(self, limit: float = 4.0, step: float = 0.1) -> None:
        check_grid(limit, step)
        self.limit = float(limit)
        self.step = float(step)
        self.size = round(2 * limit / step) + 1

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """(..., 2) wheel displacements -> (..., 2) int64 grid indices."""
        a = np.clip(np.asarray(actions, dtype=np.float64), -self.limit, self.limit)
        return np.rint((a + self.limit) / self.step).astype(np.int64)

    def decode(self, indices: Any) -> np.ndarray:
        """(..., 2) grid indices (an array or a torch tensor) -> (..., 2) float32 wheel displacements."""
        idx = indices.cpu().numpy() if hasattr(indices, "cpu") else np.asarray(indices)  # a tensor: no torch here
        values = idx.astype(np.float64) * self.step - self.limit
        decimals = max(0, -math.floor(math.log10(self.step) + 1e-9))
        return np.round(values, decimals).astype(np.float32)

    def __repr__(self) -> str:
        return f"ActionGrid(limit={self.limit:g}, step={self.step:g}, size={self.size})"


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


#: Bytes per parameter while training: float32 weights, gradients and AdamW's two moments.
TRAINING_BYTES_PER_PARAMETER = 16


def check_model_memory(parameters: int, what: str) -> None:
    """Refuse a model whose parameters (with gradients and optimiser moments) would not fit in memory."""
    check_memory(
        TRAINING_BYTES_PER_PARAMETER * parameters,
        f"a model of {what} (about {parameters:,} parameters)",
        "use a smaller model",
    )


def check_schedule(config: Schedule) -> None:
    """Raise ``ValueError`` unless ``min_lr <= lr`` and ``warmup_steps <= max_steps`` (for a config's validator)."""
    if config.min_lr > config.lr:
        raise ValueError(f"min_lr ({config.min_lr}) must not exceed lr ({config.lr})")
    if config.warmup_steps > config.max_steps:
        raise ValueError(f"warmup_steps ({config.warmup_steps}) must not exceed max_steps ({config.max_steps})")


class TransformerConfig(BaseModel):
    """Every size of :class:`LanguageBDTransformer`; the defaults are the paper's (SPEC section 6).

    Presets: :meth:`paper` (the published model, 8.36 M parameters with a 1500-token vocabulary; 8.38 M published)
    and :meth:`cpu` (a small model that trains in minutes on a laptop CPU).

    ``dropout`` is applied GPT-2 style: to the attention probabilities, to the output of each
    attention and MLP sub-layer, and to the input embeddings. On CPU, any ``dropout > 0``
    during training makes ``scaled_dot_product_attention`` fall back from its fused kernel to
    the plain math kernel, about 4x slower; the ``cpu`` preset therefore uses 0.

    ``window`` limits what a trajectory token sees to the text plus the last ``window`` steps
    (its own step included): a banded causal mask. As in any sliding-window transformer, each
    layer looks ``window`` steps further back, so the output of ``n_layer`` layers depends on
    the last ``n_layer * (window - 1) + 1`` steps. With a window, deployment keeps a rolling KV
    cache of constant size that is *exactly* the banded model; ``None`` attends to the whole
    past (the paper: all 400 steps fit in the context).

    ``action_inputs=False`` feeds every action token a zero value (the token and its timestep
    embedding stay): the policy then cannot copy its own past actions, the "copycat" shortcut
    by which a policy imitating deterministic controllers learns to continue whichever
    controller its history identifies instead of reading its conditioning. The paper feeds the
    actions (``True``).

    ``bd_frequencies=F > 0`` appends Fourier features ``sin(2^k pi b), cos(2^k pi b)`` for
    ``k < F`` to each normalised BD coordinate before the BD's MLP, which otherwise sees two
    numbers in [0, 1] and learns only smooth functions of them (spectral bias); 0 is the paper.

    ``text_mask=True`` hides the padding of shorter texts from attention, so an output does not
    depend on how much padding its batch needed. ``text_mask=False`` is the original's parity
    mode: the text is padded (by the caller) to ``max_text`` tokens and every position,
    padding included, is attended.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    vocab_size: int = Field(gt=0, description="text vocabulary size (the tokenizer's vocab_size_)")
    n_embd: int = Field(360, gt=0, description="width of every token embedding and of the residual stream")
    n_layer: int = Field(2, gt=0, description="transformer blocks")
    n_head: int = Field(4, gt=0, description="attention heads per block; must divide n_embd")
    max_text: int = Field(226, gt=0, description="text budget in tokens ([CLS] and [SEP] included)")
    max_steps: int = Field(400, gt=0, description="longest episode: timesteps 0 .. max_steps - 1 are embedded")
    window: int | None = Field(None, gt=0, description="attend to the last `window` steps only (None: all)")
    obs_dim: int = Field(5, gt=0, description="observation size (3 lasers + 2 bumpers)")
    bd_dim: int = Field(2, gt=0, description="behaviour descriptor size")
    action_dim: int = Field(2, gt=0, description="action size (left and right wheel)")
    head_bins: tuple[int, ...] = Field(
        (4, 4),
        min_length=1,
        description="clusters per classification head: one head per action dimension, or one joint head",
    )
    action_inputs: bool = Field(True, description="feed past actions to the action tokens (False: zeros)")
    bd_frequencies: int = Field(0, ge=0, le=16, description="Fourier octaves of the target BD (0: raw, the paper)")
    dropout: float = Field(0.1, ge=0.0, lt=1.0, description="dropout probability (see the class docstring)")
    text_mask: bool = Field(True, description="mask text padding (False: the original's parity mode)")
    bias: bool = Field(False, description="biases in the attention, MLP and LayerNorm of the blocks")
    cls_hidden: int = Field(64, gt=0, description="hidden width of each cluster classifier")
    offset_hidden: int = Field(1024, gt=0, description="hidden width of the offset head")
    position_table: int | None = Field(
        None, gt=0, description="rows of the text position table (None: max_text; the paper: 1435)"
    )
    timestep_table: int | None = Field(
        None, gt=0, description="rows of the timestep table (None: max_steps; the paper: 1000)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> TransformerConfig:
        if self.n_embd % self.n_head:
            raise ValueError(f"n_head={self.n_head} must divide n_embd={self.n_embd}")
        if len(self.head_bins) not in (1, self.action_dim):
            raise ValueError(
                f"head_bins={self.head_bins} must have one entry per action dimension ({self.action_dim}, "
                "codec mode 'per_dim') or a single entry (mode 'joint')"
            )
        if any(b < 1 for b in self.head_bins):
            raise ValueError(f"every head needs at least one cluster, got head_bins={self.head_bins}")
        if self.position_table is not None and self.position_table < self.max_text:
            raise ValueError(f"position_table={self.position_table} must be >= max_text={self.max_text}")
        if self.timestep_table is not None and self.timestep_table < self.max_steps:
            raise ValueError(f"timestep_table={self.timestep_table} must be >= max_steps={self.max_steps}")
        check_model_memory(self.parameter_estimate(), f"n_embd = {self.n_embd} and n_layer = {self.n_layer}")
        return self

    def parameter_estimate(self) -> int:
        """A lower estimate of the parameter count (the blocks, tables and heads; computed without building it)."""
        e = self.n_embd
        tables = (self.vocab_size + self.text_positions + self.timesteps + self.obs_dim + self.bd_dim + 8) * e
        heads = sum(self.head_bins) * (e * self.cls_hidden + self.cls_hidden) + e * self.offset_hidden * 2
        return 12 * self.n_layer * e * e + tables + heads

    @classmethod
    def paper(cls, vocab_size: int, **overrides: Any) -> TransformerConfig:
        """The published model: n_embd 360, 2 layers, 4 heads, dropout 0.1, 226 text + 400 steps.

        The original implementation sized its text position table for its whole context (1435
        rows, of which the first 226 are ever used) and its timestep table for 1000 steps (400
        used); ``position_table`` and ``timestep_table`` reproduce those shapes, so the count
        is the paper's: 8,355,992 parameters with ``vocab_size=1500`` (8.38 M published). The
        unused rows never receive a gradient and change no output.
        """
        values: dict[str, Any] = {"vocab_size": vocab_size, "position_table": 1435, "timestep_table": 1000}
        values.update(overrides)
        return cls(**values)

    @classmethod
    def cpu(cls, vocab_size: int, **overrides: Any) -> TransformerConfig:
        """A small model for CPU training: n_embd 128, 2 layers, 4 heads, a 64-step window, no dropout."""
        values: dict[str, Any] = {
            "vocab_size": vocab_size,
            "n_embd": 128,
            "n_layer": 2,
            "n_head": 4,
            "window": 64,
            "dropout": 0.0,
            "cls_hidden": 64,
            "offset_hidden": 256,
        }
        values.update(overrides)
        return cls(**values)

    @property
    def n_heads(self) -> int:
        """H: number of cluster classification heads."""
        return len(self.head_bins)

    @property
    def head_dims(self) -> tuple[int, ...]:
        """Action dimensions each head decides: 1 each per dimension, all of them for a joint head."""
        return (self.action_dim,) if self.n_heads == 1 else (1,) * self.n_heads

    @property
    def text_positions(self) -> int:
        """Rows of the text position table."""
        return self.position_table if self.position_table is not None else self.max_text

    @property
    def timesteps(self) -> int:
        """Rows of the timestep table."""
        return self.timestep_table if self.timestep_table is not None else self.max_steps

    @property
    def context(self) -> int:
        """Longest sequence in tokens: ``max_text + 3 * max_steps`` (1426 for the paper)."""
        return self.max_text + 3 * self.max_steps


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
        check_schedule(self)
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


class SteeringConfig(BaseModel):
    """Every size of :class:`SteeringModel` and what its inputs are; the defaults are the shipped model's.

    ``world_size``, ``horizon``, ``max_speed`` and ``obs_scale`` describe the maze the model is
    trained for (they scale the inputs); ``walls`` is the odometry's rule for refused moves
    (:class:`~langqd.envs.Odometry`), recorded so that deployment repeats it.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    vocab_size: int = Field(gt=0, description="text vocabulary size (the tokenizer's vocab_size_)")
    max_text: int = Field(226, gt=1, description="text budget in tokens ([CLS] and [SEP] included)")
    text_embd: int = Field(128, gt=0, description="width of the text encoder")
    text_layers: int = Field(2, ge=1, description="bidirectional transformer blocks over the prompt")
    n_head: int = Field(4, gt=0, description="attention heads (text encoder and cross-attention)")
    hidden: int = Field(384, gt=0, description="width of the per-step trunk")
    n_block: int = Field(4, ge=1, description="residual MLP blocks of the trunk")
    cross_at: tuple[int, ...] = Field((1, 3), description="trunk blocks after which the step reads the text")
    frequencies: int = Field(6, ge=0, le=12, description="Fourier octaves of the pose and goal coordinates")
    head: Head = Field("autoregressive", description="action head: autoregressive or independent wheels")
    obs_scale: tuple[float, ...] = Field((100.0, 100.0, 100.0, 1.0, 1.0), description="observation divisors")
    world_size: float = Field(600.0, gt=0, description="side of the square world (positions are divided by it)")
    horizon: int = Field(400, gt=0, description="episode length: the steps remaining at the start")
    max_speed: float = Field(4.0, gt=0, description="wheel limit; the grid spans +-max_speed")
    grid_step: float = Field(0.1, gt=0, description="action grid step")
    walls: Literal["bumpers", "map"] = Field("map", description="odometry rule for refused moves")

    @model_validator(mode="after")
    def _consistent(self) -> SteeringConfig:
        if self.text_embd % self.n_head:
            raise ValueError(f"n_head={self.n_head} must divide text_embd={self.text_embd}")
        if any(not 0 <= b < self.n_block for b in self.cross_at):
            raise ValueError(f"cross_at={self.cross_at} must name trunk blocks 0..{self.n_block - 1}")
        if not self.obs_scale or any(not (math.isfinite(s) and s > 0) for s in self.obs_scale):
            raise ValueError(f"obs_scale must be positive numbers, got {self.obs_scale}")
        check_grid(self.max_speed, self.grid_step)  # raises if the grid does not fit
        check_model_memory(self.parameter_estimate(), f"hidden = {self.hidden} and text_embd = {self.text_embd}")
        return self

    def parameter_estimate(self) -> int:
        """About how many parameters the model has (within a few percent; computed without building it)."""
        h, e = self.hidden, self.text_embd
        actions = round(2 * self.max_speed / self.grid_step) + 1  # per wheel
        text = (self.vocab_size + self.max_text) * e + 12 * self.text_layers * e * e
        trunk = self.n_features * h + self.n_block * 4 * h * h + len(self.cross_at) * 2 * (h * e + e * e)
        head = 3 * h * actions + h * h
        return text + trunk + head

    @property
    def obs_dim(self) -> int:
        """Observation size D (lasers then bumpers)."""
        return len(self.obs_scale)

    @property
    def n_features(self) -> int:
        """Width of :func:`goal_features`' output."""
        return self.obs_dim + 16 + 8 * self.frequencies

    def grid(self) -> ActionGrid:
        """The action grid of the head."""
        return ActionGrid(self.max_speed, self.grid_step)


class SteeringTrainConfig(BaseModel):
    """Optimisation settings of :class:`SteeringTrainer` (frozen); the defaults trained the shipped model."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    lr: float = Field(1e-3, gt=0, description="peak learning rate, reached at the end of the warm-up")
    min_lr: float = Field(5e-5, ge=0, description="learning rate at max_steps (end of the cosine)")
    warmup_steps: int = Field(200, ge=0, description="optimiser steps of linear warm-up")
    max_steps: int = Field(6000, ge=1, description="optimiser steps in total")
    n_traj: int = Field(128, ge=1, description="(description, trajectory) slots per batch")
    steps_per_traj: int = Field(8, ge=1, description="random steps per slot (batch = n_traj x steps_per_traj)")
    weight_decay: float = Field(0.01, ge=0, description="AdamW decoupled weight decay on matrices")
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float = Field(1.0, gt=0, description="clip the global gradient norm to this")
    bf16: bool = Field(False, description="bf16 autocast (about 2x faster on CPUs with AMX, slower without)")
    eval_every: int = Field(500, ge=1, description="closed-loop validation every this many steps (and at the end)")
    val_cases: int = Field(200, ge=1, description="validation cases driven at each evaluation (one rollout each)")
    checkpoint_every: int = Field(500, ge=1, description="write a resumable checkpoint every this many steps")
    log_every: int = Field(50, ge=1, description="write a metrics record this often")
    keep_checkpoints: int = Field(2, ge=1, description="resumable checkpoints kept")
    num_threads: int | None = Field(None, ge=1, description="torch threads; None: physical cores")
    seed: int = Field(0, ge=0, description="seeds the validation rollouts (the batches follow the dataset's seed)")

    @model_validator(mode="after")
    def _check(self) -> SteeringTrainConfig:
        check_schedule(self)
        return self
