"""Packaging: ``langqd --version``, the LICENSE, the PEP 639 metadata and the CI browser step."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from email.parser import Parser
from importlib.metadata import version
from pathlib import Path

import pytest

from langqd.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def test_version_flag_prints_the_installed_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"langqd {version('langqd')}\n"
    assert "--version" in build_parser().format_help()


def test_version_flag_from_the_console_script() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "langqd", "--version"], capture_output=True, text=True, timeout=60, check=False
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"langqd {version('langqd')}"


def test_license_file_is_the_mit_license() -> None:
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License\n\nCopyright (c) 2026 the langqd authors\n")
    assert "Permission is hereby granted, free of charge" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND' in text


def test_built_metadata_has_spdx_license_and_urls_without_warnings(tmp_path: Path) -> None:
    # a minimal copy of the project: metadata needs pyproject, README, LICENSE and the package root
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, tmp_path / name)
    (tmp_path / "src" / "langqd").mkdir(parents=True)
    shutil.copy(ROOT / "src" / "langqd" / "__init__.py", tmp_path / "src" / "langqd" / "__init__.py")
    code = "from setuptools import build_meta; print(build_meta.prepare_metadata_for_build_wheel('out'))"
    (tmp_path / "out").mkdir()
    # -W error: setuptools' "project.license as a TOML table is deprecated" would fail the build
    proc = subprocess.run(
        [sys.executable, "-W", "error", "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    dist_info = tmp_path / "out" / proc.stdout.strip().splitlines()[-1]
    meta = Parser().parsestr((dist_info / "METADATA").read_text(encoding="utf-8"))
    assert meta["License-Expression"] == "MIT"
    assert meta.get_all("License-File") == ["LICENSE"]
    assert (dist_info / "licenses" / "LICENSE").read_text(encoding="utf-8").startswith("MIT License")
    assert not [c for c in meta.get_all("Classifier", []) if c.startswith("License ::")]  # PEP 639 forbids both
    urls = dict(u.split(", ", 1) for u in meta.get_all("Project-URL", []))
    assert set(urls) >= {"Homepage", "Documentation", "Repository", "Changelog"}
    assert all(u.startswith("https://") for u in urls.values())


# -- .ci/install-chromium, run with fake apt-get / sudo / chromium on an otherwise empty PATH ------

SCRIPT = ROOT / ".ci" / "install-chromium"


def _fake(bin_dir: Path, name: str, log: Path) -> None:
    path = bin_dir / name
    if name == "sudo":
        body = f'echo "sudo $*" >> {log}\nexec "$@"\n'
    else:
        body = f'echo "{name} $*" >> {log}\n'
    path.write_text(f"#!/bin/bash\n{body}", encoding="utf-8")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


def _run_script(tmp_path: Path, fakes: tuple[str, ...]) -> tuple[subprocess.CompletedProcess[str], list[str]]:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "calls.log"
    for name in fakes:
        _fake(bin_dir, name, log)
    proc = subprocess.run(
        ["/bin/bash", str(SCRIPT)],
        env={"PATH": str(bin_dir), "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    calls = log.read_text(encoding="utf-8").splitlines() if log.exists() else []
    return proc, calls


@pytest.mark.skipif(not Path("/bin/bash").exists(), reason="needs bash")
def test_install_chromium_installs_with_apt_get_when_missing(tmp_path: Path) -> None:
    proc, calls = _run_script(tmp_path, ("apt-get", "sudo"))
    assert proc.returncode == 0, proc.stderr
    prefix = "" if os.geteuid() == 0 else "sudo "
    apt = [c for c in calls if c.startswith("apt-get")]
    assert apt == ["apt-get update", "apt-get install -y chromium"]
    assert [c for c in calls if c.startswith("sudo")] == (
        [] if not prefix else ["sudo apt-get update", "sudo apt-get install -y chromium"]
    )


@pytest.mark.skipif(not Path("/bin/bash").exists(), reason="needs bash")
def test_install_chromium_does_nothing_when_present_or_without_apt(tmp_path: Path) -> None:
    (tmp_path / "present").mkdir()
    proc, calls = _run_script(tmp_path / "present", ("apt-get", "sudo", "chromium"))
    assert proc.returncode == 0 and calls == [], (proc.stderr, calls)
    assert "already installed" in proc.stdout
    (tmp_path / "no-apt").mkdir()
    proc, calls = _run_script(tmp_path / "no-apt", ())
    assert proc.returncode == 0 and calls == []
    assert "no apt-get" in proc.stderr


def test_ci_run_installs_chromium_before_the_tests() -> None:
    lines = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    install = next(i for i, line in enumerate(lines) if line.startswith(".ci/install-chromium"))
    pip = next(i for i, line in enumerate(lines) if "pip install" in line)
    assert lines[pip].startswith("python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0 && ")
    assert install < pip and lines[pip].endswith("&& pytest")
    assert os.access(SCRIPT, os.X_OK)


def test_ci_runs_the_readme_test_command_with_the_lock_and_both_fresh_resolutions() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    commands = [line for line in readme.splitlines() if line.startswith("python3 -m venv .venv")]
    assert len(commands) == 2 and all("pip install -c constraints.txt -e " in c for c in commands)
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert commands[1] in ci, "the README's test command must be .ci/run's, verbatim"
    assert ".ci/fresh-resolution newest" in ci and ".ci/fresh-resolution lowest" in ci
    assert os.access(ROOT / ".ci" / "fresh-resolution", os.X_OK)
