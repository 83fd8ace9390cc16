"""Argument checks shared by every stage: integers that are not bools, numbers, read-only arrays.

``bool`` is a subclass of ``int`` in Python, so ``isinstance(True, int)`` holds and a stray
``True`` would pass for ``1``; every integer argument in langqd is checked through :func:`is_int`
so that this rule lives in one place. :func:`frozen` is how the frozen record classes take
their arrays: a read-only copy, so a record can never be changed behind its back.
"""

from __future__ import annotations

import os
from typing import Any, Literal, TypeGuard, overload

import numpy as np
import numpy.typing as npt

from langqd.errors import ConfigError, InputError, LangQDError

__all__ = ["available_memory", "check_int", "check_memory", "format_bytes", "frozen", "is_int", "is_number"]

#: What :func:`check_memory` compares against when the machine does not say how much memory is free.
FALLBACK_MEMORY = 64 * 2**30
#: Estimates up to this size are taken to fit without asking the machine (a cheap check for small sizes).
_ALWAYS_FITS = 64 * 2**20


@overload
def is_int(value: object, *, numpy: Literal[False] = False) -> TypeGuard[int]: ...
@overload
def is_int(value: object, *, numpy: bool) -> TypeGuard[int | np.integer[Any]]: ...
def is_int(value: object, *, numpy: bool = False) -> TypeGuard[int | np.integer[Any]]:
    """Whether ``value`` is an ``int`` and not a ``bool`` (with ``numpy=True``, a NumPy integer also counts).

    Plain ``int`` only by default, because most callers keep the value as given and a NumPy
    integer would not serialise to JSON; callers that convert with ``int(value)`` pass ``numpy=True``.
    """
    if isinstance(value, bool):
        return False
    return isinstance(value, (int, np.integer)) if numpy else isinstance(value, int)


@overload
def is_number(value: object, *, numpy: Literal[False] = False) -> TypeGuard[int | float]: ...
@overload
def is_number(value: object, *, numpy: bool) -> TypeGuard[int | float | np.integer[Any] | np.floating[Any]]: ...
def is_number(value: object, *, numpy: bool = False) -> TypeGuard[int | float | np.integer[Any] | np.floating[Any]]:
    """Whether ``value`` is an ``int`` or ``float``, not a ``bool`` (``numpy=True``: NumPy scalars count too)."""
    if isinstance(value, bool):
        return False
    kinds: tuple[type, ...] = (int, float, np.integer, np.floating) if numpy else (int, float)
    return isinstance(value, kinds)


def check_int(
    value: Any,
    name: str,
    *,
    minimum: int | None = None,
    numpy: bool = False,
    error: type[LangQDError] = ConfigError,
) -> int:
    """``value`` as an ``int``, or ``error`` saying ``"{name} must be an int >= {minimum}, got {value!r}"``.

    The one spelling of langqd's integer-argument check (bools refused, see :func:`is_int`);
    ``error`` is :class:`~langqd.errors.ConfigError` for settings and
    :class:`~langqd.errors.InputError` for data, as the caller's docs say.
    """
    if not is_int(value, numpy=numpy) or (minimum is not None and value < minimum):
        bound = "" if minimum is None else f" >= {minimum}"
        raise error(f"{name} must be an int{bound}, got {value!r}")
    return int(value)


def frozen(
    value: Any,
    dtype: npt.DTypeLike | None = None,
    *,
    name: str = "array",
    ndim: int | None = None,
    axes: str = "",
    last_dim: int | None = None,
    copy: bool | None = True,
) -> np.ndarray:
    """``value`` as a read-only array (of ``dtype`` when given), checked for rank and last dimension.

    ``copy=True`` always copies, so the caller's array stays theirs; ``copy=None`` shares
    ``value`` when it is already a read-only array of ``dtype`` whose base is read-only too
    (frozen all the way down, so no one can write to it) and copies otherwise; ``copy=False``
    marks ``value`` itself read-only, for an array the caller has just made. ``ndim`` and
    ``last_dim`` failures raise :class:`~langqd.errors.InputError` naming ``name`` (and the
    ``axes`` hint, e.g. ``"cases, rollouts, ..."``).
    """
    if copy is None and _frozen_through(value, dtype):
        arr: np.ndarray = value
    elif copy is False:
        arr = np.asarray(value, dtype=dtype)
    else:
        arr = np.array(value, dtype=dtype, copy=True)
    if ndim is not None and arr.ndim != ndim:
        hint = f" ({axes})" if axes else ""
        raise InputError(f"{name} must be a {ndim}-d array{hint}, got shape {arr.shape}")
    if last_dim is not None and (arr.ndim == 0 or arr.shape[-1] != last_dim):
        raise InputError(f"{name} must have a last dimension of {last_dim}, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def _frozen_through(value: Any, dtype: npt.DTypeLike | None) -> bool:
    """Whether ``value`` is a read-only array (of ``dtype``) that no writable base can change."""
    if not isinstance(value, np.ndarray) or value.flags.writeable:
        return False
    if dtype is not None and value.dtype != dtype:
        return False
    base = value.base
    return base is None or (isinstance(base, np.ndarray) and not base.flags.writeable)


def available_memory() -> int:
    """Bytes of memory available to a new allocation: ``MemAvailable`` of ``/proc/meminfo`` where there is one.

    Elsewhere the free physical pages (``os.sysconf``), and :data:`FALLBACK_MEMORY` when the
    machine says neither.
    """
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return FALLBACK_MEMORY


def format_bytes(count: float) -> str:
    """``count`` bytes in binary units, e.g. ``"220.0 TiB"``."""
    value = float(count)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(value) < 1024 or unit == "PiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    raise AssertionError("unreachable")  # pragma: no cover


def check_memory(
    bytes_needed: float,
    what: str,
    hint: str = "",
    *,
    error: type[LangQDError] = ConfigError,
) -> None:
    """Refuse, before anything is allocated, a size whose arrays would not fit in the available memory.

    ``bytes_needed`` is the caller's estimate of the arrays ``what`` (e.g. ``"pop_size = 100000000000"``)
    would allocate; above :func:`available_memory` raises ``error`` (a
    :class:`~langqd.errors.ConfigError` by default) stating the estimate, what is available and
    ``hint`` (what to change).
    """
    if bytes_needed <= _ALWAYS_FITS:
        return
    available = available_memory()
    if bytes_needed > available:
        advice = f"; {hint}" if hint else ""
        raise error(
            f"{what} would need about {format_bytes(bytes_needed)} of memory, more than the "
            f"{format_bytes(available)} available{advice}"
        )
