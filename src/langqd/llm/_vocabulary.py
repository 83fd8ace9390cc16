"""The describer's shared vocabulary: the description styles and the names a text may give a maze's objects."""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Literal, get_args

from langqd._core._memo import cache_key
from langqd.envs import SemanticLayout
from langqd.errors import ConfigError

__all__ = ["STYLES", "Style", "check_style", "object_aliases", "unambiguous_aliases"]

#: The three description styles of SPEC section 5.
Style = Literal["request", "instruction", "narrative"]
#: The styles, in their canonical order.
STYLES: tuple[Style, ...] = get_args(Style)


def check_style(style: str) -> Style:
    """``style``, checked: a :class:`~langqd.errors.ConfigError` unless it is one of :data:`STYLES`."""
    if style not in STYLES:
        raise ConfigError(f"style must be one of {list(STYLES)}, got {style!r}")
    return style


def unambiguous_aliases(aliases: Mapping[str, Sequence[str]]) -> dict[str, tuple[str, ...]]:
    """The aliases that name one object only: not a whole-word part of another object's name or alias.

    ``{"wood cabinet": ["cabinet"], "file cabinet": []}`` drops "cabinet" (it is part of
    "file cabinet"); aliases with digits are dropped too.
    """
    surfaces = {name: [name, *alts] for name, alts in aliases.items()}
    out: dict[str, tuple[str, ...]] = {}
    for name, alts in aliases.items():
        keep = []
        for alias in alts:
            pattern = re.compile(rf"\b{re.escape(alias.lower())}\b")
            clash = any(
                pattern.search(other.lower()) for owner, forms in surfaces.items() if owner != name for other in forms
            )
            if not clash and not re.search(r"\d", alias):
                keep.append(alias)
        out[name] = tuple(keep)
    return out


def object_aliases(layout: SemanticLayout) -> Mapping[str, tuple[str, ...]]:
    """The layout's objects and their unambiguous aliases (see :func:`unambiguous_aliases`), in layout order."""
    key = cache_key(layout)
    return _object_aliases(layout) if key is None else _cached_aliases(key)


def _object_aliases(layout: SemanticLayout) -> Mapping[str, tuple[str, ...]]:
    return MappingProxyType(unambiguous_aliases({obj.name: obj.aliases for obj in layout.objects}))


_cached_aliases = functools.lru_cache(maxsize=64)(_object_aliases)
