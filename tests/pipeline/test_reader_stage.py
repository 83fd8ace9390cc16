"""The route reader through the pipeline: ``[train] reader`` fits it, ``[deploy] reader`` reads the prompts with it."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import langqd.pipeline._train_reader
from langqd.envs import MazeConfig
from langqd.errors import ConfigError
from langqd.evaluate import EvalCase, deploy
from langqd.llm import read_descriptions
from langqd.model import (
    LoadedReader,
    RouteReader,
    RouteReaderConfig,
    SteeringConfig,
    SteeringModel,
    SteeringPolicy,
    TextTokenizer,
    load_route_reader,
)
from langqd.model._pretrained import _root
from langqd.pipeline import (
    AnnotateStageConfig,
    DeployStageConfig,
    DescribeStageConfig,
    TrainStageConfig,
    load_deployment,
    read_manifest,
    read_split,
    run_annotate,
    run_deploy,
    run_describe,
    run_repertoire,
    run_train,
)
from tests.pipeline.conftest import DEPLOY, REPERTOIRE, TINY_STEERING, TRAIN

QUIET: dict[str, Any] = {"seed": 0, "progress": False}
READER_FILES = ("reader.json", "reader.safetensors", "tokenizer.json")

#: The cpu preset's steering policy, shrunk to a few seconds, with a 5-step route reader of width 16.
STEERING = TrainStageConfig.cpu(
    **TINY_STEERING,
    reader=True,
    reader_steps=5,
    reader_width=16,
)
#: A few cases, one rollout each.
FEW = DEPLOY.model_copy(update={"max_cases": 3, "n_rollouts": 1})


@pytest.fixture(scope="module")
def described(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("reader-chain")
    rep = run_repertoire(REPERTOIRE, out=root / "repertoire", **QUIET)
    ann = run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", **QUIET)
    return run_describe(DescribeStageConfig(), ann, out=root / "describe", **QUIET)


@pytest.fixture(scope="module")
def with_reader(described: Path) -> Path:
    return run_train(STEERING, described, out=described.parent / "train-reader", **QUIET)


@pytest.fixture(scope="module")
def without_reader(described: Path) -> Path:
    config = STEERING.model_copy(update={"reader": False})
    return run_train(config, described, out=described.parent / "train-plain", **QUIET)


@pytest.fixture
def reads(monkeypatch: pytest.MonkeyPatch) -> list[tuple[list[str], np.ndarray]]:
    """Every ``RouteReader.read`` call: the prompts and the targets it read them with."""
    calls: list[tuple[list[str], np.ndarray]] = []
    original = RouteReader.read

    def spy(self: RouteReader, tokenizer: TextTokenizer, prompts: Any, targets: Any, **kw: Any) -> Any:
        calls.append((list(prompts), np.array(targets, dtype=np.float64)))
        return original(self, tokenizer, prompts, targets, **kw)

    monkeypatch.setattr(RouteReader, "read", spy)
    return calls


# -- configuration ----------------------------------------------------------------------------------------
def test_the_reader_fields_default_off_and_need_the_steering_policy() -> None:
    for config in (TrainStageConfig(), TrainStageConfig.cpu()):
        assert (config.reader, config.reader_steps, config.reader_width) == (False, 2000, 96)
    assert DeployStageConfig().reader is False and DeployStageConfig.cpu().reader is False
    with pytest.raises(ConfigError, match=r"reader = true needs model = 'steering'"):
        TrainStageConfig.cpu(model="transformer", reader=True)
    with pytest.raises(ConfigError, match=r"reader = true needs model = 'steering'"):  # the paper preset's model
        TrainStageConfig.from_toml({"train": {"reader": True}})
    with pytest.raises(ConfigError, match=r"reader_steps = 0"):
        TrainStageConfig.cpu(reader=True, reader_steps=0)
    with pytest.raises(ConfigError, match=r"reader_width = 8"):
        TrainStageConfig.cpu(reader=True, reader_width=8)
    # refused before the stage, not after the policy's training (the reader's 4 heads must divide the width)
    with pytest.raises(ConfigError, match=r"reader_width must be a multiple of 4.*got 18"):
        TrainStageConfig.cpu(reader=True, reader_width=18)
    assert TrainStageConfig.cpu(reader=False).model == "steering"


def test_the_reader_fields_round_trip_through_toml() -> None:
    text = STEERING.to_toml()
    assert "reader = true\nreader_steps = 5\nreader_width = 16\n" in text
    assert TrainStageConfig.from_toml(tomllib.loads(text)) == STEERING
    assert TrainStageConfig.from_toml(tomllib.loads(text), preset="cpu") == STEERING
    deploy_config = DeployStageConfig.cpu(reader=True)
    text = deploy_config.to_toml()
    assert "reader = true" in text
    assert DeployStageConfig.from_toml(tomllib.loads(text)) == deploy_config


# -- the train stage --------------------------------------------------------------------------------------
def test_a_steering_train_stage_fits_the_reader_on_its_training_rows(with_reader: Path, described: Path) -> None:
    manifest = read_manifest(with_reader)
    assert manifest.complete and manifest.config == STEERING.to_json()
    assert TrainStageConfig.create(**manifest.config) == STEERING
    assert manifest.outputs["reader"] == "reader" and manifest.output("reader") == with_reader / "reader"
    for name in READER_FILES:
        assert (with_reader / "reader" / name).is_file(), name
    loaded = load_route_reader(with_reader / "reader")
    assert isinstance(loaded, LoadedReader)
    tokenizer = TextTokenizer.load(manifest.output("tokenizer"))
    config = loaded.model.config
    assert config.d_model == 16 and config.horizon == 60 and config.vocab_size == tokenizer.vocab_size_
    # the stage's tokenizer, not one of its own
    assert (with_reader / "reader" / "tokenizer.json").read_bytes() == manifest.output("tokenizer").read_bytes()
    train_rows = set(read_split(with_reader)[0].tolist())
    texts = read_descriptions(read_manifest(described).output("descriptions"))
    used = [d for d in texts if d.trajectory_index in train_rows and d.valid and d.text.strip()]
    assert loaded.extra["examples"] == len(used) < len(texts)  # the training rows' descriptions only
    assert loaded.extra["trainer"]["max_steps"] == 5
    summary = manifest.summary["reader"]
    assert summary == loaded.extra["final"] and summary["step"] == 5.0 and "lr" not in summary
    assert summary["val_point_error"] is None or summary["val_point_error"] >= 0  # standard JSON, never NaN
    routes = loaded.read(["go to the fridge"], [[300.0, 300.0]])
    assert len(routes) == 1 and len(routes[0]) <= config.slots


def test_a_train_stage_without_reader_writes_none(without_reader: Path) -> None:
    manifest = read_manifest(without_reader)
    assert manifest.complete and "reader" not in manifest.outputs and "reader" not in manifest.summary
    assert not (without_reader / "reader").exists()


def test_a_resumed_train_stage_keeps_its_reader(
    with_reader: Path, described: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    copy = with_reader.parent / "train-resumed"
    shutil.copytree(with_reader, copy)
    data = json.loads((copy / "manifest.json").read_text())
    data.update(status="running", finished=None, outputs={}, summary={})  # killed after the reader was written
    (copy / "manifest.json").write_text(json.dumps(data))
    before = {
        name: ((copy / "reader" / name).read_bytes(), (copy / "reader" / name).stat().st_mtime_ns)
        for name in READER_FILES
    }

    def refit(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the resumed stage fitted its reader again")

    monkeypatch.setattr(langqd.pipeline._train_reader.RouteReaderTrainer, "fit", refit)
    with pytest.raises(ConfigError, match=r"config\.reader_steps: 5 in the directory, 6 now"):
        run_train(STEERING.model_copy(update={"reader_steps": 6}), described, out=copy, resume=True, progress=False)
    run_train(STEERING, described, out=copy, resume=True, progress=False)
    after = {
        name: ((copy / "reader" / name).read_bytes(), (copy / "reader" / name).stat().st_mtime_ns)
        for name in READER_FILES
    }
    assert after == before
    manifest = read_manifest(copy)
    assert manifest.complete and manifest.outputs["reader"] == "reader"
    assert manifest.summary["reader"] == read_manifest(with_reader).summary["reader"]


# -- the deploy stage -------------------------------------------------------------------------------------
def test_deploy_with_the_reader_reads_each_prompt(
    with_reader: Path, tmp_path: Path, reads: list[tuple[list[str], np.ndarray]]
) -> None:
    out = run_deploy(FEW.model_copy(update={"reader": True}), with_reader, out=tmp_path / "deploy", progress=False)
    manifest = read_manifest(out)
    assert manifest.complete and manifest.config["reader"] is True
    deployment = load_deployment(out)
    assert deployment.n_cases == 3 and deployment.n_rollouts == 1
    assert np.isfinite(deployment.poses).all()
    prompts = [case.prompt for case in deployment.cases]
    assert sorted(p for call, _ in reads for p in call) == sorted(prompts)  # every case's words were read
    given = np.concatenate([targets for _, targets in reads])
    np.testing.assert_allclose(np.sort(given, axis=0), np.sort(np.stack([c.target for c in deployment.cases]), axis=0))
    reads.clear()
    plain = run_deploy(FEW, with_reader, out=tmp_path / "plain", progress=False)  # reader = false: no reading
    assert reads == [] and load_deployment(plain).n_cases == 3


def test_deploy_with_the_reader_needs_a_train_stage_that_fitted_one(without_reader: Path, tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    with pytest.raises(ConfigError, match=r"holds no route reader; train with \[train\] reader = true"):
        run_deploy(FEW.model_copy(update={"reader": True}), without_reader, out=out, progress=False)
    assert not (out / "manifest.json").exists()  # refused before the stage started: no --resume needed
    assert load_deployment(run_deploy(FEW, without_reader, out=out, progress=False)).n_cases == 3


def test_deploy_with_the_reader_refuses_a_policy_it_cannot_steer(
    with_reader: Path, described: Path, tmp_path: Path
) -> None:
    for policy in ("retrieval", "random"):
        config = FEW.model_copy(update={"reader": True, "policy": policy})
        with pytest.raises(ConfigError, match=rf"reader = true needs a steering policy, not policy = '{policy}'"):
            run_deploy(config, with_reader, out=tmp_path / policy, progress=False)
        assert not (tmp_path / policy / "manifest.json").exists()
    transformer = run_train(TRAIN, described, out=tmp_path / "train-transformer", progress=False)
    with pytest.raises(ConfigError, match="reader = true needs a steering policy"):
        run_deploy(FEW.model_copy(update={"reader": True}), transformer, out=tmp_path / "t", progress=False)


@pytest.mark.skipif((_root() / "paper-maze-reader").exists(), reason="a pretrained route reader is shipped")
def test_deploy_of_the_pretrained_policy_with_a_reader_says_none_is_shipped(with_reader: Path, tmp_path: Path) -> None:
    config = FEW.model_copy(update={"reader": True, "policy": "pretrained"})
    with pytest.raises(ConfigError, match=r"no pretrained route reader for 'paper-maze'; shipped for: \[\]"):
        run_deploy(config, with_reader, out=tmp_path / "deploy", progress=False)
    assert not (tmp_path / "deploy" / "manifest.json").exists()


# -- evaluate.deploy with prompt-only cases ---------------------------------------------------------------
PROMPTS = ["go to the fridge", "visit the red tile then stop at the sofa"]
HORIZON = 30


def tiny_policy() -> tuple[SteeringPolicy, LoadedReader]:
    """An untrained steering policy and an untrained reader sure that each slot holds a waypoint."""
    tokenizer = TextTokenizer(vocab_size=200, min_frequency=1).fit(PROMPTS * 2)
    torch.manual_seed(0)
    steering = SteeringConfig(
        vocab_size=tokenizer.vocab_size_,
        max_text=24,
        text_embd=16,
        text_layers=1,
        hidden=16,
        n_block=1,
        cross_at=(0,),
        frequencies=2,
        horizon=HORIZON,
    )
    policy = SteeringPolicy(SteeringModel(steering), tokenizer, seed=1)
    config = RouteReaderConfig(
        vocab_size=tokenizer.vocab_size_, max_text=24, slots=2, d_model=16, heads=2, layers=1, horizon=HORIZON
    )
    model = RouteReader(config).eval()
    with torch.no_grad():
        model.head.weight[3].zero_()
        model.head.bias[3] = 6.0
    return policy, LoadedReader(model, tokenizer, {"note": "test"})


def test_deploy_of_prompt_only_cases_reads_them_with_the_policy_s_reader(
    monkeypatch: pytest.MonkeyPatch, reads: list[tuple[list[str], np.ndarray]]
) -> None:
    policy, reader = tiny_policy()
    cases = [EvalCase(prompt, None, f"case-{i}") for i, prompt in enumerate(PROMPTS)]
    ends = np.array([r.points[-1] for r in policy.routes(PROMPTS)])

    def follow(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the planner's route was followed")

    monkeypatch.setattr(SteeringPolicy, "follow", follow)
    maze = MazeConfig(episode_steps=HORIZON)
    deployment = deploy(policy.with_reader(reader), cases, n_rollouts=2, seed=0, config=maze, progress=False)
    assert deployment.n_cases == 2 and deployment.poses.shape == (2, 2, HORIZON, 3)
    for case, end in zip(deployment.cases, ends, strict=True):  # the recorded target is the plan's end
        np.testing.assert_allclose(case.target, end)
    assert len(reads) == 1
    prompts, targets = reads[0]
    assert prompts == [p for p in PROMPTS for _ in range(2)]
    np.testing.assert_allclose(targets, np.repeat(ends, 2, axis=0))  # the reader is given the plans' ends
    with pytest.raises(AssertionError, match="the planner's route was followed"):  # without a reader: followed
        deploy(policy, cases, n_rollouts=2, seed=0, config=maze, progress=False)


def test_the_route_reader_preset_configures_its_stages() -> None:
    """examples/route-reader.toml: a route-diverse repertoire, a steering policy with a reader, a reading deploy."""
    from langqd.pipeline._registry import load_config

    preset = Path(__file__).resolve().parents[2] / "examples" / "route-reader.toml"
    repertoire = load_config("repertoire", preset)
    assert repertoire.novelty_search().descriptor == "route" and repertoire.novelty_search().route_points == 4
    train = load_config("train", preset)
    assert isinstance(train, TrainStageConfig) and train.model == "steering" and train.reader
    deploy = load_config("deploy", preset)
    assert isinstance(deploy, DeployStageConfig) and deploy.reader
