"""A tiny pipeline, built once per session, and the loopback LLM server of ``tests/llm``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from langqd.pipeline import (
    AnnotateStageConfig,
    DeployStageConfig,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    ReportStageConfig,
    TrainStageConfig,
    run_annotate,
    run_deploy,
    run_describe,
    run_evaluate,
    run_repertoire,
    run_report,
    run_train,
)
from tests.llm.conftest import api_key, closed_port, llm_server  # noqa: F401  (fixtures reused here)

#: Budgets small enough for a whole pipeline in a few seconds.
REPERTOIRE = RepertoireStageConfig.cpu(
    runs=2, pop_size=10, offspring=10, archive_add=4, generations=6, episode_steps=60, checkpoint_every=2
)
TRAIN = TrainStageConfig.cpu(
    model="transformer",
    split=(0.6, 0.2, 0.2),
    transformer={"n_embd": 32, "n_head": 2, "window": 16, "offset_hidden": 32, "cls_hidden": 16},
    trainer={
        "max_steps": 4,
        "warmup_steps": 1,
        "batch_size": 4,
        "eval_every": 4,
        "checkpoint_every": 2,
        "log_every": 1,
        "num_threads": 1,
    },
)
#: The cpu preset's steering policy shrunk to a few seconds: ``TrainStageConfig.cpu(**TINY_STEERING)``.
TINY_STEERING: dict[str, Any] = {
    "split": (0.6, 0.2, 0.2),
    "steering": {"hidden": 32, "n_block": 2, "cross_at": [0], "text_embd": 32, "frequencies": 2},
    "steering_trainer": {
        "max_steps": 4,
        "warmup_steps": 1,
        "n_traj": 4,
        "steps_per_traj": 2,
        "eval_every": 2,
        "val_cases": 3,
        "checkpoint_every": 2,
        "num_threads": 1,
    },
}
DEPLOY = DeployStageConfig.cpu(max_cases=4, n_rollouts=2, num_threads=1)


@dataclass(frozen=True)
class Chain:
    root: Path
    repertoire: Path
    annotate: Path
    describe: Path
    train: Path
    deploy: Path
    deploy_retrieval: Path
    evaluate: Path
    evaluate_retrieval: Path
    report: Path


@pytest.fixture(scope="session")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Chain:
    root = tmp_path_factory.mktemp("chain")
    quiet = {"seed": 0, "progress": False}
    rep = run_repertoire(REPERTOIRE, out=root / "repertoire", **quiet)
    ann = run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", **quiet)
    desc = run_describe(DescribeStageConfig(), ann, out=root / "describe", **quiet)
    train = run_train(TRAIN, desc, out=root / "train", **quiet)
    dep = run_deploy(DEPLOY, train, out=root / "deploy", **quiet)
    dep_r = run_deploy(DEPLOY.model_copy(update={"policy": "retrieval"}), train, out=root / "deploy-r", **quiet)
    ev = run_evaluate(EvaluateStageConfig(), dep, out=root / "evaluate", **quiet)
    ev_r = run_evaluate(EvaluateStageConfig(), dep_r, out=root / "evaluate-r", **quiet)
    rpt = run_report(ReportStageConfig(gallery=2), [ev, ev_r], out=root / "report", **quiet)
    return Chain(root, rep, ann, desc, train, dep, dep_r, ev, ev_r, rpt)
