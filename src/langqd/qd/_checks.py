"""Conformance check for QD algorithms (the ``QDAlgorithm`` extension point)."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from langqd._core._types import FloatArray
from langqd.envs import MazeConfig, Rollouts
from langqd.errors import InputError, LangQDError
from langqd.qd._loop import default_evaluate
from langqd.qd._protocols import GenerationStats, QDAlgorithm
from langqd.qd._repertoire import Repertoire

__all__ = ["check_qd_algorithm"]


def _fail(message: str) -> InputError:
    return InputError(f"QDAlgorithm check failed: {message}")


def _expect_error(action: Callable[[], object], what: str) -> None:
    try:
        action()
    except (LangQDError, ValueError, RuntimeError):
        return
    raise _fail(f"{what} must raise (a langqd error, ValueError or RuntimeError) with a message saying what to do")


def _same_repertoire(a: Repertoire, b: Repertoire) -> bool:
    return (
        len(a) == len(b)
        and np.array_equal(a.genomes, b.genomes)
        and np.array_equal(a.poses, b.poses)
        and np.array_equal(a.generation, b.generation)
        and np.array_equal(a.novelty, b.novelty, equal_nan=True)
    )


def _same_stats(a: GenerationStats, b: GenerationStats) -> bool:
    return a.to_json() == b.to_json()  # NaN novelties compare equal this way


def _check_alternation(
    factory: Callable[[int], QDAlgorithm], first: QDAlgorithm, run_eval: Callable[[FloatArray], Rollouts]
) -> None:
    """Check 2: ``tell`` before any ``ask`` raises, and so does a second ``ask`` without ``tell``."""
    probe = factory(0)
    probe_genomes = probe.ask()
    probe_rollouts = run_eval(probe_genomes)
    _expect_error(lambda: first.tell(probe_genomes, probe_rollouts), "tell() before any ask()")
    _expect_error(probe.ask, "a second ask() without tell()")


def _check_shapes(
    first: QDAlgorithm, run_eval: Callable[[FloatArray], Rollouts], generations: int
) -> tuple[list[FloatArray], Repertoire]:
    """Check 3 over ``generations`` generations of ``first``: the genomes it asked, and its repertoire."""
    size: int | None = None
    asked: list[FloatArray] = []
    for g in range(1, generations + 1):
        genomes = first.ask()
        asked.append(np.array(genomes, copy=True))
        arr = np.asarray(genomes)
        if (
            arr.ndim != 2
            or arr.shape[0] < 1
            or not np.issubdtype(arr.dtype, np.floating)
            or not np.all(np.isfinite(arr))
        ):
            raise _fail(f"ask() must return a non-empty finite (n, G) float array, got {arr.dtype} {arr.shape}")
        if size is not None and arr.shape[1] != size:
            raise _fail(f"ask() changed the genome size from {size} to {arr.shape[1]}")
        size = int(arr.shape[1])
        first.tell(genomes, run_eval(genomes))
        stats = first.stats()
        if not isinstance(stats, GenerationStats):
            raise _fail(f"stats() must return a GenerationStats, got {type(stats).__name__}")
        if stats.generation != g:
            raise _fail(f"stats().generation is {stats.generation} after {g} tell() calls")
    rep = first.repertoire()
    if not isinstance(rep, Repertoire):
        raise _fail(f"repertoire() must return a langqd.qd.Repertoire, got {type(rep).__name__}")
    if len(rep) and rep.genome_size != size:
        raise _fail(f"the repertoire's genomes have {rep.genome_size} genes but ask() returns {size}")
    return asked, rep


def _check_repeatable(
    factory: Callable[[int], QDAlgorithm],
    asked: list[FloatArray],
    rep: Repertoire,
    run_eval: Callable[[FloatArray], Rollouts],
) -> None:
    """Check 4: a twin from the same seed asks the same genomes and ends with the same repertoire."""
    twin = factory(0)
    for previous in asked:
        genomes = twin.ask()
        if not np.array_equal(genomes, previous):
            raise _fail("two algorithms built with the same seed asked different genomes")
        twin.tell(genomes, run_eval(genomes))
    if not _same_repertoire(rep, twin.repertoire()):
        raise _fail("two algorithms built with the same seed ended with different repertoires")


def _check_round_trip(
    first: QDAlgorithm, rep: Repertoire, run_eval: Callable[[FloatArray], Rollouts], generations: int
) -> None:
    """Check 5: ``first`` saved and loaded continues exactly as the original (asks, repertoire, stats)."""
    with tempfile.TemporaryDirectory(prefix="langqd-check-") as tmp:
        folder = Path(tmp) / "state"
        first.save(folder)
        loaded = type(first).load(folder)
        if not isinstance(loaded, type(first)):
            raise _fail(f"load() returned a {type(loaded).__name__}, not a {type(first).__name__}")
        if not _same_stats(loaded.stats(), first.stats()):
            raise _fail("stats() differ after save() and load()")
        if not _same_repertoire(loaded.repertoire(), rep):
            raise _fail("the repertoire differs after save() and load()")
        for _ in range(generations):
            a, b = first.ask(), loaded.ask()
            if not np.array_equal(a, b):
                raise _fail("after save() and load() the algorithm asks other genomes than the original")
            rollouts = run_eval(a)
            first.tell(a, rollouts)
            loaded.tell(b, rollouts)
        if not _same_repertoire(first.repertoire(), loaded.repertoire()) or not _same_stats(
            first.stats(), loaded.stats()
        ):
            raise _fail("after save() and load() the algorithm's repertoire or stats diverge from the original")


def check_qd_algorithm(
    factory: Callable[[int], QDAlgorithm],
    *,
    evaluate: Callable[[FloatArray], Rollouts] | None = None,
    generations: int = 3,
    steps: int = 20,
) -> None:
    """Check that ``factory(seed)`` builds a conforming :class:`QDAlgorithm`; raise :class:`InputError` if not.

    ``factory`` takes a seed and returns a fresh algorithm (keep its populations small: the
    check runs about ``4 * generations`` generations). ``evaluate`` defaults to
    :func:`langqd.qd.evaluate_genomes` with the algorithm's ``config.layer_sizes`` on the
    paper maze cut to ``steps`` steps. Checked:

    1. it is a :class:`QDAlgorithm` (ask, tell, repertoire, stats, save, load);
    2. alternation: ``tell`` before any ``ask`` raises, and so does a second ``ask`` without ``tell``;
    3. shapes: ``ask`` returns a non-empty finite (n, G) float array with the same G each time;
       ``stats()`` is a :class:`GenerationStats` whose ``generation`` counts the ``tell`` calls;
       ``repertoire()`` is a :class:`langqd.qd.Repertoire` with genomes of G genes;
    4. seed repeatability: two algorithms from the same seed ask the same genomes and end
       with the same repertoire;
    5. save/load round trip: an algorithm saved and loaded after a few generations continues
       exactly as the original (same asks, same repertoire, same stats).
    """
    if generations < 1:
        raise InputError(f"generations must be >= 1, got {generations}")
    first = factory(0)
    if not isinstance(first, QDAlgorithm):
        raise _fail(f"{type(first).__name__} lacks some of ask, tell, repertoire, stats, save, load")
    run_eval = evaluate if evaluate is not None else default_evaluate(first, maze=MazeConfig(episode_steps=steps))
    _check_alternation(factory, first, run_eval)
    asked, rep = _check_shapes(first, run_eval, generations)
    _check_repeatable(factory, asked, rep, run_eval)
    _check_round_trip(first, rep, run_eval, generations)
