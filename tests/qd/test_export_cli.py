"""``langqd export minari``: a repertoire stage directory as a Minari dataset, refused twice unless --overwrite."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from langqd.cli import main
from langqd.envs import generate_maze, layout_to_json, save_layout
from langqd.llm import read_descriptions
from langqd.pipeline import (
    AnnotateStageConfig,
    DescribeStageConfig,
    RepertoireStageConfig,
    run_annotate,
    run_describe,
    run_repertoire,
)
from langqd.qd import Repertoire, from_minari
from langqd.qd._minari import minari_descriptions

minari = pytest.importorskip("minari", reason="minari is an optional extra: pip install 'langqd[minari]'")
pytest.importorskip("h5py", reason="Minari's default storage needs h5py: pip install 'minari[hdf5]'")

#: A tiny stage whose maze is not the default one, so the exported env_spec must carry it.
CONFIG = RepertoireStageConfig.cpu(
    pop_size=6, offspring=6, archive_add=2, generations=2, episode_steps=20, env={"laser_range": 80.0}
)


@pytest.fixture(scope="module")
def stage_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_repertoire(CONFIG, out=tmp_path_factory.mktemp("rep") / "repertoire", progress=False)


def test_export_minari_command(
    stage_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", "minari")  # relative, as a user would type it
    command = ["export", "minari", "--repertoire", str(stage_dir), "--dataset-id", "langqd/cli-v0"]
    assert main(command) == 0
    assert "wrote" in capsys.readouterr().out
    dataset = minari.load_dataset("langqd/cli-v0")
    assert (tmp_path / "minari" / "langqd" / "cli-v0").is_dir()  # under MINARI_DATASETS_PATH
    rep = Repertoire.load(stage_dir / "repertoire")
    assert dataset.total_episodes == len(rep) and dataset.total_steps == len(rep) * 20
    np.testing.assert_array_equal(from_minari(dataset).genomes, rep.genomes)
    env = dataset.recover_environment()
    assert env.unwrapped.config == CONFIG.maze() and env.unwrapped.config.laser_range == 80.0

    assert main([*command, "--quiet"]) == 2  # an existing id is refused, with what to do
    err = capsys.readouterr().err
    assert "exists already" in err and "--overwrite" in err
    assert main([*command, "--overwrite", "--quiet"]) == 0
    assert capsys.readouterr().out == ""
    assert minari.load_dataset("langqd/cli-v0").total_episodes == len(rep)


def test_export_minari_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", "minari", "--repertoire", str(tmp_path), "--dataset-id", "x-v0"]) == 2
    assert "neither a repertoire stage directory" in capsys.readouterr().err


@pytest.mark.parametrize("overwrite", [False, True])
def test_export_minari_refuses_an_id_that_leaves_the_datasets_folder(
    stage_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    overwrite: bool,
) -> None:
    root = tmp_path / "a" / "b" / "c"
    (tmp_path / "x" / "evil-v0").mkdir(parents=True)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    command = ["export", "minari", "--repertoire", str(stage_dir), "--dataset-id", "../../../x/evil-v0", "--quiet"]
    assert main(command + (["--overwrite"] if overwrite else [])) == 2
    err = capsys.readouterr().err
    assert "dataset id" in err and "Traceback" not in err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before  # nothing made or renamed


def test_export_minari_of_a_run_on_a_relative_layout_file_from_another_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The export reads the layout the stage recorded, not the config's relative path (from another cwd)."""
    made = tmp_path / "made"
    made.mkdir()
    layout = generate_maze(3, 3, seed=5, objects=["lamp", "piano", "aquarium"], name="three-rooms")
    save_layout(layout, made / "maze.json")
    monkeypatch.chdir(made)
    config = RepertoireStageConfig.cpu(
        pop_size=6, offspring=6, archive_add=2, generations=2, episode_steps=20, env={"layout": "maze.json"}
    )
    stage_dir = run_repertoire(config, out=made / "repertoire", progress=False)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # maze.json is not here: the config's relative path no longer resolves
    monkeypatch.setenv("MINARI_DATASETS_PATH", "minari")
    command = ["export", "minari", "--repertoire", str(stage_dir), "--dataset-id", "langqd/rooms-v0"]
    assert main(command) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and "recover_environment" in out and "load_layout" not in out  # no file to hunt for
    dataset = minari.load_dataset("langqd/rooms-v0")
    rep = Repertoire.load(stage_dir / "repertoire")
    assert rep.layout_name == "three-rooms" and dataset.env_spec.kwargs["layout"]["name"] == "three-rooms"
    assert layout_to_json(dataset.recover_environment().unwrapped.layout) == layout_to_json(layout)  # embedded
    assert dataset.total_episodes == len(rep) and dataset.total_steps == len(rep) * 20
    np.testing.assert_array_equal(from_minari(dataset).genomes, rep.genomes)


@pytest.fixture(scope="module")
def describe_dir(stage_dir: Path) -> Path:
    """The describe stage (offline backend) of ``stage_dir``, through its annotate stage."""
    annotate = run_annotate(AnnotateStageConfig(), stage_dir, out=stage_dir.parent / "annotate", progress=False)
    return run_describe(DescribeStageConfig(), annotate, out=stage_dir.parent / "describe", progress=False)


def _export(repertoire: Path, descriptions: Path, dataset_id: str, *extra: str) -> int:
    command = ["export", "minari", "--repertoire", str(repertoire), "--dataset-id", dataset_id]
    return main([*command, "--descriptions", str(descriptions), *extra])


def test_export_minari_with_descriptions(
    stage_dir: Path,
    describe_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    rep = Repertoire.load(stage_dir / "repertoire")
    records = read_descriptions(describe_dir / "descriptions.jsonl")
    assert records and len(records) == len(rep)
    assert _export(stage_dir, describe_dir, "langqd/text-v0") == 0
    assert f"{len(rep)} episodes ({len(rep) * 20} steps), {len(records)} of them with a description" in (
        capsys.readouterr().out
    )
    dataset = minari.load_dataset("langqd/text-v0")
    expected: list[str | None] = [None] * len(rep)
    for record in records:
        expected[record.trajectory_index] = record.text
    assert minari_descriptions(dataset) == expected
    metas = list(dataset.storage.get_episode_metadata(range(len(rep))))
    assert [m["description_style"] for m in metas] == [
        r.style for r in sorted(records, key=lambda r: r.trajectory_index)
    ]
    assert not any("Description(" in str(m["description"]) for m in metas)

    # the describer log itself, and the repertoire as a saved folder (the stage's repertoire/): the same texts
    assert _export(stage_dir, describe_dir / "descriptions.jsonl", "langqd/log-v0", "--quiet") == 0
    assert minari_descriptions("langqd/log-v0") == expected
    assert _export(stage_dir / "repertoire", describe_dir, "langqd/saved-v0", "--quiet") == 0
    assert minari_descriptions("langqd/saved-v0") == expected
    assert capsys.readouterr().out == ""


def test_export_minari_refuses_descriptions_of_another_repertoire(
    stage_dir: Path,
    describe_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    other = run_repertoire(CONFIG, out=tmp_path / "other", seed=1, progress=False)  # same maze, other elites
    assert _export(other, describe_dir, "langqd/mismatch-v0") == 2
    err = capsys.readouterr().err
    assert f"describe the repertoire {stage_dir.resolve()}, not --repertoire {other}" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert _export(other / "repertoire", describe_dir, "langqd/mismatch-v0") == 2  # a saved folder, too
    assert "not --repertoire" in capsys.readouterr().err

    default_lasers = RepertoireStageConfig.cpu(
        pop_size=6, offspring=6, archive_add=2, generations=2, episode_steps=20
    )  # the laser range differs from CONFIG's: another maze
    other_maze = run_repertoire(default_lasers, out=tmp_path / "lasers", progress=False)
    assert _export(other_maze, describe_dir, "langqd/mismatch-v0") == 2  # the layout/sensor check
    assert "two different mazes" in capsys.readouterr().err
    assert _export(stage_dir, stage_dir.parent / "annotate", "langqd/mismatch-v0") == 2  # not a describe stage
    assert "must be a 'describe' one" in capsys.readouterr().err
    assert _export(stage_dir, tmp_path, "langqd/mismatch-v0") == 2
    assert "neither a describe stage directory" in capsys.readouterr().err

    log = tmp_path / "elsewhere.jsonl"  # a lone log records only its layout's name
    lines = (describe_dir / "descriptions.jsonl").read_text(encoding="utf-8").splitlines()
    head = json.loads(lines[0])
    log.write_text("\n".join([json.dumps({**head, "layout": "other-maze"}), *lines[1:]]) + "\n", encoding="utf-8")
    assert _export(stage_dir, log, "langqd/mismatch-v0") == 2
    assert "layout 'other-maze'" in capsys.readouterr().err
    assert not (tmp_path / "minari" / "langqd" / "mismatch-v0").exists()
