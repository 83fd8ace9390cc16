"""Names that moved: a package's module-level ``__getattr__`` resolves them with a warning (PEP 562)."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Mapping

__all__ = ["moved_attribute"]


def moved_attribute(
    package: str, name: str, moved: Mapping[str, str], advice: Mapping[str, str] | None = None
) -> object:
    """``name`` of ``package`` from its new home ``moved[name]``, with a :class:`DeprecationWarning`.

    The warning reads ``"<package>.<name> is deprecated; import it from <new home>"`` (or
    ``"...; <advice[name]>"``) and points at the line that used the old name: call this from the
    package's ``__getattr__`` only (``stacklevel`` 3 is that ``__getattr__``'s caller). A name
    that never moved raises the :class:`AttributeError` Python would have raised.
    """
    home = moved.get(name)
    if home is None:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    hint = (advice or {}).get(name, f"import it from {home}")
    warnings.warn(f"{package}.{name} is deprecated; {hint}", DeprecationWarning, stacklevel=3)
    return getattr(importlib.import_module(home), name)
