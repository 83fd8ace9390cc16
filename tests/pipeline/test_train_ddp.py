"""``langqd train --nproc 2``: the train stage as two DDP processes (torchrun, gloo on CPU).

The subprocess tests (marked ``slow``, still run by default) each start torchrun with two
workers, about 5-10 s each; the inputs are a small repertoire / annotate / describe chain
built once for the module (about 2 s).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from langqd.cli import build_parser, main
from langqd.errors import ConfigError
from langqd.model._ddp import weights_digest
from langqd.pipeline import (
    AnnotateStageConfig,
    DescribeStageConfig,
    TrainStageConfig,
    read_manifest,
    run_annotate,
    run_deploy,
    run_describe,
    run_repertoire,
    run_train,
)
from langqd.pipeline._torchrun import _worker_args, check_processes, launched_by_torchrun
from tests.pipeline.conftest import DEPLOY, REPERTOIRE, TRAIN

ROOT = Path(__file__).resolve().parents[2]

#: The cpu preset's steering policy, tiny: 4 steps of 4 slots (2 per process), one closed-loop validation.
STEERING = TrainStageConfig.cpu(
    split=(0.6, 0.2, 0.2),
    steering={"hidden": 32, "n_block": 2, "cross_at": [0], "text_embd": 32, "frequencies": 2},
    steering_trainer={
        "max_steps": 4,
        "warmup_steps": 1,
        "n_traj": 4,
        "steps_per_traj": 2,
        "eval_every": 4,
        "val_cases": 2,
        "checkpoint_every": 2,
        "log_every": 1,
        "num_threads": 1,
    },
)


@pytest.fixture(scope="module")
def described(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A describe stage directory (with its repertoire) and ``train.toml``: the transformer, tiny budgets."""
    root = tmp_path_factory.mktemp("ddp")
    quiet: dict[str, Any] = {"seed": 0, "progress": False}
    rep = run_repertoire(REPERTOIRE, out=root / "repertoire", **quiet)
    ann = run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", **quiet)
    run_describe(DescribeStageConfig(), ann, out=root / "describe", **quiet)
    (root / "train.toml").write_text(TRAIN.to_toml())
    (root / "steering.toml").write_text(STEERING.to_toml())
    return root


def _langqd_train(root: Path, out: Path, *extra: str, config: str = "train.toml") -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "langqd", "train", "--descriptions", str(root / "describe")]
    command += ["--config", str(root / config), "--out", str(out), "--quiet", *extra]
    return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)


def _ranks(train_dir: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((train_dir / "ranks").glob("rank-*.json"))]


def _final_digest(train_dir: Path) -> str:
    from langqd.model import load_checkpoint

    return weights_digest(load_checkpoint(train_dir / "run" / "final").model)


def _steering_weights(train_dir: Path) -> dict[str, torch.Tensor]:
    """The final steering weights, without the attention key biases.

    A key bias adds the same number to every attention logit of a query, so its exact gradient
    is zero and what it gets is rounding noise, which AdamW scales up to steps of about ``lr``:
    it differs between any two summation orders and never changes what the model computes.
    """
    from langqd.model import load_steering_checkpoint

    model = load_steering_checkpoint(train_dir / "run" / "final").model
    embd = model.config.text_embd
    weights = dict(model.state_dict())
    for name, value in list(weights.items()):
        if name.startswith("cross.") and name.endswith(".kv.bias"):  # (keys, values)
            weights[name] = value[embd:]
        elif name.startswith("text_blocks.") and name.endswith(".qkv.bias"):  # (queries, keys, values)
            weights[name] = torch.cat([value[:embd], value[2 * embd :]])
    return weights


def _interrupted_at_step_2(finished: Path, out: Path) -> None:
    """``out``: a copy of the finished 4-step stage ``finished`` as if killed after its step-2 checkpoint."""
    shutil.copytree(finished, out)
    for gone in ("run/checkpoints/step-00000004", "run/final", "run/best", "ranks"):
        shutil.rmtree(out / gone, ignore_errors=gone == "run/best")
    manifest = json.loads((out / "manifest.json").read_text())
    manifest.update(status="running", outputs={}, summary={}, finished=None)
    (out / "manifest.json").write_text(json.dumps(manifest))


@pytest.fixture(scope="module")
def ddp_train(described: Path) -> Path:
    """``langqd train --nproc 2`` into ``train-ddp``."""
    out = described / "train-ddp"
    done = _langqd_train(described, out, "--nproc", "2")
    assert done.returncode == 0, done.stderr[-3000:]
    return out


@pytest.mark.slow
def test_two_processes_end_with_identical_weights(described: Path, ddp_train: Path) -> None:
    ranks = _ranks(ddp_train)
    assert [r["rank"] for r in ranks] == [0, 1] and all(r["world_size"] == 2 for r in ranks)
    assert ranks[0]["weights_sha256"] == ranks[1]["weights_sha256"]  # both replicas, bit for bit
    assert _final_digest(ddp_train) == ranks[0]["weights_sha256"]  # ... and rank 0's checkpoint holds them
    manifest = read_manifest(ddp_train)
    assert manifest.complete and manifest.summary["processes"] == 2
    assert manifest.summary["replica_max_abs_diff"] == 0.0 and manifest.summary["steps"] == 4
    metrics = [json.loads(line) for line in (ddp_train / "run" / "metrics.jsonl").read_text().splitlines()]
    assert metrics[0]["event"] == "start" and metrics[0]["world_size"] == 2
    assert [m["step"] for m in metrics[1:]] == [1, 2, 3, 4]  # rank 0 alone writes the records

    # every global batch was split over the ranks: the weights of one process, up to float rounding
    from langqd.model import load_checkpoint

    single = run_train(TRAIN, described / "describe", out=described / "train-one", seed=0, progress=False)
    assert read_manifest(single).summary.get("processes") is None
    one = load_checkpoint(single / "run" / "final").model.state_dict()
    two = load_checkpoint(ddp_train / "run" / "final").model.state_dict()
    assert max(float((one[k] - two[k]).abs().max()) for k in one) < 1e-5
    assert (single / "tokenizer.json").read_bytes() == (ddp_train / "tokenizer.json").read_bytes()

    # the stage is usable downstream
    deploy = run_deploy(DEPLOY, ddp_train, out=described / "deploy-ddp", seed=0, progress=False)
    assert read_manifest(deploy).complete


@pytest.mark.slow
def test_resume_needs_the_same_number_of_processes(
    described: Path, ddp_train: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An interrupted 2-process training resumes with --nproc 2 to the same weights; --nproc 1 is refused."""
    out = described / "train-interrupted"
    _interrupted_at_step_2(ddp_train, out)
    args = ["train", "--descriptions", str(described / "describe"), "--config", str(described / "train.toml")]
    assert main([*args, "--out", str(out), "--resume", "--quiet"]) == 2
    assert "written by 2 processes, this run has 1; resume with --nproc 2" in capsys.readouterr().err

    done = _langqd_train(described, out, "--nproc", "2", "--resume")
    assert done.returncode == 0, done.stderr[-3000:]
    assert read_manifest(out).summary["resumed_from"] == 2
    assert {r["weights_sha256"] for r in _ranks(out)} == {_final_digest(ddp_train)}
    # a complete stage resumes to nothing, whatever --nproc
    assert main([*args, "--out", str(out), "--resume", "--quiet"]) == 0


@pytest.fixture(scope="module")
def ddp_steering(described: Path) -> Path:
    """``langqd train --nproc 2`` of the steering policy (the cpu preset's model) into ``steering-ddp``."""
    out = described / "steering-ddp"
    done = _langqd_train(described, out, "--nproc", "2", config="steering.toml")
    assert done.returncode == 0, done.stderr[-3000:]
    return out


@pytest.mark.slow
def test_two_processes_train_the_steering_policy(described: Path, ddp_steering: Path) -> None:
    """Both ranks end bit-identical, rank 0's checkpoint holds their weights, a one-process run is close."""
    ranks = _ranks(ddp_steering)
    assert [r["rank"] for r in ranks] == [0, 1] and all(r["world_size"] == 2 for r in ranks)
    assert ranks[0]["weights_sha256"] == ranks[1]["weights_sha256"]
    from langqd.model import load_steering_checkpoint

    final = load_steering_checkpoint(ddp_steering / "run" / "final").model
    assert weights_digest(final) == ranks[0]["weights_sha256"]
    manifest = read_manifest(ddp_steering)
    assert manifest.complete and manifest.summary["model"] == "steering" and manifest.summary["processes"] == 2
    assert manifest.summary["replica_max_abs_diff"] == 0.0 and manifest.summary["steps"] == 4
    assert manifest.summary["best_step"] == 4 and 0.0 <= manifest.summary["best_val_error"] < 1.0
    metrics = [json.loads(line) for line in (ddp_steering / "run" / "metrics.jsonl").read_text().splitlines()]
    assert metrics[0]["event"] == "start" and metrics[0]["world_size"] == 2
    assert [m["step"] for m in metrics[1:]] == [1, 2, 3, 4]  # rank 0 alone writes the records
    assert "val_mean_error" in metrics[-1]  # rank 0 validated once, at the end

    # every rank took its slots of each one-process batch: the weights of one process, up to float rounding
    single = run_train(STEERING, described / "describe", out=described / "steering-one", seed=0, progress=False)
    assert read_manifest(single).summary.get("processes") is None
    one, two = _steering_weights(single), _steering_weights(ddp_steering)
    assert max(float((one[k] - two[k]).abs().max()) for k in one) < 1e-5
    assert (single / "tokenizer.json").read_bytes() == (ddp_steering / "tokenizer.json").read_bytes()
    assert (single / "split.json").read_bytes() == (ddp_steering / "split.json").read_bytes()

    deploy = run_deploy(DEPLOY, ddp_steering, out=described / "deploy-steering-ddp", seed=0, progress=False)
    assert read_manifest(deploy).complete


@pytest.mark.slow
def test_steering_resume_needs_the_same_number_of_processes(
    described: Path, ddp_steering: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An interrupted 2-process steering training resumes with --nproc 2 to the same weights; --nproc 1 is refused."""
    out = described / "steering-interrupted"
    _interrupted_at_step_2(ddp_steering, out)
    args = ["train", "--descriptions", str(described / "describe"), "--config", str(described / "steering.toml")]
    assert main([*args, "--out", str(out), "--resume", "--quiet"]) == 2
    assert "written by 2 processes, this run has 1; resume with --nproc 2" in capsys.readouterr().err

    done = _langqd_train(described, out, "--nproc", "2", "--resume", config="steering.toml")
    assert done.returncode == 0, done.stderr[-3000:]
    assert read_manifest(out).summary["resumed_from"] == 2
    assert {r["weights_sha256"] for r in _ranks(out)} == {_ranks(ddp_steering)[0]["weights_sha256"]}


def test_nproc_refusals(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Checked before any process starts: exit status 2 and a message naming the setting."""
    args = ["train", "--descriptions", str(tmp_path / "missing"), "--out", str(tmp_path / "t")]
    assert main([*args, "--preset", "cpu", "--nproc", "3"]) == 2  # the cpu preset trains the steering policy
    assert "[train.steering_trainer] n_traj = 128 is not divisible by 3" in capsys.readouterr().err
    (tmp_path / "t.toml").write_text(TRAIN.to_toml())
    assert main([*args, "--config", str(tmp_path / "t.toml"), "--nproc", "3"]) == 2
    assert "batch_size = 4 is not divisible by 3" in capsys.readouterr().err
    assert main([*args, "--config", str(tmp_path / "t.toml"), "--nproc", "0"]) == 2
    assert "--nproc must be an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()
    with pytest.raises(ConfigError, match="n_traj = 128 is not divisible by 3"):
        check_processes(TrainStageConfig.cpu(), 3, out=tmp_path / "t", resume=False)
    check_processes(TrainStageConfig.cpu(), 2, out=tmp_path / "t", resume=False)  # the steering policy, 2 processes
    check_processes(TrainStageConfig.cpu(), 1, out=tmp_path / "t", resume=False)


def test_worker_arguments_are_the_users() -> None:
    """The workers torchrun starts parse to the user's own arguments (without --nproc)."""
    parser = build_parser()
    given = ["train", "--descriptions", "d", "--repertoire", "r", "--out", "o", "--seed", "3", "--config", "c.toml"]
    given += ["--preset", "cpu", "--resume", "--quiet", "--nproc", "4"]
    user = vars(parser.parse_args(given))
    worker = vars(parser.parse_args(_worker_args(parser.parse_args(given))))
    assert worker.pop("nproc") == 1 and user.pop("nproc") == 4
    worker.pop("func"), user.pop("func")
    assert worker == user
    bare = parser.parse_args(["train", "--descriptions", "d", "--out", "o"])
    assert _worker_args(bare) == ["train", "--descriptions", "d", "--out", "o", "--seed", "0"]


def test_torchrun_environment_and_digest() -> None:
    assert not launched_by_torchrun({"RANK": "0", "WORLD_SIZE": "2"})
    assert launched_by_torchrun({"RANK": "1", "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1"})
    torch.manual_seed(0)
    layer = torch.nn.Linear(3, 2)
    before = weights_digest(layer)
    assert weights_digest(layer) == before
    with torch.no_grad():
        layer.weight[0, 0] += 1e-6
    assert weights_digest(layer) != before
