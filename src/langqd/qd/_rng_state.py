"""A random generator's exact state as JSON and back: how the built-in algorithms' checkpoints keep their RNG."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from langqd.errors import ConfigError, FormatError

__all__ = ["rng_from_json", "rng_state_to_json"]

_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def rng_state_to_json(rng: np.random.Generator) -> dict[str, Any]:
    """The bit generator's state as JSON-ready data (``rng.bit_generator.state``, arrays as lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.integer):
            return int(value)
        return value

    state = plain(rng.bit_generator.state)
    if state.get("bit_generator") not in _BIT_GENERATORS:
        raise ConfigError(f"cannot save a {state.get('bit_generator')!r} generator; use one of {_BIT_GENERATORS}")
    return dict(state)


def rng_from_json(state: Any, *, source: Path) -> np.random.Generator:
    """Rebuild a Generator from :func:`rng_state_to_json` output (exactly the same future draws)."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise FormatError(f"{source}: unknown or missing random generator state ({name!r})")
    bit_generator = getattr(np.random, str(name))()
    restored = dict(state)
    if name == "MT19937":
        inner = dict(restored["state"])
        inner["key"] = np.asarray(inner["key"], dtype=np.uint32)
        restored["state"] = inner
    try:
        bit_generator.state = restored
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"{source}: invalid random generator state: {exc}") from exc
    return np.random.Generator(bit_generator)
