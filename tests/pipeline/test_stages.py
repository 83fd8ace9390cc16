"""Each stage on a tiny budget: its files, its manifest, what the next stage reads, resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from langqd.errors import ConfigError
from langqd.evaluate import load_cases
from langqd.llm import read_descriptions
from langqd.model import TextTokenizer, load_checkpoint, load_steering_checkpoint
from langqd.pipeline import (
    PIPELINE_REPORT_FORMAT,
    AnnotateStageConfig,
    DeployStageConfig,
    RepertoireStageConfig,
    ReportStageConfig,
    TrainStageConfig,
    find_upstream,
    load_deployment,
    read_annotations,
    read_judgements,
    read_manifest,
    read_split,
    run_annotate,
    run_deploy,
    run_repertoire,
    run_report,
    run_train,
)
from langqd.pipeline._manifest import sha256_file
from langqd.qd import Repertoire
from tests.pipeline.conftest import DEPLOY, REPERTOIRE, TINY_STEERING, TRAIN, Chain


def test_repertoire_merges_runs_and_records_them(chain: Chain) -> None:
    manifest = read_manifest(chain.repertoire)
    assert manifest.stage == "repertoire" and manifest.complete and manifest.config == REPERTOIRE.to_json()
    rep = Repertoire.load(manifest.output("repertoire"))
    summary = manifest.summary
    assert len(rep) == summary["elites"] > 20 and summary["elites"] <= sum(summary["run_elites"])  # deduped
    assert len(rep.runs) == 2 and rep.steps == 60 and 0 < summary["coverage"] <= 1
    assert len(set(summary["run_seeds"])) == 2
    history = json.loads(manifest.output("history").read_text())
    assert [len(r["fill"]) for r in history["runs"]] == [6, 6]
    assert (chain.repertoire / "runs" / "run-1" / "run.json").is_file()


def test_repertoire_resumes_after_a_crash_with_the_same_result(chain: Chain, tmp_path: Path) -> None:
    copy = tmp_path / "rep"
    shutil.copytree(chain.repertoire, copy)
    shutil.rmtree(copy / "repertoire")  # killed after the searches, before the merge was saved
    data = json.loads((copy / "manifest.json").read_text())
    data.update(status="running", finished=None, outputs={}, summary={})
    (copy / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="--resume"):
        run_repertoire(REPERTOIRE, out=copy, progress=False)
    run_repertoire(REPERTOIRE, out=copy, resume=True, progress=False)
    assert sha256_file(copy / "repertoire" / "repertoire.npz") == sha256_file(
        chain.repertoire / "repertoire" / "repertoire.npz"
    )
    with pytest.raises(ConfigError, match=r"config\.generations: 6 in the directory, 7 now"):
        run_repertoire(REPERTOIRE.model_copy(update={"generations": 7}), out=copy, resume=True, progress=False)


def test_annotate_hashes_its_input_and_skips_when_done(chain: Chain) -> None:
    manifest = read_manifest(chain.annotate)
    files = manifest.inputs["repertoire"]["files"]
    npz = chain.repertoire / "repertoire" / "repertoire.npz"
    assert files["repertoire/repertoire.npz"] == sha256_file(npz)
    assert manifest.inputs["repertoire"]["dir"] == "../repertoire"
    annotations = read_annotations(chain.annotate)
    assert len(annotations) == read_manifest(chain.repertoire).summary["elites"]
    assert [p.timestep for p in annotations[0].points] == [0, 40, 59]
    before = (chain.annotate / "manifest.json").read_bytes()
    assert run_annotate(AnnotateStageConfig(), chain.repertoire, out=chain.annotate, resume=True) == chain.annotate
    assert (chain.annotate / "manifest.json").read_bytes() == before  # done: nothing rewritten
    with pytest.raises(ConfigError, match="must be a 'repertoire' one"):
        run_annotate(AnnotateStageConfig(), chain.annotate, out=chain.root / "wrong")


def test_describe_writes_the_three_styles_offline(chain: Chain) -> None:
    manifest = read_manifest(chain.describe)
    descriptions = read_descriptions(manifest.output("descriptions"))
    assert len(descriptions) == manifest.summary["descriptions"] == len(read_annotations(chain.annotate))
    assert manifest.summary["backend"] == "template:train:0" and manifest.summary["requests"] == len(descriptions)
    assert set(manifest.summary["styles"]) <= {"request", "instruction", "narrative"}
    assert all(d.text and d.backend == "template:train:0" for d in descriptions)


def test_train_splits_fits_and_checkpoints(chain: Chain) -> None:
    manifest = read_manifest(chain.train)
    train, val, test = read_split(chain.train)
    n = read_manifest(chain.repertoire).summary["elites"]
    assert sorted(np.concatenate([train, val, test]).tolist()) == list(range(n))
    assert len(test) == manifest.summary["test_rows"] > 0
    tokenizer = TextTokenizer.load(manifest.output("tokenizer"))
    assert tokenizer.vocab_size_ == manifest.summary["vocab_size"]
    loaded = load_checkpoint(manifest.output("checkpoint"))
    assert loaded.meta.model_config.n_embd == 32 and loaded.meta.model_config.window == 16
    assert manifest.summary["steps"] == 4 and manifest.summary["best_val_loss"] > 0
    assert manifest.config == TRAIN.to_json()
    assert find_upstream(chain.train, "repertoire") == chain.repertoire.resolve()
    assert set(manifest.inputs) == {"repertoire", "descriptions"}


def test_the_cpu_preset_trains_the_steering_policy_and_deploys_it(chain: Chain, tmp_path: Path) -> None:
    config = TrainStageConfig.cpu(**TINY_STEERING)
    assert config.model == "steering" and TrainStageConfig.paper().model == "transformer"
    train = run_train(config, chain.describe, out=tmp_path / "train", progress=False)
    manifest = read_manifest(train)
    assert manifest.summary["model"] == "steering" and manifest.summary["steps"] == 4
    assert 0.0 <= manifest.summary["best_val_error"] < 1.0 and manifest.summary["best_step"] in (2, 4)
    loaded = load_steering_checkpoint(manifest.output("checkpoint"))
    assert loaded.meta.model_config.horizon == 60 and loaded.meta.model_config.hidden == 32
    deployed = run_deploy(DEPLOY, train, out=tmp_path / "deploy", progress=False)
    assert load_deployment(deployed).n_cases == 4
    with pytest.raises(ConfigError, match=r"steering\.horizon cannot be set"):
        TrainStageConfig.cpu(steering={"horizon": 10})
    with pytest.raises(ConfigError, match=r"steering\.hiden: unknown field"):
        TrainStageConfig.cpu(steering={"hiden": 10})


def test_deploy_uses_the_test_rows(chain: Chain) -> None:
    deployment = load_deployment(chain.deploy)
    meta = json.loads((chain.deploy / "deployment.json").read_text())
    assert deployment.n_cases == 4 and deployment.n_rollouts == 2 and deployment.poses.shape[2] == 60
    assert set(meta["reference_rows"]) <= set(read_split(chain.train)[2].tolist())
    assert meta["policy"] == "transformer" and deployment.seeded
    assert read_manifest(chain.deploy).summary["median_best"] == pytest.approx(deployment.summary().median_best)
    inputs = read_manifest(chain.deploy).inputs["train"]["files"]
    assert "run/best/model.safetensors" in inputs and "split.json" in inputs
    retrieval = load_deployment(chain.deploy_retrieval)
    assert [c.case_id for c in retrieval.cases] == [c.case_id for c in deployment.cases]
    assert np.array_equal(retrieval.poses[:, 0], retrieval.poses[:, 1])  # deterministic: equal rollouts
    assert len(load_cases(chain.deploy / "cases.jsonl")) == 4


def test_deploy_is_reproducible_with_the_same_seed(chain: Chain, tmp_path: Path) -> None:
    again = run_deploy(DEPLOY, chain.train, out=tmp_path / "again", progress=False)
    assert np.array_equal(load_deployment(again).actions, load_deployment(chain.deploy).actions)
    other = run_deploy(DEPLOY, chain.train, out=tmp_path / "other", seed=1, progress=False)
    assert not np.array_equal(load_deployment(other).actions, load_deployment(chain.deploy).actions)


def test_deploy_refuses_a_stage_that_is_not_a_train_stage(chain: Chain, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="must be a 'train' one"):
        run_deploy(DeployStageConfig(), chain.describe, out=tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_evaluate_scores_every_case_with_both_judges(chain: Chain) -> None:
    judgements = read_judgements(chain.evaluate)
    assert set(judgements) == {"event", "path-ndtw(d_th=15)"}
    assert all(len(v) == 4 for v in judgements.values())
    path_scores = [j.score for j in read_judgements(chain.evaluate_retrieval)["path-ndtw(d_th=15)"]]
    assert all(0.0 <= s <= 1.0 for s in path_scores)
    summary = read_manifest(chain.evaluate).summary
    assert summary["cases"] == 4 and set(summary["judges"]) == set(judgements)
    report = json.loads((chain.evaluate / "report.json").read_text())
    assert report["format"] == "langqd.eval-report"
    assert len(read_annotations(chain.evaluate / "annotations.jsonl")) == 4


def test_report_compares_the_policies_with_figures(chain: Chain) -> None:
    data = json.loads((chain.report / "report.json").read_text())
    assert data["format"] == PIPELINE_REPORT_FORMAT
    assert [p["label"] for p in data["policies"]] == ["transformer", "retrieval"]
    assert set(data["pipeline"]) == {"repertoire", "annotate", "describe", "train"}
    for figure in data["figures"]:
        assert (chain.report / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    names = {Path(f).name for f in data["figures"]}
    assert {"repertoire_bds.png", "training_loss.png", "gallery-transformer.png"} <= names
    markdown = (chain.report / "report.md").read_text()
    assert markdown.startswith("# langqd report") and "[retrieval](retrieval/report.md)" in markdown
    assert (chain.report / "transformer" / "report.md").is_file()
    assert (chain.report / "retrieval" / "bd_errors.png").is_file()


def test_report_without_matplotlib_says_so(chain: Chain, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from langqd.pipeline import _report_stage as _report

    monkeypatch.setattr(_report, "_has_matplotlib", lambda: False)
    out = run_report(ReportStageConfig(), [chain.evaluate], out=tmp_path / "r", progress=False)
    data = json.loads((out / "report.json").read_text())
    assert data["figures"] == [] and "matplotlib is not installed" in data["notes"][0]
    assert "pip install 'langqd[plot]'" in (out / "report.md").read_text()
    assert not (out / "figures").exists()


def test_stage_configs_are_checked_before_the_stage_exists(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        run_annotate(AnnotateStageConfig(), tmp_path / "nothing", out=tmp_path / "a")
    with pytest.raises(ConfigError, match="own configuration class"):
        run_repertoire(AnnotateStageConfig(), out=tmp_path / "r")  # type: ignore[arg-type]
    assert RepertoireStageConfig.stage == "repertoire" and not (tmp_path / "a").exists()


def test_map_elites_in_the_repertoire_stage_spans_the_layouts_bounds(tmp_path: Path) -> None:
    """A generated maze of world size 300: the grid covers 0..300 (not the paper's 0..600), the fill is of it."""
    from langqd._core._grid import grid_cells
    from langqd.envs import load_layout

    config = RepertoireStageConfig(
        algorithm="map-elites",
        runs=1,
        generations=3,
        pop_size=8,
        offspring=8,
        archive_add=2,
        episode_steps=60,
        env={"layout": "generated", "generator": {"rows": 3, "cols": 3, "seed": 2, "world_size": 300.0, "objects": 4}},
        map_elites={"cells": (10, 10), "initial_size": 16, "batch_size": 16},
    )
    out = run_repertoire(config, out=tmp_path / "rep", progress=False)
    layout = load_layout(out / "layout.json")
    low, high = (np.asarray(b, dtype=np.float64) for b in layout.bd_bounds)
    assert np.all(high <= 300.0)
    state = json.loads((out / "runs" / "run-0" / "algorithm" / "state.json").read_text())
    assert state["extra"]["bd_low"] == low.tolist() and state["extra"]["bd_high"] == high.tolist()
    rep = Repertoire.load(out / "repertoire")
    cells = np.unique(grid_cells(np.asarray(rep.bds, dtype=np.float64), low, high, (10, 10)))
    assert len(cells) == len(rep)  # one elite per cell of the layout's grid
    fill = json.loads((out / "history.json").read_text())["runs"][0]["fill"]
    assert fill[-1] == pytest.approx(len(cells) / 100)


def test_huge_rollouts_are_refused_before_the_deploy_stage_starts(chain: Chain, tmp_path: Path) -> None:
    out = tmp_path / "deploy"
    with pytest.raises(ConfigError, match=r"n_rollouts = 1000000000 .* would need about [\d.]+ TiB of memory"):
        run_deploy(DEPLOY.model_copy(update={"n_rollouts": 10**9}), chain.train, out=out, progress=False)
    assert not (out / "manifest.json").exists()  # no manifest left "running"


def test_an_endless_config_file_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"config file /dev/zero is larger than 1024 KiB \(or never ends\)"):
        RepertoireStageConfig.from_toml("/dev/zero")


def test_deploy_with_planned_targets_grounds_the_test_prompts(chain: Chain, tmp_path: Path) -> None:
    """The words alone: targets dropped, each held-out prompt planned; BD errors to the plan's end."""
    from langqd.envs import paper_layout
    from langqd.plan import RulePlanner, route

    config = DEPLOY.model_copy(update={"targets": "planned", "policy": "retrieval"})
    out = run_deploy(config, chain.train, out=tmp_path / "planned", progress=False)
    summary = read_manifest(out).summary
    deployment = load_deployment(out)
    assert summary["targets"] == "planned" and deployment.n_cases + summary["refused"] == 4
    given = {c.case_id: c for c in load_deployment(chain.deploy_retrieval).cases}
    layout = paper_layout()
    for case in deployment.cases:  # the recorded target is the plan's end, not the case's final position
        end = route(RulePlanner().plan(case.prompt, layout), layout).points[-1]
        np.testing.assert_allclose(case.target, end)
        assert case.prompt == given[case.case_id].prompt


def test_deploy_refuses_an_unknown_targets_mode() -> None:
    with pytest.raises(ConfigError, match=r"deploy\.targets = 'guessed': Input should be 'given' or 'planned'"):
        DeployStageConfig.cpu(targets="guessed")
