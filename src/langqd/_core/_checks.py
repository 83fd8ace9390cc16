"""Argument checks shared by every stage: integers that are not bools, numbers, read-only arrays.

``bool`` is a subclass of ``int`` in Python, so ``isinstance(True, int)`` holds and a stray
``True`` would pass for ``1``; every integer argument in langqd is checked through :func:`is_int`
so that this rule lives in one place. :func:`frozen` is how the frozen record classes take
their arrays: a read-only copy, so a record can never be changed behind its back.
"""

from __future__ import annotations

from typing import Any, Literal, TypeGuard, overload

import numpy as np
import numpy.typing as npt

from langqd.errors import ConfigError, InputError, LangQDError

__all__ = ["check_int", "frozen", "is_int", "is_number"]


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
