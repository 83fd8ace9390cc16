"""Stage configurations: SPEC defaults, presets, TOML round trips, errors that name field, value and what is allowed."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from langqd.errors import ConfigError
from langqd.pipeline import (
    STAGES,
    DeployStageConfig,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    TrainStageConfig,
    load_config,
)
from langqd.qd import NoveltySearchConfig


@pytest.mark.parametrize("stage", list(STAGES))
@pytest.mark.parametrize("preset", [None, "paper", "cpu"])
def test_toml_round_trip_of_every_preset(stage: str, preset: str | None) -> None:
    cls = STAGES[stage]
    config = cls.from_preset(preset)
    text = config.to_toml()
    assert text.startswith(f"[{stage}]\n")
    data = tomllib.loads(text)
    assert cls.from_toml(data) == config
    assert cls.from_toml(data, preset=preset) == config
    assert config.stage == stage and cls.paper() == cls()


def test_defaults_are_the_papers_and_cpu_differs_where_documented() -> None:
    rep = RepertoireStageConfig()
    assert rep.novelty_search() == NoveltySearchConfig()  # SPEC section 3
    assert (rep.runs, rep.episode_steps, rep.generations) == (5, 400, 1000)
    assert RepertoireStageConfig.cpu().runs == 1
    train, small = TrainStageConfig(), TrainStageConfig.cpu()
    assert train.transformer["n_embd"] == 360 and train.transformer["dropout"] == 0.1  # SPEC section 6
    assert train.transformer["position_table"] == 1435 and train.trainer["lr"] == 3e-5
    assert train.trainer["warmup_steps"] == 2000 and train.trainer["batch_size"] == 30
    assert small.transformer["n_embd"] == 128 and small.transformer["window"] == 64 and small.trainer["lr"] == 1e-3
    assert train.split == (0.9, 0.05, 0.05) and train.vocab_size == 1500 and train.clusters == (4, 4)
    assert DeployStageConfig().n_rollouts == 5 and DeployStageConfig().max_cases is None
    assert DeployStageConfig.cpu().max_cases == 100
    assert EvaluateStageConfig().judges == ("event", "path")
    assert DescribeStageConfig().backend == "offline" and DescribeStageConfig().temperature == 0.2


def test_nested_tables_override_the_preset_field_by_field(tmp_path: Path) -> None:
    path = tmp_path / "train.toml"
    path.write_text('[train]\npreset = "cpu"\n\n[train.transformer]\nn_embd = 64\n\n[train.trainer]\nmax_steps = 700\n')
    config = TrainStageConfig.from_toml(path)
    assert config.transformer["n_embd"] == 64 and config.transformer["window"] == 64  # the rest: cpu preset
    assert config.trainer["max_steps"] == 700 and config.trainer["lr"] == 1e-3
    assert load_config("train", path) == config
    assert load_config("train", path, preset="paper").transformer["n_embd"] == 64


@pytest.mark.parametrize(
    ("stage", "values", "expected"),
    [
        ("repertoire", {"pop_size": -3}, ["repertoire.pop_size = -3", "greater than or equal to 1"]),
        ("repertoire", {"popsize": 5}, ["repertoire.popsize: unknown field", "'pop_size'"]),
        ("deploy", {"policy": "gpt"}, ["deploy.policy = 'gpt'", "'pretrained', 'retrieval' or 'random'"]),
        ("describe", {"backend": "openai"}, ["describe.backend = 'openai'", "'offline', 'openai-compatible'"]),
        ("train", {"transformer": {"n_embd": -3}}, ["transformer.n_embd = -3", "greater than 0"]),
        ("train", {"transformer": {"n_head": 7}}, ["n_head=7 must divide n_embd"]),
        ("train", {"transformer": {"vocab_size": 9}}, ["transformer.vocab_size cannot be set", "tokenizer"]),
        ("train", {"trainer": {"seed": 1}}, ["trainer.seed cannot be set", "stage seed"]),
        ("train", {"trainer": {"lr_max": 1}}, ["trainer.lr_max: unknown field", "'lr'"]),
        ("train", {"split": [0.5, 0.2, 0.2]}, ["sum to 1", "[0.5, 0.2, 0.2]"]),
        ("describe", {"model": "x"}, ["backend = 'offline' does not use model"]),
        ("describe", {"backend": "openai-compatible", "model": "m"}, ["needs base_url"]),
        ("describe", {"backend": "ollama"}, ["needs model"]),
        (
            "describe",
            {"backend": "ollama", "model": "m", "api_key_env": "sk-live-123"},
            ["NAME of an environment variable", "never the key itself"],
        ),
        ("describe", {"style_weights": [1.0, 2.0]}, ["one weight per style"]),
        ("evaluate", {"judges": ["llm"]}, ["'llm' judge needs a server"]),
        ("evaluate", {"backend": "ollama", "model": "m"}, ["serves only the LLM judge"]),
        ("evaluate", {"judges": ["event", "event"]}, ["must not repeat"]),
        ("evaluate", {"llm_prompt_variant": "nope"}, ["llm_prompt_variant must be one of"]),
    ],
)
def test_bad_values_name_the_field_the_value_and_what_is_allowed(
    stage: str, values: dict[str, object], expected: list[str]
) -> None:
    with pytest.raises(ConfigError) as info:
        STAGES[stage].create(**values)
    message = str(info.value)
    assert message.startswith(f"invalid [{stage}] config: ")
    for part in expected:
        assert part in message, message


def test_the_key_itself_never_appears_in_an_error() -> None:
    with pytest.raises(ConfigError) as info:
        DescribeStageConfig.create(backend="ollama", model="m", api_key_env="sk-live-secret")
    assert "sk-live-secret" not in str(info.value)


def test_file_errors_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config("deploy", tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[deploy\nn_rollouts = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config("deploy", bad)
    scalar = tmp_path / "scalar.toml"
    scalar.write_text("deploy = 3\n")
    with pytest.raises(ConfigError, match=r"\[deploy\] must be a TOML table"):
        load_config("deploy", scalar)
    with pytest.raises(ConfigError, match="unknown stage 'nope'"):
        load_config("nope")
    with pytest.raises(ConfigError, match="unknown preset 'gpu'"):
        load_config("deploy", preset="gpu")
    other = tmp_path / "other.toml"
    other.write_text("[train]\nvocab_size = 99\n")
    assert load_config("deploy", other) == DeployStageConfig()  # no [deploy] table: the preset


def test_configs_are_frozen() -> None:
    config = DeployStageConfig()
    with pytest.raises(ValueError, match="frozen"):
        config.n_rollouts = 3  # type: ignore[misc]
