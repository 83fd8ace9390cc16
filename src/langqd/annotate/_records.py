"""Annotation records: what the annotator saw at each sampled point of a trajectory.

The JSON form is the shape of SPEC section 4, one dictionary per sampled point::

    {"timestep": 120, "pos": [15.6, 150.1], "semantics": ["south west of wood cabinet"], "colors": "red"}

Positions are in the annotation frame (the layout's ``annotation_size`` square, 200 x 200
for the paper's maze; origin bottom-left, y north) and are written with one decimal.
:meth:`Annotation.to_json_str` is the canonical text (sorted keys, no spaces) that prompts
and cache keys are built from.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from langqd._core._types import FloatArray
from langqd.annotate._directions import parse_semantic
from langqd.errors import FormatError, InputError

__all__ = ["ANNOTATION_FORMAT", "ANNOTATION_VERSION", "AnnotatedPoint", "Annotation"]

#: ``format`` tag of the envelope written by :meth:`Annotation.to_dict`.
ANNOTATION_FORMAT = "langqd-annotation"
#: Version of that envelope; :meth:`Annotation.from_dict` refuses any other.
ANNOTATION_VERSION = 1

_POINT_KEYS = frozenset({"timestep", "pos", "semantics", "colors"})
_DICT_KEYS = frozenset({"format", "version", "trajectory_index", "layout_name", "points"})


def _round1(value: float) -> float:
    """One decimal, correctly rounded, with -0.0 folded to 0.0 (so JSON text is canonical)."""
    return round(float(value), 1) + 0.0


def _is_int(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


@dataclass(frozen=True, slots=True)
class AnnotatedPoint:
    """One sampled point of a trajectory and what lies around it.

    ``timestep`` is the index of the pose in the trajectory (the pose *after* step
    ``timestep``); ``position`` is (x, y) in the annotation frame; ``semantics`` lists the
    nearby objects as ``"<relation> <object>"`` (relation from
    :data:`~langqd.annotate.RELATIONS`), nearest object first; ``color`` is the floor tile
    under the point.
    """

    timestep: int
    position: tuple[float, float]
    semantics: tuple[str, ...]
    color: str

    def __post_init__(self) -> None:
        # fast paths for the exact types the annotator builds (it makes ~10^5 points at once)
        if type(self.timestep) is not int:
            if not _is_int(self.timestep):
                raise InputError(f"timestep must be an int >= 0, got {self.timestep!r}")
            object.__setattr__(self, "timestep", int(self.timestep))
        if self.timestep < 0:
            raise InputError(f"timestep must be an int >= 0, got {self.timestep!r}")
        pos = self.position
        if not (type(pos) is tuple and len(pos) == 2 and type(pos[0]) is float and type(pos[1]) is float):
            raw = tuple(pos)
            if len(raw) != 2 or not all(_is_number(v) for v in raw):
                raise InputError(f"position must be two finite numbers (x, y), got {self.position!r}")
            pos = (float(raw[0]), float(raw[1]))
            object.__setattr__(self, "position", pos)
        if not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
            raise InputError(f"position must be two finite numbers (x, y), got {self.position!r}")
        if type(self.semantics) is not tuple:
            object.__setattr__(self, "semantics", tuple(self.semantics))
        for entry in self.semantics:
            if type(entry) is not str or not entry:
                raise InputError(f"semantics must be non-empty strings like 'north of sofa', got {self.semantics!r}")
        if not isinstance(self.color, str) or not self.color:
            raise InputError(f"color must be a non-empty tile colour name, got {self.color!r}")

    @property
    def near(self) -> tuple[tuple[str, str], ...]:
        """The semantics split into ``(relation, object name)`` pairs, nearest first."""
        return tuple(parse_semantic(s) for s in self.semantics)

    @property
    def objects(self) -> tuple[str, ...]:
        """Names of the nearby objects, nearest first."""
        return tuple(name for _, name in self.near)

    def to_json(self) -> dict[str, Any]:
        """The point in the SPEC section 4 shape (position rounded to one decimal)."""
        return {
            "timestep": self.timestep,
            "pos": [_round1(self.position[0]), _round1(self.position[1])],
            "semantics": list(self.semantics),
            "colors": self.color,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> AnnotatedPoint:
        """Parse one point dictionary, strictly: exactly the four keys, right types, known relations.

        Raises :class:`~langqd.errors.FormatError` naming the offending key.
        """
        if not isinstance(data, Mapping):
            raise FormatError(f"an annotated point must be a JSON object, got {type(data).__name__}")
        keys = set(data)
        if keys != _POINT_KEYS:
            missing, extra = sorted(_POINT_KEYS - keys), sorted(keys - _POINT_KEYS)
            raise FormatError(
                f"an annotated point needs exactly the keys {sorted(_POINT_KEYS)}; "
                f"missing {missing}, unexpected {extra}"
            )
        timestep, pos, semantics, color = data["timestep"], data["pos"], data["semantics"], data["colors"]
        if not _is_int(timestep) or int(timestep) < 0:
            raise FormatError(f"'timestep' must be an integer >= 0, got {timestep!r}")
        if (
            not isinstance(pos, (list, tuple))
            or len(pos) != 2
            or not all(_is_number(v) and math.isfinite(float(v)) for v in pos)
        ):
            raise FormatError(f"'pos' must be a list of two finite numbers [x, y], got {pos!r}")
        if not isinstance(semantics, (list, tuple)):
            raise FormatError(f"'semantics' must be a list of strings, got {semantics!r}")
        for entry in semantics:
            parse_semantic(entry)  # FormatError on anything that is not '<relation> <object>'
        if not isinstance(color, str) or not color:
            raise FormatError(f"'colors' must be a non-empty tile colour name, got {color!r}")
        return cls(int(timestep), (float(pos[0]), float(pos[1])), tuple(semantics), color)


def _point_at(item: Any, index: int) -> AnnotatedPoint:
    """:meth:`AnnotatedPoint.from_json` of the ``index``-th point, its errors saying which point it was."""
    try:
        return AnnotatedPoint.from_json(item)
    except FormatError as exc:
        raise FormatError(f"point {index}: {exc}") from exc


@dataclass(frozen=True, slots=True)
class Annotation:
    """The annotation of one trajectory: its sampled points in time order.

    ``trajectory_index`` is the trajectory's index in its source (repertoire row or rollout
    batch); ``layout_name`` names the maze whose objects and tiles were used. This is the
    record describers (stage 4) and judges (stage 6) read.
    """

    trajectory_index: int
    points: tuple[AnnotatedPoint, ...]
    layout_name: str = "paper-maze"

    def __post_init__(self) -> None:
        if not _is_int(self.trajectory_index) or int(self.trajectory_index) < 0:
            raise InputError(f"trajectory_index must be an int >= 0, got {self.trajectory_index!r}")
        points = tuple(self.points)
        if not points or not all(isinstance(p, AnnotatedPoint) for p in points):
            raise InputError("an Annotation needs at least one AnnotatedPoint (and only AnnotatedPoints)")
        steps = [p.timestep for p in points]
        if any(b <= a for a, b in itertools.pairwise(steps)):
            raise InputError(f"annotated points must have strictly increasing timesteps, got {steps}")
        if not isinstance(self.layout_name, str) or not self.layout_name:
            raise InputError(f"layout_name must be a non-empty string, got {self.layout_name!r}")
        object.__setattr__(self, "trajectory_index", int(self.trajectory_index))
        object.__setattr__(self, "points", points)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def timesteps(self) -> tuple[int, ...]:
        """The sampled timesteps, increasing."""
        return tuple(p.timestep for p in self.points)

    @property
    def positions(self) -> FloatArray:
        """(K, 2) annotation-frame positions of the sampled points (a fresh array)."""
        return np.array([p.position for p in self.points], dtype=np.float64).reshape(-1, 2)

    # -- JSON ---------------------------------------------------------------------------
    def to_json(self) -> list[dict[str, Any]]:
        """The points in the SPEC section 4 shape: a list of point dictionaries."""
        return [p.to_json() for p in self.points]

    def to_json_str(self) -> str:
        """Canonical compact JSON text of :meth:`to_json` (sorted keys, no spaces, ASCII).

        Equal annotations give byte-identical text, so it serves as prompt content and as
        a hash or cache key.
        """
        return json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)

    @classmethod
    def from_json(
        cls,
        data: str | Sequence[Mapping[str, Any]],
        *,
        trajectory_index: int = 0,
        layout_name: str = "paper-maze",
    ) -> Annotation:
        """Parse the list form (or its JSON text) written by :meth:`to_json` / :meth:`to_json_str`.

        The list carries no trajectory index or layout name, so pass them here. Validation
        is strict (see :meth:`AnnotatedPoint.from_json`; timesteps must increase) and every
        problem raises :class:`~langqd.errors.FormatError`.
        """
        if isinstance(data, str):
            try:
                data = json.loads(data)
            except json.JSONDecodeError as exc:
                raise FormatError(
                    f"annotation text is not valid JSON ({exc}); pass the output of to_json_str()"
                ) from exc
        if not isinstance(data, (list, tuple)):
            raise FormatError(f"an annotation must be a JSON list of point objects, got {type(data).__name__}")
        if not data:
            raise FormatError("an annotation must contain at least one point; got an empty list")
        points = tuple(_point_at(item, index) for index, item in enumerate(data))
        try:
            return cls(trajectory_index, points, layout_name)
        except InputError as exc:
            raise FormatError(f"invalid annotation: {exc}") from exc

    def to_dict(self) -> dict[str, Any]:
        """A self-describing envelope for storage: format tag, version, index, layout and points."""
        return {
            "format": ANNOTATION_FORMAT,
            "version": ANNOTATION_VERSION,
            "trajectory_index": self.trajectory_index,
            "layout_name": self.layout_name,
            "points": self.to_json(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Annotation:
        """Parse an envelope written by :meth:`to_dict`; a foreign or other-version one raises FormatError."""
        if not isinstance(data, Mapping) or set(data) != _DICT_KEYS:
            got = sorted(data) if isinstance(data, Mapping) else type(data).__name__
            raise FormatError(f"an annotation envelope needs exactly the keys {sorted(_DICT_KEYS)}, got {got}")
        if data["format"] != ANNOTATION_FORMAT:
            raise FormatError(f"not a langqd annotation: format is {data['format']!r}, expected {ANNOTATION_FORMAT!r}")
        if data["version"] != ANNOTATION_VERSION:
            raise FormatError(
                f"annotation version {data['version']!r} is not supported (this langqd reads version "
                f"{ANNOTATION_VERSION}); re-annotate the trajectories with this version"
            )
        index, layout = data["trajectory_index"], data["layout_name"]
        if not _is_int(index) or int(index) < 0:
            raise FormatError(f"'trajectory_index' must be an integer >= 0, got {index!r}")
        if not isinstance(layout, str) or not layout:
            raise FormatError(f"'layout_name' must be a non-empty string, got {layout!r}")
        points = data["points"]
        if not isinstance(points, (list, tuple)):  # a string here is a wrong type, not JSON text to parse
            raise FormatError(f"'points' must be a list of point objects, got {type(points).__name__} {points!r:.60}")
        return cls.from_json(points, trajectory_index=int(index), layout_name=layout)

    def __repr__(self) -> str:
        first, last = self.points[0], self.points[-1]
        return (
            f"Annotation(trajectory_index={self.trajectory_index}, points={len(self.points)}, "
            f"t={first.timestep}..{last.timestep}, colors={first.color}->{last.color}, layout={self.layout_name!r})"
        )
