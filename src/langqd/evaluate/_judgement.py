"""What a judge returns: the ``Judgement`` record and the score scale (the ``Judge`` Protocol is in ``_protocols.py``).

A judge reads a prompt (what the user asked for) and the :class:`~langqd.annotate.Annotation`
of the trajectory a policy produced, optionally with a reference trajectory, and says how
well the trajectory follows the prompt as a score on the paper's scale (SPEC section 7): one
of the eleven values ``0.0, 0.1, ..., 1.0`` (:data:`SCORES`).

A judge that cannot score a pair (an LLM answer without a readable score, a prompt the
parser does not understand, a reference-based judge without a reference) returns a
*missing* judgement: ``parsed=False`` and ``score=nan``. Missing judgements are never read
as 0: :func:`~langqd.evaluate.agreement` skips them and counts them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from langqd._core._validate import is_number
from langqd.errors import InputError

__all__ = ["SCORES", "Judgement", "is_score", "quantise_score"]

#: The eleven scores a judge may give, increasing: 0.0, 0.1, ..., 1.0 (SPEC section 7).
SCORES: tuple[float, ...] = tuple(round(i / 10, 1) for i in range(11))


def quantise_score(value: float) -> float:
    """The value of :data:`SCORES` nearest to ``value`` (clipped to [0, 1]; halves round up).

    ``0.75 -> 0.8``, ``0.749 -> 0.7``, ``-3 -> 0.0``, ``1.7 -> 1.0``; NaN stays NaN (a missing
    score stays missing).
    """
    x = float(value)
    if math.isnan(x):
        return math.nan
    tenths = math.floor(min(max(x, 0.0), 1.0) * 10.0 + 0.5 + 1e-9)
    return SCORES[min(max(tenths, 0), 10)]


def is_score(value: object) -> bool:
    """Whether ``value`` is a number equal (within 1e-9) to one of the eleven :data:`SCORES`."""
    if not is_number(value):
        return False
    x = float(value)
    return math.isfinite(x) and any(abs(x - s) <= 1e-9 for s in SCORES)


def _freeze(value: Any) -> Any:
    if isinstance(value, Mapping):
        return MappingProxyType({str(k): _freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, Mapping):
        return {k: _thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass(frozen=True, slots=True)
class Judgement:
    """A judge's verdict on one prompt/trajectory pair.

    * ``score``: one of :data:`SCORES` when ``parsed`` is True; ``nan`` when ``parsed`` is
      False (a *missing* score: no score could be read or computed; never counted as 0).
    * ``reasoning``: why, in words (an LLM's reasoning, or a summary of the components).
    * ``judge``: the :attr:`Judge.name` of the judge that gave it.
    * ``parsed``: whether ``score`` is a real score.
    * ``details``: judge-specific, JSON-ready facts (components, raw answers, reasons),
      stored read-only.

    A score within 1e-9 of a scale value is stored as that value; anything else raises
    :class:`~langqd.errors.InputError` (use :func:`quantise_score` first).
    """

    score: float
    reasoning: str
    judge: str
    parsed: bool = True
    details: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        if not isinstance(self.parsed, bool):
            raise InputError(f"Judgement.parsed must be a bool, got {self.parsed!r}")
        if self.parsed:
            if not is_score(self.score):
                raise InputError(
                    f"Judgement.score must be one of {list(SCORES)} when parsed=True, got {self.score!r}; "
                    "round it with langqd.evaluate.quantise_score"
                )
            object.__setattr__(self, "score", quantise_score(float(self.score)))
        else:
            if not (isinstance(self.score, float) and math.isnan(self.score)):
                raise InputError(f"a missing Judgement (parsed=False) must have score=float('nan'), got {self.score!r}")
        if not isinstance(self.reasoning, str):
            raise InputError(f"Judgement.reasoning must be a str, got {type(self.reasoning).__name__}")
        if not isinstance(self.judge, str) or not self.judge:
            raise InputError(f"Judgement.judge must be the judge's non-empty name, got {self.judge!r}")
        if not isinstance(self.details, Mapping):
            raise InputError(f"Judgement.details must be a mapping, got {type(self.details).__name__}")
        object.__setattr__(self, "details", _freeze(self.details))

    @classmethod
    def missing(cls, judge: str, reason: str, details: Mapping[str, Any] | None = None) -> Judgement:
        """A missing judgement (``parsed=False``, ``score=nan``) of ``judge`` because of ``reason``."""
        extra = dict(details or {})
        extra.setdefault("missing_reason", reason)
        return cls(math.nan, reason, judge, False, extra)

    @property
    def value(self) -> float | None:
        """The score, or None when missing (convenient for lists fed to :func:`agreement`)."""
        return self.score if self.parsed else None

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary (a missing score is written as ``null``)."""
        return {
            "score": self.score if self.parsed else None,
            "reasoning": self.reasoning,
            "judge": self.judge,
            "parsed": self.parsed,
            "details": _thaw(self.details),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Judgement:
        """The inverse of :meth:`to_json`."""
        try:
            parsed = data["parsed"]
            score = math.nan if data["score"] is None else data["score"]
            return cls(score, data["reasoning"], data["judge"], parsed, data.get("details") or {})
        except (KeyError, TypeError) as exc:
            raise InputError(
                f"not a Judgement JSON object ({exc!r}); expected the keys of Judgement.to_json()"
            ) from None
