"""``kill -9`` in the middle of a stage command, then ``--resume``: the result equals an uninterrupted run.

Each test starts the real command line (``python -m langqd <stage> ...``) in a subprocess,
waits until the job has written a checkpoint (or, for deploy, has started), kills it with
SIGKILL (no cleanup code runs, as when a machine loses power), resumes it with ``--resume``,
and compares its output, byte for byte, with that of an uninterrupted run of the same command.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from langqd.pipeline import DeployStageConfig, RepertoireStageConfig, read_manifest
from langqd.pipeline._manifest import sha256_file
from langqd.qd import Repertoire
from tests.pipeline.conftest import TRAIN, Chain

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]

#: Long enough (a few seconds) that the kill lands mid-search, with a checkpoint every 5 generations.
REPERTOIRE = RepertoireStageConfig.cpu(
    runs=2, pop_size=20, offspring=20, archive_add=4, generations=60, episode_steps=200, checkpoint_every=5
)
TRAIN_LONG = TRAIN.model_copy(
    update={"trainer": TRAIN.trainer.model_copy(update={"max_steps": 300, "eval_every": 100, "checkpoint_every": 20})}
)
DEPLOY = DeployStageConfig.cpu(max_cases=6, n_rollouts=30, num_threads=1)


def _command(stage: str, config: Path, out: Path, *inputs: str, resume: bool = False) -> list[str]:
    args = [sys.executable, "-m", "langqd", stage, *inputs, "--out", str(out), "--config", str(config), "--quiet"]
    return [*args, "--resume"] if resume else args


def _run(args: list[str]) -> None:
    proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]


def _kill_when(args: list[str], ready: Callable[[], bool], *, timeout: float = 120.0) -> None:
    """Start ``args``, SIGKILL it as soon as ``ready()`` holds; fail if it finished first."""
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                _, err = proc.communicate()
                raise AssertionError(f"the job ended (status {proc.returncode}) before the kill point: {err[-2000:]}")
            if ready():
                proc.send_signal(signal.SIGKILL)
                proc.communicate(timeout=30)
                assert proc.returncode == -signal.SIGKILL
                return
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    raise AssertionError("the job did not reach the kill point in time")


def _running(out: Path) -> bool:
    try:
        return json.loads((out / "manifest.json").read_text())["status"] == "running"
    except (OSError, ValueError, KeyError):
        return False


def _toml(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_repertoire_killed_twice_resumes_to_the_uninterrupted_repertoire(tmp_path: Path) -> None:
    config = _toml(tmp_path / "repertoire.toml", REPERTOIRE.to_toml())
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    _run(_command("repertoire", config, reference))

    def checkpoint(run: int, at_least: int) -> Callable[[], bool]:
        def ready() -> bool:
            try:
                data = json.loads((killed / "runs" / f"run-{run}" / "run.json").read_text())
            except (OSError, ValueError):
                return False
            return int(data.get("generation", 0)) >= at_least

        return ready

    _kill_when(_command("repertoire", config, killed), checkpoint(0, 10))
    assert not (killed / "repertoire").exists() and read_manifest(killed).status == "running"
    _kill_when(_command("repertoire", config, killed, resume=True), checkpoint(1, 5))
    _run(_command("repertoire", config, killed, resume=True))
    assert read_manifest(killed).complete
    a, b = Repertoire.load(reference / "repertoire"), Repertoire.load(killed / "repertoire")
    assert len(a) == len(b) and np.array_equal(a.genomes, b.genomes) and np.array_equal(a.poses, b.poses)
    npz = Path("repertoire") / "repertoire.npz"
    assert sha256_file(reference / npz) == sha256_file(killed / npz)


def test_train_killed_mid_run_resumes_to_the_same_weights(chain: Chain, tmp_path: Path) -> None:
    config = _toml(tmp_path / "train.toml", TRAIN_LONG.to_toml())
    inputs = ("--descriptions", str(chain.describe))
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    _run(_command("train", config, reference, *inputs))

    def checkpointed() -> bool:
        folder = killed / "run" / "checkpoints"
        return folder.is_dir() and any((p / "train_state.json").is_file() for p in folder.glob("step-*"))

    _kill_when(_command("train", config, killed, *inputs), checkpointed)
    assert read_manifest(killed).status == "running"
    _run(_command("train", config, killed, *inputs, resume=True))
    done = read_manifest(killed)
    assert done.complete and done.summary["resumed_from"] is not None and done.summary["resumed_from"] > 0
    for which in ("checkpoint", "final_checkpoint"):
        ours, theirs = done.output(which), read_manifest(reference).output(which)
        assert sha256_file(ours / "model.safetensors") == sha256_file(theirs / "model.safetensors"), which


def test_deploy_killed_mid_job_resumes_to_the_same_rollouts(chain: Chain, tmp_path: Path) -> None:
    config = _toml(tmp_path / "deploy.toml", DEPLOY.to_toml())
    inputs = ("--train", str(chain.train))
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    _run(_command("deploy", config, reference, *inputs))
    _kill_when(_command("deploy", config, killed, *inputs), lambda: _running(killed))
    assert not read_manifest(killed).complete
    _run(_command("deploy", config, killed, *inputs, resume=True))
    assert read_manifest(killed).complete
    for name in sorted(read_manifest(reference).outputs):
        ours, theirs = read_manifest(killed).output(name), read_manifest(reference).output(name)
        if ours.is_file() and ours.suffix == ".npz":
            assert sha256_file(ours) == sha256_file(theirs), name
