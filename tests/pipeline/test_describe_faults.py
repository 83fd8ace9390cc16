"""The describe stage against a faulty LLM server: it finishes, or says clearly why not (issue 16).

The ``langqd describe`` command runs as a subprocess against the loopback server of
``tests/llm/conftest.py`` (the server lives in this process): killed with SIGKILL twice
mid-job and resumed, it ends complete with one description per trajectory; a job left with
failures exits 1 with one line on stderr, is refused by ``train``, and ``--resume`` asks again
for exactly the failed trajectories.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from langqd.cli import main
from langqd.errors import ConfigError, IncompleteStageError
from langqd.pipeline import (
    AnnotateStageConfig,
    DescribeStageConfig,
    read_manifest,
    require_stage,
    run_annotate,
    run_describe,
    run_repertoire,
    run_train,
)
from langqd.pipeline._annotate_stage import read_annotations
from tests.llm.conftest import FaultMix, LLMServer, Reply
from tests.pipeline.conftest import REPERTOIRE, TRAIN


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small annotate stage directory (37 trajectories, half a second)."""
    root = tmp_path_factory.mktemp("faults")
    rep = run_repertoire(REPERTOIRE, out=root / "repertoire", seed=0, progress=False)
    return run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", seed=0, progress=False)


def _config(tmp_path: Path, server: LLMServer, **extra: Any) -> Path:
    backend = {"kind": "openai-compatible", "base_url": server.openai_url, "model": "test-model", "timeout_s": 5.0}
    values = {
        "concurrency": 2,
        "retry_delay_s": 0.005,
        "retry_max_elapsed_s": 20.0,
        **extra,
    }
    lines = ["[describe]"] + [f"{k} = {json.dumps(v)}" for k, v in values.items()]
    lines += ["", "[describe.backend]"] + [f"{k} = {json.dumps(v)}" for k, v in backend.items()]
    path = tmp_path / "describe.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _command(annotations: Path, out: Path, config: Path, *flags: str) -> list[str]:
    args = ["--annotations", str(annotations), "--out", str(out), "--config", str(config), *flags]
    return [sys.executable, "-m", "langqd", "describe", *args]


def _descriptions_logged(log: Path) -> int:
    if not log.is_file():
        return 0
    return log.read_bytes().count(b'"type": "description"') + log.read_bytes().count(b'"type":"description"')


def _run_until(cmd: list[str], log: Path, lines: int, cwd: Path) -> None:
    """Start ``cmd`` and SIGKILL it once ``log`` holds ``lines`` descriptions (it must still be running)."""
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    try:
        while _descriptions_logged(log) < lines:
            if proc.poll() is not None:
                _, err = proc.communicate()
                pytest.fail(f"the job ended (rc {proc.returncode}) before it could be killed: {err.decode()[-2000:]}")
            assert time.monotonic() < deadline, "the job made no progress"
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        assert proc.stdout is not None and proc.stderr is not None
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL


def test_killed_twice_under_faults_then_resumed_the_command_ends_complete(
    tmp_path: Path, annotated: Path, llm_server: LLMServer
) -> None:
    faults = FaultMix(rate=0.5, seed=11, slow_s=0.1)
    llm_server.respond = faults
    llm_server.latency = 0.03  # a job of a few seconds: time to kill it twice
    n = len(read_annotations(annotated))
    out = tmp_path / "describe"
    log = out / "descriptions.jsonl"
    config = _config(tmp_path, llm_server)
    _run_until(_command(annotated, out, config, "--quiet"), log, n // 4, tmp_path)
    _run_until(_command(annotated, out, config, "--quiet", "--resume"), log, n // 2, tmp_path)
    assert read_manifest(out).status == "running"
    done = subprocess.run(
        _command(annotated, out, config, "--quiet", "--resume"), cwd=tmp_path, capture_output=True, timeout=120
    )
    assert done.returncode == 0, done.stderr.decode()[-3000:]
    assert done.stdout == b"" and done.stderr == b""
    # no torn line, exactly one description per trajectory, no failure left
    records = [json.loads(line) for line in log.read_text(encoding="utf-8").splitlines()]
    assert records[0]["type"] == "header"
    described = Counter(r["trajectory_index"] for r in records if r["type"] == "description")
    assert described == Counter(a.trajectory_index for a in read_annotations(annotated))
    assert not any(r["type"] == "failure" for r in records)
    manifest = read_manifest(out)
    assert manifest.complete and manifest.summary["undescribed"] == 0 and manifest.summary["errors"] == {}
    assert manifest.summary["descriptions"] == n
    # every fault was served, and the truncated answers were asked again with twice max_tokens
    assert set(faults.drawn) >= {"429", "500", "503", "slow", "cut", "length", "ok"}, faults.drawn
    with llm_server.lock:
        # (a request cut short by a kill reaches the server without a readable body)
        assert {r.body["max_tokens"] for r in llm_server.received if isinstance(r.body, dict)} == {160, 320}
    assert any(r["attempts"] > 1 for r in records if r["type"] == "description")
    # a rerun of the finished stage sends nothing
    sent = llm_server.count()
    again = subprocess.run(
        _command(annotated, out, config, "--quiet", "--resume"), cwd=tmp_path, capture_output=True, timeout=60
    )
    assert again.returncode == 0 and llm_server.count() == sent


def _broken_for(share: int) -> tuple[dict[str, bool], Any]:
    """A responder failing a fixed quarter of the prompts with 500 and another with truncation, while on."""
    state = {"on": True}

    def respond(body: dict[str, Any]) -> Reply | None:
        if not state["on"]:
            return None
        digest = int(hashlib.sha256(json.dumps(body["messages"]).encode()).hexdigest(), 16) % share
        if digest == 0:
            return Reply(status=500, json={"error": {"message": "down"}})
        if digest == 1:
            return Reply(finish_reason="length")
        return None

    return state, respond


def test_an_incomplete_job_exits_1_says_why_on_one_line_and_resume_finishes_it(
    tmp_path: Path, annotated: Path, llm_server: LLMServer
) -> None:
    state, llm_server.respond = _broken_for(4)
    out = tmp_path / "describe"
    config = _config(tmp_path, llm_server, concurrency=4)
    first = subprocess.run(_command(annotated, out, config, "--quiet"), cwd=tmp_path, capture_output=True, timeout=120)
    assert first.returncode == 1
    lines = first.stderr.decode().splitlines()
    assert len(lines) == 1 and first.stdout == b"", first.stderr.decode()
    manifest = read_manifest(out)
    assert manifest.status == "incomplete" and manifest.finished is not None
    errors = manifest.summary["errors"]
    assert set(errors) == {"LLMServerError", "LLMTruncated"} and all(v > 0 for v in errors.values())
    missing = manifest.summary["undescribed"]
    n = len(read_annotations(annotated))
    assert missing == sum(errors.values()) and 0 < missing < n
    kinds = f"LLMServerError: {errors['LLMServerError']}, LLMTruncated: {errors['LLMTruncated']}"
    assert lines[0].startswith(f"langqd: error: describe: {missing} of {n} trajectories have no description ({kinds})")
    assert "--resume" in lines[0] and "allow_incomplete" in lines[0]
    # later stages refuse it, with the reason
    with pytest.raises(ConfigError, match=rf"incomplete describe stage \({missing} of {n} .*allow_incomplete = true"):
        run_train(TRAIN, out, out=tmp_path / "train", seed=0, progress=False)
    assert not (tmp_path / "train").exists()
    with pytest.raises(ConfigError, match=r"incomplete describe stage.*--resume"):
        require_stage(out, "describe")
    assert require_stage(out, "describe", allow_incomplete=True).incomplete
    # resumed while still broken: asked again (a fresh budget each), still incomplete, exit 1 again
    sent = llm_server.count()
    second = subprocess.run(
        _command(annotated, out, config, "--quiet", "--resume"), cwd=tmp_path, capture_output=True, timeout=120
    )
    assert second.returncode == 1 and read_manifest(out).status == "incomplete"
    per_failure = {"LLMServerError": 3, "LLMTruncated": 2}  # 3 attempts; one ask with twice max_tokens
    assert llm_server.count() - sent == sum(per_failure[k] * v for k, v in errors.items())
    # the server recovers: --resume sends one request per undescribed trajectory and completes
    state["on"] = False
    sent = llm_server.count()
    third = subprocess.run(
        _command(annotated, out, config, "--quiet", "--resume"), cwd=tmp_path, capture_output=True, timeout=120
    )
    assert third.returncode == 0, third.stderr.decode()
    assert llm_server.count() - sent == missing
    manifest = read_manifest(out)
    assert manifest.complete and manifest.summary["undescribed"] == 0 and manifest.summary["descriptions"] == n
    assert require_stage(out, "describe").complete


def test_the_summary_says_incomplete_without_quiet_and_python_gets_a_typed_error(
    tmp_path: Path, annotated: Path, llm_server: LLMServer, capsys: pytest.CaptureFixture[str]
) -> None:
    _, llm_server.respond = _broken_for(3)
    config = _config(tmp_path, llm_server, concurrency=4)
    status = main(["describe", "--annotations", str(annotated), "--out", str(tmp_path / "d"), "--config", str(config)])
    captured = capsys.readouterr()
    assert status == 1
    assert "describe: incomplete (" in captured.out and "undescribed=" in captured.out
    assert "langqd: error: describe: " in captured.err
    stage = DescribeStageConfig.from_toml(config)
    with pytest.raises(IncompleteStageError) as info:
        run_describe(stage, annotated, out=tmp_path / "d", resume=True, progress=False)
    error = info.value
    assert error.stage == "describe" and error.directory == tmp_path / "d"
    assert error.missing == sum(error.errors.values()) and error.total == len(read_annotations(annotated))


def test_train_with_allow_incomplete_trains_on_the_described_ones(
    tmp_path: Path, annotated: Path, llm_server: LLMServer
) -> None:
    _, llm_server.respond = _broken_for(4)
    stage = DescribeStageConfig.from_toml(_config(tmp_path, llm_server, concurrency=4))
    with pytest.raises(IncompleteStageError):
        run_describe(stage, annotated, out=tmp_path / "d", progress=False)
    config = TRAIN.model_copy(update={"allow_incomplete": True})
    train = run_train(config, tmp_path / "d", out=tmp_path / "train", seed=0, progress=False)
    assert read_manifest(train).complete
