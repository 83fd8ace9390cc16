"""The descriptions a Minari export stores: one text per elite (and its record's fields), from any form given."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from numbers import Integral
from typing import Protocol, TypeAlias, runtime_checkable

import numpy as np

from langqd.errors import InputError

__all__ = ["DESCRIPTION", "DESCRIPTION_FIELDS", "Descriptions", "EpisodeText", "episode_texts"]

DESCRIPTION = "description"
#: Fields of a description record (``langqd.llm.Description``) kept beside its text, by episode-metadata key.
DESCRIPTION_FIELDS = {
    "description_style": "style",
    "description_backend": "backend",
    "description_model": "model",
    "description_prompt_hash": "prompt_hash",
}


@runtime_checkable
class _TextRecord(Protocol):
    """A description record: ``langqd.llm.Description`` or anything with its ``trajectory_index`` and ``text``."""

    @property
    def trajectory_index(self) -> int: ...

    @property
    def text(self) -> str: ...


#: What :func:`to_minari` takes as ``descriptions``.
Descriptions: TypeAlias = Sequence[str | None] | Sequence[_TextRecord] | Mapping[int, str | None]
#: One episode's description entries (``description`` and the record's fields), or None for an elite without one.
EpisodeText: TypeAlias = dict[str, str] | None
_DESCRIPTIONS_HELP = (
    "pass one text (str, or None) per elite, langqd.llm.Description records (matched to rows by "
    "trajectory_index), or a mapping row -> text"
)


def _text(value: object, where: str) -> str:
    """``value`` as a stored text: a non-empty str (InputError otherwise: never a repr)."""
    if not isinstance(value, str):
        raise InputError(f"{where} is a {type(value).__name__}, not a text; {_DESCRIPTIONS_HELP}")
    if not value.strip():
        raise InputError(f"{where} is an empty text; pass None for an elite without a description")
    return str(value)  # a plain str, also for a subclass (numpy.str_)


def _row(value: object, n: int, where: str) -> int:
    """``value`` as a repertoire row in ``[0, n)`` (InputError otherwise)."""
    if isinstance(value, bool) or not isinstance(value, Integral):
        raise InputError(f"{where} must be an integer row of the repertoire, got {value!r}")
    if not 0 <= int(value) < n:
        raise InputError(f"{where} is {int(value)}, outside the repertoire's rows 0..{n - 1}")
    return int(value)


def _record_entries(record: _TextRecord, where: str) -> dict[str, str]:
    """A description record's episode-metadata entries: its text and, when they are texts, its known fields."""
    entries = {DESCRIPTION: _text(record.text, f"{where}.text")}
    for key, name in DESCRIPTION_FIELDS.items():
        value = getattr(record, name, None)
        if isinstance(value, str) and value:
            entries[key] = str(value)
    return entries


def episode_texts(descriptions: object, n: int) -> list[EpisodeText]:
    """Each of the ``n`` elites' description entries from any form :func:`to_minari` takes; InputError otherwise."""
    if descriptions is None:
        return [None] * n
    out: list[EpisodeText] = [None] * n
    if isinstance(descriptions, Mapping):
        for key, value in descriptions.items():
            row = _row(key, n, f"descriptions key {key!r}")
            out[row] = None if value is None else {DESCRIPTION: _text(value, f"descriptions[{row}]")}
        return out
    if isinstance(descriptions, str | bytes) or not isinstance(descriptions, Sequence | np.ndarray):
        raise InputError(
            f"descriptions must be a sequence or a mapping, got {type(descriptions).__name__}; {_DESCRIPTIONS_HELP}"
        )
    items = list(descriptions)
    if any(isinstance(item, _TextRecord) for item in items):  # records: matched by trajectory_index
        for i, item in enumerate(items):
            if not isinstance(item, _TextRecord):
                raise InputError(
                    f"descriptions[{i}] is a {type(item).__name__} among description records; give records only "
                    "(an elite without one has no record)"
                )
            row = _row(item.trajectory_index, n, f"descriptions[{i}].trajectory_index")
            if out[row] is not None:
                raise InputError(f"two descriptions have trajectory_index {row}; give one per elite")
            out[row] = _record_entries(item, f"descriptions[{i}]")
        return out
    if len(items) != n:
        raise InputError(f"descriptions must have one entry per elite ({n}), got {len(items)}")
    return [None if item is None else {DESCRIPTION: _text(item, f"descriptions[{i}]")} for i, item in enumerate(items)]
