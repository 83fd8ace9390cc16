"""Reading a judge's score out of an LLM answer: ``score==<value>`` (SPEC section 7), robustly.

The rules of :func:`parse_score`, in order:

1. An *occurrence* is the word ``score`` (any case, possibly the end of a longer word such as
   ``final_score``), an optional closing quote or ``*`` (Markdown bold, JSON keys), optional
   spaces, a separator ``==``, ``=`` or ``:``, optional spaces, optional opening brackets or
   quotes (``<``, ``[``, ``(``, ``"``, ``'``, ``*``), then a number (``0.7``, ``.7``, ``7``,
   ``7.0``), optionally followed by ``/10``, ``/100``, ``/1`` or ``%``.
2. The **last** occurrence wins (models restate the format before answering; the answer
   comes last). Occurrences without a number (``score==<float>``) are not occurrences.
3. The value is read on the scale it is written in: ``x/10``, ``x/100`` and ``x%`` are divided by
   10, 100 and 100; a bare number in [0, 1] is taken as is (so ``score==1`` is 1.0); a bare number
   in (1, 10] is read as tenths (``score==7`` is 0.7, ``score==10`` is 1.0).
4. Anything else (negative, above 10, above 100 %, not a number) is *no score*: ``None``,
   never 0 and never the previous occurrence.
5. The value is rounded to the nearest of the eleven :data:`~langqd.evaluate.SCORES`
   (halves up: 0.75 -> 0.8).

:func:`read_score_value` applies rules 3 to 5 to a number or string taken from a structured
(JSON) answer.
"""

from __future__ import annotations

import math
import re

from langqd.evaluate._judgement import quantise_score

__all__ = ["parse_score", "read_score_value"]

_NUMBER = r"[+-]?(?:\d+(?:\.\d+)?|\.\d+)(?:[eE][+-]?\d+)?"
_SCORE_RE = re.compile(
    r"(?<![a-z])score[\"'*]*\s*(?:==|=|:)\s*[<\[(\"'*]*\s*(?P<num>"
    + _NUMBER
    + r")(?:\s*(?P<unit>/\s*(?:100|10|1)\b|%))?",
    re.IGNORECASE,
)


def _scale(value: float, unit: str | None) -> float | None:
    """Rules 3-5 for one number and its optional unit."""
    if not math.isfinite(value) or value < 0:
        return None
    if unit is not None:
        unit = unit.replace(" ", "")
        if unit == "%":
            value /= 100.0
        elif unit == "/10":
            value /= 10.0
        elif unit == "/100":
            value /= 100.0
        # "/1": as is
        return quantise_score(value) if value <= 1.0 + 1e-12 else None
    if value <= 1.0:
        return quantise_score(value)
    if value <= 10.0:
        return quantise_score(value / 10.0)
    return None


def parse_score(text: str) -> float | None:
    """The score written in ``text`` as ``score==<value>``, as one of the eleven scores, or None.

    See the module rules: case and spaces are free, trailing punctuation is ignored, the
    last occurrence wins, values in (1, 10] are tenths, out-of-range values give None.

    >>> parse_score("The robot reached the sofa. score==0.7")
    0.7
    >>> parse_score("Score == 8.")
    0.8
    >>> parse_score("score==<float> ... score==0.25") == 0.3
    True
    >>> parse_score("no score here") is None
    True
    """
    matches = list(_SCORE_RE.finditer(text))
    if not matches:
        return None
    last = matches[-1]
    return _scale(float(last.group("num")), last.group("unit"))


def read_score_value(value: object) -> float | None:
    """A score from a structured answer's ``"score"`` field (number or numeric string), or None.

    Numbers follow the module's rules 3 to 5; a string is read with :func:`parse_score`
    rules (``"0.7"``, ``"7/10"``, ``"score==0.7"``); booleans and anything else give None.
    """
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return _scale(float(value), None)
    if isinstance(value, str):
        text = value.strip()
        match = re.fullmatch(r"[<\[(\"'*\s]*(" + _NUMBER + r")\s*(/\s*(?:100|10|1)\b|%)?[>\])\"'*.\s]*", text)
        if match is not None:
            return _scale(float(match.group(1)), match.group(2))
        return parse_score(text)
    return None
