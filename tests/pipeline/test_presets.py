"""One meaning for ``preset`` (flag or table field, every stage) and model tables checked against the model."""

from __future__ import annotations

from pathlib import Path

import pytest

from langqd.cli import main
from langqd.errors import ConfigError
from langqd.pipeline import STAGES, RepertoireStageConfig, TrainStageConfig, load_config
from tests.pipeline.conftest import Chain


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "f.toml"
    path.write_text(text)
    return path


def test_a_preset_field_in_the_train_table_means_the_same_as_the_flag(tmp_path: Path) -> None:
    path = _write(tmp_path, '[train]\npreset = "cpu"\n\n[train.steering]\nhidden = 32\n')
    from_file = load_config("train", path)
    with_flag = load_config("train", path, preset="cpu")
    assert from_file == with_flag == TrainStageConfig.cpu(steering={"hidden": 32})
    assert from_file.model == "steering" and from_file.steering.hidden == 32  # was: the transformer, 2000 steps
    assert TrainStageConfig(preset="cpu") == TrainStageConfig.cpu()  # the Python field too


@pytest.mark.parametrize("stage", list(STAGES))
def test_every_stage_table_accepts_preset(tmp_path: Path, stage: str) -> None:
    path = _write(tmp_path, f'[{stage}]\npreset = "cpu"\n')
    assert load_config(stage, path) == STAGES[stage].from_preset("cpu")  # [repertoire] preset was refused
    assert load_config(stage, path, preset="cpu") == STAGES[stage].from_preset("cpu")


def test_a_preset_field_that_contradicts_the_flag_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path, '[repertoire]\npreset = "cpu"\n')
    with pytest.raises(ConfigError, match=r"preset = 'cpu'.*--preset paper"):
        load_config("repertoire", path, preset="paper")
    with pytest.raises(ConfigError, match="unknown preset 'gpu'"):
        load_config("repertoire", _write(tmp_path, '[repertoire]\npreset = "gpu"\n'))
    with pytest.raises(ConfigError, match="preset"):
        TrainStageConfig.from_preset("paper", preset="cpu")
    assert RepertoireStageConfig.from_toml({"repertoire": {"preset": "cpu", "runs": 3}}).runs == 3


@pytest.mark.parametrize(
    ("text", "preset", "key"),
    [
        ("[train.transformer]\nn_embd = 64\n", "cpu", 'model = "transformer"'),  # cpu: the steering policy
        ('[train]\npreset = "cpu"\n\n[train.trainer]\nmax_steps = 500\n', None, 'model = "transformer"'),
        ("[train.steering]\nhidden = 32\n", None, 'model = "steering"'),  # paper: the transformer
        ('[train]\nmodel = "transformer"\n\n[train.steering_trainer]\nmax_steps = 900\n', "cpu", 'model = "steering"'),
    ],
)
def test_a_model_table_for_another_model_is_refused(tmp_path: Path, text: str, preset: str | None, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        load_config("train", _write(tmp_path, text), preset=preset)


def test_model_tables_of_the_chosen_model_and_printed_defaults_are_accepted(tmp_path: Path) -> None:
    config = load_config(
        "train", _write(tmp_path, '[train]\nmodel = "transformer"\n\n[train.transformer]\nn_embd = 64\n'), preset="cpu"
    )
    assert config.model == "transformer" and config.transformer.n_embd == 64
    for preset in ("paper", "cpu"):  # `config show` prints every table: the unused ones at their defaults
        printed = TrainStageConfig.from_preset(preset).to_toml()
        assert load_config("train", _write(tmp_path, printed), preset=preset) == TrainStageConfig.from_preset(preset)


def test_the_cli_refuses_an_ignored_transformer_table_with_exit_code_2(
    chain: Chain, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tiny = "[train.steering]\nhidden = 32\n\n[train.steering_trainer]\nmax_steps = 1\nwarmup_steps = 1\n"
    path = _write(tmp_path, f"[train]\nsplit = [0.6, 0.2, 0.2]\n\n[train.transformer]\nn_embd = 64\n\n{tiny}")
    out = tmp_path / "train"
    argv = ["train", "--descriptions", str(chain.describe), "--out", str(out), "--preset", "cpu", "--config", str(path)]
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'model = "transformer"' in err and "train.transformer" in err, err
    assert not out.exists()
