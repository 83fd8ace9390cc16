"""Batch API export and import: the same requests as describe(), answers back into the log."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from langqd._core._jsonl import read_jsonl
from langqd.errors import ConfigError, FormatError
from langqd.llm import DescribeConfig, TemplateBackend, describe, export_batch, import_batch, read_descriptions
from tests.llm.test_offline import synthetic_annotations


def _answer(custom_id: str, text: str, *, status: int = 200, finish: str = "stop") -> dict[str, Any]:
    """One line of a Batch API (or ``vllm run-batch``) output file."""
    body = {
        "id": "chatcmpl-x",
        "object": "chat.completion",
        "model": "gpt-test-2024",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": finish}],
        "usage": {"prompt_tokens": 900, "completion_tokens": 20, "total_tokens": 920},
    }
    if status != 200:
        body = {"error": {"message": "server overloaded", "type": "server_error"}}
    return {
        "id": "batch_req_1",
        "custom_id": custom_id,
        "response": {"status_code": status, "request_id": "r", "body": body},
        "error": None,
    }


def _write(path: Path, lines: list[dict[str, Any]]) -> Path:
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return path


def test_export_import_round_trip_matches_an_online_run(tmp_path: Path) -> None:
    annotations = synthetic_annotations(25, seed=8)
    log = tmp_path / "job.jsonl"
    exported = export_batch(annotations, tmp_path / "requests.jsonl", log_path=log, model="gpt-test", seed=3)
    assert exported.n_requests == 25 and exported.n_settled == 0
    lines = [json.loads(line) for line in exported.path.read_text().splitlines()]
    assert all(set(line) == {"custom_id", "method", "url", "body"} for line in lines)
    assert all(line["method"] == "POST" and line["url"] == "/v1/chat/completions" for line in lines)
    assert len({line["custom_id"] for line in lines}) == 25
    body = lines[0]["body"]
    assert body["model"] == "gpt-test" and body["messages"][0]["role"] == "system"
    assert set(body) == {"model", "messages", "temperature", "max_tokens", "seed"}  # never the context
    assert "context" not in exported.path.read_text()

    # the online reference: the same job described by the offline backend
    online = describe(annotations, TemplateBackend(0), log_path=tmp_path / "online.jsonl", seed=3, progress=False)
    by_index = {d.trajectory_index: d for d in online.descriptions}
    answers = [_answer(line["custom_id"], by_index[int(line["custom_id"].split("-")[1])].text) for line in lines]
    results = _write(tmp_path / "results.jsonl", answers[::-1])  # batch outputs come in any order

    imported = import_batch(results, annotations, log_path=log, backend="openai-batch")
    assert [d.trajectory_index for d in imported.descriptions] == list(range(25))
    for got, want in zip(imported.descriptions, online.descriptions, strict=True):
        assert (got.text, got.style, got.seed, got.prompt_hash) == (want.text, want.style, want.seed, want.prompt_hash)
        assert got.backend == "openai-batch" and got.model == "gpt-test-2024" and got.valid
        assert got.usage == {"prompt_tokens": 900, "completion_tokens": 20, "total_tokens": 920}
    # importing twice repeats nothing; describe() finds nothing to do
    again = import_batch(results, annotations, log_path=log)
    assert again.descriptions == imported.descriptions and again.stats.n_requests == 0
    assert len([r for r in read_jsonl(log) if r["type"] == "description"]) == 25
    after = describe(annotations, TemplateBackend(0), log_path=log, progress=False)
    assert after.stats.n_requests == 0
    assert export_batch(annotations, tmp_path / "none.jsonl", log_path=log, model="gpt-test").n_requests == 0


def test_failed_lines_become_failures_and_can_be_re_exported(tmp_path: Path) -> None:
    annotations = synthetic_annotations(6, seed=9)
    log = tmp_path / "job.jsonl"
    config = DescribeConfig(reask_invalid=1)
    exported = export_batch(annotations, tmp_path / "req.jsonl", log_path=log, model="m", seed=0, config=config)
    ids = [json.loads(line)["custom_id"] for line in exported.path.read_text().splitlines()]
    answers = [
        _answer(ids[0], "The robot goes to the pink tile."),
        _answer(ids[1], "ignored", status=503),
        {"custom_id": ids[2], "response": None, "error": {"code": "expired", "message": "batch expired"}},
        _answer(ids[3], "The robot", finish="length"),
        _answer(ids[4], "At timestep forty it reaches the dictionary."),  # invalid: a re-ask is due
    ]
    result = import_batch(_write(tmp_path / "res.jsonl", answers), annotations, log_path=log, config=config)
    failures = {f.trajectory_index: f.error for f in result.failures}
    assert failures == {1: "LLMServerError", 2: "LLMResponseError", 3: "LLMTruncated"}
    assert [(d.trajectory_index, d.valid) for d in result.descriptions] == [(0, True), (4, False)]
    # the next export holds the missing one, the re-ask, and (on request) the failures
    plain = export_batch(annotations, tmp_path / "next.jsonl", log_path=log, model="m", config=config)
    retry = export_batch(
        annotations, tmp_path / "retry.jsonl", log_path=log, model="m", config=config, retry_failed=True
    )
    next_ids = [json.loads(line)["custom_id"] for line in plain.path.read_text().splitlines()]
    assert [i.split("-")[1:3] for i in next_ids] == [["4", "r1"], ["5", "r0"]]
    assert retry.n_requests == 5
    reask = json.loads(plain.path.read_text().splitlines()[0])["body"]["messages"]
    assert [m["role"] for m in reask] == ["system", "user", "assistant", "user"]
    assert "timesteps" in reask[-1]["content"]
    assert read_descriptions(log, drop_invalid=True)[0].trajectory_index == 0


def test_foreign_results_are_refused(tmp_path: Path) -> None:
    annotations = synthetic_annotations(4, seed=10)
    log = tmp_path / "job.jsonl"
    export_batch(annotations, tmp_path / "req.jsonl", log_path=log, model="m", seed=1)
    with pytest.raises(FormatError, match="not a request of this job"):
        import_batch(_write(tmp_path / "a.jsonl", [_answer("something-else", "x")]), annotations, log_path=log)
    with pytest.raises(FormatError, match="another export"):
        import_batch(_write(tmp_path / "b.jsonl", [_answer("langqd-1-r0-" + "0" * 16, "x")]), annotations, log_path=log)
    with pytest.raises(FormatError, match="custom_id"):
        import_batch(_write(tmp_path / "c.jsonl", [{"response": {}}]), annotations, log_path=log)
    with pytest.raises(FormatError, match="not found"):
        import_batch(tmp_path / "missing.jsonl", annotations, log_path=log)
    with pytest.raises(ConfigError, match="another seed"):
        export_batch(annotations, tmp_path / "r2.jsonl", log_path=log, model="m", seed=2)
    with pytest.raises(ConfigError, match="model"):
        export_batch(annotations, tmp_path / "r3.jsonl", log_path=log, model=" ")
