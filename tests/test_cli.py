"""The command line: every stage subcommand, config show, exit code 2 before any work, the quick demo with resume."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from langqd.cli import COMMANDS, build_parser, main
from langqd.envs import paper_layout
from langqd.pipeline import STAGES, RepertoireStageConfig, read_manifest
from langqd.qd import NoveltySearchConfig, Repertoire

TINY_NS = "[repertoire]\npop_size = 8\noffspring = 8\narchive_add = 2\nepisode_steps = 60\n"


def test_every_stage_has_a_subcommand_and_the_help_shows_examples(capsys: pytest.CaptureFixture[str]) -> None:
    assert [c.stage for c in COMMANDS] == list(STAGES)
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    assert "examples:" in text and "langqd train      --descriptions runs/x/describe" in text
    for command in [*STAGES, "demo", "config"]:
        assert command in text
    with pytest.raises(SystemExit):
        main(["deploy", "--help"])
    text = capsys.readouterr().out
    for flag in ("--train DIR", "--out DIR", "--config FILE.toml", "--preset", "--seed", "--resume", "--quiet"):
        assert flag in text
    assert "langqd config show deploy" in text
    assert build_parser().prog == "langqd"


@pytest.mark.parametrize("stage", list(STAGES))
def test_config_show_prints_the_settings_as_toml(stage: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", stage]) == 0
    parsed = tomllib.loads(capsys.readouterr().out)
    assert STAGES[stage].from_toml(parsed) == STAGES[stage]()
    assert main(["config", "show", stage, "--preset", "cpu"]) == 0
    assert STAGES[stage].from_toml(tomllib.loads(capsys.readouterr().out)) == STAGES[stage].cpu()


def test_config_show_of_the_repertoire_holds_the_novelty_search(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "repertoire"]) == 0
    text = capsys.readouterr().out
    parsed = tomllib.loads(text)["repertoire"]
    assert RepertoireStageConfig(**parsed).novelty_search() == NoveltySearchConfig()
    assert parsed["pop_size"] == 50 and parsed["k"] == 15 and parsed["runs"] == 5
    assert "[env]\n" in text and "[map-elites]\n" in text  # the tables the stage also reads
    assert main(["config", "show", "env"]) == 0
    text = capsys.readouterr().out
    assert tomllib.loads(text)["env"]["laser_range"] == 100.0 and "langqd repertoire --config" in text
    assert "episode_steps: the [repertoire] table's (400)" in text
    assert main(["config", "show", "map-elites"]) == 0
    text = capsys.readouterr().out
    assert tomllib.loads(text) == {
        "map-elites": {"cells": [50, 50], "route_cells": 4, "batch_size": 50, "initial_size": 50}
    }
    assert 'algorithm = "map-elites"' in text


def test_unknown_stage_and_misplaced_preset_are_exit_code_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "nope"]) == 2
    assert "unknown stage 'nope'" in capsys.readouterr().err
    assert main(["config", "show", "env", "--preset", "cpu"]) == 2
    assert "env has no presets" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("stage", "toml", "expected"),
    [
        ("repertoire", "[repertoire]\npop_size = -3\n", ["repertoire.pop_size = -3", "greater than or equal to 1"]),
        ("deploy", '[deploy]\npolicy = "gpt"\n', ["deploy.policy = 'gpt'", "'pretrained', 'retrieval' or 'random'"]),
        ("train", "[train.transformer]\nn_embd = 0\n", ["transformer.n_embd = 0", "greater than 0"]),
        ("describe", '[describe.backend]\nkind = "ollama"\n', ["needs model"]),
    ],
)
def test_bad_config_value_fails_before_any_work(
    stage: str, toml: str, expected: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    inputs = [f for c in COMMANDS if c.stage == stage for f in c.inputs if f.required]
    args = [stage, "--out", str(tmp_path / "out"), "--config", str(cfg)]
    for item in inputs:
        args += [item.flag, str(tmp_path / "missing-input")]  # never read: the config fails first
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"langqd: error: invalid [{stage}] config:")
    for part in expected:
        assert part in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("stage", "toml", "expected"),
    [
        ("repertoire", "[repertoir]\npop_size = 8\n", ["unknown table [repertoir] (did you mean [repertoire]?)"]),
        ("repertoire", "[train]\nvocab_size = 99\n", ["no table that the repertoire stage reads", "[train] is read"]),
        ("deploy", "[deploy]\nn_rollouts = 2\n\n[deploy-cpu]\nn_rollouts = 3\n", ["unknown table [deploy-cpu]"]),
        ("train", "[env]\nlaser_range = 50.0\n", ["no table that the train stage reads", "[env] is read by the"]),
    ],
)
def test_a_config_file_the_command_does_not_read_fails_before_any_work(
    stage: str, toml: str, expected: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml)
    args = [stage, "--out", str(tmp_path / "out"), "--config", str(cfg)]
    for item in (f for c in COMMANDS if c.stage == stage for f in c.inputs if f.required):
        args += [item.flag, str(tmp_path / "missing-input")]  # never read: the config fails first
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"langqd: error: config file {cfg}: ")
    for part in [*expected, "it holds [", f"the {stage} stage reads [{stage}]"]:
        assert part in err, err
    assert not (tmp_path / "out").exists()


def test_the_env_table_changes_the_repertoire_episodes(tmp_path: Path) -> None:
    plain, near = tmp_path / "plain.toml", tmp_path / "near.toml"
    plain.write_text(TINY_NS)
    near.write_text(TINY_NS.replace("episode_steps = 60\n", "") + "\n[env]\nlaser_range = 40.0\nepisode_steps = 30\n")
    for cfg in (plain, near):
        out = tmp_path / cfg.stem
        assert main(["repertoire", "--out", str(out), "--config", str(cfg), "--generations", "2", "--quiet"]) == 0
    default, short = (
        Repertoire.load(tmp_path / "plain" / "repertoire"),
        Repertoire.load(tmp_path / "near" / "repertoire"),
    )
    lasers = slice(0, 3)  # a laser that hits nothing reads its range
    assert default.observations.shape[1] == 60 and default.observations[:, :, lasers].max() == 100.0
    assert short.observations.shape[1] == 30 and short.observations[:, :, lasers].max() == 40.0
    manifest = read_manifest(tmp_path / "near")
    assert manifest.config["env"]["laser_range"] == 40.0 and manifest.config["episode_steps"] == 30
    assert manifest.summary["episode_steps"] == 30
    clash = tmp_path / "clash.toml"
    clash.write_text(TINY_NS + "\n[env]\nepisode_steps = 30\n")
    assert main(["repertoire", "--out", str(tmp_path / "clash"), "--config", str(clash)]) == 2
    assert not (tmp_path / "clash").exists()


TINY_ME = (
    '[repertoire]\nalgorithm = "map-elites"\nruns = 2\ngenerations = 5\nepisode_steps = 60\ncheckpoint_every = 2\n\n'
    "[map-elites]\ncells = [12, 12]\nbatch_size = 8\ninitial_size = 10\n"
)


def test_map_elites_builds_the_repertoire_and_resumes_exactly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import langqd.pipeline._repertoire_stage as stage

    cfg = tmp_path / "me.toml"
    cfg.write_text(TINY_ME)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(["repertoire", "--out", str(whole), "--config", str(cfg), "--quiet"]) == 0
    rep = Repertoire.load(whole / "repertoire")
    manifest = read_manifest(whole)
    assert {r.algorithm for r in rep.runs} == {"map_elites"} and len(rep.runs) == 2
    assert manifest.summary["algorithm"] == "map-elites" and manifest.summary["elites"] == len(rep) >= 4
    assert manifest.summary["robot_steps"] == 2 * (10 + 4 * 8) * 60
    assert manifest.config["map_elites"]["cells"] == [12, 12] and manifest.config["algorithm"] == "map-elites"
    assert rep.steps == 60
    history = json.loads((whole / "history.json").read_text())
    assert [len(r["fill"]) for r in history["runs"]] == [5, 5]
    # killed in the second run's fourth generation (its checkpoint holds generation 2), then resumed
    calls = {"n": 0}
    real = stage.evaluate_genomes

    def dies(*args: object, **kwargs: object) -> object:
        calls["n"] += 1
        if calls["n"] == 5 + 4:
            raise KeyboardInterrupt
        return real(*args, **kwargs)  # type: ignore[arg-type]

    with monkeypatch.context() as patch:
        patch.setattr(stage, "evaluate_genomes", dies)
        assert main(["repertoire", "--out", str(cut), "--config", str(cfg), "--quiet"]) == 130
    assert json.loads((cut / "runs" / "run-1" / "run.json").read_text())["generation"] == 2
    assert not (cut / "repertoire").exists()
    capsys.readouterr()
    assert main(["repertoire", "--out", str(cut), "--config", str(cfg), "--quiet", "--resume"]) == 0
    assert (cut / "repertoire" / "repertoire.npz").read_bytes() == (
        whole / "repertoire" / "repertoire.npz"
    ).read_bytes()
    # a resume with other MAP-Elites settings is refused
    shutil.rmtree(cut / "repertoire")
    other = tmp_path / "other.toml"
    other.write_text(TINY_ME.replace("batch_size = 8", "batch_size = 9"))
    assert main(["repertoire", "--out", str(cut), "--config", str(other), "--quiet", "--resume"]) == 2
    assert "config.map_elites.batch_size: 8 in the directory, 9 now" in capsys.readouterr().err


def test_missing_arguments_and_inputs_are_exit_code_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["annotate", "--out", str(tmp_path / "a")])  # no --repertoire
    assert info.value.code == 2
    assert "--repertoire" in capsys.readouterr().err
    assert main(["annotate", "--repertoire", str(tmp_path / "nothing"), "--out", str(tmp_path / "a")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


def test_stage_commands_chain_and_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "ns.toml"
    cfg.write_text(TINY_NS)
    rep, ann, desc = tmp_path / "rep", tmp_path / "ann", tmp_path / "desc"
    args = ["repertoire", "--out", str(rep), "--config", str(cfg), "--preset", "cpu", "--generations", "3"]
    assert main([*args, "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    loaded = Repertoire.load(rep / "repertoire")
    assert len(loaded) >= 4 and loaded.observations.shape[1:] == (60, 5)
    assert read_manifest(rep).config["generations"] == 3 and read_manifest(rep).config["runs"] == 1
    assert main(["annotate", "--repertoire", str(rep), "--out", str(ann)]) == 0
    out = capsys.readouterr().out
    assert f"annotations={len(loaded)}" in out and f"annotate directory: {ann}" in out
    assert main(["describe", "--annotations", str(ann), "--out", str(desc), "--seed", "4", "--quiet"]) == 0
    assert read_manifest(desc).seed == 4 and read_manifest(desc).summary["backend"] == "template:train:4"
    # the same command again needs --resume, and then has nothing to do
    assert main(["describe", "--annotations", str(ann), "--out", str(desc), "--seed", "4", "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["describe", "--annotations", str(ann), "--out", str(desc), "--seed", "4", "--resume", "--quiet"]) == 0
    assert main(["describe", "--annotations", str(ann), "--out", str(desc), "--seed", "5", "--resume"]) == 2
    assert "seed: 4 in the directory, 5 now" in capsys.readouterr().err


def test_a_missing_api_key_is_exit_code_2_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("LANGQD_CLI_TEST_KEY", raising=False)
    cfg = tmp_path / "describe.toml"
    cfg.write_text(
        '[describe.backend]\nkind = "openai-compatible"\nbase_url = "http://127.0.0.1:9/v1"\nmodel = "m"\n'
        'api_key_env = "LANGQD_CLI_TEST_KEY"\n'
    )
    rep = tmp_path / "rep"
    ns = tmp_path / "ns.toml"
    ns.write_text(TINY_NS)
    assert main(["repertoire", "--out", str(rep), "--config", str(ns), "--generations", "2", "--quiet"]) == 0
    assert main(["annotate", "--repertoire", str(rep), "--out", str(tmp_path / "ann"), "--quiet"]) == 0
    args = ["describe", "--annotations", str(tmp_path / "ann"), "--out", str(tmp_path / "d"), "--config", str(cfg)]
    assert main(args) == 2
    assert "LANGQD_CLI_TEST_KEY is not set" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_demo_quick_runs_resumes_after_an_interrupt_and_refuses_other_settings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["elites"] > 100 and 0.05 < summary["coverage"] <= 1.0
    assert summary["descriptions"] == summary["elites"] == summary["descriptions_valid"]
    assert set(summary["styles"]) == {"request", "instruction", "narrative"}
    assert summary["train_steps"] == 12 and summary["parameters"] > 50_000  # the cpu preset
    assert summary["model"] == "steering" and 0.0 <= summary["best_val_error"] < 1.0
    for policy in ("trained", "retrieval", "pretrained"):
        numbers = summary["policies"][policy]
        assert numbers["cases"] == 6 and numbers["rollouts"] == 2
        assert 0.0 <= numbers["median_best_bd_error"] < 1.0
        assert 0.0 <= numbers["median_event_score"] <= 1.0 and 0.0 <= numbers["median_path_score"] <= 1.0
    assert summary["policies"]["retrieval"]["median_best_bd_error"] < 0.2  # it replays the nearest elite
    words = summary["words"]  # the words alone: a route prompt, no target, planned and followed
    assert words["plan"] == "pass the wood cabinet, then end at the sofa"
    assert set(words["policies"]) == {"trained", "pretrained"} and words["policies"]["pretrained"] >= 4
    report = out / "report"
    assert (report / "report.md").read_text().startswith("# langqd demo")
    assert json.loads((report / "report.json").read_text())["format"] == "langqd.pipeline-report"
    assert len(summary["figures"]) >= 5 and all((out / f).is_file() for f in summary["figures"])
    assert read_manifest(out / "deploy-pretrained").summary["policy"] == "pretrained"
    for stage in ("repertoire", "annotate", "describe", "train", "deploy", "deploy-retrieval", "evaluate", "report"):
        assert read_manifest(out / stage).complete
    assert read_manifest(out).stage == "demo" and read_manifest(out).complete
    # a second run into the same directory must be asked for explicitly
    assert main(["demo", "--quick", "--out", str(out), "--quiet"]) == 2
    assert "--resume" in capsys.readouterr().err
    # interrupted right after the train stage (Ctrl-C), then resumed: the same result
    import langqd.demo

    interrupted = tmp_path / "interrupted"

    def stop(*args: object, **kwargs: object) -> Path:
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(langqd.demo, "run_deploy", stop)
        assert main(["demo", "--quick", "--out", str(interrupted), "--quiet"]) == 130
    assert "--resume" in capsys.readouterr().err
    assert read_manifest(interrupted / "train").complete and not (interrupted / "deploy").exists()
    assert not read_manifest(interrupted).complete
    assert main(["demo", "--quick", "--out", str(interrupted), "--quiet", "--resume"]) == 0
    again = json.loads((interrupted / "summary.json").read_text())
    for key in ("elites", "coverage", "descriptions", "best_val_error", "policies", "styles", "words"):
        assert again[key] == summary[key], key
    # resuming with other settings is refused
    assert main(["demo", "--quick", "--out", str(interrupted), "--quiet", "--resume", "--seed", "3"]) == 2
    assert "seed: 0 in the directory, 3 now" in capsys.readouterr().err
    assert main(["demo", "--out", str(interrupted), "--quiet", "--resume"]) == 2
    assert "config.quick: True in the directory, False now" in capsys.readouterr().err
    shutil.rmtree(interrupted)


def test_generate_rolls_out_the_pretrained_policy_and_saves_the_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "g"
    argv = ["generate", "--prompt", "Go to the sofa, then stop on the blue tile.", "--target", "500", "100"]
    assert main([*argv, "--out", str(out), "--rollouts", "2", "--seed", "1"]) == 0
    text = capsys.readouterr().out
    assert "BD error of the 2 rollouts" in text and "event-judge score" in text
    summary = json.loads((out / "generate.json").read_text())
    assert summary["target"] == [500.0, 100.0] and len(summary["bd_errors"]) == 2
    # rollouts are numbered from 1, on the screen as in generate.json
    assert summary["bd_errors"][summary["best_rollout"] - 1] == min(summary["bd_errors"])
    assert f"best rollout {summary['best_rollout']}:" in text and "best" not in summary
    records = summary["rollouts"]
    assert [r["rollout"] for r in records] == [1, 2] and [r["bd_error"] for r in records] == summary["bd_errors"]
    names = {o.name for o in paper_layout().objects}
    for record in records:  # each rollout's path (world frame, 0.1) and the objects it passed, in order
        path = np.asarray(record["path"])
        assert path.ndim == 2 and path.shape[1] == 2 and len(path) > 100
        np.testing.assert_array_equal(path, np.round(path, 1))
        assert set(record["passed"]) <= names and len(set(record["passed"])) == len(record["passed"])
    best_path = records[summary["best_rollout"] - 1]["path"]
    np.testing.assert_allclose(best_path[-1], summary["final_position"], atol=0.051)
    assert 0.0 <= summary["event_score"] <= 1.0
    assert (out / "generate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the same seed, the same rollouts
    assert main([*argv, "--out", str(tmp_path / "g2"), "--rollouts", "2", "--seed", "1", "--quiet"]) == 0
    assert json.loads((tmp_path / "g2" / "generate.json").read_text())["bd_errors"] == summary["bd_errors"]


def test_generate_refuses_a_target_outside_the_maze_with_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["generate", "--prompt", "Stop.", "--target", "900", "100", "--out", str(tmp_path / "g")]
    assert main(argv) == 2
    assert "outside the world" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_python_dash_m_langqd_runs_the_cli() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "langqd", "config", "show", "deploy", "--preset", "cpu"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert tomllib.loads(proc.stdout)["deploy"]["max_cases"] == 100


def test_generate_without_a_target_follows_the_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "g"
    argv = ["generate", "--prompt", "Go to the couch, passing by the statue.", "--out", str(out)]
    assert main([*argv, "--rollouts", "2", "--seed", "0"]) == 0
    text = capsys.readouterr().out
    assert "plan: pass the statue, then end at the sofa" in text and "from the plan" in text
    summary = json.loads((out / "generate.json").read_text())
    assert summary["plan"]["end"] == {"kind": "object", "name": "sofa", "relation": "near"}
    assert [w["name"] for w in summary["plan"]["waypoints"]] == ["statue"] and len(summary["waypoints"]) == 1
    best = summary["rollouts"][summary["best_rollout"] - 1]
    assert "statue" in best["passed"]  # "did it pass the statue?" is answered by generate.json
    assert f"best rollout {summary['best_rollout']}:" in text and "passed statue" in text
    layout = paper_layout()
    # both in the annotation frame: the annotator's radius (30) is in annotation units
    sofa = layout.to_annotation_frame(np.asarray(layout.object_named("sofa").position))
    end = layout.to_annotation_frame(np.asarray(summary["final_position"]))
    assert np.linalg.norm(end - sofa) <= 30.0  # the best rollout ends at the sofa (annotator's radius)
    assert (out / "generate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_generate_refuses_a_prompt_naming_nothing_with_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["generate", "--prompt", "fly to the moon", "--out", str(tmp_path / "g")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "names no place of the maze" in err and "sofa" in err and "blue tile" in err
    assert err.count("\n") == 1  # one line, no traceback
    assert not (tmp_path / "g").exists()


def test_generate_writes_standard_json_for_a_prompt_the_event_judge_cannot_score(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "g"
    argv = ["generate", "--prompt", "Stop.", "--target", "500", "100", "--rollouts", "1", "--out", str(out)]
    assert main(argv) == 0
    assert "event-judge score n/a" in capsys.readouterr().out

    def refuse(name: str) -> None:
        raise ValueError(f"not standard JSON: {name}")

    summary = json.loads((out / "generate.json").read_text(), parse_constant=refuse)
    assert summary["event_score"] is None


def test_generate_and_stages_refuse_huge_sizes_with_exit_code_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "g"
    argv = ["generate", "--prompt", "Stop.", "--target", "500", "100", "--rollouts", str(10**8), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "n_rollouts = 100000000" in err and "of memory" in err and err.count("\n") == 1
    assert not out.exists()
    rep = tmp_path / "rep"
    assert main(["repertoire", "--out", str(rep), "--config", "/dev/zero", "--quiet"]) == 2
    assert "/dev/zero is larger than 1024 KiB" in capsys.readouterr().err
    config = tmp_path / "big.toml"
    config.write_text("[repertoire]\npop_size = 1e11\n")
    assert main(["repertoire", "--out", str(rep), "--config", str(config), "--quiet"]) == 2
    assert "TiB of memory" in capsys.readouterr().err
    assert not rep.exists()
