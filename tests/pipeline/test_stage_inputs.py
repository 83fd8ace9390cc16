"""Stage inputs are checked against the producer's manifest (SHA-256, line count) before any work."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from langqd.cli import main
from langqd.errors import FormatError
from langqd.pipeline import DescribeStageConfig, read_manifest, run_describe
from tests.pipeline.conftest import TRAIN, Chain


def _copy(chain: Chain, tmp_path: Path, *stages: str) -> Path:
    """Copy the named stage directories of the chain side by side (their manifests point at each other)."""
    for name in stages:
        shutil.copytree(chain.root / name, tmp_path / name)
    return tmp_path


def _tear_last_line(path: Path) -> None:
    data = path.read_bytes()
    assert data.endswith(b"\n") and data.count(b"\n") > 2
    path.write_bytes(data[: len(data) - 10])  # the last line loses its end: a torn write


def test_a_complete_manifest_records_the_sha256_and_lines_of_its_outputs(chain: Chain) -> None:
    manifest = read_manifest(chain.annotate)
    record = manifest.files["annotations.jsonl"]
    text = (chain.annotate / "annotations.jsonl").read_bytes()
    assert record["lines"] == text.count(b"\n") and record["bytes"] == len(text) and len(record["sha256"]) == 64
    assert "repertoire/repertoire.npz" in read_manifest(chain.repertoire).files


@pytest.mark.parametrize("damage", ["torn", "empty", "missing"])
def test_describe_refuses_damaged_annotations_before_any_work(
    chain: Chain, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    root = _copy(chain, tmp_path, "repertoire", "annotate")
    target = root / "annotate" / "annotations.jsonl"
    if damage == "torn":
        _tear_last_line(target)
    elif damage == "empty":
        target.write_bytes(b"")
    else:
        target.unlink()
    out = root / "describe"
    assert main(["describe", "--annotations", str(root / "annotate"), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err  # one line
    assert str(target) in err and "annotate" in err and "re-run" in err, err
    if damage != "missing":
        assert "SHA-256" in err and "lines" in err, err
    assert not out.exists()  # nothing written
    with pytest.raises(FormatError, match=r"annotations\.jsonl"):
        run_describe(DescribeStageConfig(), root / "annotate", out=out, progress=False)
    assert not out.exists()


@pytest.mark.parametrize("damage", ["torn", "empty"])
def test_train_refuses_damaged_descriptions_before_any_work(
    chain: Chain, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    root = _copy(chain, tmp_path, "repertoire", "annotate", "describe")
    target = root / "describe" / "descriptions.jsonl"
    if damage == "torn":
        _tear_last_line(target)
    else:
        target.write_bytes(b"")
    out = root / "train"
    config = root / "train.toml"
    config.write_text(TRAIN.to_toml())  # the chain's tiny transformer: a run before the fix took seconds
    argv = ["train", "--descriptions", str(root / "describe"), "--out", str(out), "--config", str(config), "--quiet"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(target) in err and "describe" in err and "re-run" in err, err
    assert not out.exists()


def test_an_intact_copy_of_a_stage_is_accepted(chain: Chain, tmp_path: Path) -> None:
    root = _copy(chain, tmp_path, "repertoire", "annotate")
    out = run_describe(DescribeStageConfig(), root / "annotate", out=root / "describe", progress=False)
    assert read_manifest(out).complete
