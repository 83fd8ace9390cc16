"""Describer jobs: seeded styles, the append-only log, kill -9 and resume, failures, re-asks."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from langqd._core._jsonl import read_jsonl
from langqd.annotate import Annotation
from langqd.envs import paper_layout
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm import (
    Completion,
    CompletionRequest,
    DescribeConfig,
    Description,
    TemplateBackend,
    describe,
    read_descriptions,
)
from langqd.llm.errors import LLMBadRequest, LLMServerError
from tests.llm.test_offline import synthetic_annotations

ROOT = Path(__file__).resolve().parents[2]


def _records(path: Path, kind: str) -> list[dict[str, object]]:
    return [r for r in read_jsonl(path) if r.get("type") == kind]


def test_describes_every_trajectory_in_index_order_with_recorded_styles(tmp_path: Path) -> None:
    annotations = synthetic_annotations(90, seed=1)
    result = describe(annotations[::-1], TemplateBackend(0), log_path=tmp_path / "log.jsonl", seed=5, progress=False)
    assert [d.trajectory_index for d in result.descriptions] == list(range(90))
    assert result.failures == ()
    assert all(d.valid and d.issues == () for d in result.descriptions)
    assert set(Counter(d.style for d in result.descriptions)) == {"request", "instruction", "narrative"}
    assert all(d.backend == "template:train:0" and d.model == "langqd-template-train" for d in result.descriptions)
    stats = result.stats
    assert (stats.n_annotations, stats.n_described, stats.n_valid, stats.n_requests, stats.n_from_log) == (
        90,
        90,
        90,
        90,
        0,
    )
    assert stats.report.n == 90 and stats.report.hallucination_rate == 0.0
    header, *rest = read_jsonl(tmp_path / "log.jsonl")
    assert header["format"] == "langqd-descriptions" and header["base_seed"] == 5
    assert len(rest) == 90 and all(r["type"] == "description" for r in rest)
    assert read_descriptions(tmp_path / "log.jsonl") == list(result.descriptions)
    assert result.texts()[3] == result.descriptions[3].text


def test_same_seed_same_job_any_order_or_batching(tmp_path: Path) -> None:
    annotations = synthetic_annotations(60, seed=2)
    whole = describe(annotations, TemplateBackend(0), log_path=tmp_path / "a.jsonl", seed=9, progress=False)
    describe(annotations[30:], TemplateBackend(0), log_path=tmp_path / "b.jsonl", seed=9, progress=False)
    pieces = describe(annotations[::-1], TemplateBackend(0), log_path=tmp_path / "b.jsonl", seed=9, progress=False)
    assert pieces.descriptions == whole.descriptions
    assert pieces.stats.n_from_log == 30 and pieces.stats.n_requests == 30
    other = describe(annotations, TemplateBackend(0), log_path=tmp_path / "c.jsonl", seed=10, progress=False)
    assert [d.style for d in other.descriptions] != [d.style for d in whole.descriptions]
    # seed=None resumes with the log's own seed
    again = describe(annotations, TemplateBackend(0), log_path=tmp_path / "a.jsonl", seed=None, progress=False)
    assert again.descriptions == whole.descriptions and again.stats.n_requests == 0
    generator = describe(
        annotations, TemplateBackend(0), log_path=tmp_path / "d.jsonl", seed=np.random.default_rng(3), progress=False
    )
    same_generator = describe(
        annotations, TemplateBackend(0), log_path=tmp_path / "e.jsonl", seed=np.random.default_rng(3), progress=False
    )
    assert generator.descriptions == same_generator.descriptions


def test_style_weights_are_followed(tmp_path: Path) -> None:
    annotations = synthetic_annotations(300, seed=3)
    config = DescribeConfig(styles=("request", "narrative"), style_weights=(0.8, 0.2))
    result = describe(
        annotations, TemplateBackend(0), log_path=tmp_path / "l.jsonl", config=config, seed=0, progress=False
    )
    counts = Counter(d.style for d in result.descriptions)
    assert set(counts) == {"request", "narrative"}
    assert 0.7 < counts["request"] / 300 < 0.9


def test_resuming_with_other_settings_is_refused(tmp_path: Path) -> None:
    annotations = synthetic_annotations(5, seed=4)
    log = tmp_path / "l.jsonl"
    describe(annotations, TemplateBackend(0), log_path=log, seed=1, progress=False)
    with pytest.raises(ConfigError, match="another seed"):
        describe(annotations, TemplateBackend(0), log_path=log, seed=2, progress=False)
    with pytest.raises(ConfigError, match="styles"):
        describe(
            annotations, TemplateBackend(0), log_path=log, config=DescribeConfig(styles=("request",)), progress=False
        )
    with pytest.raises(ConfigError, match="style_weights"):
        weights = DescribeConfig(style_weights=(1, 1, 2))
        describe(annotations, TemplateBackend(0), log_path=log, config=weights, progress=False)
    (tmp_path / "foreign.jsonl").write_text('{"hello": 1}\n')
    with pytest.raises(FormatError, match="not a langqd describer log"):
        describe(annotations, TemplateBackend(0), log_path=tmp_path / "foreign.jsonl", progress=False)
    twice = [annotations[0], annotations[0]]
    with pytest.raises(InputError, match="unique"):
        describe(twice, TemplateBackend(0), log_path=tmp_path / "t.jsonl", seed=0, progress=False)
    other_maze = [Annotation(0, annotations[0].points, layout_name="my-maze")]
    with pytest.raises(ConfigError, match="layout"):
        describe(other_maze, TemplateBackend(0), log_path=tmp_path / "m.jsonl", seed=0, progress=False)
    with pytest.raises(ValueError, match="style_weights"):
        DescribeConfig(style_weights=(1.0,))
    with pytest.raises(ValueError, match="repeat"):
        DescribeConfig(styles=("request", "request"))


def test_description_json_round_trip() -> None:
    d = Description(
        3, "narrative", "The robot moves.", "b", "m", "ab" * 32, 7, 2, 0.5, {"total_tokens": 4}, False, ("x",)
    )
    assert Description.from_json(json.loads(json.dumps(d.to_json()))) == d
    assert hash(d) == hash(Description.from_json(d.to_json()))
    with pytest.raises(FormatError):
        Description.from_json({"trajectory_index": 1})


# -- failures, retries and re-asks -----------------------------------------------------------------------


class ScriptedBackend:
    """Wraps TemplateBackend; fails chosen trajectories, or answers them invalidly on the first ask."""

    def __init__(self, fail: dict[int, type[Exception]], *, invalid_first: set[int] | None = None) -> None:
        self.inner = TemplateBackend(0)
        self.fail = dict(fail)
        self.invalid_first = invalid_first or set()
        self.calls: Counter[int] = Counter()
        self.lock = threading.Lock()

    @property
    def name(self) -> str:
        return "scripted"

    def complete(self, request: CompletionRequest) -> Completion:
        index = _index_of(request)
        with self.lock:
            self.calls[index] += 1
        error = self.fail.get(index)
        if error is not None:
            raise error("scripted failure")  # type: ignore[call-arg]
        if index in self.invalid_first and len(request.messages) == 2:
            return Completion("At timestep forty it goes to the bed, see the dictionary.", "m", "stop")
        return self.inner.complete(request)


_INDEX_BY_ANNOTATION: dict[str, int] = {}


def _index_of(request: CompletionRequest) -> int:
    assert request.context is not None
    return _INDEX_BY_ANNOTATION[str(request.context["annotation"])]


def _register(annotations: list[Annotation]) -> list[Annotation]:
    for a in annotations:
        _INDEX_BY_ANNOTATION[a.to_json_str()] = a.trajectory_index
    return annotations


def test_failures_are_logged_and_retried_on_request(tmp_path: Path) -> None:
    annotations = _register(synthetic_annotations(20, seed=6))
    log = tmp_path / "l.jsonl"
    backend = ScriptedBackend({3: LLMServerError, 7: LLMBadRequest})
    config = DescribeConfig(max_attempts=3, concurrency=4)
    result = describe(annotations, backend, log_path=log, config=config, seed=0, progress=False)
    assert [f.trajectory_index for f in result.failures] == [3, 7]
    assert {f.trajectory_index: f.error for f in result.failures} == {3: "LLMServerError", 7: "LLMBadRequest"}
    assert backend.calls[3] == 3 and backend.calls[7] == 1  # retryable: max_attempts; not retryable: once
    assert result.failures[0].attempts == 3
    assert len(result.descriptions) == 18 and result.stats.n_failed == 2
    # a plain re-run leaves failures alone
    again = describe(annotations, backend, log_path=log, config=config, progress=False)
    assert again.stats.n_requests == 0 and len(again.failures) == 2
    # the server recovers: retry_failed describes them
    backend.fail.clear()
    fixed = describe(annotations, backend, log_path=log, config=config, progress=False, retry_failed=True)
    assert fixed.failures == () and len(fixed.descriptions) == 20 and fixed.stats.n_requests == 2
    reference = describe(annotations, TemplateBackend(0), log_path=tmp_path / "ref.jsonl", seed=0, progress=False)
    assert [d.text for d in fixed.descriptions] == [d.text for d in reference.descriptions]


def test_invalid_descriptions_are_reasked_or_dropped(tmp_path: Path) -> None:
    annotations = _register(synthetic_annotations(10, seed=7))
    backend = ScriptedBackend({}, invalid_first={2, 5})
    kept = describe(annotations, backend, log_path=tmp_path / "a.jsonl", seed=0, progress=False)
    bad = {d.trajectory_index: d for d in kept.descriptions if not d.valid}
    assert set(bad) == {2, 5}
    assert {"timestep", "number_word", "data_reference"} <= {i.split(":")[0] for i in bad[2].issues}
    assert kept.stats.report.n_valid == 8
    dropped = describe(
        annotations,
        backend,
        log_path=tmp_path / "b.jsonl",
        seed=0,
        progress=False,
        config=DescribeConfig(drop_invalid=True),
    )
    assert [d.trajectory_index for d in dropped.descriptions] == [0, 1, 3, 4, 6, 7, 8, 9]
    assert dropped.stats.n_dropped == 2
    reasked = describe(
        annotations,
        backend,
        log_path=tmp_path / "c.jsonl",
        seed=0,
        progress=False,
        config=DescribeConfig(reask_invalid=1),
    )
    assert all(d.valid for d in reasked.descriptions) and len(reasked.descriptions) == 10
    assert reasked.stats.n_reasked == 2
    assert {d.trajectory_index: d.attempts for d in reasked.descriptions if d.attempts > 1} == {2: 2, 5: 2}
    rounds = Counter((r["trajectory_index"], r["round"]) for r in _records(tmp_path / "c.jsonl", "description"))
    assert rounds[(2, 0)] == rounds[(2, 1)] == 1
    # a job that stopped after the first round re-asks on resume
    resumed = describe(
        annotations, backend, log_path=tmp_path / "a.jsonl", progress=False, config=DescribeConfig(reask_invalid=1)
    )
    assert resumed.stats.n_requests == 2 and all(d.valid for d in resumed.descriptions)


# -- kill -9 and resume ----------------------------------------------------------------------------------

_JOB = textwrap.dedent(
    """
    import sys, time
    from langqd.llm import DescribeConfig, TemplateBackend, describe
    from tests.llm.test_offline import synthetic_annotations

    class Slow(TemplateBackend):
        def complete(self, request):
            time.sleep(0.005)
            return super().complete(request)

    annotations = synthetic_annotations(int(sys.argv[2]), seed=11)
    describe(annotations, Slow(seed=0), log_path=sys.argv[1], seed=4, progress=False,
             config=DescribeConfig(concurrency=4, durability=sys.argv[3]))
    print("done")
    """
)


def _start(log: Path, n: int, durability: str = "line") -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen(
        [sys.executable, "-c", _JOB, str(log), str(n), durability],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _kill_after(proc: subprocess.Popen[str], log: Path, lines: int) -> int:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log.exists() and log.read_bytes().count(b"\n") >= lines:
            proc.send_signal(signal.SIGKILL)
            proc.communicate(timeout=10)  # reaps it and closes the pipes
            return proc.returncode
        if proc.poll() is not None:
            _, err = proc.communicate()
            raise AssertionError(f"the job ended before the kill point:\n{err}")
        time.sleep(0.005)
    proc.kill()
    proc.communicate()
    raise AssertionError("the job did not reach the kill point in time")


def test_kill_9_mid_job_then_resume_loses_and_repeats_nothing(tmp_path: Path) -> None:
    n = 240
    log = tmp_path / "job.jsonl"
    assert _kill_after(_start(log, n), log, 50) == -signal.SIGKILL
    first = len(_records(log, "description"))
    assert 0 < first < n
    # killed again, later, while fsyncing in the background: kill -9 loses nothing either way
    assert _kill_after(_start(log, n, "batch"), log, 150) == -signal.SIGKILL
    second = len(_records(log, "description"))
    assert first < second < n
    finish = _start(log, n)
    out, err = finish.communicate(timeout=60)
    assert finish.returncode == 0 and "done" in out, err
    per_index = Counter(r["trajectory_index"] for r in _records(log, "description"))
    assert sorted(per_index) == list(range(n)) and set(per_index.values()) == {1}  # each exactly once
    resumed = read_descriptions(log)
    reference = describe(
        synthetic_annotations(n, seed=11), TemplateBackend(0), log_path=tmp_path / "ref.jsonl", seed=4, progress=False
    )
    strip = [dataclasses.replace(d, latency_s=0.0) for d in resumed]
    assert strip == [dataclasses.replace(d, latency_s=0.0) for d in reference.descriptions]


def test_in_process_interruption_resumes(tmp_path: Path) -> None:
    annotations = synthetic_annotations(30, seed=12)

    class Boom(TemplateBackend):
        calls = 0

        def complete(self, request: CompletionRequest) -> Completion:
            Boom.calls += 1
            if Boom.calls == 12:
                raise KeyboardInterrupt
            return super().complete(request)

    log = tmp_path / "l.jsonl"
    with pytest.raises(KeyboardInterrupt):
        describe(annotations, Boom(0), log_path=log, seed=0, progress=False, config=DescribeConfig(concurrency=1))
    assert len(_records(log, "description")) == 11
    done = describe(annotations, TemplateBackend(0), log_path=log, progress=False)
    assert done.stats.n_from_log == 11 and done.stats.n_requests == 19
    reference = describe(annotations, TemplateBackend(0), log_path=tmp_path / "r.jsonl", seed=0, progress=False)
    assert done.descriptions == reference.descriptions
    assert paper_layout().name == "paper-maze"
