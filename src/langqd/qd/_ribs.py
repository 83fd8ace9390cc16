"""pyribs interop (the optional extra ``langqd[ribs]``): a repertoire as a pyribs archive and back.

pyribs (https://pyribs.org) separates the archive, the emitters and the scheduler, and leaves
evaluation to the caller. langqd fits in both directions:

* :func:`ribs_evaluate` is the evaluation step of a pyribs loop on a langqd maze: the
  solutions of ``scheduler.ask()`` are MLP genomes, rolled out in one batched simulator; it
  returns the objective, the measures (final positions, world frame) and the rollouts to hand to
  ``scheduler.tell(objective, measures)``;
* :func:`repertoire_from_ribs` turns the elites of a pyribs archive (filled by such a loop, or
  by any other) into a langqd :class:`~langqd.qd.Repertoire` with their trajectories, ready for
  the annotate, describe and train stages;
* :func:`to_ribs_archive` exports a repertoire as a pyribs ``GridArchive`` over the layout's BD
  bounds (one elite per cell, the best by objective), whose ``stats.qd_score`` equals
  :func:`langqd.qd.qd_score` of the same grid.

pyribs' own archives and emitters cannot be saved without pickle, so a pyribs search does not
resume the way langqd's algorithms do; save its results with :meth:`Repertoire.save`.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from langqd._core._deps import require
from langqd._core._progress import ProgressBar
from langqd._core._types import FloatArray
from langqd._core._validate import check_int
from langqd.envs import MazeConfig, MazeLayout, Rollouts, layout_or_paper
from langqd.errors import InputError
from langqd.qd._coverage import _as_bds, _cells
from langqd.qd._evaluate import evaluate_genomes
from langqd.qd._mlp_policy import DEFAULT_LAYER_SIZES, genome_size
from langqd.qd._repertoire import Repertoire

__all__ = ["repertoire_from_ribs", "ribs_evaluate", "ribs_search", "to_ribs_archive"]

_INSTALL_HINT = "pip install 'langqd[ribs]' (or: pip install ribs)"
#: An objective of rollouts: (N,) floats, larger is better (pyribs keeps the best per cell).
Objective = Callable[[Rollouts], FloatArray]


def _ribs_archives() -> Any:
    """``ribs.archives``, imported lazily, with an install hint when pyribs is missing."""
    require("ribs")
    try:
        return importlib.import_module("ribs.archives")
    except ImportError as exc:
        raise ImportError(f"langqd's pyribs adapter needs the optional extra ribs: {_INSTALL_HINT}") from exc


def _objective_values(objective: Objective | FloatArray | None, rollouts: Rollouts | None, n: int) -> FloatArray:
    """The (N,) objective: ones for None (pure diversity), a callable's result on the rollouts, or the array given."""
    if objective is None:
        return np.ones(n)
    if callable(objective):
        if rollouts is None:  # pragma: no cover - every caller passes rollouts with a callable
            raise InputError("a callable objective needs the rollouts")
        values = np.asarray(objective(rollouts), dtype=np.float64)
    else:
        values = np.asarray(objective, dtype=np.float64)
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise InputError(f"the objective must give {n} finite numbers (one per elite), got shape {values.shape}")
    return values


def ribs_evaluate(
    solutions: FloatArray,
    *,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    layer_sizes: Sequence[int] = DEFAULT_LAYER_SIZES,
    objective: Objective | None = None,
) -> tuple[FloatArray, FloatArray, Rollouts]:
    """Evaluate a pyribs ``scheduler.ask()`` batch in the maze: ``(objective, measures, rollouts)``.

    Each solution is the genome of an :class:`~langqd.qd.MLPPolicy` of ``layer_sizes``; all run
    at once in ``layout`` (default: the paper's maze) with ``config``. ``measures`` are the final
    world positions (the BD); ``objective`` is ``objective(rollouts)`` or ones (pure diversity,
    as Novelty Search: every filled cell then adds 1 to the QD score). Hand the first two to
    ``scheduler.tell(objective, measures)``.
    """
    genomes = np.asarray(solutions, dtype=np.float64)
    if genomes.ndim != 2 or genomes.shape[1] != genome_size(layer_sizes):
        raise InputError(
            f"solutions must be (N, {genome_size(layer_sizes)}) genomes of an MLP {tuple(layer_sizes)}, got shape "
            f"{genomes.shape}; give the pyribs archive solution_dim={genome_size(layer_sizes)}"
        )
    rollouts = evaluate_genomes(genomes, layer_sizes=layer_sizes, layout=layout, config=config)
    return _objective_values(objective, rollouts, len(rollouts)), np.asarray(rollouts.bds, dtype=np.float64), rollouts


def ribs_search(
    scheduler: Any,
    iterations: int,
    *,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    layer_sizes: Sequence[int] = DEFAULT_LAYER_SIZES,
    objective: Objective | None = None,
    seed: int | None = None,
    progress: bool = True,
) -> Repertoire:
    """Drive a pyribs ``Scheduler`` for ``iterations`` ask / :func:`ribs_evaluate` / tell rounds; its repertoire.

    The scheduler's archive must have ``solution_dim = genome_size(layer_sizes)`` and two
    measures over the layout's BD bounds (the final x and y, world frame). The result is
    :func:`repertoire_from_ribs` of the scheduler (its ``result_archive``). The randomness is the
    scheduler's (seed its archive and emitters); ``seed`` is only recorded.
    """
    count = check_int(iterations, "iterations", minimum=1)
    with ProgressBar(total=count, desc="pyribs", enabled=progress) as bar:
        for _ in range(count):
            solutions = scheduler.ask()
            values, measures, _ = ribs_evaluate(
                solutions, layout=layout, config=config, layer_sizes=layer_sizes, objective=objective
            )
            scheduler.tell(values, measures)
            bar.update(1, elites=len(scheduler.result_archive))
    return repertoire_from_ribs(scheduler, layout=layout, config=config, layer_sizes=layer_sizes, seed=seed)


def repertoire_from_ribs(
    archive: Any,
    *,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    layer_sizes: Sequence[int] = DEFAULT_LAYER_SIZES,
    seed: int | None = None,
) -> Repertoire:
    """A langqd :class:`~langqd.qd.Repertoire` of a pyribs archive's elites (or of a scheduler's result archive).

    Every elite's solution is rolled out again in ``layout`` (the maze is deterministic, so its
    trajectory ends at the measures the archive recorded; a mismatch beyond 1e-6 raises
    InputError: the archive was filled in another maze or with other settings). The objective
    becomes the ``novelty`` column; ``algorithm`` is ``"pyribs"``, with the archive's class and
    grid in ``config_json``. Pass a ``Scheduler`` to take its ``result_archive``.
    """
    archive = getattr(archive, "result_archive", archive)
    if not hasattr(archive, "data"):
        raise InputError(f"expected a pyribs archive or scheduler, got {type(archive).__name__}")
    data = archive.data()
    solutions = np.asarray(data["solution"], dtype=np.float64)
    if len(solutions) == 0:
        raise InputError("the pyribs archive holds no elite: run the search first")
    order = np.argsort(np.asarray(data["index"]), kind="stable")  # cell order: the same archive, the same repertoire
    _, measures, rollouts = ribs_evaluate(solutions[order], layout=layout, config=config, layer_sizes=layer_sizes)
    recorded = np.asarray(data["measures"], dtype=np.float64)[order]
    if recorded.shape != measures.shape or not np.allclose(measures, recorded, atol=1e-6, rtol=0):
        worst = float(np.abs(measures - recorded).max()) if recorded.shape == measures.shape else float("inf")
        raise InputError(
            f"the archive's measures are not the final positions of its solutions in layout "
            f"{layout_or_paper(layout).name!r} (off by up to {worst:.3g}): was it filled in another maze, "
            "with other settings or another measure than ribs_evaluate's?"
        )
    meta = {"archive": type(archive).__name__, "dims": [int(d) for d in getattr(archive, "dims", ())]}
    return Repertoire.from_rollouts(
        solutions[order],
        rollouts,
        generation=0,
        novelty=np.asarray(data["objective"], dtype=np.float64)[order],
        layer_sizes=layer_sizes,
        algorithm="pyribs",
        config_json=json.dumps(meta, sort_keys=True),
        seed=seed,
    )


def to_ribs_archive(
    repertoire: Repertoire,
    layout: MazeLayout,
    *,
    cells: int | tuple[int, int] = (20, 20),
    objective: Objective | FloatArray | None = None,
    qd_score_offset: float = 0.0,
) -> Any:
    """The repertoire as a pyribs ``GridArchive`` over ``layout.bd_bounds`` (cells = (rows, columns)).

    Measures are the BDs (x, y): the archive's ``dims`` are ``(columns, rows)``. Each cell keeps
    the elite of the highest ``objective`` (an (N,) array, a callable of the repertoire's
    rollouts, or None: ones, pure diversity); the extra field ``row`` is each
    kept elite's row in the repertoire. ``archive.stats.qd_score`` is then
    :func:`langqd.qd.qd_score` of the same grid, objective and offset.
    """
    archives = _ribs_archives()
    rows, cols = _cells(cells)
    bds = _as_bds(repertoire)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in layout.bd_bounds)
    values = _objective_values(objective, repertoire.trajectories() if callable(objective) else None, len(bds))
    archive = archives.GridArchive(
        solution_dim=repertoire.genomes.shape[1],
        dims=(cols, rows),
        ranges=[(float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))],
        qd_score_offset=float(qd_score_offset),
        extra_fields={"row": ((), np.int64)},
    )
    archive.add(repertoire.genomes, values, bds, row=np.arange(len(bds), dtype=np.int64))
    return archive
