"""The paper's input normalisation: observations and behaviour descriptors scaled into [0, 1] for the policies."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from langqd.envs import MazeConfig, MazeLayout, layout_or_paper
from langqd.errors import ConfigError, InputError

__all__ = ["NORMALISATION", "Normalisation", "denormalise_bd", "normalise_bd", "normalise_obs"]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True)
class Normalisation:
    """How raw observations and behaviour descriptors are scaled into [0, 1] for the transformer.

    Observation channel ``j`` is divided by ``obs_scale[j]``: the lasers by the laser range
    (100), the bumpers by 1 (they are already 0/1). A BD ``b`` becomes
    ``(b - bd_low) / (bd_high - bd_low)``: the world square [0, 600]^2 (ENV.md section 3).
    Actions are not normalised (the codec's offsets are in wheel units).
    """

    obs_scale: tuple[float, ...]
    bd_low: tuple[float, float]
    bd_high: tuple[float, float]

    def __post_init__(self) -> None:
        scale = tuple(float(s) for s in self.obs_scale)
        low = tuple(float(v) for v in self.bd_low)
        high = tuple(float(v) for v in self.bd_high)
        if not scale or any(not (math.isfinite(s) and s > 0) for s in scale):
            raise ConfigError(f"obs_scale must be positive finite numbers, got {self.obs_scale!r}")
        if (
            len(low) != 2
            or len(high) != 2
            or any(not (math.isfinite(a) and b > a) for a, b in zip(low, high, strict=True))
        ):
            raise ConfigError(f"bd_low/bd_high must be two finite pairs with high > low, got {low} and {high}")
        object.__setattr__(self, "obs_scale", scale)
        object.__setattr__(self, "bd_low", low)
        object.__setattr__(self, "bd_high", high)

    @classmethod
    def from_env(cls, layout: MazeLayout | None = None, config: MazeConfig | None = None) -> Normalisation:
        """The normalisation of a maze: lasers / ``config.laser_range``, bumpers / 1, BDs / ``layout.bd_bounds``."""
        config = config if config is not None else MazeConfig()
        layout = layout_or_paper(layout)
        low, high = layout.bd_bounds
        scale = (float(config.laser_range),) * config.n_lasers + (1.0, 1.0)
        return cls(scale, (float(low[0]), float(low[1])), (float(high[0]), float(high[1])))

    @property
    def obs_dim(self) -> int:
        """Observation size D this normalisation expects."""
        return len(self.obs_scale)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (training checkpoints store it, so the policy repeats it)."""
        return {"obs_scale": list(self.obs_scale), "bd_low": list(self.bd_low), "bd_high": list(self.bd_high)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Normalisation:
        """Inverse of :meth:`to_json`; a malformed dict raises :class:`ConfigError`."""
        try:
            return cls(tuple(data["obs_scale"]), tuple(data["bd_low"]), tuple(data["bd_high"]))
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"not a normalisation dict (obs_scale, bd_low, bd_high): {exc}") from exc


#: The paper's normalisation: 3 lasers / 100, 2 bumpers / 1, BDs / 600 (paper maze, default MazeConfig).
NORMALISATION = Normalisation.from_env()


def normalise_obs(observations: npt.ArrayLike, normalisation: Normalisation = NORMALISATION) -> F32:
    """(..., D) raw observations -> float32 observations in [0, 1] (lasers / range, bumpers as 0/1)."""
    arr = np.asarray(observations, dtype=np.float32)
    if arr.ndim < 1 or arr.shape[-1] != normalisation.obs_dim:
        raise InputError(f"observations must have shape (..., {normalisation.obs_dim}), got {arr.shape}")
    out: F32 = (arr / np.asarray(normalisation.obs_scale, dtype=np.float32)).astype(np.float32, copy=False)
    return out


def normalise_bd(bds: npt.ArrayLike, normalisation: Normalisation = NORMALISATION) -> F32:
    """(..., 2) world-frame behaviour descriptors -> float32 in [0, 1] (the model's input)."""
    arr = np.asarray(bds, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != 2:
        raise InputError(f"behaviour descriptors must have shape (..., 2), got {arr.shape}")
    low, high = np.asarray(normalisation.bd_low), np.asarray(normalisation.bd_high)
    out: F32 = ((arr - low) / (high - low)).astype(np.float32)
    return out


def denormalise_bd(bds: npt.ArrayLike, normalisation: Normalisation = NORMALISATION) -> npt.NDArray[np.float64]:
    """Inverse of :func:`normalise_bd`: (..., 2) values in [0, 1] -> world-frame float64 BDs."""
    arr = np.asarray(bds, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != 2:
        raise InputError(f"behaviour descriptors must have shape (..., 2), got {arr.shape}")
    low, high = np.asarray(normalisation.bd_low), np.asarray(normalisation.bd_high)
    out: npt.NDArray[np.float64] = low + arr * (high - low)
    return out
