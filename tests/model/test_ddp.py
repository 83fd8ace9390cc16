"""Multi-process data parallel: torchrun with 2 gloo processes on this machine, against one process.

``test_two_processes_match_one`` is the slow one (a subprocess running torchrun; about 10-20 s,
most of it two Python + torch start-ups): marked ``slow``, still run by default.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from langqd.errors import ConfigError
from langqd.model import DDPJob, KMeansActionCodec, LanguageBDTransformer, TextTokenizer, TrainConfig, Trainer
from langqd.model._batches import Batches as _Batches
from langqd.model._ddp import _load_factory, main, process_group
from langqd.model._dist import DistContext, dist_context
from tests.model.test_train import tiny_model_config, tiny_setup, tiny_train_config

ROOT = Path(__file__).resolve().parents[2]
JOB_DIR_ENV = "LANGQD_TEST_DDP_DIR"


def _config() -> TrainConfig:
    return tiny_train_config(max_steps=8, eval_every=4, checkpoint_every=4, log_every=2, batch_size=6)


def make_job() -> DDPJob:
    """The torchrun factory: tokenizer and codec come from files, so every rank gets the very same ones.

    (Fitting a tokenizer in each process would be fragile: HF ``tokenizers`` breaks frequency
    ties differently from one process to the next.)
    """
    directory = Path(os.environ[JOB_DIR_ENV])
    tok = TextTokenizer.load(directory / "tokenizer.json")
    codec = KMeansActionCodec.load(directory / "codec.json")
    train, val, _, _ = tiny_setup(window=8, tokenizer=tok, codec=codec)
    model = LanguageBDTransformer(tiny_model_config(tok, dropout=0.0), seed=0)
    return DDPJob(model, train, val, tok, codec, config=_config())


def test_one_process_context() -> None:
    ctx = dist_context()
    assert ctx == DistContext(0, 1, 1) and not ctx.distributed and ctx.is_main
    with process_group() as inside:  # no torchrun variables: nothing is initialised
        assert inside == DistContext()
    assert not torch.distributed.is_initialized()


def test_batches_split_the_global_batch_over_ranks() -> None:
    train, _, _, _ = tiny_setup(window=8)
    cfg = tiny_train_config(batch_size=6)
    whole = _Batches(train, cfg, DistContext(0, 1, 1))
    halves = [_Batches(train, cfg, DistContext(r, 2, 2)) for r in range(2)]
    assert whole.steps_per_epoch == halves[0].steps_per_epoch == 3 and halves[0].local_batch == 3
    streams = [whole.from_step(0), *(h.from_step(0) for h in halves)]
    for _ in range(5):  # across an epoch boundary
        (e, full), (e0, part0), (e1, part1) = (next(s) for s in streams)
        assert e == e0 == e1
        ranks = torch.cat([part0["trajectory_index"], part1["trajectory_index"]]).sort().values
        assert torch.equal(full["trajectory_index"].sort().values, ranks)
    # resuming at step s continues the same order
    again = whole.from_step(4)
    step4 = [b for _, (_, b) in zip(range(5), whole.from_step(0), strict=False)][4]
    assert torch.equal(next(again)[1]["observations"], step4["observations"])
    with pytest.raises(ConfigError, match="not divisible"):
        _Batches(train, cfg, DistContext(0, 4, 4))


def test_factory_spec_errors() -> None:
    with pytest.raises(ConfigError, match="module:function"):
        _load_factory("no_colon")
    with pytest.raises(ConfigError, match="cannot import"):
        _load_factory("langqd_no_such_module:f")
    with pytest.raises(ConfigError, match="no callable"):
        _load_factory("langqd.model._ddp:nothing_here")


def test_main_runs_in_one_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    _, _, tok, codec = tiny_setup()
    tok.save(tmp_path / "tokenizer.json")
    codec.save(tmp_path / "codec.json")
    monkeypatch.setenv(JOB_DIR_ENV, str(tmp_path))
    for var in ("RANK", "WORLD_SIZE"):
        monkeypatch.delenv(var, raising=False)
    assert main(["--factory", "tests.model.test_ddp:make_job", "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["rank"] == 0 and report["world_size"] == 1 and report["steps"] == 8
    assert (tmp_path / "run" / "final" / "model.safetensors").is_file()


@pytest.mark.slow
def test_two_processes_match_one(tmp_path: Path) -> None:
    """torchrun --nproc_per_node 2: both ranks finish with identical weights equal to a one-process run."""
    _, _, tok, codec = tiny_setup()
    tok.save(tmp_path / "tokenizer.json")
    codec.save(tmp_path / "codec.json")
    out = tmp_path / "ddp"
    env = {
        **os.environ,
        JOB_DIR_ENV: str(tmp_path),
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
        "OMP_NUM_THREADS": "1",
    }
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "langqd.model._ddp",
        "--factory",
        "tests.model.test_ddp:make_job",
        "--out",
        str(out),
        "--no-progress",
    ]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    reports = [json.loads(line) for line in done.stdout.splitlines() if line.startswith('{"')]
    assert sorted(r["rank"] for r in reports) == [0, 1]
    assert all(r["world_size"] == 2 and r["steps"] == 8 for r in reports)
    assert all(r["replica_max_abs_diff"] == 0.0 for r in reports)  # the two replicas agree exactly
    assert reports[0]["best_val_loss"] == reports[1]["best_val_loss"]
    # rank 0 wrote the files
    for name in ("final/model.safetensors", "best/checkpoint.json", "checkpoints/step-00000008/train_state.json"):
        assert (out / name).is_file(), name
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert metrics[0]["event"] == "start" and metrics[0]["world_size"] == 2
    assert [m["step"] for m in metrics[1:]] == [2, 4, 6, 8]  # one line per record: rank 0 only

    # the same job in one process: same global batches, so the same weights up to float rounding
    os.environ[JOB_DIR_ENV] = str(tmp_path)
    try:
        job = make_job()
    finally:
        del os.environ[JOB_DIR_ENV]
    assert job.config is not None
    single = Trainer(job.config).fit(
        job.model, job.train_dataset, job.val_dataset, tmp_path / "one", tokenizer=tok, codec=codec, progress=False
    )
    from langqd.model import load_checkpoint

    ddp_model = load_checkpoint(out / "final").model
    diffs = {k: float((v - job.model.state_dict()[k]).abs().max()) for k, v in ddp_model.state_dict().items()}
    assert max(diffs.values()) < 1e-5, sorted(diffs.items(), key=lambda kv: -kv[1])[:3]
    assert reports[0]["best_val_loss"] == pytest.approx(single.best_val_loss, rel=1e-4)
