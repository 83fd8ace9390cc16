"""Conformance check for LLM backends (the ``LLMBackend`` extension point)."""

from __future__ import annotations

import asyncio
import inspect
from typing import Any, cast

from langqd.errors import InputError
from langqd.llm._protocols import LLMBackend
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm.errors import LLMError
from langqd.llm.prompts import describe_request

__all__ = ["check_backend"]


def _fail(message: str) -> InputError:
    return InputError(f"LLMBackend check failed: {message}")


def _check_completion(result: object, what: str) -> Completion:
    if not isinstance(result, Completion):
        raise _fail(f"{what} must return a langqd.llm.Completion, got {type(result).__name__}")
    if not isinstance(result.text, str):
        raise _fail(f"{what} returned a Completion whose text is a {type(result.text).__name__}, not a str")
    return result


def _call(backend: LLMBackend, request: CompletionRequest, what: str) -> Completion:
    try:
        result = backend.complete(request)
    except LLMError as error:
        raise _fail(f"{what} raised {type(error).__name__}: {error}") from error
    except Exception as error:
        raise _fail(f"{what} raised {type(error).__name__}, which is not an LLMError subclass: {error}") from error
    return _check_completion(result, what)


async def _acall(backend: Any, request: CompletionRequest) -> Completion:
    try:
        return cast(Completion, await backend.acomplete(request))
    finally:
        aclose = getattr(backend, "aclose", None)
        if aclose is not None and inspect.iscoroutinefunction(aclose):
            await aclose()


def check_backend(
    backend: LLMBackend,
    *,
    request: CompletionRequest | None = None,
    deterministic: bool = True,
    probe_invalid: bool = True,
) -> None:
    """Check that ``backend`` follows the :class:`~langqd.llm.LLMBackend` contract; raise ``InputError`` if not.

    ``request`` is what to complete (default: :func:`~langqd.llm.prompts.describe_request`, a describer's
    temperature-0 request for one small annotation, so that backends which read the path, or
    the ``context``, pass as they would in a ``describe`` job). Checked:

    1. it is an ``LLMBackend`` and ``name`` is a non-empty ``str``;
    2. ``complete(request)`` returns a :class:`~langqd.llm.Completion` whose ``text`` is a
       ``str`` (raising any error, even an ``LLMError``, fails the check);
    3. with ``probe_invalid``: ``complete`` of something that is not a ``CompletionRequest``
       raises an :class:`~langqd.llm.LLMError` subclass (``LLMBadRequest``), not another
       exception, and does not return;
    4. with ``deterministic`` (turn it off for sampling backends): the same temperature-0
       request completed twice gives the same text;
    5. if the backend has an ``async def acomplete``: it returns a ``Completion`` too (and the
       same text, with ``deterministic``); ``aclose()`` is awaited afterwards when defined.
       Skipped when called from inside a running event loop.

    Every step but 3 sends ``request`` to the backend, so a networked backend is called
    3 or 4 times.
    """
    request = _check_surface(backend, request)
    first = _call(backend, request, "complete(request)")
    if probe_invalid:
        _check_invalid_request(backend)
    if deterministic:
        second = _call(backend, request, "a second complete(request)")
        if second.text != first.text:
            raise _fail(
                f"the same request gave different texts ({first.text[:60]!r} vs {second.text[:60]!r}); "
                "pass deterministic=False for sampling backends"
            )
    _check_async(backend, request, first, deterministic)


def _check_surface(backend: LLMBackend, request: CompletionRequest | None) -> CompletionRequest:
    """Step 1: the protocol and ``name``; return the request to send (the default one when None)."""
    if not isinstance(backend, LLMBackend):
        raise _fail(f"{type(backend).__name__} lacks a `name` property or a `complete(request)` method")
    name = backend.name
    if not isinstance(name, str) or not name:
        raise _fail(f"name must be a non-empty str, got {name!r}")
    if request is None:
        return describe_request()
    if not isinstance(request, CompletionRequest):
        raise InputError(f"request must be a langqd.llm.CompletionRequest, got {type(request).__name__}")
    return request


def _check_invalid_request(backend: LLMBackend) -> None:
    """Step 3: ``complete`` of something that is not a request raises an :class:`LLMError` subclass."""
    try:
        returned = backend.complete(cast(Any, "not a CompletionRequest"))
    except LLMError:
        pass
    except Exception as error:
        raise _fail(
            f"complete() of a non-request raised {type(error).__name__}; backends must raise only LLMError "
            "subclasses (raise LLMBadRequest for a malformed request)"
        ) from error
    else:
        raise _fail(
            f"complete() of a str instead of a CompletionRequest returned {type(returned).__name__}; "
            "it must raise LLMBadRequest"
        )


def _check_async(backend: LLMBackend, request: CompletionRequest, first: Completion, deterministic: bool) -> None:
    """Step 5: an ``async def acomplete`` returns a ``Completion`` (the same text with ``deterministic``)."""
    acomplete = getattr(backend, "acomplete", None)
    if acomplete is None:
        return
    if not inspect.iscoroutinefunction(acomplete):
        raise _fail("acomplete must be an `async def` coroutine function")
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        pass
    else:
        return  # inside a running loop: cannot run ours
    try:
        result = asyncio.run(_acall(backend, request))
    except LLMError as error:
        raise _fail(f"acomplete(request) raised {type(error).__name__}: {error}") from error
    except Exception as error:
        raise _fail(f"acomplete(request) raised {type(error).__name__}, not an LLMError: {error}") from error
    async_result = _check_completion(result, "acomplete(request)")
    if deterministic and async_result.text != first.text:
        raise _fail(
            f"acomplete(request) gave another text than complete(request) ({async_result.text[:60]!r} vs "
            f"{first.text[:60]!r})"
        )
