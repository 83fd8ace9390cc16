"""Describer jobs as OpenAI Batch API files: export the requests, import the results into the log.

:func:`export_batch` writes the requests a job still needs (the same requests, styles and
seeds :func:`~langqd.llm.describe` would send) as a Batch API input file: one JSON line
per request with ``custom_id``, ``method`` (``"POST"``), ``url``
(``"/v1/chat/completions"``) and ``body`` (the chat completion payload). Upload it to the
OpenAI Batch API, or run it locally with ``vllm run-batch -i requests.jsonl -o
results.jsonl --model ...``. :func:`import_batch` reads the output file back (lines with
``custom_id``, ``response.status_code``, ``response.body`` or ``error``), validates each
answer and appends it to the job's results log, exactly as :func:`describe` would have:
the log stays the single source of truth, and a later ``describe`` or ``export_batch``
continues from it.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from langqd._core._io import atomic_write_text
from langqd._core._jsonl import read_jsonl
from langqd._core._validate import is_int
from langqd.annotate import Annotation
from langqd.envs import SemanticLayout, layout_or_paper
from langqd.errors import ConfigError, FormatError
from langqd.llm._describe_job import (
    _open_job,
    _pending,
    _plans,
    _record_completion,
    _record_failure,
    _result,
    _settled,
    _Task,
    _task,
)
from langqd.llm._describe_records import DescribeConfig, DescribeResult
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm.errors import (
    LLMBadRequest,
    LLMError,
    LLMRateLimited,
    LLMResponseError,
    LLMServerError,
    LLMTruncated,
)
from langqd.llm.validation import Validator

__all__ = ["BATCH_URL", "BatchExport", "batch_body", "export_batch", "import_batch"]

#: The endpoint every exported line targets (OpenAI Batch API and ``vllm run-batch``).
BATCH_URL = "/v1/chat/completions"
_CUSTOM_ID = re.compile(r"^langqd-(\d+)-r(\d+)-([0-9a-f]{16})$")


@dataclass(frozen=True, slots=True)
class BatchExport:
    """What :func:`export_batch` wrote: ``n_requests`` lines at ``path``; ``n_settled`` trajectories were done."""

    path: Path
    n_requests: int
    n_settled: int


def _custom_id(task: _Task) -> str:
    return f"langqd-{task.plan.index}-r{task.round}-{task.request.hash()[:16]}"


def batch_body(
    request: CompletionRequest,
    model: str,
    *,
    max_tokens_field: Literal["max_tokens", "max_completion_tokens"] = "max_tokens",
) -> dict[str, Any]:
    """The chat-completions body of ``request`` for ``model`` (never ``request.context``)."""
    body: dict[str, Any] = {
        "model": model,
        "messages": [m.to_json() for m in request.messages],
        "temperature": request.temperature,
        max_tokens_field: request.max_tokens,
    }
    if request.seed is not None:
        body["seed"] = request.seed
    if request.response_schema is not None:
        body["response_format"] = {
            "type": "json_schema",
            "json_schema": {"name": "response", "schema": dict(request.response_schema), "strict": True},
        }
    return body


def export_batch(
    annotations: Iterable[Annotation],
    path: str | os.PathLike[str],
    *,
    log_path: str | os.PathLike[str],
    model: str,
    config: DescribeConfig | None = None,
    seed: int | np.random.Generator | None = None,
    layout: SemanticLayout | None = None,
    retry_failed: bool = False,
    max_tokens_field: Literal["max_tokens", "max_completion_tokens"] = "max_tokens",
) -> BatchExport:
    """Write the requests the job at ``log_path`` still needs as a Batch API input file at ``path``.

    The job is the one :func:`~langqd.llm.describe` would run with the same arguments (a
    new log gets its header, and so its seed, now). Settled trajectories are skipped;
    invalid descriptions with re-asks left are exported as re-asks; failures only with
    ``retry_failed``. The file is written atomically; no API key goes into it.
    """
    if not isinstance(model, str) or not model.strip():
        raise ConfigError(f"model must be a non-empty model name, got {model!r}")
    config = config if config is not None else DescribeConfig()
    layout = layout_or_paper(layout)
    job = _open_job(log_path, config, seed, layout)
    try:
        plans = _plans(job, annotations)
        tasks = [_task(job, todo) for todo in _pending(job, plans, retry_failed=retry_failed)]
        lines = [
            json.dumps(
                {
                    "custom_id": _custom_id(task),
                    "method": "POST",
                    "url": BATCH_URL,
                    "body": batch_body(task.request, model, max_tokens_field=max_tokens_field),
                },
                sort_keys=True,
                separators=(",", ":"),
                ensure_ascii=False,
            )
            for task in tasks
        ]
        target = atomic_write_text(path, "".join(line + "\n" for line in lines))
        return BatchExport(target, len(lines), _settled(job, plans))
    finally:
        job.close()


def _status_error(status: int, message: str) -> LLMError:
    if status == 429:
        return LLMRateLimited(message, status=status)
    if status >= 500 or status in (408, 409):
        return LLMServerError(message, status=status)
    return LLMBadRequest(message, status=status)


def _parse_line(record: Mapping[str, Any], source: Path) -> tuple[str, Completion | LLMError]:
    custom_id = record.get("custom_id")
    if not isinstance(custom_id, str):
        raise FormatError(f"{source}: a line lacks 'custom_id'; is this a Batch API output file?")
    error = record.get("error")
    response = record.get("response")
    if error:
        detail = error.get("message", error) if isinstance(error, Mapping) else error
        return custom_id, LLMResponseError(f"batch request {custom_id} failed: {detail}")
    if not isinstance(response, Mapping):
        return custom_id, LLMResponseError(f"batch request {custom_id} has neither 'response' nor 'error'")
    status = response.get("status_code", 200)
    body = response.get("body")
    if not isinstance(status, int) or status != 200:
        message = body.get("error", body) if isinstance(body, Mapping) else body
        return custom_id, _status_error(int(status) if isinstance(status, int) else 0, f"HTTP {status}: {message}")
    try:
        assert isinstance(body, Mapping)
        choice = body["choices"][0]
        content = choice["message"]["content"]
        if not isinstance(content, str):
            raise TypeError("content is not a string")
    except (AssertionError, KeyError, IndexError, TypeError) as exc:
        return custom_id, LLMResponseError(f"batch request {custom_id}: no choices[0].message.content ({exc!r})")
    finish = choice.get("finish_reason") or "stop"
    if finish == "length":
        return custom_id, LLMTruncated(f"batch request {custom_id} stopped at max_tokens; export with a larger one")
    usage = body.get("usage")
    counts = {k: v for k, v in usage.items() if is_int(v) and v >= 0} if isinstance(usage, Mapping) else None
    model = body.get("model")
    return custom_id, Completion(
        text=content,
        model=model if isinstance(model, str) and model else "unknown",
        finish_reason=str(finish),
        usage=counts or None,
    )


def import_batch(
    results_path: str | os.PathLike[str],
    annotations: Iterable[Annotation],
    *,
    log_path: str | os.PathLike[str],
    config: DescribeConfig | None = None,
    seed: int | np.random.Generator | None = None,
    layout: SemanticLayout | None = None,
    backend: str = "openai-batch",
) -> DescribeResult:
    """Append the answers of a Batch API output file to the job's results log; return the job's result.

    ``annotations``, ``config``, ``seed`` and ``layout`` must be those of the export (the
    requests are rebuilt and matched by ``custom_id``, which carries the trajectory index,
    the round and a prefix of the request hash: a result of another job raises
    :class:`~langqd.errors.FormatError`). Answers for trajectories already settled in the
    log are skipped, so importing twice changes nothing. ``backend`` is recorded as the
    descriptions' backend name. Failed lines become failure records (retry them with
    ``export_batch(..., retry_failed=True)`` or ``describe(..., retry_failed=True)``).
    """
    started = time.perf_counter()
    source = Path(results_path)
    if not source.is_file():
        raise FormatError(f"batch results file not found: {source}")
    config = config if config is not None else DescribeConfig()
    layout = layout_or_paper(layout)
    job = _open_job(log_path, config, seed, layout)
    try:
        job.validator = Validator(layout)
        plans = _plans(job, annotations)
        stats: dict[str, Any] = {"from_log": _settled(job, plans), "requests": 0, "reasked": 0}
        tasks = {_custom_id(t): t for t in (_task(job, todo) for todo in _pending(job, plans, retry_failed=True))}
        known = {p.index for p in plans}
        for record in read_jsonl(source, what="batch results file"):
            custom_id, outcome = _parse_line(record, source)
            task = tasks.pop(custom_id, None)
            if task is None:
                match = _CUSTOM_ID.match(custom_id)
                if match is None or int(match.group(1)) not in known:
                    raise FormatError(
                        f"{source}: custom_id {custom_id!r} is not a request of this job; pass the annotations, "
                        "config, seed and log_path used for export_batch"
                    )
                index = int(match.group(1))
                state = job.states.get(index)
                if state is not None and state.failure is None and state.round >= int(match.group(2)):
                    continue  # already imported (or described since): repeat nothing
                raise FormatError(
                    f"{source}: custom_id {custom_id!r} does not match the request this job would send for "
                    f"trajectory {index}; the results belong to another export (other settings or seed)"
                )
            stats["requests"] += 1
            if isinstance(outcome, LLMError):
                _record_failure(job, task, outcome, task.attempts_before + 1)
            else:
                _record_completion(job, task, backend, outcome)
        return _result(job, plans, stats, started)
    finally:
        job.close()
