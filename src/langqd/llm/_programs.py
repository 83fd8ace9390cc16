"""A bounded memo of the event programs of built requests, so offline backends need no re-parse."""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping
from typing import Any

from langqd.annotate import EventProgram

__all__ = ["PROGRAMS"]


class _Programs:
    """A bounded memo ``events JSON text -> EventProgram``: requests built here need no re-parse offline.

    ``context["events"]`` is a dict (``EventProgram.to_json()``); the memo is keyed by its
    canonical text (``to_json_str()``), which is cheaper to write than the program is to parse.
    """

    def __init__(self, size: int = 8192) -> None:
        self._size = size
        self._items: dict[str, EventProgram] = {}
        self._lock = threading.Lock()

    def remember(self, text: str, program: EventProgram) -> None:
        with self._lock:
            if len(self._items) >= self._size:
                self._items.pop(next(iter(self._items)))
            self._items[text] = program

    def parse(self, text: str | Mapping[str, Any]) -> EventProgram:
        """The program of ``text`` or its dict (memoised when from :func:`build_request`); FormatError if not."""
        key = text if isinstance(text, str) else _canonical_text(text)
        if key is not None:
            with self._lock:
                found = self._items.get(key)
            if found is not None:
                return found
        return EventProgram.from_json(text)


def _canonical_text(data: Mapping[str, Any]) -> str | None:
    """``EventProgram.to_json_str()``'s form of ``data`` (None when it is not JSON: the parser says why)."""
    try:
        return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    except (TypeError, ValueError):
        return None


PROGRAMS = _Programs()
