"""Training data and trainer of the :class:`~langqd.model.RouteReader`: descriptions -> the waypoints they name.

:class:`RouteExamples` pairs each description with its trajectory: the target is the
trajectory's final position (its BD), the waypoints are the objects it passes in order (the
``"object"`` events of its :class:`~langqd.annotate.EventProgram`, first visits), each as the
position the robot had and the step it was at when it came within the annotator's radius.
The objects near the final position may be left out as the end (``exclude_end``). The
description is the only place the route is said: the reader must read it.

:class:`RouteReaderTrainer` fits the reader on them (AdamW, warmup then cosine decay) and
measures, at every evaluation, the waypoint error on held-out trajectories with their own
prompt and with a **swapped** prompt (that of a held-out trajectory ending near the same place
by another route): the gap is how much the prediction depends on the words.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field
from tqdm.auto import tqdm

from langqd._core._rng import as_generator
from langqd.annotate import Annotator, AnnotatorConfig, event_program, parse_semantic
from langqd.envs import MazeLayout
from langqd.errors import InputError
from langqd.llm import Description
from langqd.model._dataset import _pairs, described_rows
from langqd.model._policy import encode_prompts
from langqd.model._route_reader import RouteReader, RouteReaderConfig
from langqd.model._schedule import set_lr
from langqd.model._tokenizer import _SPECIALS, UNK, TextTokenizer
from langqd.qd import Repertoire

__all__ = ["RouteExamples", "RouteReaderResult", "RouteReaderTrainConfig", "RouteReaderTrainer"]


@dataclass(frozen=True, slots=True, eq=False)
class RouteExamples:
    """Per description: ``ids``/``mask`` (N, L) the text, ``targets`` (N, 2) the end, and its waypoints.

    ``points`` (N, K, 2) world frame, ``steps`` (N, K) int, ``present`` (N, K) bool (slot k
    holds the k-th object passed); ``trajectory`` (N,) the repertoire row it describes and
    ``routes`` the passed objects' names (for the swap pairs and reports).
    """

    ids: npt.NDArray[np.int64]
    mask: npt.NDArray[np.bool_]
    targets: npt.NDArray[np.float64]
    points: npt.NDArray[np.float64]
    steps: npt.NDArray[np.int64]
    present: npt.NDArray[np.bool_]
    trajectory: npt.NDArray[np.int64]
    routes: tuple[tuple[str, ...], ...]

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def build(
        cls,
        repertoire: Repertoire,
        descriptions: Sequence[Description] | Mapping[int, str],
        tokenizer: TextTokenizer,
        *,
        layout: MazeLayout,
        rows: Sequence[int] | npt.NDArray[np.integer] | None = None,
        slots: int = 4,
        max_text: int = 226,
        annotator: AnnotatorConfig | None = None,
        exclude_end: bool = False,
    ) -> RouteExamples:
        """Annotate ``repertoire`` in ``layout`` and pair each valid description with its trajectory's route.

        ``descriptions`` are :class:`~langqd.llm.Description` records (invalid or empty ones are
        left out) or a mapping ``row -> text``; ``rows`` keeps only those rows' descriptions (a
        training split). Routes with more than ``slots`` objects keep their first ``slots``.
        With ``exclude_end``, the objects near the final position count as the end, not as
        waypoints (a trajectory that reaches the sofa at step 300 and stays there passed
        nothing); the shipped reader was trained without it (the default), which makes it read a
        waypoint by the end object too.
        """
        if isinstance(descriptions, Mapping):
            given: Sequence[Description] | Mapping[int, str] = {k: t for k, t in descriptions.items() if str(t).strip()}
        else:
            given = [d for d in descriptions if not isinstance(d, Description) or (d.valid and d.text.strip())]
        n_rows = len(repertoire)
        pairs = [(i, text) for i, text, _ in _pairs(given)]
        bad = sorted({i for i, _ in pairs if not 0 <= i < n_rows})
        if bad:
            raise InputError(
                f"descriptions refer to trajectories {bad[:5]} but the repertoire has {n_rows}: "
                "pass the repertoire the descriptions were written for"
            )
        pairs = [(i, text) for i, text, _ in described_rows(given, rows, n_rows)[0]]
        if not pairs:
            raise InputError("no valid description to learn from; describe the repertoire first")
        programs = [event_program(a) for a in Annotator(annotator, layout=layout).annotate_many(repertoire)]
        poses = repertoire.poses
        last = poses.shape[1] - 1
        per_row: list[tuple[list[str], list[int]]] = []
        for program in programs:
            names: list[str] = []
            steps: list[int] = []
            ending = {parse_semantic(entry)[1] for entry in program.end_objects} if exclude_end else set()
            for event in program.events:
                if event.kind == "object" and event.name not in names and event.name not in ending:
                    names.append(event.name)
                    steps.append(min(event.timestep, last))
            per_row.append((names[:slots], steps[:slots]))
        n = len(pairs)
        points = np.zeros((n, slots, 2))
        when = np.zeros((n, slots), dtype=np.int64)
        present = np.zeros((n, slots), dtype=bool)
        index = np.array([i for i, _ in pairs], dtype=np.int64)
        for i, row in enumerate(index.tolist()):
            _, steps = per_row[row]
            k = len(steps)
            present[i, :k] = True
            when[i, :k] = steps
            points[i, :k] = poses[row, steps, :2]
        ids, mask = encode_prompts(tokenizer, [text for _, text in pairs], max_text, "truncate")
        return cls(
            ids=ids,
            mask=mask,
            targets=np.asarray(repertoire.bds, dtype=np.float64)[index],
            points=points,
            steps=when,
            present=present,
            trajectory=index,
            routes=tuple(tuple(per_row[r][0]) for r in index.tolist()),
        )

    def select(self, rows: npt.NDArray[np.int64]) -> RouteExamples:
        """The examples at ``rows``."""
        return RouteExamples(
            self.ids[rows],
            self.mask[rows],
            self.targets[rows],
            self.points[rows],
            self.steps[rows],
            self.present[rows],
            self.trajectory[rows],
            tuple(self.routes[int(r)] for r in rows),
        )


class RouteReaderTrainConfig(BaseModel):
    """How :class:`RouteReaderTrainer` fits a reader."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_steps: int = Field(3000, ge=1, description="optimizer steps")
    batch_size: int = Field(128, ge=1, description="examples per step")
    lr: float = Field(1e-3, gt=0, description="peak learning rate")
    min_lr: float = Field(5e-5, ge=0, description="learning rate at the end of the cosine decay")
    warmup_steps: int = Field(100, ge=0, description="linear warmup steps")
    weight_decay: float = Field(0.01, ge=0, description="AdamW weight decay")
    val_fraction: float = Field(0.05, gt=0, lt=1, description="share of trajectories held out")
    eval_every: int = Field(250, ge=1, description="steps between evaluations (the last step is always one)")
    token_dropout: float = Field(
        0.0,
        ge=0,
        lt=1,
        description=(
            "share of a training prompt's word pieces replaced by [UNK]; 0.2 was measured: no better on "
            "unseen wordings, worse on the describer's (docs/results.md)"
        ),
    )
    point_weight: float = Field(10.0, ge=0, description="weight of the waypoint position loss")
    step_weight: float = Field(2.0, ge=0, description="weight of the waypoint step loss")
    seed: int = Field(0, description="seeds the split, the initialisation and the batches")
    num_threads: int | None = Field(None, ge=1, description="torch threads (None: torch's default)")


@dataclass(frozen=True, slots=True)
class RouteReaderResult:
    """A fitted reader and its evaluations (``history``: one dict per evaluation)."""

    reader: RouteReader
    history: tuple[dict[str, float], ...] = field(default=())

    @property
    def final(self) -> dict[str, float]:
        """The last evaluation."""
        return self.history[-1] if self.history else {}


def _tensors(ex: RouteExamples) -> dict[str, torch.Tensor]:
    return {
        "ids": torch.from_numpy(ex.ids),
        "mask": torch.from_numpy(ex.mask),
        "targets": torch.from_numpy(ex.targets),
        "points": torch.from_numpy(ex.points),
        "steps": torch.from_numpy(ex.steps),
        "present": torch.from_numpy(ex.present),
    }


def _loss(reader: RouteReader, batch: dict[str, torch.Tensor], cfg: RouteReaderTrainConfig) -> torch.Tensor:
    points, steps, logits = reader(batch["ids"], batch["mask"], batch["targets"])
    present = batch["present"].float()
    rc = reader.config
    exist = F.binary_cross_entropy_with_logits(logits, present)
    n = present.sum().clamp_min(1.0)
    where = F.smooth_l1_loss(points, (batch["points"] / rc.world_size).float(), reduction="none", beta=0.02)
    when = F.smooth_l1_loss(steps, (batch["steps"] / rc.horizon).float(), reduction="none", beta=0.02)
    return exist + cfg.point_weight * (where.sum(-1) * present).sum() / n + cfg.step_weight * (when * present).sum() / n


_FIRST_WORD_ID = len(_SPECIALS)  # the special tokens come first in a TextTokenizer's vocabulary
_UNK_ID = _SPECIALS.index(UNK)


def _drop_tokens(ids: torch.Tensor, p: float, rng: np.random.Generator) -> torch.Tensor:
    """``ids`` with each word piece (not a special token) replaced by [UNK] with probability ``p``."""
    drop = torch.from_numpy(rng.random(tuple(ids.shape)) < p) & (ids >= _FIRST_WORD_ID)
    return torch.where(drop, torch.full_like(ids, _UNK_ID), ids)


def swap_partners(ex: RouteExamples, *, radius: float = 60.0) -> npt.NDArray[np.int64]:
    """For each example, the nearest-ending other example with a different route (-1 if none within ``radius``)."""
    ids: dict[tuple[str, ...], int] = {}
    route_id = np.array([ids.setdefault(r, len(ids)) for r in ex.routes], dtype=np.int64)
    out = np.full(len(ex), -1, dtype=np.int64)
    for i in range(len(ex)):
        d = np.linalg.norm(ex.targets - ex.targets[i], axis=1)
        d[route_id == route_id[i]] = np.inf  # the same route (itself included) is no swap
        j = int(np.argmin(d))
        if d[j] <= radius:
            out[i] = j
    return out


@torch.no_grad()
def _evaluate(reader: RouteReader, val: RouteExamples, partners: npt.NDArray[np.int64]) -> dict[str, float]:
    """Own-prompt and swapped-prompt waypoint errors (world units), count accuracy, on held-out examples."""
    reader.eval()
    t = _tensors(val)
    points, _, logits = reader(t["ids"], t["mask"], t["targets"])
    count = (torch.sigmoid(logits) >= 0.5).cumprod(dim=1).sum(dim=1).numpy()
    truth = val.present.sum(axis=1)
    xy = points.double().numpy() * reader.config.world_size
    err = np.linalg.norm(xy - val.points, axis=-1)
    own = float(err[val.present].mean()) if val.present.any() else math.nan
    out = {"val_point_error": own, "val_count_accuracy": float(np.mean(count == truth))}
    has = partners >= 0
    if has.any():
        rows = np.flatnonzero(has)
        swapped, _, _ = reader(t["ids"][partners[rows]], t["mask"][partners[rows]], t["targets"][rows])
        serr = np.linalg.norm(swapped.double().numpy() * reader.config.world_size - val.points[rows], axis=-1)
        mask = val.present[rows]
        out["val_swap_point_error"] = float(serr[mask].mean()) if mask.any() else math.nan
        out["val_own_point_error_paired"] = float(err[rows][mask].mean()) if mask.any() else math.nan
        out["swap_pairs"] = float(len(rows))
    reader.train()
    return out


class RouteReaderTrainer:
    """Fits a :class:`RouteReader` on :class:`RouteExamples` (deterministic for a seed)."""

    def __init__(self, config: RouteReaderTrainConfig | None = None) -> None:
        self.config = config if config is not None else RouteReaderTrainConfig()

    def fit(
        self, examples: RouteExamples, reader_config: RouteReaderConfig, *, progress: bool = True
    ) -> RouteReaderResult:
        """Split by trajectory, train for ``config.max_steps``, evaluate every ``eval_every`` steps."""
        cfg = self.config
        if len(examples) < 2:
            raise InputError(f"need at least 2 examples to train and validate, got {len(examples)}")
        if cfg.num_threads is not None:
            torch.set_num_threads(cfg.num_threads)
        rng = as_generator(cfg.seed)
        trajectories = np.unique(examples.trajectory)
        held = rng.permutation(trajectories)[: max(1, round(cfg.val_fraction * len(trajectories)))]
        is_val = np.isin(examples.trajectory, held)
        train, val = examples.select(np.flatnonzero(~is_val)), examples.select(np.flatnonzero(is_val))
        if not len(train):
            raise InputError("every example was held out; lower val_fraction or describe more trajectories")
        partners = swap_partners(val)
        torch.manual_seed(cfg.seed)
        reader = RouteReader(reader_config)
        optimizer = torch.optim.AdamW(reader.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, betas=(0.9, 0.95))
        data = _tensors(train)
        history: list[dict[str, float]] = []
        bar = tqdm(range(1, cfg.max_steps + 1), desc="route reader", disable=not progress, leave=False, mininterval=2)
        for step in bar:
            lr = set_lr(optimizer, cfg, step - 1)
            rows = torch.from_numpy(rng.integers(0, len(train), size=cfg.batch_size))
            batch = {k: v[rows] for k, v in data.items()}
            width = int(batch["mask"].sum(dim=1).max())  # drop the columns that are padding in this batch
            batch["ids"], batch["mask"] = batch["ids"][:, :width], batch["mask"][:, :width]
            if cfg.token_dropout > 0:
                batch["ids"] = _drop_tokens(batch["ids"], cfg.token_dropout, rng)
            loss = _loss(reader, batch, cfg)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            torch.nn.utils.clip_grad_norm_(reader.parameters(), 1.0)
            optimizer.step()
            if step % cfg.eval_every == 0 or step == cfg.max_steps:
                row: dict[str, Any] = {"step": float(step), "loss": float(loss.detach()), "lr": lr}
                row.update(_evaluate(reader, val, partners))
                history.append(row)
                bar.set_postfix(loss=f"{row['loss']:.3f}", err=f"{row['val_point_error']:.1f}")
        return RouteReaderResult(reader.eval(), tuple(history))
