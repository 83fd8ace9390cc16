"""The extension point for LLM backends: the ``LLMBackend`` Protocol (and its optional async half).

A backend turns a :class:`~langqd.llm.CompletionRequest` into a
:class:`~langqd.llm.Completion`. It must raise only :class:`~langqd.llm.LLMError`
subclasses. ``docs/extending/llm_backend.md`` shows a complete example and
:func:`~langqd.llm.check_backend` tests an implementation.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from langqd.llm._records import Completion, CompletionRequest

__all__ = ["AsyncLLMBackend", "LLMBackend"]


@runtime_checkable
class LLMBackend(Protocol):
    """What every LLM backend provides: a ``name`` and a blocking ``complete``.

    * ``name``: a short, stable identifier of the backend and model (e.g.
      ``"openai-compatible:gpt-4o-mini"``); caches and logs key on it, so it must change when
      the model changes and must never contain a secret.
    * ``complete(request)``: one completion for ``request``. Honour ``temperature``,
      ``max_tokens``, ``seed`` and ``response_schema`` as far as the model allows; HTTP
      backends never send ``request.context`` (it is structured data for offline backends).
      Raise only :class:`~langqd.llm.LLMError` subclasses (``LLMTruncated`` when the token
      limit cut the answer short). ``complete`` must be safe to call from several threads at
      once, because :func:`~langqd.llm.complete_many` runs backends without ``acomplete`` in a
      thread pool.

    Optional: an ``async def acomplete(request) -> Completion`` (see :class:`AsyncLLMBackend`)
    with the same contract. When present, :func:`~langqd.llm.complete_many` runs requests as
    concurrent coroutines on one event loop instead of threads, and awaits an optional
    ``async def aclose()`` before that loop ends so that loop-bound resources (an
    ``httpx.AsyncClient``) can be released.
    """

    @property
    def name(self) -> str:
        """A short, stable, secret-free identifier of the backend and its model."""
        ...

    def complete(self, request: CompletionRequest) -> Completion:
        """Return one completion for ``request``; raise only ``LLMError`` subclasses."""
        ...


@runtime_checkable
class AsyncLLMBackend(LLMBackend, Protocol):
    """An :class:`LLMBackend` that can also complete requests as coroutines (``acomplete``).

    :func:`~langqd.llm.complete_many` prefers ``acomplete`` and, when the backend has one,
    awaits ``aclose()`` at the end of its event loop (define it to close an
    ``httpx.AsyncClient`` or similar; it is not part of this Protocol's required members).
    """

    async def acomplete(self, request: CompletionRequest) -> Completion:
        """The coroutine version of ``complete`` with the same contract."""
        ...
