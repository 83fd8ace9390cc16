"""The errors of LLM backends: one class per way a completion can fail, each saying how to fix it.

Backends raise only these (``LLMBackend.complete`` never leaks ``httpx`` or ``OSError``), all
subclasses of :class:`LLMError` (itself a :class:`langqd.errors.LangQDError`). ``retryable`` says
whether trying again can help: connection errors, timeouts, rate limits, server errors and
malformed bodies are retried; bad requests, authentication failures, exhausted quotas, response
errors and truncated completions are not.

:class:`LLMError` is also in :mod:`langqd.llm`.
"""

from langqd.llm._errors import (
    LLMAuthError,
    LLMBadRequest,
    LLMConnectionError,
    LLMError,
    LLMMalformedResponse,
    LLMQuotaExceeded,
    LLMRateLimited,
    LLMResponseError,
    LLMServerError,
    LLMTimeout,
    LLMTruncated,
)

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
