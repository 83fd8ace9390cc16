"""manifest.json: contents, atomic writes, resume checks (stage, configuration, seed, inputs), the chain of stages."""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path

import pytest

from langqd.errors import ConfigError, FormatError
from langqd.pipeline import (
    MANIFEST_FILE,
    MANIFEST_FORMAT,
    ReportStageConfig,
    StageInput,
    StageRun,
    TrainStageConfig,
    find_upstream,
    read_manifest,
    require_stage,
)
from langqd.pipeline._manifest import sha256_file


def _fake_stage(folder: Path, inputs: dict[str, StageInput] | None = None) -> Path:
    """A complete (report) stage directory with one output file, made with the real bookkeeping."""
    run = StageRun.prepare("report", ReportStageConfig(), out=folder, seed=1, resume=False, inputs=inputs)
    run.start()
    (folder / "data.txt").write_text("output\n")
    run.complete({"data": "data.txt"}, {"answer": 42})
    return folder


def test_a_complete_manifest_records_everything(tmp_path: Path) -> None:
    upstream = _fake_stage(tmp_path / "up")
    config = ReportStageConfig(title="t")
    run = StageRun.prepare(
        "report", config, out=tmp_path / "out", seed=7, resume=False, inputs={"up": StageInput(upstream, ["data.txt"])}
    )
    assert not (tmp_path / "out").exists()  # prepare writes nothing
    run.start()
    running = read_manifest(tmp_path / "out")
    assert running.status == "running" and not running.complete and running.finished is None
    manifest = run.complete({"thing": "thing.txt"}, {"n": 3})
    data = json.loads((tmp_path / "out" / MANIFEST_FILE).read_text())
    assert data["format"] == MANIFEST_FORMAT and data["version"] == 1
    assert data["stage"] == "report" and data["status"] == "complete" and data["seed"] == 7
    assert data["config"] == config.model_dump(mode="json")
    assert set(data["versions"]) >= {"langqd", "python", "numpy", "platform"}
    assert data["inputs"]["up"] == {
        "dir": "../up",
        "stage": "report",
        "files": {"data.txt": sha256_file(upstream / "data.txt")},
    }
    assert data["outputs"] == {"thing": "thing.txt"} and data["summary"] == {"n": 3}
    started, finished = datetime.fromisoformat(data["started"]), datetime.fromisoformat(data["finished"])
    assert started <= finished and started.tzinfo is not None and data["elapsed_s"] >= 0
    assert manifest == read_manifest(tmp_path / "out") and manifest.output("thing") == tmp_path / "out" / "thing.txt"
    assert manifest.input_dir("up") == upstream.resolve()
    leftovers = [p.name for p in (tmp_path / "out").iterdir() if p.name.endswith(".tmp")]
    assert leftovers == []  # atomic writes leave no temporary files


def test_resume_is_refused_for_other_settings_and_other_inputs(tmp_path: Path) -> None:
    upstream = _fake_stage(tmp_path / "up")
    inputs = {"up": StageInput(upstream, ["data.txt"])}
    out = tmp_path / "out"
    run = StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=False, inputs=inputs)
    run.start()
    run.complete({}, {})
    again = StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=True, inputs=inputs)
    assert again.done  # same settings: nothing to do
    with pytest.raises(ConfigError, match="is not empty: pass --resume"):
        StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=False, inputs=inputs)
    with pytest.raises(ConfigError, match=r"config\.gallery: 6 in the directory, 2 now"):
        StageRun.prepare("report", ReportStageConfig(gallery=2), out=out, seed=0, resume=True, inputs=inputs)
    with pytest.raises(ConfigError, match="seed: 0 in the directory, 5 now"):
        StageRun.prepare("report", ReportStageConfig(), out=out, seed=5, resume=True, inputs=inputs)
    (upstream / "data.txt").write_text("changed upstream\n")  # changed behind its stage's back
    with pytest.raises(FormatError, match=r"data\.txt is not what the report stage wrote"):
        StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=True, inputs=inputs)
    rerun = StageRun.prepare("report", ReportStageConfig(), out=upstream, seed=1, resume=True)
    rerun.complete({"data": "data.txt"}, {"answer": 42})  # the upstream stage made it again: other inputs
    with pytest.raises(ConfigError, match=r"inputs\.up\.files\.data\.txt"):
        StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=True, inputs=inputs)


def test_directories_that_are_not_stages_are_refused(tmp_path: Path) -> None:
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "notes.txt").write_text("mine\n")
    with pytest.raises(ConfigError, match=r"has no manifest\.json"):
        StageRun.prepare("report", ReportStageConfig(), out=stray, seed=0, resume=True)
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        StageRun.prepare("report", ReportStageConfig(), out=afile, seed=0, resume=False)
    with pytest.raises(ConfigError, match="own configuration class"):
        StageRun.prepare("train", ReportStageConfig(), out=tmp_path / "x", seed=0, resume=False)
    with pytest.raises(ConfigError, match="seed must be an int >= 0"):
        StageRun.prepare("report", ReportStageConfig(), out=tmp_path / "x", seed=-1, resume=False)
    with pytest.raises(ConfigError, match="does not exist"):
        require_stage(tmp_path / "missing", "train")
    with pytest.raises(ConfigError, match="holds the output of stage 'report'"):
        require_stage(_fake_stage(tmp_path / "r"), "train")
    damaged = tmp_path / "damaged"
    damaged.mkdir()
    (damaged / MANIFEST_FILE).write_text('{"format": "langqd.stage-manifest", "vers')
    with pytest.raises(FormatError, match="not valid JSON"):
        read_manifest(damaged)


def test_an_unfinished_stage_is_not_an_input(tmp_path: Path) -> None:
    run = StageRun.prepare("report", ReportStageConfig(), out=tmp_path / "half", seed=0, resume=False)
    run.start()
    with pytest.raises(ConfigError, match="unfinished report stage"):
        require_stage(tmp_path / "half", "report")


def test_find_upstream_follows_the_inputs(tmp_path: Path) -> None:
    first = _fake_stage(tmp_path / "a")
    second = _fake_stage(tmp_path / "b", inputs={"a": StageInput(first, ["data.txt"])})
    assert find_upstream(second, "report") == second.resolve()
    os.rename(second, tmp_path / "moved")  # paths are relative: a moved pair still resolves
    assert read_manifest(tmp_path / "moved").input_dir("a") == first.resolve()
    with pytest.raises(ConfigError, match="not made from a 'train' stage"):
        find_upstream(tmp_path / "moved", "train")
    assert TrainStageConfig.stage == "train"


def test_an_incomplete_stage_is_finished_but_not_done_and_refused_downstream(tmp_path: Path) -> None:
    run = StageRun.prepare("report", ReportStageConfig(), out=tmp_path / "out", seed=1, resume=False)
    run.start()
    manifest = run.incomplete({"data": "data.txt"}, {"n": 3}, "2 of 5 items are missing (LLMServerError: 2)")
    assert manifest.status == "incomplete" and manifest.incomplete and not manifest.complete
    assert manifest.finished is not None
    assert manifest.summary == {"n": 3, "incomplete": "2 of 5 items are missing (LLMServerError: 2)"}
    assert read_manifest(tmp_path / "out") == manifest
    with pytest.raises(ConfigError, match=r"incomplete report stage \(2 of 5 items are missing.*--resume"):
        require_stage(tmp_path / "out", "report")
    assert require_stage(tmp_path / "out", "report", allow_incomplete=True).incomplete
    assert find_upstream(tmp_path / "out", "report") == (tmp_path / "out").resolve()
    # a resume is not skipped: the stage runs again for what is missing
    again = StageRun.prepare("report", ReportStageConfig(), out=tmp_path / "out", seed=1, resume=True)
    assert not again.done
    again.start()
    assert read_manifest(tmp_path / "out").status == "running"
    assert again.complete({"data": "data.txt"}, {"n": 5}).complete
    assert StageRun.prepare("report", ReportStageConfig(), out=tmp_path / "out", seed=1, resume=True).done


def test_a_running_stage_is_refused_even_with_allow_incomplete(tmp_path: Path) -> None:
    run = StageRun.prepare("report", ReportStageConfig(), out=tmp_path / "out", seed=1, resume=False)
    run.start()
    with pytest.raises(ConfigError, match="unfinished report stage"):
        require_stage(tmp_path / "out", "report", allow_incomplete=True)


def test_an_unknown_status_is_a_format_error(tmp_path: Path) -> None:
    folder = _fake_stage(tmp_path / "up")
    data = json.loads((folder / MANIFEST_FILE).read_text())
    data["status"] = "partial"
    (folder / MANIFEST_FILE).write_text(json.dumps(data))
    with pytest.raises(FormatError, match="status 'partial'"):
        read_manifest(folder)


def test_a_directory_from_before_a_setting_existed_resumes_with_its_default(tmp_path: Path) -> None:
    out = tmp_path / "out"
    run = StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=False)
    run.start()
    run.complete({}, {})
    data = json.loads((out / MANIFEST_FILE).read_text())
    del data["config"]["gallery"]  # written by a langqd that had no such setting
    (out / MANIFEST_FILE).write_text(json.dumps(data))
    assert StageRun.prepare("report", ReportStageConfig(), out=out, seed=0, resume=True).done
    with pytest.raises(ConfigError, match=r"config\.gallery: 6 in the directory, 2 now"):
        StageRun.prepare("report", ReportStageConfig(gallery=2), out=out, seed=0, resume=True)
