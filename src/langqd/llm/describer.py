"""Describer jobs: one description per annotation and style, resumable, and their records.

* :func:`describe` (:class:`DescribeConfig`) -> :class:`DescribeResult`: the jobs over an
  append-only results log, each :class:`Description` validated, each failure a
  :class:`DescribeFailure`, counted in :class:`DescribeStats`; :func:`read_descriptions` reads a
  log back; :data:`MAX_TOKENS_CAP` bounds the retry of a truncated answer.
* :func:`export_batch` -> :class:`BatchExport`, :func:`import_batch`: the same jobs as OpenAI
  Batch API / ``vllm run-batch`` files.
* :func:`paraphrase` -> :class:`ParaphraseResult` (one :class:`ParaphraseRecord` per text): an
  optional LLM rewording pass, accepted only when it keeps the places in order.

:func:`describe`, :class:`DescribeConfig`, :class:`Description`, :func:`read_descriptions`,
:func:`export_batch`, :func:`import_batch` and :func:`paraphrase` are also in :mod:`langqd.llm`.

How a job runs: :func:`describe` draws a style per trajectory from a seeded generator, builds the request
with :func:`~langqd.llm.build_request`, sends the requests concurrently through
:func:`~langqd.llm.complete_many`, validates each answer (:class:`~langqd.llm.Validator`)
and appends one line per outcome to a JSON Lines **results log**, the job's source of
truth. A job killed at any point (even ``kill -9``) and started again with the same
arguments skips every trajectory already in the log, sends nothing twice that was
logged, and ends with the same descriptions as an uninterrupted run. Failures are logged
as failures; ``retry_failed=True`` tries them again (the ``describe`` stage does on every
``--resume``).

What is asked again within one call: a request failing with a transient error (429, 5xx,
timeouts, dropped connections, a cut HTTP 200 body) gets ``DescribeConfig.max_attempts``
attempts in all, the backend's own retries included; a completion cut at the token limit
(:class:`~langqd.llm.LLMTruncated`) is asked again once with twice the ``max_tokens``
(at most :data:`MAX_TOKENS_CAP`). Anything else (bad requests, auth, quota, a refusal) is
logged as a failure at once.

Log lines (``"type"``): one ``"header"`` (format, version, the job's base seed, styles,
weights, layout), then ``"description"`` and ``"failure"`` records, each with the
trajectory index and the round (0 for the first ask, ``k`` for the ``k``-th re-ask of an
invalid description).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from langqd._core._jsonl import read_jsonl
from langqd._core._progress import ProgressBar
from langqd.annotate import Annotation
from langqd.envs import SemanticLayout, layout_or_paper
from langqd.errors import ConfigError, FormatError
from langqd.llm._batch import BatchExport, export_batch, import_batch
from langqd.llm._cache import CachedBackend, ResponseCache
from langqd.llm._concurrency import complete_many
from langqd.llm._describe_job import (
    DESCRIPTIONS_FORMAT,
    _apply,
    _Job,
    _open_job,
    _pending,
    _plans,
    _record_completion,
    _record_failure,
    _result,
    _settled,
    _State,
    _Task,
    _task,
    _Todo,
    _todo,
)
from langqd.llm._describe_records import (
    MAX_TOKENS_CAP,
    DescribeConfig,
    DescribeFailure,
    DescribeResult,
    DescribeStats,
    Description,
)
from langqd.llm._paraphrase import ParaphraseRecord, ParaphraseResult, paraphrase
from langqd.llm._protocols import LLMBackend
from langqd.llm._records import Completion
from langqd.llm.errors import LLMError, LLMTruncated
from langqd.llm.validation import Validator

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # Describing
    "describe",
    "DescribeConfig",
    "DescribeResult",
    "Description",
    "DescribeFailure",
    "DescribeStats",
    "MAX_TOKENS_CAP",
    "read_descriptions",
    # Batch files
    "export_batch",
    "import_batch",
    "BatchExport",
    # Paraphrasing
    "paraphrase",
    "ParaphraseResult",
    "ParaphraseRecord",
]

_CHUNK = 4096


def _response_cache(
    cache: ResponseCache | str | os.PathLike[str] | None, config: DescribeConfig
) -> ResponseCache | None:
    """The response cache of ``cache`` (opened when it is a path); :class:`ConfigError` for anything else."""
    response_cache = ResponseCache(cache, fsync=config.durability) if isinstance(cache, (str, os.PathLike)) else cache
    if response_cache is not None and not isinstance(response_cache, ResponseCache):
        raise ConfigError(f"cache must be a ResponseCache, a path or None, got {type(cache).__name__}")
    return response_cache


def _on_failure(
    job: _Job,
    task: _Task,
    result: LLMError,
    config: DescribeConfig,
    used: dict[tuple[int, int, int], int],
    stats: dict[str, Any],
    later: list[_Todo],
) -> None:
    """A failed request: send it again while the attempt budget lasts (wider when truncated), else log a failure."""
    limit = task.request.max_tokens
    key = (task.plan.index, task.round, limit)
    spent = max(1, result.attempts)
    used[key] = used.get(key, 0) + spent
    attempts = task.attempts_before + result.attempts
    wider = min(2 * limit, MAX_TOKENS_CAP)
    # send again only if another call as long as this one fits in the budget
    fits = used[key] + spent <= config.max_attempts
    if result.retryable and not result.out_of_time and fits:
        later.append(replace(task.todo, attempts_before=attempts))
    elif isinstance(result, LLMTruncated) and task.todo.max_tokens is None and wider > limit:
        stats["widened"] += 1
        later.append(replace(task.todo, attempts_before=attempts, max_tokens=wider))
    else:
        note = ""
        if task.todo.max_tokens is not None:
            note = f" (asked again with max_tokens={limit} after {config.max_tokens})"
        _record_failure(job, task, result, attempts, note)


def _send_round(
    job: _Job,
    todos: Sequence[_Todo],
    runner: LLMBackend,
    name: str,
    config: DescribeConfig,
    used: dict[tuple[int, int, int], int],
    stats: dict[str, Any],
    progress: bool,
) -> list[_Todo]:
    """Send one round of requests, chunk by chunk, and record the answers; return what to send again."""
    later: list[_Todo] = []
    stats["requests"] += len(todos)
    with ProgressBar(total=len(todos), desc="describing", enabled=progress) as bar:
        for start in range(0, len(todos), _CHUNK):  # bounded memory: requests are built per chunk
            chunk = [_task(job, todo) for todo in todos[start : start + _CHUNK]]

            def on_result(k: int, result: Completion | LLMError, chunk: list[_Task] = chunk) -> None:
                task = chunk[k]
                bar.update()
                if isinstance(result, LLMError):
                    _on_failure(job, task, result, config, used, stats, later)
                    return
                desc = _record_completion(job, task, name, result)
                if not desc.valid and task.round < config.reask_invalid:
                    stats["reasked"] += 1
                    later.append(_todo(task.plan, task.round + 1, job.states[task.plan.index]))

            complete_many(
                runner,
                [t.request for t in chunk],
                concurrency=config.concurrency,
                progress=False,
                on_result=on_result,
            )
    return later


def describe(
    annotations: Iterable[Annotation],
    backend: LLMBackend,
    *,
    log_path: str | os.PathLike[str],
    config: DescribeConfig | None = None,
    seed: int | np.random.Generator | None = None,
    layout: SemanticLayout | None = None,
    cache: ResponseCache | str | os.PathLike[str] | None = None,
    retry_failed: bool = False,
    progress: bool = True,
) -> DescribeResult:
    """Describe every annotation with ``backend``; resumable, with the results log at ``log_path``.

    Each trajectory gets a style drawn from ``config.styles`` / ``style_weights`` and a
    request seed, both from a generator seeded by ``(seed, trajectory_index)``, so they do
    not depend on the order, the batch or the resumption. ``seed=None`` resumes an
    existing log with its own seed (a new log then gets a fresh one). Answers are
    validated against their annotation with the names of ``layout`` (default: the paper
    maze); invalid ones are re-asked ``config.reask_invalid`` times, then kept marked
    invalid (or left out of the result with ``config.drop_invalid``). A request failing
    with a transient :class:`~langqd.llm.LLMError` gets ``config.max_attempts`` attempts in
    all; a truncated one is asked again once with twice the ``max_tokens`` (at most
    :data:`MAX_TOKENS_CAP`). What still fails is logged as a failure (``result.failures``);
    a later call with ``retry_failed=True`` asks again for them, each with a fresh budget.

    ``cache`` (a :class:`ResponseCache` or a path) answers requests sent before, by this
    or another job, without calling the backend. Returns the descriptions in
    trajectory-index order, the failures and the :class:`DescribeStats`.
    """
    started = time.perf_counter()
    config = config if config is not None else DescribeConfig()
    if not isinstance(config, DescribeConfig):
        raise ConfigError(f"config must be a DescribeConfig, got {type(config).__name__}")
    layout = layout_or_paper(layout)
    owned_cache = isinstance(cache, (str, os.PathLike))
    response_cache = _response_cache(cache, config)
    runner: LLMBackend = CachedBackend(backend, response_cache) if response_cache is not None else backend
    hits_before = response_cache.hits if response_cache is not None else 0
    job = _open_job(log_path, config, seed, layout)
    try:
        job.validator = Validator(layout)
        plans = _plans(job, annotations)
        stats: dict[str, Any] = {"from_log": _settled(job, plans), "requests": 0, "reasked": 0, "widened": 0}
        todos = _pending(job, plans, retry_failed=retry_failed)
        name = backend.name
        used: dict[tuple[int, int, int], int] = {}  # attempts made per request (trajectory, round, max_tokens)
        while todos:
            later = _send_round(job, todos, runner, name, config, used, stats, progress)
            todos = sorted(later, key=lambda t: (t.plan.index, t.round))
        if response_cache is not None:
            stats["cache_hits"] = response_cache.hits - hits_before
        return _result(job, plans, stats, started)
    finally:
        job.close()
        if owned_cache and response_cache is not None:
            response_cache.close()


def read_descriptions(log_path: str | os.PathLike[str], *, drop_invalid: bool = False) -> list[Description]:
    """The final description of every trajectory in a results log, in trajectory-index order.

    Failed trajectories are absent; ``drop_invalid`` also leaves out descriptions the
    validator rejected. The log is only read (a running job may keep writing it).
    """
    records = read_jsonl(log_path, what="describer log")
    if not records or records[0].get("format") != DESCRIPTIONS_FORMAT:
        raise FormatError(f"{log_path} is not a langqd describer log")
    states: dict[int, _State] = {}
    for record in records[1:]:
        _apply(states, record)
    out = [s.description for _, s in sorted(states.items()) if s.description is not None and s.failure is None]
    return [d for d in out if d is not None and (d.valid or not drop_invalid)]
