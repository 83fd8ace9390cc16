"""``[train] init``: fine-tuning a steering checkpoint on another maze, and deploying one zero-shot there."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from langqd.envs import generate_maze, save_layout
from langqd.errors import ConfigError
from langqd.evaluate import EvalCase, deploy
from langqd.model import load_policy, pretrained_path
from langqd.pipeline import (
    AnnotateStageConfig,
    DeployStageConfig,
    DescribeStageConfig,
    RepertoireStageConfig,
    TrainStageConfig,
    read_manifest,
    run_annotate,
    run_deploy,
    run_describe,
    run_repertoire,
    run_train,
)
from tests.pipeline.conftest import TINY_STEERING, Chain

QUIET = {"seed": 0, "progress": False}
#: A few fine-tuning steps: the run takes seconds, the policy is (nearly) the shipped one.
FINE_TUNE = {**TINY_STEERING["steering_trainer"], "lr": 3e-5, "min_lr": 3e-6}


@pytest.fixture(scope="module")
def maze_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A generated maze's repertoire (400-step episodes, as the shipped policy's), annotated and described."""
    root = tmp_path_factory.mktemp("init")
    save_layout(generate_maze(seed=5), root / "maze.json")
    config = RepertoireStageConfig.cpu(
        runs=1, pop_size=16, offspring=16, archive_add=8, generations=4, env={"layout": str(root / "maze.json")}
    )
    rep = run_repertoire(config, out=root / "repertoire", **QUIET)
    ann = run_annotate(AnnotateStageConfig.cpu(), rep, out=root / "annotate", **QUIET)
    run_describe(DescribeStageConfig.cpu(), ann, out=root / "describe", **QUIET)
    return root


@pytest.fixture(scope="module")
def fine_tuned(maze_run: Path) -> Path:
    config = TrainStageConfig.cpu(split=(0.6, 0.2, 0.2), init="pretrained", steering_trainer=FINE_TUNE)
    return run_train(config, maze_run / "describe", out=maze_run / "train", **QUIET)


def test_init_starts_from_the_shipped_weights_and_tokenizer(fine_tuned: Path) -> None:
    summary = read_manifest(fine_tuned).summary
    shipped = json.loads((pretrained_path("paper-maze") / "checkpoint.json").read_text())
    assert summary["init"] == "pretrained"
    assert summary["vocab_size"] == shipped["model_config"]["vocab_size"]
    policy = load_policy(fine_tuned / "run" / "best")
    assert policy.model.config.hidden == shipped["model_config"]["hidden"]  # the shipped sizes, not the preset's
    # the tokenizer is the shipped one (its embeddings are indexed by it), not one fitted on this maze
    assert (fine_tuned / "tokenizer.json").read_bytes() == (
        pretrained_path("paper-maze") / "tokenizer.json"
    ).read_bytes()
    # the checkpoint records the maze it was fine-tuned on, so it deploys there by default
    assert policy.layout.name == generate_maze(seed=5).name


def test_fine_tuned_policy_moves_towards_its_targets(fine_tuned: Path) -> None:
    """The documented smallest custom-maze pipeline: a few steps from the shipped weights give a policy that goes.

    Targets: the maze's twelve objects (``position_of``), one rollout each, on the maze the
    checkpoint records; a policy that does not move would end where it started.
    """
    policy = load_policy(fine_tuned / "run" / "best", seed=0)
    layout = policy.layout
    targets = np.stack([layout.position_of(o.name) for o in layout.objects])
    cases = [EvalCase("Go there.", t, case_id=str(i)) for i, t in enumerate(targets)]
    reached = deploy(policy, cases, n_rollouts=1, seed=0, layout=layout, progress=False).reached[:, 0]
    start = np.array([layout.start.x, layout.start.y])
    before, after = np.linalg.norm(targets - start, axis=1), np.linalg.norm(reached - targets, axis=1)
    assert np.median(after) < 0.5 * np.median(before), (after.round(), before.round())


def test_the_shipped_policy_deploys_zero_shot_only_when_asked(maze_run: Path, fine_tuned: Path) -> None:
    with pytest.raises(ConfigError, match="any_layout"):
        run_deploy(DeployStageConfig.cpu(policy="pretrained", max_cases=2), fine_tuned, out=maze_run / "d0", **QUIET)
    assert not (maze_run / "d0" / "deployment.npz").exists()
    config = DeployStageConfig.cpu(policy="pretrained", any_layout=True, max_cases=4, n_rollouts=1)
    dep = run_deploy(config, fine_tuned, out=maze_run / "d1", **QUIET)
    assert read_manifest(dep).summary["policy"] == "pretrained"


def test_load_policy_takes_another_layout_with_any_layout() -> None:
    maze = generate_maze(seed=5)
    with pytest.raises(ConfigError, match="any_layout=True"):
        load_policy(pretrained_path("paper-maze"), layout=maze)
    policy = load_policy(pretrained_path("paper-maze"), layout=maze, any_layout=True)
    assert policy.layout is maze


def test_init_with_other_maze_inputs_is_refused_before_anything_is_written(chain: Chain, tmp_path: Path) -> None:
    # the conftest chain's repertoire has 60-step episodes; the shipped policy was trained for 400
    config = TrainStageConfig.cpu(split=(0.6, 0.2, 0.2), init="pretrained", steering_trainer=FINE_TUNE)
    with pytest.raises(ConfigError, match=r"horizon = 400.*60"):
        run_train(config, chain.describe, out=tmp_path / "t", **QUIET)
    assert not (tmp_path / "t" / "split.json").exists()


@pytest.mark.parametrize(
    ("init", "message"),
    [
        ("no/such/dir", "no checkpoint there"),
        ("pretrained:paper-maze-v1", "holds a transformer"),
        ("pretrained:nothing", "nothing"),
    ],
)
def test_bad_init_gets_one_clear_error(maze_run: Path, tmp_path: Path, init: str, message: str) -> None:
    config = TrainStageConfig.cpu(split=(0.6, 0.2, 0.2), init=init, steering_trainer=FINE_TUNE)
    with pytest.raises(ConfigError, match=message):
        run_train(config, maze_run / "describe", out=tmp_path / "t", **QUIET)


def test_init_refuses_the_settings_it_overrides() -> None:
    with pytest.raises(ConfigError, match=r"steering\.hidden would be ignored"):
        TrainStageConfig.cpu(init="pretrained", steering={"hidden": 64})
    with pytest.raises(ConfigError, match="vocab_size would be ignored"):
        TrainStageConfig.cpu(init="pretrained", vocab_size=300)
    with pytest.raises(ConfigError, match="needs model = 'steering'"):
        TrainStageConfig.cpu(init="pretrained", model="transformer")
    # the preset's own values, as `langqd config show` prints them, are accepted back
    config = TrainStageConfig.cpu(init="pretrained")
    assert TrainStageConfig.model_validate(config.to_json()).init == "pretrained"
