"""The generation loop: ask, evaluate, tell, report, checkpoint, resume."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from langqd._core._io import atomic_write_json, read_versioned_json
from langqd._core._progress import ProgressBar
from langqd._core._types import FloatArray
from langqd._core._validate import check_int, is_int
from langqd.envs import MazeConfig, Rollouts
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd._protocols import GenerationStats, QDAlgorithm
from langqd.qd._repertoire import Repertoire

__all__ = ["Callback", "Evaluate", "RunResult", "run"]

Evaluate = Callable[[FloatArray], Rollouts]
"""Turns (n, G) genomes into their n rollouts, e.g. ``functools.partial(evaluate_genomes, config=...)``."""

Callback = Callable[[int, GenerationStats], None]
"""Called after every generation with (generation, stats)."""

_RUN_FILE = "run.json"
_ALGORITHM_DIR = "algorithm"
_RUN_KIND = "langqd.qd-run"
_RUN_VERSION = 1


@dataclass(frozen=True, slots=True, eq=False)
class RunResult:
    """What :func:`run` returns.

    ``repertoire`` is the final repertoire, ``history`` one :class:`GenerationStats` per
    generation from the very first (a resumed run includes the generations done before the
    interruption, read back from the checkpoint), ``algorithm`` the algorithm object at the end
    (the one passed in, or the one restored from the checkpoint: keep using this one), and
    ``resumed_from`` the generation the checkpoint held (None for a fresh run).
    """

    repertoire: Repertoire
    history: tuple[GenerationStats, ...]
    algorithm: QDAlgorithm
    resumed_from: int | None = None

    def __repr__(self) -> str:
        last = self.history[-1] if self.history else None
        where = "" if self.resumed_from is None else f", resumed_from={self.resumed_from}"
        return (
            f"RunResult(generations={last.generation if last else 0}, elites={len(self.repertoire)}, "
            f"algorithm={type(self.algorithm).__name__}{where})"
        )


def default_evaluate(
    algorithm: QDAlgorithm, executor: Executor | None = None, maze: MazeConfig | None = None
) -> Evaluate:
    """``evaluate_genomes`` with the algorithm's layer sizes and rounding, on ``executor``.

    The maze settings are ``maze``'s (default: the paper's, 400 steps); :func:`run` and
    :func:`~langqd.qd.check_qd_algorithm` evaluate this way unless given an ``evaluate``.
    """
    from langqd.qd._evaluate import evaluate_genomes

    config = getattr(algorithm, "config", None)
    layer_sizes: Sequence[int] = tuple(getattr(config, "layer_sizes", (5, 10, 10, 10, 2)))
    round_actions = bool(getattr(config, "round_actions", True))

    def evaluate(genomes: FloatArray) -> Rollouts:
        return evaluate_genomes(
            genomes, layer_sizes=layer_sizes, round_actions=round_actions, config=maze, executor=executor
        )

    return evaluate


def _algorithm_saved(folder: Path, algorithm: QDAlgorithm) -> bool:
    """Whether ``folder`` holds a finished ``algorithm.save``.

    The built-in algorithms say so themselves (``is_saved``: their ``state.json`` is written
    last); for another algorithm, any visible file (not a hidden temporary one) counts.
    """
    if not folder.is_dir():
        return False
    is_saved = getattr(type(algorithm), "is_saved", None)
    if callable(is_saved):
        return bool(is_saved(folder))
    return any(not f.name.startswith(".") for f in folder.iterdir())


def _read_checkpoint(directory: Path, algorithm: QDAlgorithm) -> tuple[QDAlgorithm, list[GenerationStats]] | None:
    """The algorithm and history held by a checkpoint directory, or None if it holds none."""
    run_file = directory / _RUN_FILE
    if not run_file.exists():
        return None
    meta = read_versioned_json(run_file, kind=_RUN_KIND, versions=(_RUN_VERSION,), what="QD run checkpoint")
    if meta.get("algorithm_class") != type(algorithm).__qualname__:
        raise ConfigError(
            f"{directory} holds a checkpoint of a {meta.get('algorithm_class')} run, not of a "
            f"{type(algorithm).__qualname__}; pass another checkpoint_dir or the same algorithm type"
        )
    if not _algorithm_saved(directory / _ALGORITHM_DIR, algorithm):
        # killed between writing run.json and the algorithm's first save: nothing to resume from,
        # and a run is a pure function of its seed, so starting again gives the uninterrupted result
        return None
    # a built-in algorithm loads with its parts that a checkpoint cannot hold (a custom descriptor function)
    load_like = getattr(algorithm, "_load_like", None)
    folder = directory / _ALGORITHM_DIR
    restored = load_like(folder) if callable(load_like) else type(algorithm).load(folder)
    mine, theirs = getattr(algorithm, "config", None), getattr(restored, "config", None)
    if mine is not None and theirs is not None and mine != theirs:
        raise ConfigError(
            f"{directory} holds a checkpoint made with another configuration ({theirs!r}); "
            "resume with the same configuration, or use a fresh checkpoint_dir"
        )
    mine_bounds, theirs_bounds = getattr(algorithm, "bd_bounds", None), getattr(restored, "bd_bounds", None)
    if (
        mine_bounds is not None
        and theirs_bounds is not None
        and not all(np.array_equal(a, b) for a, b in zip(mine_bounds, theirs_bounds, strict=True))
    ):
        raise ConfigError(
            f"{directory} holds a checkpoint whose BD grid covers {[b.tolist() for b in theirs_bounds]}, but the "
            f"algorithm given covers {[b.tolist() for b in mine_bounds]}; resume with the same bounds (or layout), "
            "or use a fresh checkpoint_dir"
        )
    try:
        history = [GenerationStats.from_json(h) for h in meta["history"]]
    except (KeyError, TypeError) as exc:
        raise FormatError(f"{run_file} has no readable history: {exc}") from exc
    # run.json is written before the algorithm: after a crash between the two it may be ahead
    done = restored.stats().generation
    return restored, [h for h in history if h.generation <= done]


def _write_checkpoint(directory: Path, algorithm: QDAlgorithm, history: Sequence[GenerationStats]) -> None:
    meta = {
        "format": _RUN_KIND,
        "version": _RUN_VERSION,
        "algorithm_class": type(algorithm).__qualname__,
        "generation": algorithm.stats().generation,
        "history": [h.to_json() for h in history],
    }
    atomic_write_json(directory / _RUN_FILE, meta)
    algorithm.save(directory / _ALGORITHM_DIR)


def run(
    algorithm: QDAlgorithm,
    *,
    generations: int | None = None,
    evaluate: Evaluate | None = None,
    checkpoint_dir: str | Path | None = None,
    checkpoint_every: int = 10,
    callbacks: Sequence[Callback] = (),
    progress: bool = True,
    executor: Executor | Any | None = None,
) -> RunResult:
    """Run ``algorithm`` until it has completed ``generations`` ask/tell rounds; return a :class:`RunResult`.

    Each generation: ``genomes = algorithm.ask()``, ``rollouts = evaluate(genomes)``,
    ``algorithm.tell(genomes, rollouts)``, then every callback gets ``(generation, stats)``.
    ``generations`` counts all rounds, the first (random) one included, and defaults to the
    algorithm's ``config.generations`` (1000 for the paper's Novelty Search). ``evaluate``
    defaults to :func:`langqd.qd.evaluate_genomes` with the algorithm's ``config.layer_sizes``
    and ``config.round_actions`` on the paper maze.

    ``executor`` spreads each generation's evaluations over workers: a
    :class:`concurrent.futures.Executor` (``ProcessPoolExecutor`` on one machine) or a
    ``dask.distributed.Client`` (a cluster; its ``get_executor()`` is used). The episodes are
    deterministic and independent, so the repertoire is the same as without one. With a custom
    ``evaluate``, give the executor to it instead (``functools.partial(evaluate_genomes,
    executor=...)``): passing both raises :class:`ConfigError`.

    With ``checkpoint_dir`` the state is saved every ``checkpoint_every`` generations and at
    the end (``run.json`` with the history, ``algorithm/`` with ``algorithm.save``). If
    ``checkpoint_dir`` already holds a checkpoint, the run resumes from it instead of starting
    from ``algorithm`` (which then only names the type and configuration, checked to match):
    since the state, RNG included, is restored exactly, an interrupted and resumed run gives
    the same repertoire as an uninterrupted one with the same seed. ``progress`` shows a bar
    with the archive size and novelty.
    """
    generations, directory = _check_run_args(algorithm, generations, checkpoint_every, checkpoint_dir)
    history: list[GenerationStats] = []
    resumed_from: int | None = None
    if directory is not None:
        found = _read_checkpoint(directory, algorithm)
        if found is not None:
            algorithm, history = found
            resumed_from = algorithm.stats().generation
    evaluate_fn = _evaluator(algorithm, evaluate, executor)
    last_saved = _generations(
        algorithm, evaluate_fn, generations, history, callbacks, directory, checkpoint_every, progress
    )
    if directory is not None and (last_saved != algorithm.stats().generation or resumed_from is None):
        _write_checkpoint(directory, algorithm, history)
    return RunResult(algorithm.repertoire(), tuple(history), algorithm, resumed_from)


def _check_run_args(
    algorithm: QDAlgorithm, generations: int | None, checkpoint_every: int, checkpoint_dir: str | Path | None
) -> tuple[int, Path | None]:
    """Validate :func:`run`'s arguments: the number of generations (default filled in) and the checkpoint folder."""
    if not isinstance(algorithm, QDAlgorithm):
        raise InputError(
            f"{type(algorithm).__name__} is not a QDAlgorithm (it needs ask, tell, repertoire, stats, save, load); "
            "see docs/extending/qd_algorithm.md"
        )
    if generations is None:
        generations = getattr(getattr(algorithm, "config", None), "generations", None)
        if generations is None:
            raise ConfigError(f"pass generations=...: {type(algorithm).__name__} has no config.generations default")
    check_int(generations, "generations", minimum=1)
    if not is_int(checkpoint_every) or checkpoint_every < 1:
        raise ConfigError(
            f"checkpoint_every must be an int >= 1 (generations between checkpoints), got {checkpoint_every!r}"
        )
    directory = Path(checkpoint_dir) if checkpoint_dir is not None else None
    if directory is not None and directory.exists() and not directory.is_dir():
        raise InputError(f"checkpoint_dir {directory} is a file; pass a folder path")
    return generations, directory


def _evaluator(algorithm: QDAlgorithm, evaluate: Evaluate | None, executor: Executor | Any | None) -> Evaluate:
    """``evaluate``, or the default evaluation on ``executor`` (passing both raises ConfigError)."""
    if evaluate is not None and executor is not None:
        raise ConfigError(
            "pass executor= or evaluate=, not both: run uses the executor only for its default evaluation; "
            "give it to your evaluate instead, e.g. functools.partial(evaluate_genomes, executor=...)"
        )
    from langqd.qd._evaluate import as_executor

    pool = as_executor(executor)  # a Dask Client becomes its executor; anything else is refused here
    return evaluate if evaluate is not None else default_evaluate(algorithm, pool)


def _generations(
    algorithm: QDAlgorithm,
    evaluate_fn: Evaluate,
    generations: int,
    history: list[GenerationStats],
    callbacks: Sequence[Callback],
    directory: Path | None,
    checkpoint_every: int,
    progress: bool,
) -> int:
    """Ask, evaluate, tell and report until ``generations``, appending to ``history``; the last generation saved."""
    start = algorithm.stats().generation
    last_saved = start
    with ProgressBar(total=generations, initial=min(start, generations), desc="qd", enabled=progress) as bar:
        for _ in range(start, generations):
            genomes = algorithm.ask()
            algorithm.tell(genomes, evaluate_fn(genomes))
            stats = algorithm.stats()
            history.append(stats)
            for callback in callbacks:
                callback(stats.generation, stats)
            bar.update(1, archive=stats.archive_size, novelty=_short(stats.mean_novelty))
            if directory is not None and stats.generation % checkpoint_every == 0:
                _write_checkpoint(directory, algorithm, history)
                last_saved = stats.generation
    return last_saved


def _short(value: float) -> Any:
    return "nan" if not math.isfinite(value) else f"{value:.1f}"
