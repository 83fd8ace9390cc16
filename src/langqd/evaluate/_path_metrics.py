"""Path-fidelity metrics against a reference path: DTW, nDTW, SDTW and CLS, and a judge built on nDTW.

The definitions are those of the vision-and-language navigation literature, for paths given
as point sequences ``R`` (reference, ``|R|`` points) and ``Q`` (query) with Euclidean
distance ``d`` and a success radius ``d_th`` in the same units:

* ``DTW(R, Q)``: the minimum, over monotone alignments of the two sequences that match both
  first points and both last points, of the summed distances of the matched pairs.
* ``nDTW = exp(-DTW(R, Q) / (|R| * d_th))`` and ``SDTW = success * nDTW`` with
  ``success = d(R[-1], Q[-1]) <= d_th`` (Ilharco et al. 2019, "General Evaluation for
  Instruction Conditioned Navigation using Dynamic Time Warping").
* ``CLS = PC * LS`` (Jain et al. 2019, "Stay on the Path"): the path coverage
  ``PC = mean over r in R of exp(-d(r, Q) / d_th)`` (``d(r, Q)``: distance from ``r`` to the
  nearest point of ``Q``), the expected length ``EPL = PC * PL(R)`` and the length score
  ``LS = EPL / (EPL + |EPL - PL(Q)|)``, where ``PL`` is the polyline length. Two paths of
  length 0 have ``LS = 1``.

:class:`PathJudge` turns nDTW into a :class:`~langqd.evaluate.Judge`: it compares the
annotated points of the judged trajectory with a reference trajectory sampled at the same
timesteps, in the annotation frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from langqd._core._types import FloatArray
from langqd._core._validate import is_number
from langqd.annotate import Annotation
from langqd.envs import SemanticLayout, Trajectory, layout_or_paper
from langqd.errors import ConfigError, InputError
from langqd.evaluate._judgement import Judgement, quantise_score

__all__ = ["PathJudge", "PathScores", "cls_score", "dtw", "ndtw", "path_scores", "sdtw"]


def _path(points: object, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.size > 0:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InputError(f"{name} must be a non-empty (N, D) array of points, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite coordinates")
    return arr


def _pair(reference: object, query: object) -> tuple[np.ndarray, np.ndarray]:
    r = _path(reference, "reference")
    q = _path(query, "query")
    if r.shape[1] != q.shape[1]:
        raise InputError(f"reference and query must have the same dimension, got {r.shape[1]} and {q.shape[1]}")
    return r, q


def _check_threshold(d_th: float) -> float:
    if not is_number(d_th) or not math.isfinite(d_th) or d_th <= 0:
        raise ConfigError(f"d_th (the success radius) must be a finite number > 0, got {d_th!r}")
    return float(d_th)


def _distances(r: np.ndarray, q: np.ndarray) -> np.ndarray:
    diff = r[:, None, :] - q[None, :, :]
    return np.asarray(np.sqrt(np.einsum("ijk,ijk->ij", diff, diff)))


def dtw(reference: FloatArray, query: FloatArray) -> float:
    """Dynamic time warping distance between two point sequences (sum of Euclidean distances).

    ``reference`` (N, D) and ``query`` (M, D); O(N * M) time, vectorised along the
    anti-diagonals of the cost matrix.
    """
    r, q = _pair(reference, query)
    cost = _distances(r, q)
    n, m = cost.shape
    acc = np.full((n, m), np.inf)
    acc[0, 0] = cost[0, 0]
    for k in range(1, n + m - 1):
        i = np.arange(max(0, k - m + 1), min(n, k + 1))
        j = k - i
        best = np.full(i.shape, np.inf)
        up = i >= 1
        best[up] = np.minimum(best[up], acc[i[up] - 1, j[up]])
        left = j >= 1
        best[left] = np.minimum(best[left], acc[i[left], j[left] - 1])
        diag = up & left
        best[diag] = np.minimum(best[diag], acc[i[diag] - 1, j[diag] - 1])
        acc[i, j] = cost[i, j] + best
    return float(acc[-1, -1])


def ndtw(reference: FloatArray, query: FloatArray, *, d_th: float) -> float:
    """Normalised DTW, ``exp(-DTW(R, Q) / (|R| * d_th))``, in (0, 1]; 1 for identical paths."""
    threshold = _check_threshold(d_th)
    r = _path(reference, "reference")
    return math.exp(-dtw(r, query) / (r.shape[0] * threshold))


def sdtw(reference: FloatArray, query: FloatArray, *, d_th: float) -> float:
    """Success-weighted nDTW: nDTW when the query ends within ``d_th`` of the reference's end, else 0."""
    r, q = _pair(reference, query)
    success = float(np.linalg.norm(r[-1] - q[-1])) <= _check_threshold(d_th)
    return ndtw(r, q, d_th=d_th) if success else 0.0


def _length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) if len(points) > 1 else 0.0


def cls_score(reference: FloatArray, query: FloatArray, *, d_th: float) -> float:
    """Coverage weighted by length score (CLS), in [0, 1]; 1 for identical paths."""
    threshold = _check_threshold(d_th)
    r, q = _pair(reference, query)
    coverage = float(np.exp(-_distances(r, q).min(axis=1) / threshold).mean())
    expected = coverage * _length(r)
    length = _length(q)
    denominator = expected + abs(expected - length)
    length_score = expected / denominator if denominator > 0 else 1.0
    return coverage * length_score


@dataclass(frozen=True, slots=True)
class PathScores:
    """Every path metric of one query against one reference (see the module docstring).

    ``final_distance`` is ``d(R[-1], Q[-1])`` and ``success`` whether it is ``<= d_th``.
    """

    dtw: float
    ndtw: float
    sdtw: float
    cls: float
    final_distance: float
    success: bool
    d_th: float

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {
            "dtw": self.dtw,
            "ndtw": self.ndtw,
            "sdtw": self.sdtw,
            "cls": self.cls,
            "final_distance": self.final_distance,
            "success": self.success,
            "d_th": self.d_th,
        }


def path_scores(reference: FloatArray, query: FloatArray, *, d_th: float) -> PathScores:
    """DTW, nDTW, SDTW, CLS and success of ``query`` against ``reference`` at once."""
    threshold = _check_threshold(d_th)
    r, q = _pair(reference, query)
    distance = dtw(r, q)
    normalised = math.exp(-distance / (r.shape[0] * threshold))
    final = float(np.linalg.norm(r[-1] - q[-1]))
    success = final <= threshold
    return PathScores(
        dtw=distance,
        ndtw=normalised,
        sdtw=normalised if success else 0.0,
        cls=cls_score(r, q, d_th=threshold),
        final_distance=final,
        success=success,
        d_th=threshold,
    )


class PathJudge:
    """A reference-based judge: nDTW of the annotated path against a reference trajectory, rounded to a score.

    The judged path is the annotation's points (annotation frame); the reference is
    ``reference.positions`` converted to the annotation frame with ``layout`` and sampled at
    the annotation's timesteps (clipped to the reference's last step), so both sequences
    have the same number of points. ``d_th`` is the success radius in annotation units
    (default 15, i.e. 45 world units of the paper's maze, about 5 % of its diagonal).

    The prompt is not read: this judge measures how closely the trajectory follows a path
    known to do what the prompt asks. Without a reference the judgement is missing
    (``parsed=False``, ``score=nan``). ``details`` holds every metric of :class:`PathScores`.
    """

    def __init__(self, d_th: float = 15.0, *, layout: SemanticLayout | None = None) -> None:
        self.d_th = _check_threshold(d_th)
        self.layout = layout_or_paper(layout)
        if not isinstance(self.layout, SemanticLayout):
            raise ConfigError(f"layout must be a langqd.envs.SemanticLayout, got {type(layout).__name__}")

    @property
    def name(self) -> str:
        """``"path-ndtw(d_th=15)"``."""
        return f"path-ndtw(d_th={self.d_th:g})"

    def __repr__(self) -> str:
        return f"PathJudge(d_th={self.d_th:g}, layout={self.layout.name!r})"

    def reference_points(self, annotation: Annotation, reference: Trajectory) -> FloatArray:
        """The reference's positions at the annotation's timesteps, in the annotation frame."""
        steps = np.minimum(np.asarray(annotation.timesteps, dtype=np.int64), len(reference) - 1)
        return self.layout.to_annotation_frame(np.asarray(reference.positions)[steps])

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        """The nDTW of ``annotation``'s points against ``reference``, as one of the eleven scores."""
        if not isinstance(annotation, Annotation):
            raise InputError(f"judge() takes an Annotation, got {type(annotation).__name__}")
        if reference is None:
            return Judgement.missing(self.name, "no reference trajectory: PathJudge compares against one")
        if not isinstance(reference, Trajectory):
            raise InputError(f"reference must be a langqd.envs.Trajectory, got {type(reference).__name__}")
        scores = path_scores(self.reference_points(annotation, reference), annotation.positions, d_th=self.d_th)
        score = quantise_score(scores.ndtw)
        reasoning = (
            f"nDTW {scores.ndtw:.3f} against the reference (DTW {scores.dtw:.1f} over {len(annotation)} points, "
            f"d_th {self.d_th:g}); final distance {scores.final_distance:.1f} "
            f"({'within' if scores.success else 'beyond'} d_th); CLS {scores.cls:.3f} -> score {score:.1f}"
        )
        return Judgement(score, reasoning, self.name, True, scores.to_json())
