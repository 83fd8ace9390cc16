"""What a describer job asks again, against a real loopback server: budgets, cut bodies, truncation, faults."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import httpx

from langqd._core._jsonl import read_jsonl
from langqd.llm import DescribeConfig, OpenAICompatibleBackend, RetryPolicy, describe, read_descriptions
from langqd.llm.describer import MAX_TOKENS_CAP
from tests.llm.conftest import FaultMix, LLMServer, Reply
from tests.llm.test_offline import synthetic_annotations

TIMEOUT = httpx.Timeout(5.0)


def _backend(server: LLMServer, **retry: Any) -> OpenAICompatibleBackend:
    policy = RetryPolicy(**{"base_delay_s": 0.001, "max_delay_s": 0.002, "seed": 0, **retry})
    return OpenAICompatibleBackend(server.openai_url, "m", api_key_env=None, retry=policy, timeout=TIMEOUT)


def _max_tokens(server: LLMServer) -> list[int]:
    with server.lock:
        return [int(r.body["max_tokens"]) for r in server.received]


def test_a_truncated_answer_is_asked_again_once_with_twice_max_tokens(tmp_path: Path, llm_server: LLMServer) -> None:
    llm_server.respond = lambda body: Reply(finish_reason="length") if body["max_tokens"] < 200 else None
    annotations = synthetic_annotations(3, seed=1)
    with _backend(llm_server) as backend:
        result = describe(annotations, backend, log_path=tmp_path / "log.jsonl", seed=0, progress=False)
    assert result.failures == () and len(result.descriptions) == 3
    assert sorted(_max_tokens(llm_server)) == [160] * 3 + [320] * 3
    assert result.stats.n_widened == 3 and result.stats.n_requests == 6
    assert all(d.attempts == 2 for d in result.descriptions)  # the cut answer counts as an attempt


def test_a_request_still_truncated_with_twice_max_tokens_is_a_failure(tmp_path: Path, llm_server: LLMServer) -> None:
    llm_server.respond = lambda body: Reply(finish_reason="length")
    annotations = synthetic_annotations(2, seed=1)
    with _backend(llm_server) as backend:
        result = describe(annotations, backend, log_path=tmp_path / "log.jsonl", seed=0, progress=False)
    assert result.descriptions == () and len(result.failures) == 2
    assert sorted(_max_tokens(llm_server)) == [160, 160, 320, 320]  # asked again once, not more
    failure = result.failures[0]
    assert failure.error == "LLMTruncated" and failure.attempts == 2
    assert "max_tokens=320" in failure.message and "asked again with max_tokens=320 after 160" in failure.message


def test_the_wider_token_limit_is_capped(tmp_path: Path, llm_server: LLMServer) -> None:
    llm_server.respond = lambda body: Reply(finish_reason="length")
    annotations = synthetic_annotations(1, seed=1)
    for limit, sent in ((3000, [3000, MAX_TOKENS_CAP]), (MAX_TOKENS_CAP, [MAX_TOKENS_CAP])):
        llm_server.received.clear()
        config = DescribeConfig(max_tokens=limit)
        with _backend(llm_server) as backend:
            result = describe(annotations, backend, log_path=tmp_path / f"{limit}.jsonl", config=config, progress=False)
        assert _max_tokens(llm_server) == sent and result.failures[0].error == "LLMTruncated"


def test_three_attempts_in_all_whichever_layer_retries(tmp_path: Path, llm_server: LLMServer) -> None:
    """The budget counts the backend's own attempts: 3 in all, not 3 x 3 (nor 5 x 2, as before).

    Only a backend allowed more attempts than the budget (5 here) spends more, within its one call.
    """
    llm_server.respond = lambda body: Reply(status=500)
    annotations = synthetic_annotations(1, seed=1)
    assert DescribeConfig().max_attempts == 3
    for backend_attempts in (1, 2, 3, 5):
        llm_server.received.clear()
        with _backend(llm_server, max_attempts=backend_attempts) as backend:
            log = tmp_path / f"{backend_attempts}.jsonl"
            result = describe(annotations, backend, log_path=log, seed=0, progress=False)
        # a backend without retries is called 3 times; one that retries is called again only if a call fits
        expected = {1: 3, 2: 2, 3: 3, 5: 5}[backend_attempts]
        assert llm_server.count() == expected, backend_attempts
        assert result.failures[0].error == "LLMServerError" and result.failures[0].attempts == expected


def test_a_backend_out_of_time_is_not_asked_again(tmp_path: Path, llm_server: LLMServer) -> None:
    """The elapsed-time cap holds across both layers: after it, the describer does not re-send."""
    later = Reply(status=429, json={"error": {"message": "later"}}, headers={"Retry-After": "60"})
    llm_server.respond = lambda body: later
    with _backend(llm_server, max_attempts=3, max_elapsed_s=1.0) as backend:
        result = describe(synthetic_annotations(1, seed=1), backend, log_path=tmp_path / "log.jsonl", progress=False)
    assert llm_server.count() == 1
    assert result.failures[0].error == "LLMRateLimited" and "max_elapsed_s=1" in result.failures[0].message


def test_cut_bodies_are_retried_and_failures_get_a_fresh_budget(tmp_path: Path, llm_server: LLMServer) -> None:
    broken = {"on": True}
    llm_server.respond = lambda body: Reply(cut=True) if broken["on"] else None
    annotations = synthetic_annotations(4, seed=2)
    log = tmp_path / "log.jsonl"
    with _backend(llm_server) as backend:
        first = describe(annotations, backend, log_path=log, seed=0, progress=False)
        assert llm_server.count() == 12 and {f.error for f in first.failures} == {"LLMMalformedResponse"}
        again = describe(annotations, backend, log_path=log, seed=0, progress=False)  # failures stay failures
        assert llm_server.count() == 12 and len(again.failures) == 4
        broken["on"] = False
        fixed = describe(annotations, backend, log_path=log, seed=0, progress=False, retry_failed=True)
    assert fixed.failures == () and len(fixed.descriptions) == 4 and llm_server.count() == 16


def test_a_mixed_fault_server_ends_with_every_trajectory_described(tmp_path: Path, llm_server: LLMServer) -> None:
    faults = FaultMix(rate=0.5, seed=3, slow_s=0.02)
    llm_server.respond = faults
    annotations = synthetic_annotations(40, seed=3)
    with _backend(llm_server) as backend:
        result = describe(annotations, backend, log_path=tmp_path / "log.jsonl", seed=0, progress=False)
    assert result.failures == () and len(result.descriptions) == 40
    assert set(faults.drawn) >= {"429", "500", "503", "slow", "cut", "length", "ok"}, faults.drawn
    assert result.stats.n_widened == faults.drawn["length"] > 0
    records = [r for r in read_jsonl(tmp_path / "log.jsonl") if r.get("type") == "description"]
    assert Counter(r["trajectory_index"] for r in records) == Counter(range(40))
    assert len(read_descriptions(tmp_path / "log.jsonl")) == 40
