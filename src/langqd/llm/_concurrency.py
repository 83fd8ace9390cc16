"""Run many completion requests concurrently, results in input order.

Backends with an ``acomplete`` coroutine run as up to ``concurrency`` coroutines on one event
loop (the HTTP backends then share one ``httpx.AsyncClient``); other backends run in a
thread pool of ``concurrency`` threads. Either way each request's outcome, a
:class:`~langqd.llm.Completion` or the :class:`~langqd.llm.LLMError` it raised, lands at its
input index.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import inspect
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from langqd._core._progress import ProgressBar
from langqd._core._validate import check_int
from langqd.errors import InputError
from langqd.llm._protocols import LLMBackend
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm.errors import LLMError

__all__ = ["complete_many"]

Result = Completion | LLMError
OnResult = Callable[[int, Result], None]


def _async_method(backend: object, name: str) -> Callable[..., Any] | None:
    method = getattr(backend, name, None)
    return method if method is not None and inspect.iscoroutinefunction(method) else None


def _checked_requests(
    backend: LLMBackend, requests: Iterable[CompletionRequest], concurrency: int
) -> list[CompletionRequest]:
    """The requests as a list; :class:`InputError` for a bad concurrency, backend or request."""
    check_int(concurrency, "concurrency", minimum=1)
    if not isinstance(backend, LLMBackend):
        raise InputError(
            f"backend must be an LLMBackend (a `name` property and a `complete(request)` method), "
            f"got {type(backend).__name__}"
        )
    items = list(requests)
    for i, request in enumerate(items):
        if not isinstance(request, CompletionRequest):
            raise InputError(f"requests[{i}] is a {type(request).__name__}, not a langqd.llm.CompletionRequest")
    return items


def _dispatch(backend: LLMBackend, items: list[CompletionRequest], workers: int, record: OnResult) -> None:
    """Run the requests, calling ``record`` as each finishes.

    On an event loop for a backend with ``acomplete`` (in a helper thread when a loop is
    already running), otherwise in a thread pool.
    """
    if _async_method(backend, "acomplete") is not None:
        coroutine = _run_async(backend, items, workers, record)
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            asyncio.run(coroutine)
        else:  # already inside an event loop: run ours in a helper thread
            with cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="langqd-llm-loop") as pool:
                pool.submit(asyncio.run, coroutine).result()
    else:
        _run_threads(backend, items, workers, record)


def complete_many(
    backend: LLMBackend,
    requests: Iterable[CompletionRequest],
    *,
    concurrency: int = 16,
    progress: bool = True,
    on_result: OnResult | None = None,
    desc: str = "LLM requests",
) -> list[Completion | LLMError]:
    """Complete every request with ``backend``, at most ``concurrency`` at a time.

    Returns one entry per request, in input order: its :class:`~langqd.llm.Completion`, or the
    :class:`~langqd.llm.LLMError` it raised after the backend's retries (a failed request
    never stops the others). Uses ``backend.acomplete`` on an event loop when the backend has
    that coroutine (awaiting ``backend.aclose()``, if defined, before the loop ends), otherwise
    ``backend.complete`` in a thread pool. Works inside a running event loop (e.g. Jupyter)
    by running its own loop in a helper thread.

    ``on_result(index, result)`` is called as each request finishes (in completion order,
    one call at a time, never concurrently), e.g. to append to a log. ``progress`` shows a
    tqdm bar. An exception that is not an ``LLMError`` (a bug in the backend or raised by
    ``on_result``) cancels the requests not yet started and propagates.
    """
    items = _checked_requests(backend, requests, concurrency)
    results: list[Result | None] = [None] * len(items)
    if not items:
        return []
    with ProgressBar(total=len(items), desc=desc, enabled=progress) as bar:

        def record(index: int, result: Result) -> None:
            results[index] = result
            bar.update()
            if on_result is not None:
                on_result(index, result)

        _dispatch(backend, items, min(concurrency, len(items)), record)
    out: list[Completion | LLMError] = []
    for result in results:
        assert result is not None  # every index was recorded
        out.append(result)
    return out


async def _run_async(
    backend: LLMBackend,
    items: list[CompletionRequest],
    workers: int,
    record: Callable[[int, Result], None],
) -> None:
    acomplete = _async_method(backend, "acomplete")
    assert acomplete is not None
    pending: Iterator[tuple[int, CompletionRequest]] = iter(enumerate(items))

    async def worker() -> None:
        for index, request in pending:  # one shared iterator: each request is taken exactly once
            try:
                result: Result = await acomplete(request)
            except LLMError as error:
                result = error
            record(index, result)

    tasks = [asyncio.ensure_future(worker()) for _ in range(workers)]
    try:
        await asyncio.gather(*tasks)
    except BaseException:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        raise
    finally:
        aclose = _async_method(backend, "aclose")
        if aclose is not None:
            await aclose()


def _run_threads(
    backend: LLMBackend,
    items: list[CompletionRequest],
    workers: int,
    record: Callable[[int, Result], None],
) -> None:
    def call(request: CompletionRequest) -> Result:
        try:
            return backend.complete(request)
        except LLMError as error:
            return error

    pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="langqd-llm")
    try:
        futures = {pool.submit(call, request): index for index, request in enumerate(items)}
        for future in cf.as_completed(futures):
            record(futures[future], future.result())
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    else:
        pool.shutdown(wait=True)
