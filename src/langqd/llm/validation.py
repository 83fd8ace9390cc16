"""Checking a description against its annotation: digits, data references and hallucinated places.

* :class:`Validator` -> :class:`ValidationResult`: the :class:`ValidationIssue` records of one
  text (each a ``kind`` and a ``detail``) and the places it names (:class:`Mention`).
* :class:`HallucinationReport`: the hallucination rates of a set of descriptions;
  :data:`OTHER_OBJECTS`: object names that are not in the maze (a text naming one hallucinates).

:class:`Validator` is also in :mod:`langqd.llm`.
"""

from langqd.llm._validator import (
    OTHER_OBJECTS,
    HallucinationReport,
    Mention,
    ValidationIssue,
    ValidationResult,
    Validator,
)

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    "Validator",
    "ValidationResult",
    "ValidationIssue",
    "Mention",
    "HallucinationReport",
    "OTHER_OBJECTS",
]
