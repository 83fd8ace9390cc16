"""Merging repertoires: several runs' elites in one repertoire, duplicates dropped, each row's run kept."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from langqd._core._validate import frozen
from langqd.errors import ConfigError
from langqd.qd._columns import ELITE_COLUMNS
from langqd.qd._repertoire import MERGED_KEY, Repertoire, RunProvenance

__all__ = ["merge"]


def _dedupe_mask(genomes: np.ndarray, bds: np.ndarray, dedupe: str, bd_tolerance: float) -> np.ndarray:
    """Which rows to keep: the first of each group of duplicates, in row order."""
    n = genomes.shape[0]
    keep = np.ones(n, dtype=bool)
    if n == 0 or dedupe == "none":
        return keep
    if dedupe == "genome":
        _, first = np.unique(genomes, axis=0, return_index=True)
        keep[:] = False
        keep[first] = True
        return keep
    from scipy.spatial import cKDTree

    neighbours = cKDTree(bds).query_ball_point(bds, r=bd_tolerance)
    for i in range(n):
        if keep[i]:
            nb = np.asarray(neighbours[i], dtype=np.int64)
            keep[nb[nb > i]] = False
    return keep


def _check_mergeable(reps: list[Repertoire], dedupe: str, bd_tolerance: float) -> None:
    """Raise ConfigError unless ``reps`` are repertoires of one architecture, layout and episode length."""
    if not reps or not all(isinstance(r, Repertoire) for r in reps):
        raise ConfigError("merge needs a non-empty sequence of Repertoire objects")
    if dedupe not in ("genome", "behaviour", "none"):
        raise ConfigError(f"dedupe must be 'genome', 'behaviour' or 'none', got {dedupe!r}")
    if not (math.isfinite(bd_tolerance) and bd_tolerance >= 0):
        raise ConfigError(f"bd_tolerance must be a finite number >= 0 (world units), got {bd_tolerance!r}")
    first = reps[0]
    for j, r in enumerate(reps[1:], start=1):
        for what, a, b in (
            ("layer_sizes", first.layer_sizes, r.layer_sizes),
            ("layout_name", first.layout_name, r.layout_name),
            ("trajectory length", first.steps, r.steps),
            ("observation size", first.obs_dim, r.obs_dim),
        ):
            if a != b:
                raise ConfigError(
                    f"cannot merge repertoire {j} with repertoire 0: {what} {b!r} differs from {a!r}; "
                    "merge only runs of the same policy architecture, layout and episode length"
                )


def merge(
    repertoires: Sequence[Repertoire],
    *,
    dedupe: Literal["genome", "behaviour", "none"] = "genome",
    bd_tolerance: float = 0.0,
) -> Repertoire:
    """Concatenate repertoires (e.g. five Novelty Search runs) into one, dropping duplicates.

    ``dedupe="genome"`` drops rows whose genome equals an earlier row's exactly;
    ``"behaviour"`` drops rows whose BD lies within ``bd_tolerance`` (Euclidean, world
    units, inclusive) of an earlier *kept* row's (a greedy pass in row order; since the maze
    is deterministic this also removes duplicate genomes); ``"none"`` keeps everything.
    The first occurrence always wins, so the result is deterministic.

    Every row's ``source`` becomes the index of its run in the result's :attr:`Repertoire.runs`
    (runs of already merged inputs are carried over, flattened). The repertoires must share
    ``layer_sizes``, layout, trajectory length and observation size (ConfigError otherwise).
    """
    reps = list(repertoires)
    _check_mergeable(reps, dedupe, bd_tolerance)
    first = reps[0]
    runs: list[RunProvenance] = []
    sources: list[np.ndarray] = []
    for r in reps:
        sources.append(r.source + len(runs))
        runs.extend(r.runs)
    columns = {name: np.concatenate([getattr(r, name) for r in reps]) for name in ELITE_COLUMNS}
    columns["source"] = np.concatenate(sources)
    keep = _dedupe_mask(columns["genomes"], columns["poses"][:, -1, :2], dedupe, float(bd_tolerance))
    algorithms = {run.algorithm for run in runs}
    config = {
        MERGED_KEY: [run.to_json_dict() for run in runs],
        "dedupe": dedupe,
        "bd_tolerance": float(bd_tolerance),
    }
    return Repertoire(
        **{name: frozen(col[keep], copy=False) for name, col in columns.items()},
        layer_sizes=first.layer_sizes,
        algorithm=algorithms.pop() if len(algorithms) == 1 else "mixed",
        config_json=json.dumps(config, sort_keys=True),
        seed=runs[0].seed if len(runs) == 1 else None,
        layout_name=first.layout_name,
    )
