"""The human-scoring session: items, each rater's seeded order and progress, and the append-only scores file.

:class:`ScoringSession` is what :func:`langqd.evaluate.serve_scoring` serves, and can be
driven without a server too (:meth:`ScoringSession.record`, :meth:`ScoringSession.next_item`).
Every score is one line appended to the scores file (flushed and fsynced before
:meth:`~ScoringSession.record` returns), so a crash loses nothing that was acknowledged and a
new session on the same file continues where each rater stopped.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from langqd._core._jsonl import JsonlLog
from langqd._core._validate import is_int
from langqd.envs import MazeLayout, Trajectory, layout_or_paper, render_layout
from langqd.envs._render_paths import render_trajectory
from langqd.errors import ConfigError, InputError
from langqd.evaluate._human import (
    _MAX_ID,
    _MAX_NAME,
    _SCORES_VERSION,
    HUMAN_SCORES_FORMAT,
    HumanScores,
    ScoreRecord,
    ScoringItem,
    _check_score,
    _check_text,
    _parse_records,
)
from langqd.evaluate._png import encode_png

__all__ = ["ScoringSession"]

_PNG_CACHE = 64


def _now() -> str:
    """The current UTC time, ISO 8601 with milliseconds (the ``time`` of a record)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class ScoringSession:
    """Items to score, the append-only scores file and each rater's progress; thread-safe.

    Scores already in ``scores_path`` are loaded, so a new session on the same file resumes.
    Each rater sees the items in their own order, shuffled with ``shuffle_seed`` and the rater's
    name (``None``: the given order for everyone). ``layout`` (default: the paper's maze) is the
    maze the paths are drawn on, at ``scale`` pixels per world unit. The file opens (and is
    locked against a second writer) when the session is served or a score is recorded; call
    :meth:`close` (or leave the ``with`` block, or close the server) to release it.
    """

    def __init__(
        self,
        items: Iterable[ScoringItem],
        scores_path: str | os.PathLike[str],
        *,
        layout: MazeLayout | None = None,
        shuffle_seed: int | None = 0,
        scale: float = 1.0,
    ) -> None:
        self._items: tuple[ScoringItem, ...] = tuple(items)
        if not self._items:
            raise ConfigError("a ScoringSession needs at least one ScoringItem")
        bad = [type(i).__name__ for i in self._items if not isinstance(i, ScoringItem)]
        if bad:
            raise ConfigError(f"items must be ScoringItem records, got {bad[0]}")
        self._by_id = {item.item_id: item for item in self._items}
        if len(self._by_id) != len(self._items):
            ids = [item.item_id for item in self._items]
            dup = next(i for i in ids if ids.count(i) > 1)
            raise ConfigError(f"item ids must be unique; {dup!r} appears more than once")
        if shuffle_seed is not None and (not is_int(shuffle_seed) or shuffle_seed < 0):
            raise ConfigError(f"shuffle_seed must be a non-negative int or None, got {shuffle_seed!r}")
        self.layout = layout_or_paper(layout)
        for item in self._items:
            if isinstance(item.trajectory, Trajectory) and item.trajectory.layout_name != self.layout.name:
                raise ConfigError(
                    f"item {item.item_id!r} was rolled out in layout {item.trajectory.layout_name!r} but the session "
                    f"draws {self.layout.name!r}; pass layout= the maze the trajectories come from"
                )
        render_layout(self.layout, scale=scale)  # validates scale (and warms the background cache)
        self.scale = float(scale)
        self.shuffle_seed = shuffle_seed
        self._path = Path(scores_path)
        self._lock = threading.RLock()
        self._log: JsonlLog | None = None
        self._orders: dict[str, tuple[str, ...]] = {}
        self._png: OrderedDict[str, bytes] = OrderedDict()
        self._scores: dict[str, dict[str, int]] = {}
        self._load()

    # -- state ---------------------------------------------------------------------------------
    def _load(self) -> None:
        table: dict[str, dict[str, int]] = {}
        for record in _parse_records(self._path):
            table.setdefault(record.rater, {})[record.item_id] = record.score
        self._scores = table

    def open(self) -> None:
        """Open (and lock) the scores file, write its header if new, and reload what it holds (idempotent).

        :func:`serve_scoring` calls it, so a second writer fails before the page is up;
        :meth:`record` calls it otherwise. :meth:`close` releases the file.
        """
        with self._lock:
            if self._log is not None:
                return
            self._load()  # refuse a foreign or damaged file before the log touches it
            log = JsonlLog(self._path)
            try:
                if not log.read():
                    log.append({"format": HUMAN_SCORES_FORMAT, "version": _SCORES_VERSION, "created": _now()})
                self._load()
            except BaseException:
                log.close()
                raise
            self._log = log

    def close(self) -> None:
        """Fsync and release the scores file (idempotent; a later score reopens it)."""
        with self._lock:
            if self._log is not None:
                self._log.close()
                self._log = None

    def __enter__(self) -> ScoringSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- items and orders ----------------------------------------------------------------------
    @property
    def items(self) -> tuple[ScoringItem, ...]:
        """The items, in the order given."""
        return self._items

    @property
    def scores_path(self) -> Path:
        """The JSON Lines file the scores go to."""
        return self._path

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, item_id: object) -> bool:
        """Whether this session has an item named ``item_id``."""
        return isinstance(item_id, str) and item_id in self._by_id

    def item(self, item_id: str) -> ScoringItem:
        """The item named ``item_id``; InputError if there is none."""
        try:
            return self._by_id[item_id]
        except (KeyError, TypeError):
            raise InputError(f"unknown item_id {item_id!r}: this session has {len(self)} items") from None

    def order(self, rater: str) -> tuple[str, ...]:
        """The item ids in the order ``rater`` sees them (stable for a given seed and name)."""
        name = _check_text(rater, "rater", _MAX_NAME)
        with self._lock:
            if name not in self._orders:
                ids = [item.item_id for item in self._items]
                if self.shuffle_seed is not None:
                    digest = int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "big")
                    perm = np.random.default_rng([self.shuffle_seed, digest]).permutation(len(ids))
                    ids = [ids[int(i)] for i in perm]
                self._orders[name] = tuple(ids)
            return self._orders[name]

    def score_of(self, rater: str, item_id: str) -> int | None:
        """The latest score ``rater`` gave ``item_id``, or None."""
        name = _check_text(rater, "rater", _MAX_NAME)
        with self._lock:
            return self._scores.get(name, {}).get(item_id)

    def scored(self, rater: str) -> int:
        """How many of this session's items ``rater`` has scored."""
        name = _check_text(rater, "rater", _MAX_NAME)
        with self._lock:
            return sum(1 for item_id in self._scores.get(name, {}) if item_id in self._by_id)

    def progress(self) -> dict[str, int]:
        """``{rater: number of this session's items scored}`` for every rater in the file, sorted by name."""
        with self._lock:
            return {rater: self.scored(rater) for rater in sorted(self._scores)}

    def next_item(self, rater: str, *, after: str | None = None) -> ScoringItem | None:
        """The first item of ``rater``'s order they have not scored, or None when all are.

        With ``after`` (an item id) the search starts just after that item and wraps round,
        so a skipped item comes back only once the others are scored.
        """
        name = _check_text(rater, "rater", _MAX_NAME)
        order = self.order(name)
        start = 0
        if after is not None:
            start = order.index(self.item(after).item_id) + 1
        with self._lock:
            done = self._scores.get(name, {})
            for item_id in order[start:] + order[:start]:
                if item_id not in done:
                    return self._by_id[item_id]
        return None

    # -- scoring -------------------------------------------------------------------------------
    def record(self, rater: str, item_id: str, score: int) -> ScoreRecord:
        """Validate and append one score (a line, fsynced before returning); it replaces any earlier one."""
        record = ScoreRecord(
            rater=_check_text(rater, "rater", _MAX_NAME),
            item_id=self.item(_check_text(item_id, "item_id", _MAX_ID)).item_id,
            score=_check_score(score),
            time=_now(),
        )
        with self._lock:
            self.open()
            assert self._log is not None
            self._log.append(record.to_json())
            self._scores.setdefault(record.rater, {})[record.item_id] = record.score
        return record

    def scores(self) -> HumanScores:
        """Every score in the file so far (last wins), as :func:`read_scores` would read it."""
        with self._lock:
            table: dict[str, dict[str, int]] = {}
            for rater, by_item in self._scores.items():
                for item_id, score in by_item.items():
                    table.setdefault(item_id, {})[rater] = score
        return HumanScores(table)

    def image_png(self, item_id: str) -> bytes:
        """The item's picture as PNG bytes (cached)."""
        item = self.item(item_id)
        with self._lock:
            cached = self._png.get(item.item_id)
            if cached is not None:
                self._png.move_to_end(item.item_id)
                return cached
        img = render_trajectory(self.layout, item.positions, target_bd=item.target_bd, scale=self.scale)
        data = encode_png(img)
        with self._lock:
            self._png[item.item_id] = data
            while len(self._png) > _PNG_CACHE:
                self._png.popitem(last=False)
        return data

    def __repr__(self) -> str:
        return f"ScoringSession(items={len(self)}, scores_path={str(self._path)!r}, raters={len(self._scores)})"
