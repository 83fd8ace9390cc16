"""A learned route reader: prompt + end target -> the waypoints the prompt asks to pass, in order, with when.

Why: the steering policy reaches a numeric target but takes its own way there; the words of a
prompt ("pass the statue, then go to the sofa") must change the way. :class:`RouteReader` reads
them with no rules and no list of names: a small transformer, trained on a repertoire's
descriptions and the trajectories they describe (:mod:`langqd.model._route_reader_train`),
predicts for each of ``slots`` ordered slots whether the prompt names a place to pass there,
where the robot was when it passed it, and at which step. The steering policy then drives to
each predicted waypoint within its predicted steps, then to the target
(:meth:`~langqd.model.SteeringPolicy.condition` with ``reader=``): the same "be at g after h
steps" it was trained on by hindsight relabelling. Nothing of :mod:`langqd.plan` is used.

Reading order: :class:`RouteReaderConfig`, :class:`RouteReader` (``forward``; ``read`` for
deployment), :class:`ReadRoute` (one prompt's reading), :func:`save_route_reader` /
:func:`load_route_reader` (safetensors + JSON, no pickle).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from torch import Tensor, nn

from langqd._core._io import atomic_write_json, read_versioned_json
from langqd.errors import ConfigError, FormatError, InputError
from langqd.model._checkpoint import load_tensors, save_tensors
from langqd.model._policy import encode_prompts
from langqd.model._steering import _fourier
from langqd.model._tokenizer import TextTokenizer

__all__ = [
    "READER_FORMAT",
    "LoadedReader",
    "ReadRoute",
    "RouteReader",
    "RouteReaderConfig",
    "load_route_reader",
    "save_route_reader",
]

READER_FORMAT = "langqd.route-reader"
_READER_VERSION = 1
_MANIFEST = "reader.json"
_WEIGHTS = "reader.safetensors"
_TOKENIZER = "tokenizer.json"


class RouteReaderConfig(BaseModel):
    """Shape of a :class:`RouteReader`; ``vocab_size`` and ``max_text`` come from its tokenizer."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    vocab_size: int = Field(..., ge=8, description="tokenizer vocabulary size")
    max_text: int = Field(226, ge=4, description="longest prompt in tokens")
    slots: int = Field(4, ge=1, le=16, description="most waypoints a prompt can name")
    d_model: int = Field(96, ge=16, description="width of the encoder and the slot decoder")
    heads: int = Field(4, ge=1, description="attention heads")
    layers: int = Field(2, ge=1, le=8, description="text encoder layers (the slot decoder has as many)")
    frequencies: int = Field(4, ge=0, le=10, description="Fourier frequencies of the target's embedding")
    world_size: float = Field(600.0, gt=0, description="side of the world frame, to scale positions")
    horizon: int = Field(400, ge=1, description="episode length, to scale the waypoint steps")

    def model_post_init(self, _context: Any) -> None:
        """Refuse a width that the heads do not divide (torch's error would come from deep inside)."""
        if self.d_model % self.heads:
            raise ValueError(f"d_model={self.d_model} must be a multiple of heads={self.heads}")


@dataclass(frozen=True, slots=True, eq=False)
class ReadRoute:
    """What the reader read in one prompt: ``points`` (K, 2) world-frame waypoints in order, ``steps`` (K,) when.

    ``steps[i]`` is the predicted step at which the robot passes waypoint ``i`` (increasing);
    ``confidence`` (K,) the probability the prompt names waypoint ``i``. K may be 0 (the prompt
    names no place to pass: the robot goes straight for its target).
    """

    prompt: str
    points: npt.NDArray[np.float64]
    steps: npt.NDArray[np.int64]
    confidence: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.points)


class RouteReader(nn.Module):
    """Text encoder + ``slots`` learned queries that cross-attend to the prompt and the target.

    ``forward(ids, mask, targets)`` -> ``(points, steps, logits)``: ``points`` (B, K, 2) and
    ``steps`` (B, K) in [0, 1] (fractions of ``world_size`` and ``horizon``), ``logits`` (B, K)
    whether slot k holds a waypoint. ``targets`` (B, 2) are world-frame end positions.
    """

    def __init__(self, config: RouteReaderConfig) -> None:
        super().__init__()
        self.config = config
        d = config.d_model
        self.embed = nn.Embedding(config.vocab_size, d)
        self.position = nn.Embedding(config.max_text + 1, d)
        self.target = nn.Linear(2 + 4 * config.frequencies, d)

        h, ff = config.heads, 4 * d
        self.encoder = nn.TransformerEncoder(
            nn.TransformerEncoderLayer(d, h, ff, dropout=0.0, batch_first=True, norm_first=True),
            config.layers,
            enable_nested_tensor=False,
        )
        self.decoder = nn.TransformerDecoder(
            nn.TransformerDecoderLayer(d, h, ff, dropout=0.0, batch_first=True, norm_first=True), config.layers
        )
        self.queries = nn.Parameter(torch.randn(config.slots, d) * 0.02)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, 4)

    def forward(self, ids: Tensor, mask: Tensor, targets: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(B, L) ids, (B, L) bool mask, (B, 2) world targets -> points (B, K, 2), steps (B, K), logits (B, K)."""
        b, length = ids.shape
        if length > self.config.max_text:
            raise InputError(f"prompts of {length} tokens exceed the reader's max_text={self.config.max_text}")
        pos = torch.arange(1, length + 1, device=ids.device)
        tokens = self.embed(ids) + self.position(pos)[None]
        scaled = targets.float() / self.config.world_size
        goal = self.target(torch.cat([scaled, _fourier(scaled, self.config.frequencies)], dim=-1))
        goal = goal + self.position(torch.zeros(1, dtype=torch.long, device=ids.device))
        memory = torch.cat([goal[:, None], tokens], dim=1)
        keep = torch.cat([torch.ones(b, 1, dtype=torch.bool, device=ids.device), mask.bool()], dim=1)
        memory = self.encoder(memory, src_key_padding_mask=~keep)
        queries = self.queries[None].expand(b, -1, -1)
        out = self.head(self.norm(self.decoder(queries, memory, memory_key_padding_mask=~keep)))
        return torch.sigmoid(out[..., :2]), torch.sigmoid(out[..., 2]), out[..., 3]

    @torch.no_grad()
    def read(
        self,
        tokenizer: TextTokenizer,
        prompts: Sequence[str],
        targets: npt.ArrayLike,
        *,
        threshold: float = 0.5,
    ) -> list[ReadRoute]:
        """The :class:`ReadRoute` of each prompt given its (B, 2) world-frame target.

        A prompt's waypoints are its first slots whose probability is at least ``threshold``
        (reading stops at the first empty slot); their steps are made increasing.
        """
        if isinstance(prompts, str) or not len(prompts):
            raise InputError("prompts must be a non-empty sequence of strings (wrap one prompt in a list)")
        if not 0.0 < threshold < 1.0:
            raise InputError(f"threshold must be in (0, 1), got {threshold}")
        goals = np.asarray(targets, dtype=np.float64)
        if goals.shape != (len(prompts), 2) or not np.isfinite(goals).all():
            raise InputError(f"targets must be finite, of shape ({len(prompts)}, 2); got {goals.shape}")
        ids, mask = encode_prompts(tokenizer, prompts, self.config.max_text, "truncate")
        was_training = self.training
        self.eval()
        device = next(self.parameters()).device
        points, steps, logits = self(
            torch.from_numpy(ids).to(device), torch.from_numpy(mask).to(device), torch.from_numpy(goals).to(device)
        )
        self.train(was_training)
        prob = torch.sigmoid(logits).double().cpu().numpy()
        xy = points.double().cpu().numpy() * self.config.world_size
        when = steps.double().cpu().numpy() * self.config.horizon
        out = []
        for i, prompt in enumerate(prompts):
            below = np.flatnonzero(prob[i] < threshold)
            k = int(below[0]) if below.size else self.config.slots
            t = np.maximum.accumulate(np.clip(np.rint(when[i, :k]), 1, self.config.horizon - 1)).astype(np.int64)
            out.append(ReadRoute(prompt, xy[i, :k].copy(), t, prob[i, :k].copy()))
        return out


@dataclass(frozen=True, slots=True, eq=False)
class LoadedReader:
    """A :class:`RouteReader` with the tokenizer it reads with (what :func:`load_route_reader` returns).

    ``extra`` holds how it was trained and its measured results.
    """

    model: RouteReader
    tokenizer: TextTokenizer
    extra: dict[str, Any] = field(default_factory=dict)

    def read(self, prompts: Sequence[str], targets: npt.ArrayLike, *, threshold: float = 0.5) -> list[ReadRoute]:
        """:meth:`RouteReader.read` with this reader's tokenizer."""
        return self.model.read(self.tokenizer, prompts, targets, threshold=threshold)


def save_route_reader(
    directory: str | os.PathLike[str],
    reader: RouteReader,
    tokenizer: TextTokenizer,
    *,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``reader.json``, ``reader.safetensors`` and ``tokenizer.json`` into ``directory`` (each atomically)."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    sha = save_tensors(out / _WEIGHTS, reader.state_dict())
    tokenizer.save(out / _TOKENIZER)
    manifest = {
        "format": READER_FORMAT,
        "version": _READER_VERSION,
        "config": reader.config.model_dump(mode="json"),
        "files": {"weights": {"name": _WEIGHTS, "sha256": sha}, "tokenizer": {"name": _TOKENIZER}},
        "extra": extra or {},
    }
    atomic_write_json(out / _MANIFEST, manifest)
    return out


def load_route_reader(directory: str | os.PathLike[str]) -> LoadedReader:
    """Read a reader written by :func:`save_route_reader` (the model in eval mode, its tokenizer, ``extra``)."""
    source = Path(directory)
    if not (source / _MANIFEST).is_file():
        raise FormatError(f"{source} holds no route reader ({_MANIFEST} not found); write one with save_route_reader")
    manifest = read_versioned_json(
        source / _MANIFEST, kind=READER_FORMAT, versions=(_READER_VERSION,), what="route reader manifest"
    )
    try:
        config = RouteReaderConfig(**manifest["config"])
        weights = manifest["files"]["weights"]
    except (KeyError, TypeError, ValidationError) as exc:
        raise FormatError(f"{source / _MANIFEST}: malformed route reader manifest: {exc}") from exc
    tensors = load_tensors(source / str(weights["name"]), sha256=str(weights["sha256"]), what="route reader weights")
    reader = RouteReader(config)
    try:
        reader.load_state_dict(tensors)
    except RuntimeError as exc:
        raise FormatError(f"{source}: the weights do not fit the recorded config: {exc}") from exc
    tokenizer = TextTokenizer.load(source / _TOKENIZER)
    if tokenizer.vocab_size_ > config.vocab_size:
        raise ConfigError(f"{source}: the tokenizer's vocabulary is larger than the reader's ({config.vocab_size})")
    return LoadedReader(reader.eval(), tokenizer, dict(manifest.get("extra") or {}))
