"""The human-scoring records: items to score, score records, the scores table and the scores file.

:class:`ScoringItem` is one trajectory/prompt pair, :class:`ScoreRecord` one score as stored
and :class:`HumanScores` every score per item per rater (a later score of the same rater for
the same item replacing the earlier one). The scores file is JSON Lines: a header line
(``format`` :data:`HUMAN_SCORES_FORMAT`, ``version``, ``created``), then one
:meth:`ScoreRecord.to_json` object per line; :func:`read_scores` reads it for the agreement
metrics. The session that appends to it is in ``_scoring_session``; the page and its server in
:mod:`langqd.evaluate.human`; the picture in :mod:`langqd.envs._render_paths`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from langqd._core._jsonl import read_jsonl
from langqd._core._types import FloatArray
from langqd._core._validate import check_int, is_int
from langqd.envs import Trajectory
from langqd.envs._render_paths import check_point
from langqd.errors import ConfigError, FormatError, InputError

__all__ = ["HUMAN_SCORES_FORMAT", "MAX_SCORE", "HumanScores", "ScoreRecord", "ScoringItem", "read_scores"]

MAX_SCORE = 10
"""Scores are integers from 0 (ignores the prompt) to ``MAX_SCORE`` (follows it perfectly)."""

HUMAN_SCORES_FORMAT = "langqd-human-scores"
"""The ``format`` of the scores file's header line."""

_SCORES_VERSION = 1
_MAX_NAME = 64
_MAX_ID = 200


def _check_text(value: object, what: str, limit: int) -> str:
    """``value`` as a stripped, printable, non-empty string of at most ``limit`` characters."""
    if not isinstance(value, str):
        raise InputError(f"{what} must be a string, got {type(value).__name__}")
    text = value.strip()
    if not text or len(text) > limit or not text.isprintable():
        raise InputError(f"{what} must be 1 to {limit} printable characters, got {value!r}")
    return text


def _check_score(value: object) -> int:
    """``value`` as an int score in 0..MAX_SCORE (bools and floats are refused)."""
    if not is_int(value) or not 0 <= value <= MAX_SCORE:
        raise InputError(f"score must be an integer from 0 to {MAX_SCORE}, got {value!r}")
    return value


@dataclass(frozen=True, slots=True, eq=False)
class ScoringItem:
    """One trajectory/prompt pair to score: the prompt the policy was given and where it went.

    ``trajectory`` is a :class:`langqd.envs.Trajectory` or its world positions as a (T, 2)
    (or (T, 3) poses) array; ``positions`` holds the (T, 2) world positions drawn. ``target_bd``
    (the target final position, world frame) is marked on the image when given. ``item_id``
    names the pair in the scores file: keep it stable (e.g. the evaluation case id).
    """

    item_id: str
    prompt: str
    trajectory: Trajectory | FloatArray
    target_bd: Sequence[float] | FloatArray | None = None
    positions: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "item_id", _check_text(self.item_id, "item_id", _MAX_ID))
        if not isinstance(self.prompt, str) or not self.prompt.strip():
            raise InputError(f"item {self.item_id!r}: prompt must be a non-empty string, got {self.prompt!r}")
        if isinstance(self.trajectory, Trajectory):
            positions = np.array(self.trajectory.positions, dtype=np.float64)
        else:
            positions = np.array(self.trajectory, dtype=np.float64)
            if positions.ndim != 2 or positions.shape[1] not in (2, 3) or positions.shape[0] == 0:
                raise InputError(
                    f"item {self.item_id!r}: trajectory must be a Trajectory or a (T, 2) array of world positions "
                    f"(or (T, 3) poses) with T >= 1, got shape {positions.shape}"
                )
            positions = positions[:, :2].copy()
        if not np.all(np.isfinite(positions)):
            raise InputError(f"item {self.item_id!r}: the trajectory has NaN or infinite positions")
        positions.setflags(write=False)
        object.__setattr__(self, "positions", positions)
        if self.target_bd is not None:
            object.__setattr__(self, "target_bd", check_point(self.target_bd, f"item {self.item_id!r}: target_bd"))

    def __repr__(self) -> str:
        return f"ScoringItem(item_id={self.item_id!r}, prompt={self.prompt!r}, steps={len(self.positions)})"


@dataclass(frozen=True, slots=True)
class ScoreRecord:
    """One score as stored: ``rater`` gave ``item_id`` the integer ``score`` (0..10) at ``time`` (ISO 8601, UTC)."""

    rater: str
    item_id: str
    score: int
    time: str

    def to_json(self) -> dict[str, Any]:
        """The record as its JSON line's object."""
        return {"item_id": self.item_id, "rater": self.rater, "score": self.score, "time": self.time}


@dataclass(frozen=True, slots=True, eq=False)
class HumanScores:
    """Scores per item per rater (``scores[item_id][rater]``), a later score replacing an earlier one.

    Build it with :func:`read_scores` or :meth:`ScoringSession.scores`. Items keep the order in
    which they were first scored; ``raters`` are sorted.
    """

    scores: Mapping[str, Mapping[str, int]]

    def __post_init__(self) -> None:
        frozen = {
            _check_text(item, "item_id", _MAX_ID): MappingProxyType(
                {_check_text(r, "rater", _MAX_NAME): _check_score(s) for r, s in by_rater.items()}
            )
            for item, by_rater in self.scores.items()
        }
        object.__setattr__(self, "scores", MappingProxyType({k: v for k, v in frozen.items() if v}))

    @classmethod
    def from_records(cls, records: Iterable[ScoreRecord]) -> HumanScores:
        """Fold records in file order (last wins for a repeated (rater, item))."""
        table: dict[str, dict[str, int]] = {}
        for record in records:
            table.setdefault(record.item_id, {})[record.rater] = record.score
        return cls(table)

    def __len__(self) -> int:
        return len(self.scores)

    @property
    def item_ids(self) -> tuple[str, ...]:
        """Items with at least one score."""
        return tuple(self.scores)

    @property
    def raters(self) -> tuple[str, ...]:
        """Everyone who scored at least one item, sorted."""
        return tuple(sorted({r for by_rater in self.scores.values() for r in by_rater}))

    @property
    def n_scores(self) -> int:
        """Number of (item, rater) scores."""
        return sum(len(by_rater) for by_rater in self.scores.values())

    def for_rater(self, rater: str) -> dict[str, int]:
        """``{item_id: score}`` of one rater."""
        return {item: by_rater[rater] for item, by_rater in self.scores.items() if rater in by_rater}

    def mean_normalised(self, *, min_raters: int = 1) -> dict[str, float]:
        """``{item_id: mean score / 10}`` in [0, 1] (SPEC section 7), over items with ``min_raters`` or more raters."""
        check_int(min_raters, "min_raters", minimum=1)
        return {
            item: float(np.mean(list(by_rater.values()))) / MAX_SCORE
            for item, by_rater in self.scores.items()
            if len(by_rater) >= min_raters
        }

    def matrix(self, item_ids: Sequence[str] | None = None, raters: Sequence[str] | None = None) -> FloatArray:
        """(n_items, n_raters) float64 raw scores, NaN where a rater did not score an item (for agreement metrics)."""
        items = tuple(self.item_ids if item_ids is None else item_ids)
        who = tuple(self.raters if raters is None else raters)
        out = np.full((len(items), len(who)), np.nan)
        for i, item in enumerate(items):
            by_rater = self.scores.get(item, {})
            for j, rater in enumerate(who):
                if rater in by_rater:
                    out[i, j] = by_rater[rater]
        return out

    def __repr__(self) -> str:
        return f"HumanScores(items={len(self)}, raters={len(self.raters)}, scores={self.n_scores})"


def _parse_records(path: Path) -> list[ScoreRecord]:
    """The score records of a scores file in order (``[]`` if it is missing); FormatError if foreign or damaged."""
    raw = read_jsonl(path, what="scores file")
    if not raw:
        return []
    header = raw[0]
    if header.get("format") != HUMAN_SCORES_FORMAT:
        raise FormatError(
            f"{path} is not a langqd human scores file (its first line has format={header.get('format')!r}, "
            f"expected {HUMAN_SCORES_FORMAT!r}); pass the scores file written by serve_scoring"
        )
    if header.get("version") != _SCORES_VERSION:
        raise FormatError(
            f"{path}: scores file version {header.get('version')!r} is not supported (this langqd reads version "
            f"{_SCORES_VERSION}); upgrade langqd"
        )
    records: list[ScoreRecord] = []
    for number, line in enumerate(raw[1:], start=2):
        try:
            records.append(
                ScoreRecord(
                    rater=_check_text(line.get("rater"), "rater", _MAX_NAME),
                    item_id=_check_text(line.get("item_id"), "item_id", _MAX_ID),
                    score=_check_score(line.get("score")),
                    time=str(line.get("time", "")),
                )
            )
        except InputError as exc:
            raise FormatError(f"{path}, record {number}: {exc}; the file was edited by hand or damaged") from exc
    return records


def read_scores(path: str | os.PathLike[str]) -> HumanScores:
    """Read a scores file written by :func:`serve_scoring` (a torn last line is ignored; last score wins)."""
    source = Path(path)
    if not source.is_file():
        raise ConfigError(f"no scores file at {source}; serve_scoring writes one when the first score is given")
    return HumanScores.from_records(_parse_records(source))
