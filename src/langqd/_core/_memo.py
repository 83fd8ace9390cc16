"""Memoising per-layout tables: a layout is a cache key only when it is hashable."""

from __future__ import annotations

from collections.abc import Hashable

__all__ = ["cache_key"]


def cache_key(value: object) -> Hashable | None:
    """``value`` itself when it is hashable (so tables built from it can be memoised), else None.

    Layouts are frozen, identity-hashed dataclasses (:class:`langqd.envs.MazeLayout`), but a
    user's :class:`langqd.envs.SemanticLayout` may be a plain mutable dataclass: callers then
    rebuild the table instead of caching it.
    """
    try:
        hash(value)
    except TypeError:
        return None
    return value
