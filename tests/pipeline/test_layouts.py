"""Issue 14: the layout and the sensors flow with the run, from the repertoire stage to the report and `generate`."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from langqd.envs import MazeConfig, generate_maze, layout_to_json, load_layout, paper_layout, save_layout
from langqd.errors import ConfigError, InputError
from langqd.pipeline import (
    AnnotateStageConfig,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    ReportStageConfig,
    TrainStageConfig,
    read_manifest,
    run_annotate,
    run_deploy,
    run_describe,
    run_evaluate,
    run_repertoire,
    run_report,
    run_train,
    run_world,
)
from tests.pipeline.conftest import DEPLOY, REPERTOIRE, TRAIN, Chain

#: Objects with none of the paper's names (two with synonyms: "fish tank", "bookcase"); seed 1: the piano at the start.
OBJECTS = ["lamp", "piano", "aquarium", "bookshelf"]
#: Every word naming a paper object (names and synonyms), as whole words.
PAPER_WORDS = re.compile(
    r"\b(" + "|".join(re.escape(w) for o in paper_layout().objects for w in (o.name, *o.aliases)) + r")\b",
    re.IGNORECASE,
)
QUIET: dict[str, Any] = {"seed": 0, "progress": False}
GENERATED = {"layout": "generated", "generator": {"rows": 4, "cols": 4, "loops": 2, "seed": 1, "objects": OBJECTS}}
STEERING_TRAINER = {
    "max_steps": 4,
    "warmup_steps": 1,
    "n_traj": 4,
    "steps_per_traj": 4,
    "eval_every": 4,
    "val_cases": 2,
    "checkpoint_every": 2,
    "log_every": 1,
    "num_threads": 1,
}
STEERING = TrainStageConfig.cpu(
    split=(0.6, 0.2, 0.2),
    max_val_rows=2,
    steering={"hidden": 32, "n_block": 1, "cross_at": [0]},
    steering_trainer=STEERING_TRAINER,
)


@dataclass(frozen=True)
class Run:
    repertoire: Path
    annotate: Path
    describe: Path
    train: Path
    deploy: Path
    evaluate: Path
    report: Path
    figure_text: list[str]


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """Every stage, quick budgets, on a generated maze whose objects have none of the paper's names."""
    import langqd.pipeline._report_figures as report_module

    root = tmp_path_factory.mktemp("generated")
    texts: list[str] = []
    original = report_module._png

    def capture(fig: Any, path: Path) -> str:  # the text drawn in every report figure
        texts.extend(t.get_text() for ax in fig.axes for t in ax.texts)
        return original(fig, path)

    config = RepertoireStageConfig.create(**{**REPERTOIRE.model_dump(exclude={"env"}), "runs": 1, "env": GENERATED})
    rep = run_repertoire(config, out=root / "repertoire", **QUIET)
    ann = run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", **QUIET)
    desc = run_describe(DescribeStageConfig(), ann, out=root / "describe", **QUIET)
    train = run_train(TRAIN, desc, out=root / "train", **QUIET)
    dep = run_deploy(DEPLOY, train, out=root / "deploy", **QUIET)
    ev = run_evaluate(EvaluateStageConfig(), dep, out=root / "evaluate", **QUIET)
    pytest.MonkeyPatch.setattr(pytest.MonkeyPatch(), report_module, "_png", capture)
    try:
        rpt = run_report(ReportStageConfig(gallery=2), [ev], out=root / "report", **QUIET)
    finally:
        report_module._png = original
    return Run(rep, ann, desc, train, dep, ev, rpt, texts)


def test_the_repertoire_records_the_whole_layout(generated: Run) -> None:
    manifest = read_manifest(generated.repertoire)
    layout = load_layout(manifest.output("layout"))
    assert [o.name for o in layout.objects] == OBJECTS
    assert manifest.summary["layout"] == layout.name and manifest.summary["objects"] == OBJECTS
    expected = generate_maze(4, 4, loops=2, seed=1, objects=OBJECTS)
    assert layout_to_json(layout) == layout_to_json(expected)
    # every later stage reads it through its inputs, and hashes the file
    for stage in (generated.annotate, generated.train, generated.deploy, generated.evaluate):
        assert run_world(stage).layout.name == layout.name
    assert "layout.json" in read_manifest(generated.annotate).inputs["repertoire"]["files"]


def test_descriptions_judgements_and_figures_use_the_layout_names(generated: Run) -> None:
    descriptions = (generated.describe / "descriptions.jsonl").read_text(encoding="utf-8")
    texts = [json.loads(line).get("text", "") for line in descriptions.splitlines() if '"text"' in line]
    assert texts and not [t for t in texts if PAPER_WORDS.search(t)]
    assert any(name in " ".join(texts) for name in OBJECTS)
    annotated = (generated.evaluate / "annotations.jsonl").read_text(encoding="utf-8")
    assert any(name in annotated for name in OBJECTS) and not PAPER_WORDS.search(annotated)
    judged = (generated.evaluate / "judgements.jsonl").read_text(encoding="utf-8")
    assert judged.strip() and not PAPER_WORDS.search(judged)
    report = json.loads((generated.report / "report.json").read_text(encoding="utf-8"))
    assert report["layout"]["objects"] == OBJECTS
    assert not PAPER_WORDS.search((generated.report / "report.md").read_text(encoding="utf-8"))
    drawn = " ".join(generated.figure_text)
    assert all(name in drawn for name in OBJECTS), drawn
    assert not PAPER_WORDS.search(drawn)


def test_inputs_of_two_mazes_are_refused(generated: Run, chain: Chain, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="two different mazes") as err:
        run_report(ReportStageConfig(figures=False), [chain.evaluate, generated.evaluate], out=tmp_path / "r", **QUIET)
    assert "paper-maze" in str(err.value) and "maze-4x4" in str(err.value)
    with pytest.raises(ConfigError, match="the descriptions and the repertoire were made on two different mazes"):
        run_train(TRAIN, generated.describe, repertoire=chain.repertoire, out=tmp_path / "t", **QUIET)
    assert not (tmp_path / "r").exists() and not (tmp_path / "t").exists()


def test_a_legacy_repertoire_without_a_layout_is_the_paper_maze(chain: Chain, tmp_path: Path) -> None:
    import shutil

    old = tmp_path / "repertoire"
    shutil.copytree(chain.repertoire, old)
    data = json.loads((old / "manifest.json").read_text(encoding="utf-8"))
    del data["outputs"]["layout"]
    (old / "layout.json").unlink()
    (old / "manifest.json").write_text(json.dumps(data), encoding="utf-8")
    world = run_world(old)
    assert world.layout.name == "paper-maze" and not world.recorded
    assert run_world(chain.repertoire).recorded


def test_generate_deploys_on_the_checkpoint_layout_and_refuses_another(generated: Run, tmp_path: Path) -> None:
    from langqd.generate import generate
    from langqd.model import load_checkpoint
    from langqd.pipeline._train_stage import checkpoint_dir

    checkpoint = checkpoint_dir(generated.train, "best")
    layout = run_world(generated.train).layout
    meta = load_checkpoint(checkpoint).meta
    assert layout_to_json(meta.layout) == layout_to_json(layout) and meta.maze["episode_steps"] == 60
    result = generate("Go to the piano.", (300.0, 300.0), out=tmp_path / "g", checkpoint=checkpoint, figure=False)
    assert result.layout == layout.name
    same = save_layout(layout, tmp_path / "same.json")
    assert generate(
        "Go to the lamp.", (300, 300), out=tmp_path / "g2", checkpoint=checkpoint, layout=same, figure=False
    ).layout
    paper = save_layout(paper_layout(), tmp_path / "paper.json")
    with pytest.raises(ConfigError, match=r"was trained on layout 'maze-4x4.*--layout .*paper.json.*differs"):
        generate("Go to the lamp.", (300, 300), out=tmp_path / "g3", checkpoint=checkpoint, layout=paper)
    # the shipped checkpoint is the paper's maze: another layout is refused
    with pytest.raises(ConfigError, match="trained on layout 'paper-maze'"):
        generate("Go to the lamp.", (300, 300), out=tmp_path / "g4", layout=same, figure=False)


def test_the_shipped_checkpoints_say_they_are_the_paper_maze() -> None:
    from langqd.model import checkpoint_world, pretrained_path

    for name in ("paper-maze", "paper-maze-v1"):
        layout, _ = checkpoint_world(pretrained_path(name))
        assert layout is not None and layout_to_json(layout) == layout_to_json(paper_layout())
        raw = json.loads((pretrained_path(name) / "checkpoint.json").read_text(encoding="utf-8"))
        assert raw["layout"]["name"] == "paper-maze"


def test_seven_lasers_through_the_pipeline(tmp_path: Path) -> None:
    """Another sensor set: the model takes its observation size from the data and refuses another one."""
    from langqd.model import load_policy
    from langqd.pipeline._train_stage import checkpoint_dir

    angles = [90.0, 60.0, 30.0, 0.0, -30.0, -60.0, -90.0]
    env = {"laser_angles_deg": angles, "laser_range": 150.0}
    base = REPERTOIRE.model_dump(exclude={"env"})
    config = RepertoireStageConfig.create(**{**base, "runs": 1, "env": env, "layer_sizes": [9, 10, 2]})
    rep = run_repertoire(config, out=tmp_path / "repertoire", **QUIET)
    ann = run_annotate(AnnotateStageConfig(), rep, out=tmp_path / "annotate", **QUIET)
    desc = run_describe(DescribeStageConfig(), ann, out=tmp_path / "describe", **QUIET)
    train = run_train(STEERING, desc, out=tmp_path / "train", **QUIET)
    dep = run_deploy(DEPLOY, train, out=tmp_path / "deploy", **QUIET)
    observations = np.load(dep / "rollouts.npz")["observations"]
    assert observations.shape[-1] == 9
    assert float(observations[..., :7].max()) > 100.0  # the 150-unit range, not the default 100
    policy = load_policy(checkpoint_dir(train, "best"))
    assert policy.maze == MazeConfig(laser_angles_deg=tuple(angles), laser_range=150.0, episode_steps=60)
    conditioned = policy.condition(["Go to the fridge."], np.array([[300.0, 300.0]]))
    conditioned.reset(1)
    with pytest.raises(InputError, match=r"\(1, 9\).*\(1, 5\)"):
        conditioned.act(np.zeros((1, 5)))
