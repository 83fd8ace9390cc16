"""The errors of LLM backends: one class per way a completion can fail, each saying how to fix it.

Backends raise only these (``LLMBackend.complete`` never leaks ``httpx`` or ``OSError``), all
subclasses of :class:`LLMError` (itself a :class:`langqd.errors.LangQDError`). ``retryable`` says
whether trying again can help (the retry loop of :mod:`langqd.llm._retry` reads it): connection
errors, timeouts, rate limits, transient server errors and HTTP 200 bodies that are not JSON (cut
off mid-answer, or an error page of a proxy) are retried; bad requests, authentication failures,
exhausted quotas, JSON responses of the wrong shape and truncated completions are not (the
describer asks a truncated request again once with a larger ``max_tokens``, see
:func:`langqd.llm.describe`). Messages never contain an API key.

:class:`LLMError` is also in :mod:`langqd.llm`.
"""

from __future__ import annotations

from typing import ClassVar

from langqd.errors import LangQDError

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The base class
    "LLMError",
    # Retried: trying again can help
    "LLMConnectionError",
    "LLMTimeout",
    "LLMRateLimited",
    "LLMServerError",
    "LLMMalformedResponse",
    # Not retried: the request, the account or the answer must change
    "LLMBadRequest",
    "LLMAuthError",
    "LLMQuotaExceeded",
    "LLMResponseError",
    "LLMTruncated",
]


class LLMError(LangQDError):
    """Base class of every error an LLM backend raises.

    ``status`` is the HTTP status when there was one, ``retry_after`` the delay in seconds the
    server asked for (``Retry-After``), if any, and ``attempts`` how many attempts were made
    before this error was raised (set by the retry loop; 1 when the error was not retried).
    ``out_of_time`` is set by the retry loop when it gave up because the next wait would
    pass its ``max_elapsed_s``: a caller with its own budget (the describer) then does not
    send the request again, so the elapsed-time cap holds across both layers.
    """

    retryable: ClassVar[bool] = False

    def __init__(
        self,
        message: str,
        *,
        status: int | None = None,
        retry_after: float | None = None,
        attempts: int = 1,
    ) -> None:
        super().__init__(message)
        self.status = status
        self.retry_after = retry_after
        self.attempts = attempts
        self.out_of_time = False

    @property
    def message(self) -> str:
        """The message (the first argument)."""
        return str(self.args[0]) if self.args else ""


class LLMTimeout(LLMError):
    """The server did not answer in time (connect/read/write/pool timeout, or HTTP 408); retried."""

    retryable: ClassVar[bool] = True


class LLMConnectionError(LLMError):
    """The server could not be reached or dropped the connection; retried."""

    retryable: ClassVar[bool] = True


class LLMRateLimited(LLMError):
    """HTTP 429 (too many requests, not an exhausted quota); retried after ``retry_after`` when given."""

    retryable: ClassVar[bool] = True


class LLMServerError(LLMError):
    """A transient server-side failure: HTTP 5xx, or 409 (conflict/lock); retried. ``status`` says which."""

    retryable: ClassVar[bool] = True


class LLMAuthError(LLMError):
    """HTTP 401/403, or the API key environment variable is missing; never retried."""


class LLMBadRequest(LLMError):
    """HTTP 400/404/422 (or another non-transient 4xx): the request, URL or model name is wrong; never retried."""


class LLMQuotaExceeded(LLMError):
    """The account's quota or credit is used up (e.g. HTTP 429 with code ``insufficient_quota``); never retried."""


class LLMResponseError(LLMError):
    """The response is JSON of the wrong shape (missing fields, a refusal, an error object); not retried.

    A body that is not JSON at all raises the retryable subclass :class:`LLMMalformedResponse`.
    """


class LLMMalformedResponse(LLMResponseError):
    """An HTTP 2xx body that is not a JSON object (cut off mid-answer, an HTML page); retried like a 5xx.

    A body cut by an overloaded server or proxy is transient: the same request usually gets a
    whole answer next time. A subclass of :class:`LLMResponseError`, so ``except
    LLMResponseError`` still catches it.
    """

    retryable: ClassVar[bool] = True


class LLMTruncated(LLMError):
    """The completion stopped at the token limit (finish reason ``length``); raise ``max_tokens``.

    Not retried by the backend (the same request would stop at the same limit); the describer
    asks again once with twice the ``max_tokens`` (at most :data:`langqd.llm.MAX_TOKENS_CAP`).
    """
