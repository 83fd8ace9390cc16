"""Human scoring of trajectory/prompt pairs in a local web page (the judge calibration of SPEC section 7).

:class:`ScoringSession` holds the items (a prompt and the trajectory that should follow it) and
the scores file; :func:`serve_scoring` serves one page on a loopback address, with the standard
library's ``http.server``: each rater types a name, then sees one item at a time (the maze with
the path drawn, its start and end marked, and the prompt) and scores it 0..10 with a button or
a key. Every score is one line appended to a JSON Lines file (flushed and fsynced before the
page hears back), so a crash loses nothing that was acknowledged and a restart on the same file
continues where each rater stopped. :func:`read_scores` reads the file for the agreement metrics
(a later score of the same rater for the same item replaces the earlier one).

HTTP API (what the page's script calls; every answer is JSON except the page and the images):

* ``GET /``: the page (HTML with inline CSS and JS).
* ``GET /api/next?rater=NAME[&after=ITEM_ID]``: the first item of the rater's seeded order that
  they have not scored (``after``: the first one after that item, wrapping round, to skip it).
* ``GET /api/item?rater=NAME&item_id=ITEM_ID``: one given item (to go back to it).
* ``GET /api/image/ITEM_ID.png``: the maze with the item's path.
* ``POST /api/score`` with ``{"rater": ..., "item_id": ..., "score": 0..10}``.
* ``GET /api/progress[?rater=NAME]``: how many items each rater has scored.
"""

from __future__ import annotations

import hashlib
import ipaddress
import json
import logging
import math
import os
import socket
import socketserver
import threading
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import MappingProxyType
from typing import Any
from urllib.parse import parse_qs, quote, unquote, urlsplit

import numpy as np
import numpy.typing as npt

from langqd._core._checks import check_int, is_int
from langqd._core._jsonl import JsonlLog, read_jsonl
from langqd._core._types import FloatArray
from langqd.envs import MazeLayout, Trajectory, layout_or_paper, render_layout
from langqd.errors import ConfigError, FormatError, InputError
from langqd.evaluate._png import encode_png

__all__ = [
    "HUMAN_SCORES_FORMAT",
    "HumanScores",
    "ScoreRecord",
    "ScoringItem",
    "ScoringServer",
    "ScoringSession",
    "read_scores",
    "render_trajectory",
    "serve_scoring",
]

logger = logging.getLogger(__name__)

MAX_SCORE = 10
"""Scores are integers from 0 (ignores the prompt) to ``MAX_SCORE`` (follows it perfectly)."""

HUMAN_SCORES_FORMAT = "langqd-human-scores"
"""The ``format`` of the scores file's header line."""

_SCORES_VERSION = 1
_MAX_NAME = 64
_MAX_ID = 200
_MAX_BODY = 64 * 1024
_PNG_CACHE = 64

UInt8Image = npt.NDArray[np.uint8]


# -- records -----------------------------------------------------------------------------------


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


def _check_point(value: object, what: str) -> tuple[float, float]:
    """A finite 2D point as a tuple of floats."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what} must be two finite numbers (x, y), got {value!r}") from exc
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{what} must be two finite numbers (x, y), got {value!r}")
    return float(arr[0]), float(arr[1])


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
            object.__setattr__(self, "target_bd", _check_point(self.target_bd, f"item {self.item_id!r}: target_bd"))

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


# -- drawing -----------------------------------------------------------------------------------

_PATH_START = np.array([40.0, 70.0, 200.0])
_PATH_END = np.array([215.0, 40.0, 40.0])
_DARK = np.array([15, 15, 20], dtype=np.uint8)
_START = np.array([30, 160, 70], dtype=np.uint8)
_END = np.array([215, 40, 40], dtype=np.uint8)
_TARGET = np.array([200, 0, 200], dtype=np.uint8)


def _disc_offsets(radius: float, inner: float = -1.0) -> npt.NDArray[np.int64]:
    """Integer (dx, dy) offsets with ``inner < distance <= radius``."""
    r = max(1, math.ceil(radius))
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d)
    dist2 = dx * dx + dy * dy
    keep = dist2 <= radius * radius
    if inner >= 0:
        keep &= dist2 > inner * inner
    return np.stack([dx[keep], dy[keep]], axis=-1).astype(np.int64)


def _diamond_offsets(radius: float) -> npt.NDArray[np.int64]:
    """Integer (dx, dy) offsets with ``|dx| + |dy| <= radius`` (a square standing on a corner)."""
    r = max(1, math.ceil(radius))
    d = np.arange(-r, r + 1)
    dx, dy = np.meshgrid(d, d)
    keep = np.abs(dx) + np.abs(dy) <= radius
    return np.stack([dx[keep], dy[keep]], axis=-1).astype(np.int64)


def _stamp(img: UInt8Image, points: FloatArray, offsets: npt.NDArray[np.int64], colors: UInt8Image) -> None:
    """Paint ``offsets`` around every (x, y) pixel point, clipped to the image; ``colors`` (3,) or (m, 3)."""
    base = np.floor(points).astype(np.int64)
    pix = (base[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
    col = np.broadcast_to(colors, (len(points), 3)) if colors.ndim == 1 else colors
    col = np.repeat(col, len(offsets), axis=0)
    h, w = img.shape[:2]
    inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
    img[pix[inside, 1], pix[inside, 0]] = col[inside]


def _resample(points: FloatArray, spacing: float) -> tuple[FloatArray, FloatArray]:
    """Points every ``spacing`` pixels along the polyline and their arc-length fraction in [0, 1]."""
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.any(np.diff(points, axis=0) != 0.0, axis=1)
    pts = points[keep]
    if len(pts) < 2:
        return pts[:1], np.zeros(1)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    total = float(cum[-1])
    s = np.linspace(0.0, total, max(2, math.ceil(total / spacing) + 1))
    xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], axis=-1)
    return xy, s / total


def render_trajectory(
    layout: MazeLayout,
    positions: FloatArray,
    *,
    target_bd: Sequence[float] | FloatArray | None = None,
    scale: float = 1.0,
) -> UInt8Image:
    """The maze (:func:`langqd.envs.render_layout`) with a path drawn on it, as an (H, W, 3) uint8 image.

    ``positions`` (T, 2) are world coordinates. The path is a line fading from blue (start) to
    red (end), drawn in NumPy; the start is a green disc, the end a red diamond and the optional
    ``target_bd`` a magenta ring, each outlined in black.
    """
    pts = np.asarray(positions, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2 or pts.shape[0] == 0 or not np.all(np.isfinite(pts[:, :2])):
        raise InputError(f"positions must be a finite (T, 2) array of world positions, got shape {np.shape(positions)}")
    img = render_layout(layout, scale=scale)
    unit = max(1.0, img.shape[0] / 600.0)  # marker sizes follow the image size
    px = pts[:, :2] * scale
    line, frac = _resample(px, 0.5)
    colors = np.rint(_PATH_START + frac[:, None] * (_PATH_END - _PATH_START)).astype(np.uint8)
    _stamp(img, line, _disc_offsets(2.6 * unit), _DARK)
    _stamp(img, line, _disc_offsets(1.6 * unit), colors)
    if target_bd is not None:
        target = np.array([_check_point(target_bd, "target_bd")]) * scale
        _stamp(img, target, _disc_offsets(14.0 * unit, 6.0 * unit), _DARK)
        _stamp(img, target, _disc_offsets(13.0 * unit, 7.0 * unit), _TARGET)
    _stamp(img, px[-1:], _diamond_offsets(12.0 * unit), _DARK)
    _stamp(img, px[-1:], _diamond_offsets(9.0 * unit), _END)
    _stamp(img, px[:1], _disc_offsets(9.0 * unit), _DARK)
    _stamp(img, px[:1], _disc_offsets(7.0 * unit), _START)
    return img


# -- the session -------------------------------------------------------------------------------


def _now() -> str:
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
        self._serving = False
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

    def _open(self) -> None:
        """Open (and lock) the scores file, write its header if new, and reload what it holds."""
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
            self._open()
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


# -- HTTP ----------------------------------------------------------------------------------------


class _HTTPError(Exception):
    def __init__(self, status: HTTPStatus, message: str) -> None:
        super().__init__(message)
        self.status = status


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def __init__(self, address: tuple[str, int], family: socket.AddressFamily, session: ScoringSession) -> None:
        self.address_family = family
        self.session = session
        self.allowed_hosts: frozenset[str] = frozenset()
        super().__init__(address, _Handler)

    def server_bind(self) -> None:
        socketserver.TCPServer.server_bind(self)  # skip HTTPServer's reverse DNS lookup (getfqdn)
        host, port = self.server_address[:2]
        self.server_name, self.server_port = str(host), int(port)

    def handle_error(self, request: object, client_address: object) -> None:
        logger.debug("scoring server: error while handling a request from %s", client_address, exc_info=True)


class _Handler(BaseHTTPRequestHandler):
    server_version = "langqd-scoring/1"
    timeout = 30.0  # seconds a silent client may hold a connection
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        logger.debug("scoring server: %s - %s", self.address_string(), format % args)

    # -- responses -----------------------------------------------------------------------------
    def _send(self, status: HTTPStatus, body: bytes, content_type: str, *, cache: str = "no-store") -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", cache)
        self.send_header("X-Content-Type-Options", "nosniff")
        if content_type.startswith("text/html"):
            self.send_header(
                "Content-Security-Policy",
                "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src 'self'; "
                "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
            )
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, payload: Mapping[str, Any]) -> None:
        body = json.dumps(payload, ensure_ascii=False, allow_nan=False).encode("utf-8")
        self._send(status, body, "application/json; charset=utf-8")

    def do_GET(self) -> None:
        """Serve a GET request."""
        self._dispatch()

    def do_POST(self) -> None:
        """Serve a POST request."""
        self._dispatch()

    def _dispatch(self) -> None:
        try:
            self._check_host()
            url = urlsplit(self.path)
            query = parse_qs(url.query, keep_blank_values=True)
            self._route(url.path, query)
        except _HTTPError as exc:
            self._json(exc.status, {"error": str(exc), "status": int(exc.status)})
        except InputError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc), "status": 400})
        except (BrokenPipeError, ConnectionResetError):  # pragma: no cover - the browser went away
            pass
        except Exception as exc:  # a bug: answer 500 rather than hanging the page
            logger.exception("scoring server: internal error on %s %s", self.command, self.path)
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error: {exc}", "status": 500})

    def _check_host(self) -> None:
        host = self.headers.get("Host")
        if host is not None and host.lower() not in self.server.allowed_hosts:
            raise _HTTPError(
                HTTPStatus.FORBIDDEN, f"unexpected Host header {host!r}: open the page at its loopback URL"
            )

    def _route(self, path: str, query: dict[str, list[str]]) -> None:
        session = self.server.session
        method = self.command
        if path == "/api/score":
            if method != "POST":
                raise _HTTPError(HTTPStatus.METHOD_NOT_ALLOWED, "POST a JSON object {rater, item_id, score} here")
            self._score(session)
            return
        if method != "GET":
            raise _HTTPError(HTTPStatus.METHOD_NOT_ALLOWED, f"{method} is not allowed on {path}; use GET")
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.OK, _PAGE.encode("utf-8"), "text/html; charset=utf-8")
        elif path == "/api/next":
            rater = _param(query, "rater")
            after = _param(query, "after", required=False)
            item = session.next_item(rater, after=after or None)
            self._json(HTTPStatus.OK, _item_answer(session, rater, item))
        elif path == "/api/item":
            rater = _param(query, "rater")
            item = session.item(_param(query, "item_id"))
            self._json(HTTPStatus.OK, _item_answer(session, rater, item))
        elif path.startswith("/api/image/") and path.endswith(".png"):
            item_id = unquote(path[len("/api/image/") : -len(".png")])
            if item_id not in session._by_id:
                raise _HTTPError(HTTPStatus.NOT_FOUND, f"no item {item_id!r} in this session")
            self._send(HTTPStatus.OK, session.image_png(item_id), "image/png", cache="private, max-age=3600")
        elif path == "/api/progress":
            rater = _param(query, "rater", required=False)
            answer: dict[str, Any] = {"total": len(session), "raters": session.progress()}
            if rater:
                answer["rater"] = _check_text(rater, "rater", _MAX_NAME)
                answer["scored"] = session.scored(rater)
            self._json(HTTPStatus.OK, answer)
        elif path == "/favicon.ico":
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
        else:
            raise _HTTPError(HTTPStatus.NOT_FOUND, f"no such page {path!r}; the scoring page is at /")

    def _score(self, session: ScoringSession) -> None:
        content_type = self.headers.get("Content-Type", "")
        if content_type.split(";")[0].strip().lower() != "application/json":
            raise _HTTPError(
                HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send the score as JSON (Content-Type: application/json)"
            )
        length_text = self.headers.get("Content-Length")
        if length_text is None or not length_text.isdigit():
            raise _HTTPError(HTTPStatus.LENGTH_REQUIRED, "a Content-Length header is required")
        length = int(length_text)
        if length > _MAX_BODY:
            raise _HTTPError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"the body is over {_MAX_BODY} bytes")
        try:
            body = json.loads(self.rfile.read(length))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"the body is not JSON ({exc})") from None
        if not isinstance(body, dict):
            raise InputError("the body must be a JSON object {rater, item_id, score}")
        missing = [k for k in ("rater", "item_id", "score") if k not in body]
        if missing:
            raise InputError(f"missing field(s) {missing}: send {{rater, item_id, score}}")
        record = session.record(body["rater"], body["item_id"], body["score"])
        progress = {"scored": session.scored(record.rater), "total": len(session)}
        self._json(HTTPStatus.OK, {"ok": True, "record": record.to_json(), "progress": progress})


def _param(query: Mapping[str, list[str]], name: str, *, required: bool = True) -> str:
    values = query.get(name)
    if not values or not values[-1].strip():
        if required:
            raise InputError(f"missing query parameter {name!r}")
        return ""
    return values[-1]


def _item_answer(session: ScoringSession, rater: str, item: ScoringItem | None) -> dict[str, Any]:
    name = _check_text(rater, "rater", _MAX_NAME)
    progress = {"scored": session.scored(name), "total": len(session)}
    if item is None:
        return {"rater": name, "done": True, "item": None, "progress": progress}
    payload = {
        "item_id": item.item_id,
        "prompt": item.prompt,
        "image_url": f"/api/image/{quote(item.item_id, safe='')}.png",
        "target_bd": None if item.target_bd is None else list(item.target_bd),
        "score": session.score_of(name, item.item_id),
        "position": session.order(name).index(item.item_id) + 1,
    }
    return {"rater": name, "done": False, "item": payload, "progress": progress}


def _loopback(host: str) -> tuple[str, socket.AddressFamily]:
    """The address to bind and its family; ConfigError unless ``host`` is a loopback address."""
    if not isinstance(host, str):
        raise ConfigError(f"host must be a string, got {type(host).__name__}")
    name = host.strip().strip("[]")
    if name.lower() == "localhost":
        return "127.0.0.1", socket.AF_INET
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:
        ip = None
    if ip is None or not ip.is_loopback:
        raise ConfigError(
            f"refusing to serve the scoring page on {host!r}: only loopback addresses (127.0.0.1, ::1, localhost) are "
            "allowed because the page has no authentication; for a remote rater, forward the port "
            "(e.g. ssh -L 8000:127.0.0.1:8000 host) instead"
        )
    return str(ip), socket.AF_INET6 if ip.version == 6 else socket.AF_INET


class ScoringServer:
    """A running scoring page (see :func:`serve_scoring`): open :attr:`url` in a browser; close it when done.

    Use it as a context manager, or call :meth:`close`, which stops the server thread and
    releases the scores file. :meth:`wait` blocks until Ctrl-C (for a script that only serves).
    """

    def __init__(self, session: ScoringSession, httpd: _Server, thread: threading.Thread) -> None:
        self.session = session
        self._httpd = httpd
        self._thread = thread
        self._closed = False
        host, port = httpd.server_address[:2]
        self.host, self.port = str(host), int(port)

    @property
    def url(self) -> str:
        """The page's address, e.g. ``http://127.0.0.1:8000/``."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def wait(self, timeout: float | None = None) -> None:
        """Block until Ctrl-C, :meth:`close` from another thread, or ``timeout`` seconds."""
        deadline = None if timeout is None else timeout
        try:
            while self._thread.is_alive() and (deadline is None or deadline > 0):
                step = 0.5 if deadline is None else min(0.5, deadline)
                self._thread.join(step)
                if deadline is not None:
                    deadline -= step
        except KeyboardInterrupt:
            logger.info("scoring server: interrupted, closing")

    def close(self) -> None:
        """Stop serving, close the socket and release the scores file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._thread.join()
        finally:
            self.session._serving = False
            self.session.close()

    def __enter__(self) -> ScoringServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"ScoringServer(url={self.url!r}, items={len(self.session)}, closed={self._closed})"


def serve_scoring(session: ScoringSession, *, host: str = "127.0.0.1", port: int = 0) -> ScoringServer:
    """Serve ``session``'s scoring page on a loopback ``host`` in a background thread.

    ``port=0`` picks a free port (read it from :attr:`ScoringServer.url`). Non-loopback hosts
    are refused (ConfigError): the page has no authentication. The scores file is opened and
    locked now, so a second server on the same file fails here rather than at the first score.
    """
    address, family = _loopback(host)
    if not is_int(port) or not 0 <= port <= 65535:
        raise ConfigError(f"port must be an int in 0..65535 (0: any free port), got {port!r}")
    if session._serving:
        raise ConfigError("this session is already being served; close that ScoringServer first")
    session._open()
    try:
        httpd = _Server((address, port), family, session)
    except OSError as exc:
        session.close()
        raise ConfigError(f"cannot listen on {address}:{port} ({exc}); choose another port or port=0") from exc
    bound = int(httpd.server_address[1])
    names = {address, "localhost", "127.0.0.1"} if family == socket.AF_INET else {f"[{address}]", "localhost"}
    httpd.allowed_hosts = frozenset(f"{name}:{bound}".lower() for name in names)
    thread = threading.Thread(
        target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, name="langqd-scoring", daemon=True
    )
    session._serving = True
    thread.start()
    server = ScoringServer(session, httpd, thread)
    logger.info("scoring page at %s (scores go to %s)", server.url, session.scores_path)
    return server


# -- the page ------------------------------------------------------------------------------------

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>langqd - human scoring</title>
<style>
  body { font-family: system-ui, sans-serif; margin: 0; background: #f4f4f6; color: #1d1d22; }
  header { display: flex; gap: 1.5em; align-items: baseline; padding: 0.6em 1.2em; background: #26262e; color: #fff; }
  header h1 { font-size: 1.1em; margin: 0; }
  header .spacer { flex: 1; }
  header a { color: #9cc3ff; cursor: pointer; }
  main { max-width: 980px; margin: 1em auto; padding: 0 1em; }
  section[hidden] { display: none; }
  .card { display: flex; gap: 1.5em; flex-wrap: wrap; align-items: flex-start; }
  #maze { width: min(560px, 100%); image-rendering: pixelated; border: 1px solid #bbb; background: #fff; }
  .side { flex: 1; min-width: 280px; }
  #prompt { font-size: 1.25em; line-height: 1.4; background: #fff; padding: 0.8em 1em; border-left: 4px solid #3b6fd8; }
  #scores { display: grid; grid-template-columns: repeat(11, 1fr); gap: 0.3em; margin: 1em 0; }
  #scores button { font-size: 1.1em; padding: 0.55em 0; border: 1px solid #999; border-radius: 4px; background: #fff;
    cursor: pointer; }
  #scores button:hover { background: #dde7ff; }
  #scores button.current { background: #3b6fd8; color: #fff; border-color: #3b6fd8; }
  .nav { display: flex; gap: 0.6em; }
  .nav button, form button { font-size: 1em; padding: 0.4em 1em; }
  .hint, .legend { color: #555; font-size: 0.9em; }
  #error { color: #b00020; min-height: 1.2em; }
  input { font-size: 1.1em; padding: 0.3em; }
</style>
</head>
<body>
<header>
  <h1>langqd human scoring</h1>
  <span>rater: <b id="who">-</b> <a id="change">change</a></span>
  <span class="spacer"></span>
  <span>scored <b id="progress">- / -</b></span>
</header>
<main>
  <p id="error" role="alert"></p>
  <section id="login">
    <h2>Who is scoring?</h2>
    <p>Your scores are saved under this name; use the same name to continue later.</p>
    <form id="login-form">
      <input id="rater" autocomplete="nickname" maxlength="64" placeholder="your name" required>
      <button type="submit">Start</button>
    </form>
  </section>
  <section id="card" hidden>
    <div class="card">
      <img id="maze" alt="the maze and the robot's path">
      <div class="side">
        <p class="legend">Path from blue to red; green disc: start; red diamond: end; magenta ring: target.</p>
        <p id="prompt"></p>
        <p>How well does the path follow the prompt? 0: not at all, 10: perfectly.</p>
        <div id="scores"></div>
        <div class="nav">
          <button id="back" type="button">&larr; back</button>
          <button id="skip" type="button">skip &rarr;</button>
        </div>
        <p class="hint">Keys: 0-9 score 0-9, T scores 10, left arrow goes back, right arrow or S skips.</p>
        <p class="hint">item <span id="item-id"></span></p>
      </div>
    </div>
  </section>
  <section id="done" hidden>
    <h2>All items scored: thank you!</h2>
    <p>You can close this page, or go back to change a score.</p>
    <button id="back-done" type="button">&larr; back</button>
  </section>
</main>
<script>
(function () {
  "use strict";
  const state = { rater: null, item: null, history: [], busy: false };
  const $ = (id) => document.getElementById(id);
  const scoreButtons = [];

  async function api(path, options) {
    const response = await fetch(path, options);
    const body = await response.json();
    if (!response.ok) { throw new Error(body.error || ("HTTP " + response.status)); }
    return body;
  }
  function query(params) {
    return Object.keys(params).filter((k) => params[k] !== null && params[k] !== undefined)
      .map((k) => encodeURIComponent(k) + "=" + encodeURIComponent(params[k])).join("&");
  }
  function show(which) {
    for (const id of ["login", "card", "done"]) { $(id).hidden = id !== which; }
  }
  function render(data) {
    $("progress").textContent = data.progress.scored + " / " + data.progress.total;
    if (data.done) {
      state.item = null;
      $("back-done").disabled = state.history.length === 0;
      show("done");
      return;
    }
    const item = data.item;
    state.item = item;
    const maze = $("maze");
    maze.style.visibility = "hidden";
    maze.onload = () => { maze.style.visibility = "visible"; };
    maze.src = item.image_url;
    $("prompt").textContent = item.prompt;
    $("item-id").textContent = item.item_id + " (" + item.position + " of " + data.progress.total + ")";
    for (const button of scoreButtons) {
      button.classList.toggle("current", Number(button.dataset.score) === item.score);
    }
    $("back").disabled = state.history.length === 0;
    show("card");
  }
  async function guard(action) {
    if (state.busy) { return; }
    state.busy = true;
    $("error").textContent = "";
    try { await action(); } catch (error) { $("error").textContent = String(error.message || error); }
    finally { state.busy = false; }
  }
  const loadNext = (after) => guard(async () => {
    render(await api("/api/next?" + query({ rater: state.rater, after: after })));
  });
  function score(value) {
    const item = state.item;
    if (!item) { return Promise.resolve(); }
    return guard(async () => {
      await api("/api/score", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify({ rater: state.rater, item_id: item.item_id, score: value }),
      });
      state.history.push(item.item_id);
      render(await api("/api/next?" + query({ rater: state.rater })));
    });
  }
  function skip() {
    const item = state.item;
    if (!item || state.busy) { return Promise.resolve(); }
    state.history.push(item.item_id);
    return loadNext(item.item_id);
  }
  function back() {
    if (state.busy || state.history.length === 0) { return Promise.resolve(); }
    const itemId = state.history.pop();
    return guard(async () => {
      render(await api("/api/item?" + query({ rater: state.rater, item_id: itemId })));
    });
  }
  function start(name) {
    const rater = String(name || "").trim();
    if (!rater) { $("error").textContent = "Please type your name."; return Promise.resolve(); }
    state.rater = rater;
    state.history = [];
    $("who").textContent = rater;
    try { localStorage.setItem("langqd-rater", rater); } catch (error) { /* storage is optional */ }
    return loadNext(null);
  }

  for (let value = 0; value <= 10; value += 1) {
    const button = document.createElement("button");
    button.type = "button";
    button.textContent = String(value);
    button.dataset.score = String(value);
    button.addEventListener("click", () => score(value));
    $("scores").appendChild(button);
    scoreButtons.push(button);
  }
  $("back").addEventListener("click", back);
  $("back-done").addEventListener("click", back);
  $("skip").addEventListener("click", skip);
  $("change").addEventListener("click", () => { state.item = null; show("login"); $("rater").focus(); });
  $("login-form").addEventListener("submit", (event) => { event.preventDefault(); start($("rater").value); });
  document.addEventListener("keydown", (event) => {
    if (!state.rater || !$("login").hidden || event.ctrlKey || event.metaKey || event.altKey) { return; }
    if (event.target && event.target.tagName === "INPUT") { return; }
    const key = event.key;
    if (key >= "0" && key <= "9" && key.length === 1) { score(Number(key)); }
    else if (key === "t" || key === "T") { score(10); }
    else if (key === "ArrowLeft" || key === "Backspace") { back(); }
    else if (key === "ArrowRight" || key === "s" || key === "S") { skip(); }
    else { return; }
    event.preventDefault();
  });

  let saved = null;
  try { saved = localStorage.getItem("langqd-rater"); } catch (error) { saved = null; }
  const fromUrl = new URLSearchParams(location.search).get("rater");
  if (saved) { $("rater").value = saved; }
  if (fromUrl) { $("rater").value = fromUrl; start(fromUrl); }
})();
</script>
</body>
</html>
"""
