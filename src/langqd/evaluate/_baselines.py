"""Prompt-blind baselines to deploy against: the nearest repertoire elite, a random elite, a random MLP."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from scipy.spatial import cKDTree

from langqd._core._rng import as_generator
from langqd._core._types import Float64Array, FloatArray, IntArray
from langqd.errors import ConfigError, InputError
from langqd.qd import DEFAULT_LAYER_SIZES, MLPPolicy, Repertoire, genome_size, uniform_genomes

__all__ = ["RandomElitePolicy", "RandomMLPPolicy", "RetrievalPolicy"]


def _check_batch(prompts: Sequence[str], target_bds: FloatArray) -> Float64Array:
    """Validate a condition() batch: one prompt per (2,) finite target. Returns the targets."""
    bds = np.asarray(target_bds, dtype=np.float64)
    if isinstance(prompts, str):
        raise InputError("prompts must be a sequence of strings, not one string; wrap it in a list")
    if bds.ndim != 2 or bds.shape != (len(prompts), 2):
        raise InputError(
            f"target_bds must have shape ({len(prompts)}, 2): one world-frame (x, y) per prompt, got {bds.shape}"
        )
    if len(prompts) == 0:
        raise InputError("condition needs at least one prompt")
    if not np.all(np.isfinite(bds)):
        raise InputError("target_bds contain NaN or infinite values")
    return bds


def _check_repertoire(repertoire: Any, owner: str) -> Repertoire:
    """``repertoire`` if it is a non-empty :class:`~langqd.qd.Repertoire`, else an InputError naming ``owner``."""
    if not isinstance(repertoire, Repertoire):
        raise InputError(f"{owner} needs a langqd.qd.Repertoire, got {type(repertoire).__name__}")
    if len(repertoire) == 0:
        raise InputError(f"{owner} needs a non-empty repertoire")
    return repertoire


class RetrievalPolicy:
    """Baseline: replay the repertoire elite whose BD is nearest to the target (the prompt is ignored).

    ``condition`` finds, for each target, the repertoire row with the closest final position
    (a k-d tree query) and returns an :class:`langqd.qd.MLPPolicy` of those genomes. Deployed
    in the maze and settings the repertoire was built in, a target that *is* a repertoire BD is
    reached exactly (BD error 0). It shows how much a generative policy gains or loses
    against looking the behaviour up, and it ignores the text entirely. Deterministic: all
    rollouts of a case are the same.
    """

    def __init__(
        self,
        repertoire: Repertoire,
        *,
        round_actions: bool = True,
        dtype: Literal["float32", "float64"] = "float32",
    ) -> None:
        self.repertoire = _check_repertoire(repertoire, "RetrievalPolicy")
        self.round_actions = bool(round_actions)
        self.dtype: Literal["float32", "float64"] = dtype
        self._tree = cKDTree(np.asarray(repertoire.poses[:, -1, :2], dtype=np.float64))

    def nearest(self, target_bds: FloatArray) -> IntArray:
        """(B,) repertoire rows whose final positions are nearest to the (B, 2) world-frame targets."""
        bds = np.asarray(target_bds, dtype=np.float64)
        if bds.ndim != 2 or bds.shape[1] != 2 or not np.all(np.isfinite(bds)):
            raise InputError(f"target_bds must be a finite (B, 2) array of world positions, got shape {bds.shape}")
        _, rows = self._tree.query(bds, k=1)
        out: IntArray = np.asarray(rows, dtype=np.int64).reshape(len(bds))
        return out

    def condition(self, prompts: Sequence[str], target_bds: FloatArray) -> MLPPolicy:
        """An MLPPolicy replaying, for robot i, the elite nearest to ``target_bds[i]`` (prompts ignored)."""
        bds = _check_batch(prompts, target_bds)
        rows = self.nearest(bds)
        return MLPPolicy(
            self.repertoire.genomes[rows], self.repertoire.layer_sizes, self.round_actions, dtype=self.dtype
        )

    def __repr__(self) -> str:
        return f"RetrievalPolicy(elites={len(self.repertoire)})"


class RandomElitePolicy:
    """Baseline: replay a random repertoire elite per robot, ignoring the prompt and the target.

    It is the floor a conditioned policy must beat: a generator that only learned what the
    repertoire's behaviours look like, without reading its conditioning, reaches the BD errors
    of random elites (best of n rollouts: the nearest of n random final positions). ``condition``
    accepts a ``seed`` (which :func:`deploy` passes per batch); without one it draws from the
    generator seeded by ``seed`` at construction.
    """

    def __init__(
        self,
        repertoire: Repertoire,
        seed: int | np.random.Generator | None = 0,
        *,
        round_actions: bool = True,
    ) -> None:
        self.repertoire = _check_repertoire(repertoire, "RandomElitePolicy")
        self.round_actions = bool(round_actions)
        self._rng = as_generator(seed)

    def condition(self, prompts: Sequence[str], target_bds: FloatArray, *, seed: int | None = None) -> MLPPolicy:
        """An MLPPolicy replaying B elites drawn uniformly with replacement (prompts and targets ignored)."""
        bds = _check_batch(prompts, target_bds)
        rng = self._rng if seed is None else as_generator(seed)
        rows = rng.integers(0, len(self.repertoire), size=len(bds))
        return MLPPolicy(self.repertoire.genomes[rows], self.repertoire.layer_sizes, self.round_actions)

    def __repr__(self) -> str:
        return f"RandomElitePolicy(elites={len(self.repertoire)})"


class RandomMLPPolicy:
    """Baseline: a fresh random MLP per robot, ignoring both the prompt and the target (chance level).

    Genomes are drawn uniformly in ``[low, high)`` (the QD search's initial population), so
    its BD errors are what an uninformed controller reaches. ``condition`` accepts a ``seed``
    (which :func:`deploy` passes per batch); without one it draws from the generator seeded by
    ``seed`` at construction.
    """

    def __init__(
        self,
        seed: int | np.random.Generator | None = 0,
        *,
        layer_sizes: Sequence[int] = DEFAULT_LAYER_SIZES,
        low: float = -1.0,
        high: float = 1.0,
        round_actions: bool = True,
    ) -> None:
        self.layer_sizes = tuple(int(s) for s in layer_sizes)
        self.genome_size = genome_size(self.layer_sizes)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ConfigError(f"need finite genome bounds low < high, got low={low}, high={high}")
        self.low, self.high = float(low), float(high)
        self.round_actions = bool(round_actions)
        self._rng = as_generator(seed)

    def condition(self, prompts: Sequence[str], target_bds: FloatArray, *, seed: int | None = None) -> MLPPolicy:
        """An MLPPolicy of B random genomes (prompts and targets ignored; ``seed`` makes it reproducible)."""
        bds = _check_batch(prompts, target_bds)
        rng = self._rng if seed is None else as_generator(seed)
        genomes = uniform_genomes(len(bds), self.genome_size, low=self.low, high=self.high, rng=rng)
        return MLPPolicy(genomes, self.layer_sizes, self.round_actions)

    def __repr__(self) -> str:
        return f"RandomMLPPolicy(layer_sizes={self.layer_sizes}, bounds=[{self.low:g}, {self.high:g}))"
