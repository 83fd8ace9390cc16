from __future__ import annotations

import asyncio
import random
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from email.utils import format_datetime

import pytest
from pydantic import ValidationError

from langqd.llm import LLMError, RetryPolicy
from langqd.llm._retry import aretry_call, parse_retry_after, retry_call
from langqd.llm.errors import (
    LLMAuthError,
    LLMBadRequest,
    LLMConnectionError,
    LLMQuotaExceeded,
    LLMRateLimited,
    LLMResponseError,
    LLMServerError,
    LLMTimeout,
    LLMTruncated,
)


class _Clock:
    """A fake monotonic clock that sleeping advances."""

    def __init__(self) -> None:
        self.now = 0.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds

    async def asleep(self, seconds: float) -> None:
        self.sleep(seconds)


def _failing(*errors: Exception, result: str = "ok") -> tuple[list[int], Callable[[], str]]:
    calls: list[int] = []

    def fn() -> str:
        calls.append(1)
        if len(calls) <= len(errors):
            raise errors[len(calls) - 1]
        return result

    return calls, fn


def test_policy_defaults_and_validation() -> None:
    policy = RetryPolicy()
    assert (policy.max_attempts, policy.max_elapsed_s, policy.base_delay_s, policy.max_delay_s) == (3, 120, 0.5, 30)
    with pytest.raises(ValidationError, match="max_delay_s"):
        RetryPolicy(base_delay_s=2, max_delay_s=1)
    with pytest.raises(ValidationError):
        RetryPolicy(max_attempts=0)
    with pytest.raises(ValidationError):
        RetryPolicy(jitter=1.5)
    with pytest.raises(ValidationError):
        RetryPolicy(max_elapsed_s=float("inf"))
    with pytest.raises(ValidationError):
        RetryPolicy(unknown=1)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        policy.max_attempts = 3  # type: ignore[misc]


def test_backoff_is_exponential_capped_and_jittered() -> None:
    policy = RetryPolicy(base_delay_s=1.0, max_delay_s=8.0, jitter=0.0)
    rng = random.Random(0)
    assert [policy.backoff(k, rng) for k in range(1, 8)] == [0.0, 1.0, 2.0, 4.0, 8.0, 8.0, 8.0]
    jittered = RetryPolicy(base_delay_s=1.0, max_delay_s=8.0, jitter=0.5)
    rng = random.Random(0)
    delays = [jittered.backoff(4, rng) for _ in range(200)]
    assert all(2.0 < d <= 4.0 for d in delays)
    assert len(set(delays)) > 100
    assert RetryPolicy().backoff(10_000, random.Random(0)) <= 30.0


def test_seeded_jitter_is_deterministic_per_key() -> None:
    policy = RetryPolicy(seed=7)
    a = [policy.backoff(3, policy.rng("k1")) for _ in range(3)]
    assert a[0] == a[1] == a[2]
    assert policy.backoff(3, policy.rng("k1")) != policy.backoff(3, policy.rng("k2"))


def test_retry_call_retries_transient_errors_with_recorded_delays() -> None:
    clock = _Clock()
    policy = RetryPolicy(max_attempts=5, base_delay_s=1.0, max_delay_s=3.0, jitter=0.0)
    _, fn = _failing(LLMTimeout("t"), LLMConnectionError("c"), LLMServerError("s", status=500), LLMRateLimited("r"))
    result, attempts = retry_call(fn, policy, sleep=clock.sleep, clock=clock)
    assert (result, attempts) == ("ok", 5)
    assert clock.sleeps == [1.0, 2.0, 3.0, 3.0]


def test_retry_after_is_a_lower_bound() -> None:
    clock = _Clock()
    policy = RetryPolicy(base_delay_s=0.1, max_delay_s=1.0, jitter=0.0)
    _, fn = _failing(LLMRateLimited("r", retry_after=5.0), LLMServerError("s", retry_after=0.0))
    retry_call(fn, policy, sleep=clock.sleep, clock=clock)
    assert clock.sleeps == [5.0, 0.2]


@pytest.mark.parametrize(
    "error",
    [
        LLMAuthError("a", status=401),
        LLMBadRequest("b", status=400),
        LLMQuotaExceeded("q", status=429),
        LLMResponseError("r"),
        LLMTruncated("t"),
    ],
)
def test_non_retryable_errors_fail_fast(error: LLMError) -> None:
    clock = _Clock()
    calls, fn = _failing(error)
    with pytest.raises(type(error)) as info:
        retry_call(fn, RetryPolicy(), sleep=clock.sleep, clock=clock)
    assert info.value is error and len(calls) == 1 and clock.sleeps == []
    assert info.value.attempts == 1
    assert "gave up" not in str(info.value)


def test_non_retryable_after_retries_says_so() -> None:
    clock = _Clock()
    _, fn = _failing(LLMServerError("s"), LLMBadRequest("bad input"))
    with pytest.raises(LLMBadRequest) as info:
        retry_call(fn, RetryPolicy(seed=0), what="backend-x", sleep=clock.sleep, clock=clock)
    message = str(info.value)
    assert info.value.attempts == 2
    assert message.startswith("backend-x: gave up after 2 attempts")
    assert "not transient" in message and "bad input" in message


def test_max_attempts_caps_and_reports() -> None:
    clock = _Clock()
    calls, fn = _failing(*[LLMServerError("down", status=503)] * 10)
    with pytest.raises(LLMServerError) as info:
        retry_call(fn, RetryPolicy(max_attempts=3, seed=0), sleep=clock.sleep, clock=clock)
    assert len(calls) == 3 and len(clock.sleeps) == 2
    assert info.value.attempts == 3
    assert "gave up after 3 attempts" in str(info.value) and "max_attempts=3" in str(info.value)


def test_max_elapsed_caps_and_reports() -> None:
    clock = _Clock()
    policy = RetryPolicy(max_attempts=100, max_elapsed_s=10.0, base_delay_s=2.0, max_delay_s=4.0, jitter=0.0)
    calls, fn = _failing(*[LLMTimeout("slow")] * 100)
    with pytest.raises(LLMTimeout) as info:
        retry_call(fn, policy, sleep=clock.sleep, clock=clock)
    assert clock.sleeps == [2.0, 4.0, 4.0]  # a 4th wait would end at 14 s > 10 s
    assert len(calls) == 4 and info.value.attempts == 4
    assert "max_elapsed_s=10" in str(info.value)
    assert info.value.out_of_time  # the describer does not re-send after the time cap


def test_giving_up_on_max_attempts_is_not_out_of_time() -> None:
    clock = _Clock()
    calls, fn = _failing(*[LLMTimeout("slow")] * 3)
    with pytest.raises(LLMTimeout) as info:
        retry_call(fn, RetryPolicy(max_attempts=3, seed=0), sleep=clock.sleep, clock=clock)
    assert len(calls) == 3 and info.value.attempts == 3 and not info.value.out_of_time


def test_single_attempt_policy_never_retries() -> None:
    clock = _Clock()
    calls, fn = _failing(LLMTimeout("t"))
    with pytest.raises(LLMTimeout, match="gave up after 1 attempt "):
        retry_call(fn, RetryPolicy(max_attempts=1), sleep=clock.sleep, clock=clock)
    assert len(calls) == 1


def test_other_exceptions_propagate_at_once() -> None:
    calls, fn = _failing(KeyError("bug"))
    with pytest.raises(KeyError):
        retry_call(fn, RetryPolicy(), sleep=lambda s: None)
    assert len(calls) == 1


def test_async_loop_matches_sync() -> None:
    clock = _Clock()
    policy = RetryPolicy(base_delay_s=1.0, max_delay_s=3.0, jitter=0.0)
    errors = [LLMTimeout("t"), LLMServerError("s", retry_after=2.5)]
    count = 0

    async def fn() -> str:
        nonlocal count
        count += 1
        if count <= len(errors):
            raise errors[count - 1]
        return "done"

    result = asyncio.run(aretry_call(fn, policy, sleep=clock.asleep, clock=clock))
    assert result == ("done", 3)
    assert clock.sleeps == [1.0, 2.5]


def test_async_loop_gives_up_too() -> None:
    async def fn() -> str:
        raise LLMConnectionError("refused")

    policy = RetryPolicy(max_attempts=2, base_delay_s=0.001, max_delay_s=0.001)
    with pytest.raises(LLMConnectionError, match="gave up after 2 attempts"):
        asyncio.run(aretry_call(fn, policy))


def test_parse_retry_after() -> None:
    assert parse_retry_after(None) is None
    assert parse_retry_after("") is None
    assert parse_retry_after("3") == 3.0
    assert parse_retry_after(" 1.5 ") == 1.5
    assert parse_retry_after("-1") is None
    assert parse_retry_after("nan") is None
    assert parse_retry_after("soon") is None
    assert parse_retry_after("7", milliseconds="250") == 0.25
    assert parse_retry_after("7", milliseconds="bad") == 7.0
    now = datetime(2024, 5, 1, 12, 0, 0, tzinfo=UTC)
    date = format_datetime(now + timedelta(seconds=42), usegmt=True)
    assert parse_retry_after(date, now=now) == 42.0
    past = format_datetime(now - timedelta(seconds=42), usegmt=True)
    assert parse_retry_after(past, now=now) == 0.0
    live = parse_retry_after(format_datetime(datetime.now(UTC) + timedelta(seconds=30), usegmt=True))
    assert live is not None and 25 <= live <= 30
