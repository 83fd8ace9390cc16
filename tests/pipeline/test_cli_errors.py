"""File-system errors on output are one line (exit 1) and leave the run resumable; text arguments are UTF-8."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import langqd._core._io as io_module
from langqd.cli import main
from langqd.pipeline import read_manifest
from tests.pipeline.conftest import Chain

TINY = "[repertoire]\npop_size = 8\noffspring = 8\narchive_add = 2\nepisode_steps = 60\ngenerations = 1\n"


def _one_line(err: str) -> str:
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def afile(tmp_path: Path) -> Path:
    path = tmp_path / "afile"
    path.write_text("not a folder\n")
    return path


def _commands(chain: Chain, tmp_path: Path, afile: Path) -> dict[str, list[str]]:
    cfg = tmp_path / "rep.toml"
    cfg.write_text(TINY)
    layout = tmp_path / "maze.json"
    assert main(["layout", "generate", "--seed", "1", "--out", str(layout), "--quiet"]) == 0
    return {
        "repertoire": ["repertoire", "--config", str(cfg), "--out", str(afile / "rep"), "--quiet"],
        "describe": ["describe", "--annotations", str(chain.annotate), "--out", str(afile / "d"), "--quiet"],
        "generate": [
            "generate",
            "--prompt",
            "Go to the sofa.",
            "--rollouts",
            "1",
            "--out",
            str(afile / "g"),
            "--quiet",
        ],
        "score": ["score", "--deployment", str(chain.deploy), "--out", str(afile / "s"), "--port", "0"],
        "layout generate": ["layout", "generate", "--out", str(afile / "m.json"), "--quiet"],
        "layout show": ["layout", "show", str(layout), "--out", str(afile / "m.png"), "--quiet"],
    }


@pytest.mark.parametrize("command", ["repertoire", "describe", "generate", "score", "layout generate", "layout show"])
def test_an_out_below_a_file_is_one_line_naming_the_path(
    chain: Chain, tmp_path: Path, afile: Path, capsys: pytest.CaptureFixture[str], command: str
) -> None:
    argv = _commands(chain, tmp_path, afile)[command]
    capsys.readouterr()
    assert main(argv) == 1
    err = _one_line(capsys.readouterr().err)
    assert err.startswith(f"langqd: error: cannot write {afile}") and (
        "Not a directory" in err or "File exists" in err
    ), err
    assert "choose another --out" in err, err


@pytest.mark.parametrize(
    ("code", "hint"), [(errno.ENOSPC, "free"), (errno.EROFS, "read-only"), (errno.EFBIG, "ulimit")]
)
def test_a_full_disk_is_one_line_and_the_run_resumes(
    chain: Chain,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    code: int,
    hint: str,
) -> None:
    real = io_module.atomic_write_bytes
    calls: list[Path] = []

    def failing(path: str | os.PathLike[str], data: bytes) -> Path:
        calls.append(Path(path))
        if len(calls) > 1:  # the running manifest is written, the complete one is not
            raise OSError(code, os.strerror(code))  # as a write() fails: no file name
        return real(path, data)

    monkeypatch.setattr(io_module, "atomic_write_bytes", failing)
    out = tmp_path / "describe"
    argv = ["describe", "--annotations", str(chain.annotate), "--out", str(out), "--quiet"]
    assert main(argv) == 1
    err = _one_line(capsys.readouterr().err)
    assert f"cannot write {out}" in err and os.strerror(code) in err and hint in err and "--resume" in err, err
    assert read_manifest(out).status == "running"  # the manifest is intact
    monkeypatch.setattr(io_module, "atomic_write_bytes", real)
    assert main([*argv, "--resume"]) == 0
    assert read_manifest(out).complete


def test_a_temp_file_is_named_as_the_file_it_was_for(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing(*args: Any, **kwargs: Any) -> Any:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(tmp_path / ".maze.json.ab12cd_9.tmp"))

    monkeypatch.setattr(io_module.tempfile, "mkstemp", failing)
    assert main(["layout", "generate", "--out", str(tmp_path / "maze.json"), "--quiet"]) == 1
    err = _one_line(capsys.readouterr().err)
    assert f"cannot write {tmp_path / 'maze.json'}: Read-only file system" in err, err


@pytest.mark.parametrize(
    "argv",
    [
        [b"generate", b"--prompt", b"go to the sofa \xff", b"--target", b"500", b"100", b"--out", b"OUT"],
        [b"generate", b"--prompt=go to the sofa \xff", b"--target", b"500", b"100", b"--out", b"OUT"],
        [b"layout", b"generate", b"--name", b"caf\xe9", b"--out", b"OUT"],
    ],
)
def test_a_command_line_argument_that_is_not_utf8_is_exit_code_2(tmp_path: Path, argv: list[bytes]) -> None:
    out = os.fsencode(tmp_path / "g")
    args = [a.replace(b"OUT", out) for a in argv]
    proc = subprocess.run(
        [sys.executable, "-m", "langqd", *args],
        capture_output=True,
        timeout=120,
        env={**os.environ, "LC_ALL": "C.UTF-8"},
    )
    err = proc.stderr.decode("utf-8", "replace")
    assert proc.returncode == 2, err
    assert err.count("\n") == 1 and "not valid UTF-8" in err and "--" in err, err
    assert not (tmp_path / "g").exists()
