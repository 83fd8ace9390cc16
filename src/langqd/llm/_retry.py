"""One bounded retry loop for every LLM backend (sync and async): jittered exponential back-off.

Only errors whose class says ``retryable`` (transport errors, timeouts, HTTP 408/409/429/5xx,
HTTP 2xx bodies that are not JSON) are retried; the loop stops at ``max_attempts`` attempts
(default 3) or when the next wait would pass ``max_elapsed_s``, and the error it raises
then says how many attempts were made and why it gave up. A server's ``Retry-After``
(seconds or an HTTP date) is a lower bound on the wait.
"""

from __future__ import annotations

import asyncio
import email.utils
import math
import random
import time
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import TypeVar

from pydantic import BaseModel, ConfigDict, Field, model_validator

from langqd.llm.errors import LLMError

__all__ = ["RetryPolicy", "aretry_call", "parse_retry_after", "retry_call"]

T = TypeVar("T")


class RetryPolicy(BaseModel):
    """How often and how long a backend retries transient failures.

    Attempt ``k`` (``k >= 2``) waits ``min(max_delay_s, base_delay_s * 2 ** (k - 2))``, scaled
    by ``1 - jitter * u`` with ``u`` uniform in ``[0, 1)``, but at least the server's
    ``Retry-After``. ``u`` comes from a ``random.Random`` seeded with ``seed`` and the request's
    hash, so a seeded policy waits the same for the same request while concurrent requests
    still spread out; ``seed=None`` draws fresh entropy. At most ``max_attempts`` attempts
    (1: never retry) are made, and no wait is started that would end after ``max_elapsed_s``
    seconds since the first attempt began. The default of 3 attempts (two retries) is
    openai-python's (``max_retries=2``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    max_attempts: int = Field(3, ge=1)
    max_elapsed_s: float = Field(120.0, gt=0)
    base_delay_s: float = Field(0.5, ge=0)
    max_delay_s: float = Field(30.0, ge=0)
    jitter: float = Field(0.5, ge=0, le=1)
    seed: int | None = None

    @model_validator(mode="after")
    def _check_delays(self) -> RetryPolicy:
        if self.max_delay_s < self.base_delay_s:
            raise ValueError(
                f"max_delay_s ({self.max_delay_s}) must be >= base_delay_s ({self.base_delay_s}); raise max_delay_s"
            )
        return self

    def backoff(self, attempt: int, rng: random.Random) -> float:
        """The jittered wait in seconds before attempt number ``attempt`` (2 for the first retry)."""
        if attempt < 2:
            return 0.0
        exponent = min(attempt - 2, 60)  # 2**60 * any positive base is far past max_delay_s
        raw = min(self.max_delay_s, self.base_delay_s * 2.0**exponent)
        return raw * (1.0 - self.jitter * rng.random())

    def rng(self, key: str = "") -> random.Random:
        """The jitter generator for one call (seeded by ``seed`` and ``key`` when ``seed`` is set)."""
        return random.Random(f"{self.seed}:{key}") if self.seed is not None else random.Random()


def parse_retry_after(
    value: str | None, *, milliseconds: str | None = None, now: datetime | None = None
) -> float | None:
    """Seconds to wait from a ``Retry-After`` header (delta seconds or an HTTP date) or ``retry-after-ms``.

    Returns ``None`` when neither header holds a usable value; never a negative number.
    """
    if milliseconds is not None:
        try:
            ms = float(milliseconds.strip())
        except ValueError:
            ms = math.nan
        if math.isfinite(ms) and ms >= 0:
            return ms / 1000.0
    if value is None or not value.strip():
        return None
    text = value.strip()
    try:
        seconds = float(text)
    except ValueError:
        pass
    else:
        return seconds if math.isfinite(seconds) and seconds >= 0 else None
    try:
        when = email.utils.parsedate_to_datetime(text)
    except (TypeError, ValueError, IndexError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    current = now if now is not None else datetime.now(UTC)
    return max(0.0, (when - current).total_seconds())


class _Loop:
    """The bookkeeping shared by the sync and async loops."""

    def __init__(self, policy: RetryPolicy, what: str, key: str, clock: Callable[[], float]) -> None:
        self.policy = policy
        self.what = what
        self.clock = clock
        self.rng = policy.rng(key)
        self.start = clock()
        self.attempt = 0

    def failed(self, error: LLMError) -> float:
        """After attempt ``self.attempt`` failed with ``error``: the wait before the next, or raise."""
        error.attempts = self.attempt
        elapsed = self.clock() - self.start
        if not error.retryable:
            if self.attempt > 1:
                self._annotate(error, elapsed, f"{type(error).__name__} is not transient, so it is not retried")
            raise error
        if self.attempt >= self.policy.max_attempts:
            self._annotate(
                error,
                elapsed,
                f"max_attempts={self.policy.max_attempts} reached; fix the cause or allow more with "
                "RetryPolicy(max_attempts=...)",
            )
            raise error
        delay = self.policy.backoff(self.attempt + 1, self.rng)
        if error.retry_after is not None:
            delay = max(delay, error.retry_after)
        if elapsed + delay > self.policy.max_elapsed_s:
            error.out_of_time = True
            self._annotate(
                error,
                elapsed,
                f"waiting {delay:.2f} s more would pass max_elapsed_s={self.policy.max_elapsed_s:g}; "
                "try again later or allow more with RetryPolicy(max_elapsed_s=...)",
            )
            raise error
        return delay

    def _annotate(self, error: LLMError, elapsed: float, why: str) -> None:
        plural = "attempt" if self.attempt == 1 else "attempts"
        error.args = (
            f"{self.what}: gave up after {self.attempt} {plural} in {elapsed:.2f} s ({why}); "
            f"last error: {error.message}",
            *error.args[1:],
        )


def retry_call(
    fn: Callable[[], T],
    policy: RetryPolicy,
    *,
    what: str = "LLM request",
    key: str = "",
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> tuple[T, int]:
    """Call ``fn`` until it returns, retrying retryable :class:`LLMError` s per ``policy``.

    Returns ``(result, attempts)``. ``what`` names the operation in the final error, ``key``
    seeds the jitter (the request's hash). Exceptions other than ``LLMError`` propagate at once.
    """
    loop = _Loop(policy, what, key, clock)
    while True:
        loop.attempt += 1
        try:
            return fn(), loop.attempt
        except LLMError as error:
            delay = loop.failed(error)
        sleep(delay)


async def aretry_call(
    fn: Callable[[], Awaitable[T]],
    policy: RetryPolicy,
    *,
    what: str = "LLM request",
    key: str = "",
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> tuple[T, int]:
    """The coroutine version of :func:`retry_call` (``fn`` returns an awaitable; waits with ``asyncio.sleep``)."""
    loop = _Loop(policy, what, key, clock)
    while True:
        loop.attempt += 1
        try:
            return await fn(), loop.attempt
        except LLMError as error:
            delay = loop.failed(error)
        await sleep(delay)
