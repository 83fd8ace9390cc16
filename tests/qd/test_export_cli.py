"""``langqd export minari``: a repertoire stage directory as a Minari dataset, refused twice unless --overwrite."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from langqd.cli import main
from langqd.envs import generate_maze, save_layout
from langqd.pipeline import RepertoireStageConfig, run_repertoire
from langqd.qd import Repertoire, from_minari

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
    with pytest.warns(UserWarning, match="records no env_spec"):  # not the paper's maze: no registered env
        assert main(command) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and "SemanticMazeEnv(load_layout(" in out and "recover_environment" not in out
    dataset = minari.load_dataset("langqd/rooms-v0")
    rep = Repertoire.load(stage_dir / "repertoire")
    assert rep.layout_name == "three-rooms" and dataset.env_spec is None
    assert dataset.total_episodes == len(rep) and dataset.total_steps == len(rep) * 20
    np.testing.assert_array_equal(from_minari(dataset).genomes, rep.genomes)
