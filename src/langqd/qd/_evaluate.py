"""Evaluating genomes: one lockstep batched rollout, optionally split over an executor's workers."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import Executor, Future
from typing import Any

import numpy as np

from langqd._core._progress import ProgressBar
from langqd._core._types import FloatArray
from langqd._core._validate import is_int
from langqd.envs import BatchSimulator, MazeConfig, MazeLayout, Rollouts, rollout
from langqd.errors import ConfigError, InputError
from langqd.qd._mlp_policy import DEFAULT_LAYER_SIZES, MLPPolicy, genome_size

__all__ = ["as_executor", "evaluate_genomes"]

_Chunk = tuple[np.ndarray, np.ndarray, np.ndarray, str]


def _evaluate_chunk(
    genomes: np.ndarray,
    layer_sizes: tuple[int, ...],
    round_actions: bool,
    layout: MazeLayout | None,
    config: MazeConfig | None,
) -> _Chunk:
    """Roll out one chunk of genomes (runs in a worker; returns plain arrays, cheap to send back)."""
    policy = MLPPolicy(genomes, layer_sizes, round_actions)
    out = rollout(policy, BatchSimulator(layout, config, n=len(genomes)))
    return out.observations, out.actions, out.poses, out.layout_name


def _is_dask_client(obj: Any) -> bool:
    """Whether ``obj`` is a ``dask.distributed.Client``, told without importing dask (an optional extra)."""
    return any(cls.__name__ == "Client" and cls.__module__.split(".")[0] == "distributed" for cls in type(obj).__mro__)


def as_executor(executor: Any) -> Executor | None:
    """``executor`` as a :class:`concurrent.futures.Executor`: a Dask ``Client`` becomes ``client.get_executor()``.

    None stays None (the one-process path); any other object raises :class:`ConfigError`. Dask
    is recognised by the client's class, so langqd never imports it unless the caller did.
    """
    if executor is None or isinstance(executor, Executor):
        return executor
    if _is_dask_client(executor):
        converted = executor.get_executor()
        if isinstance(converted, Executor):
            return converted
    raise ConfigError(
        f"executor must be a concurrent.futures.Executor (e.g. ProcessPoolExecutor) or a "
        f"dask.distributed.Client, got {type(executor).__name__}"
    )


def _executor_workers(executor: Any) -> int:
    """Best guess of an executor's parallelism (process/thread pools, Dask's ClientExecutor), else CPUs."""
    workers = getattr(executor, "_max_workers", None)
    if isinstance(workers, int) and workers > 0:
        return workers
    client = getattr(executor, "_client", None)
    if client is not None and hasattr(client, "nthreads"):
        try:
            total = sum(int(v) for v in client.nthreads().values())
        except Exception:  # a client that cannot answer falls back to the CPU count
            total = 0
        if total > 0:
            return total
    return os.cpu_count() or 1


def evaluate_genomes(
    genomes: FloatArray,
    *,
    layer_sizes: Sequence[int] = DEFAULT_LAYER_SIZES,
    round_actions: bool = True,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    executor: Executor | Any | None = None,
    chunk_size: int | None = None,
    progress: bool = False,
) -> Rollouts:
    """Roll out every genome's :class:`MLPPolicy` for one episode and return the (N, T, ...) rollouts.

    Without ``executor`` all N robots run in one lockstep :class:`BatchSimulator` (the fast
    path on one machine: the whole population is a handful of NumPy operations per step).
    With an ``executor`` (any :class:`concurrent.futures.Executor`, e.g. a ``ProcessPoolExecutor``,
    or a ``dask.distributed.Client``, used through ``client.get_executor()``) the genomes are cut into chunks of
    ``chunk_size`` (default ``ceil(N / (2 * workers))``), each chunk is one batched rollout in
    a worker, and the results are concatenated in input order. The maze is deterministic and
    every robot evolves independently, so both paths give identical arrays.

    ``layout`` and ``config`` default to the paper's maze and settings (with an executor they
    are sent to the workers, so they must pickle, as langqd's do); ``chunk_size`` only matters
    with an executor; ``progress`` shows a bar (steps locally, chunks with an executor).
    """
    arr, sizes = _check_genomes(genomes, layer_sizes)
    n = int(arr.shape[0])
    executor = as_executor(executor)
    if executor is None:
        policy = MLPPolicy(arr, sizes, round_actions)
        return rollout(policy, BatchSimulator(layout, config, n=n), progress=progress)
    size = _chunk_size(chunk_size, n, executor)
    chunks = [arr[i : i + size] for i in range(0, n, size)]
    return _evaluate_chunks(executor, chunks, sizes, bool(round_actions), layout, config, progress)


def _check_genomes(genomes: FloatArray, layer_sizes: Sequence[int]) -> tuple[np.ndarray, tuple[int, ...]]:
    """``genomes`` as a float64 (N, G) array checked against ``layer_sizes``, and the sizes as a tuple of ints."""
    arr = np.asarray(genomes, dtype=np.float64)
    sizes = tuple(int(s) for s in layer_sizes)
    g = genome_size(sizes)
    if arr.ndim != 2 or arr.shape[1] != g or arr.shape[0] < 1:
        raise InputError(
            f"genomes must be a non-empty (N, {g}) array for layer_sizes {sizes}, got shape {np.shape(genomes)}"
        )
    return arr, sizes


def _chunk_size(chunk_size: int | None, n: int, executor: Executor) -> int:
    """Genomes per task: ``chunk_size``, or by default two tasks per worker of ``executor``."""
    if chunk_size is None:
        return max(1, math.ceil(n / (2 * _executor_workers(executor))))
    if not is_int(chunk_size, numpy=True) or chunk_size < 1:
        raise ConfigError(f"chunk_size must be a positive int (genomes per task), got {chunk_size!r}")
    return int(chunk_size)


def _evaluate_chunks(
    executor: Executor,
    chunks: list[np.ndarray],
    sizes: tuple[int, ...],
    round_actions: bool,
    layout: MazeLayout | None,
    config: MazeConfig | None,
    progress: bool,
) -> Rollouts:
    """One task per chunk on ``executor``, the rollouts concatenated in input order (all cancelled on a failure)."""
    futures: list[Future[_Chunk]] = [
        executor.submit(_evaluate_chunk, chunk, sizes, round_actions, layout, config) for chunk in chunks
    ]
    results: list[_Chunk] = []
    try:
        with ProgressBar(total=len(futures), desc="evaluate", enabled=progress) as bar:
            for future in futures:
                results.append(future.result())
                bar.update()
    except BaseException:
        for future in futures:  # do not leave the other chunks running after a failure
            future.cancel()
        raise
    return Rollouts(
        np.concatenate([r[0] for r in results]),
        np.concatenate([r[1] for r in results]),
        np.concatenate([r[2] for r in results]),
        results[0][3],
    )
