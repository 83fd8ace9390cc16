"""Where the repertoire stage evaluates its genomes: in this process, or on a Dask cluster.

``[repertoire] executor = "local"`` (the default) rolls every generation out as one lockstep
batch in this process, the fastest path on one machine. ``executor = "dask"`` sends chunks of
each generation to Dask workers: an existing cluster (``scheduler = "tcp://host:8786"``) or a
``LocalCluster`` of ``workers = N`` processes started for the stage and stopped after it. The
episodes are deterministic and independent, so every choice gives the same repertoire; that
is why these fields are :attr:`~langqd.pipeline.StageConfig.RUNTIME_FIELDS`: a stage may be
resumed with another executor.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from typing import Any, Literal

from langqd.errors import ConfigError

__all__ = ["EXECUTOR_FIELDS", "ExecutorKind", "check_executor", "stage_executor"]

ExecutorKind = Literal["local", "dask"]
#: The stage fields that choose the executor (how the stage runs, never what it computes).
EXECUTOR_FIELDS: tuple[str, ...] = ("executor", "scheduler", "workers")
_ADDRESS_SCHEMES = ("tcp://", "tls://", "ucx://", "inproc://")
_INSTALL_HINT = "pip install 'langqd[distributed]' (dask[distributed])"
#: Seconds to wait for ``scheduler`` to answer before the stage gives up with a ConfigError.
CONNECT_TIMEOUT_S = 30.0


def check_executor(executor: ExecutorKind, scheduler: str | None, workers: int | None) -> None:
    """Raise ``ValueError`` (pydantic turns it into a message naming the field) for an inconsistent choice."""
    if executor == "local":
        given = [name for name, value in (("scheduler", scheduler), ("workers", workers)) if value is not None]
        if given:
            raise ValueError(
                f"{' and '.join(given)} only apply to executor = 'dask' (executor is 'local': one process); "
                "set executor = 'dask' or remove them"
            )
        return
    if (scheduler is None) == (workers is None):
        raise ValueError(
            "executor = 'dask' needs exactly one of scheduler = 'tcp://host:8786' (an existing cluster) "
            "or workers = N (a local cluster of N processes started for the stage)"
        )
    if scheduler is not None and not scheduler.startswith(_ADDRESS_SCHEMES):
        raise ValueError(
            f"scheduler must be a Dask address starting with {' or '.join(_ADDRESS_SCHEMES)}, got {scheduler!r}"
        )


@contextlib.contextmanager
def stage_executor(
    executor: ExecutorKind, scheduler: str | None, workers: int | None
) -> Iterator[Callable[[], Executor | None]]:
    """Yield a function that returns the stage's executor (None: local), started on first call, closed on exit.

    Starting lazily means a stage that is already complete never connects to (or starts) a
    cluster. Dask is imported only here, and only for ``executor = "dask"``.
    """
    stack = contextlib.ExitStack()
    holder: list[Executor | None] = []

    def get() -> Executor | None:
        if holder:
            return holder[0]
        if executor == "local":
            holder.append(None)
            return None
        try:
            distributed: Any = importlib.import_module("distributed")
        except ImportError as exc:
            raise ConfigError(f"[repertoire] executor = 'dask' needs dask.distributed: {_INSTALL_HINT}") from exc
        if scheduler is not None:
            try:
                client = stack.enter_context(distributed.Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"))
            except (OSError, TimeoutError) as exc:
                raise ConfigError(
                    f"cannot reach the Dask scheduler at {scheduler!r} ({exc}); start one (dask scheduler, "
                    "then dask worker ADDRESS on each machine) or use workers = N for a local cluster"
                ) from exc
        else:
            cluster = stack.enter_context(
                distributed.LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(distributed.Client(cluster))
        pool: Executor = client.get_executor()
        holder.append(pool)
        return pool

    with stack:
        yield get
