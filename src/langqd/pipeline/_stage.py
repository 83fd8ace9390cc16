"""Small pieces every stage function shares: writing annotation logs and closing a backend."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from langqd._core._io import atomic_write_text
from langqd.annotate import Annotation

__all__ = ["close_backend", "write_annotations"]


def write_annotations(path: Path, annotations: Iterable[Annotation]) -> None:
    """Write ``annotations`` to ``path`` atomically: one compact, key-sorted JSON envelope per line."""
    text = "".join(
        json.dumps(a.to_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False) + "\n" for a in annotations
    )
    atomic_write_text(path, text)


def close_backend(backend: object) -> None:
    """Call ``backend.close()`` when the backend has one (HTTP backends hold a connection pool)."""
    close = getattr(backend, "close", None)
    if callable(close):
        close()
