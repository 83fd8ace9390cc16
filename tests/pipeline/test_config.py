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
    assert train.transformer.n_embd == 360 and train.transformer.dropout == 0.1  # SPEC section 6
    assert train.transformer.position_table == 1435 and train.trainer.lr == 3e-5
    assert train.trainer.warmup_steps == 2000 and train.trainer.batch_size == 30
    assert small.transformer.n_embd == 128 and small.transformer.window == 64 and small.trainer.lr == 1e-3
    assert train.split == (0.9, 0.05, 0.05) and train.vocab_size == 1500 and train.clusters == (4, 4)
    assert DeployStageConfig().n_rollouts == 5 and DeployStageConfig().max_cases is None
    assert DeployStageConfig.cpu().max_cases == 100
    assert EvaluateStageConfig().judges == ("event", "path")
    assert DescribeStageConfig().backend.kind == "offline" and DescribeStageConfig().temperature == 0.2


def test_nested_tables_override_the_preset_field_by_field(tmp_path: Path) -> None:
    path = tmp_path / "train.toml"
    path.write_text(
        '[train]\npreset = "cpu"\nmodel = "transformer"\n\n[train.transformer]\nn_embd = 64\n\n'
        "[train.trainer]\nmax_steps = 700\n"
    )
    config = TrainStageConfig.from_toml(path)
    assert config.transformer.n_embd == 64 and config.transformer.window == 64  # the rest: cpu preset
    assert config.trainer.max_steps == 700 and config.trainer.lr == 1e-3
    assert load_config("train", path) == config == load_config("train", path, preset="cpu")
    with pytest.raises(ConfigError, match="--preset paper"):  # the file's preset and the flag's must agree
        load_config("train", path, preset="paper")


@pytest.mark.parametrize(
    ("stage", "values", "expected"),
    [
        ("repertoire", {"pop_size": -3}, ["repertoire.pop_size = -3", "greater than or equal to 1"]),
        ("repertoire", {"popsize": 5}, ["repertoire.popsize: unknown field", "'pop_size'"]),
        ("deploy", {"policy": "gpt"}, ["deploy.policy = 'gpt'", "'pretrained', 'retrieval' or 'random'"]),
        (
            "describe",
            {"backend": {"kind": "openai"}},
            ["describe.backend.kind = 'openai'", "'offline', 'openai-compatible'"],
        ),
        ("train", {"transformer": {"n_embd": -3}}, ["transformer.n_embd = -3", "greater than 0"]),
        ("train", {"transformer": {"n_head": 7}}, ["n_head=7 must divide n_embd"]),
        ("train", {"transformer": {"vocab_size": 9}}, ["transformer.vocab_size cannot be set", "tokenizer"]),
        ("train", {"trainer": {"seed": 1}}, ["trainer.seed cannot be set", "stage seed"]),
        ("train", {"trainer": {"lr_max": 1}}, ["trainer.lr_max: unknown field", "'lr'"]),
        ("train", {"split": [0.5, 0.2, 0.2]}, ["sum to 1", "[0.5, 0.2, 0.2]"]),
        ("describe", {"backend": {"model": "x"}}, ["kind = 'offline' does not use model"]),
        ("describe", {"backend": {"kind": "openai-compatible", "model": "m"}}, ["needs base_url"]),
        ("describe", {"backend": {"kind": "ollama"}}, ["needs model"]),
        (
            "describe",
            {"backend": {"kind": "ollama", "model": "m", "api_key_env": "sk-live-123"}},
            ["NAME of an environment variable", "never the key itself"],
        ),
        ("describe", {"style_weights": [1.0, 2.0]}, ["one weight per style"]),
        ("evaluate", {"judges": ["llm"]}, ["'llm' judge needs a server"]),
        ("evaluate", {"backend": {"kind": "ollama", "model": "m"}}, ["serves only the LLM judge"]),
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
        DescribeStageConfig.create(backend={"kind": "ollama", "model": "m", "api_key_env": "sk-live-secret"})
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
    with pytest.raises(ConfigError, match=r"no table that the deploy stage reads \(\[train\] is read by the train"):
        load_config("deploy", other)  # no [deploy] table: refused, not the preset


@pytest.mark.parametrize(
    ("stage", "toml", "expected"),
    [
        (
            "repertoire",
            "[repertoir]\npop_size = 8\n",
            [
                "unknown table [repertoir] (did you mean [repertoire]?)",
                "no table that the repertoire stage reads",
                "it holds [repertoir]",
                "reads [repertoire], [env], [map-elites]",
            ],
        ),
        (
            "deploy",
            "[train]\nvocab_size = 99\n",
            ["no table that the deploy stage reads", "[train] is read by the train"],
        ),
        (
            "deploy",
            "[deploy]\nn_rollouts = 2\n\n[deplyo]\nn_rollouts = 3\n",
            ["unknown table [deplyo] (did you mean [deploy]?)"],
        ),
        (
            "train",
            "[train]\nvocab_size = 99\n\n[map_elites]\ncells = [5, 5]\n",
            ["unknown table [map_elites] (did you mean [map-elites]?)", "the train stage reads [train]"],
        ),
        ("repertoire", "pop_size = 8\n", ["unknown top-level key 'pop_size'", "inside a table such as [repertoire]"]),
        ("report", "", ["no table that the report stage reads", "it holds no table"]),
        ("train", "[env]\nlaser_range = 50.0\n", ["[env] is read by the repertoire stage"]),
    ],
)
def test_a_file_with_no_table_the_stage_reads_or_an_unknown_table_is_refused(
    stage: str, toml: str, expected: list[str], tmp_path: Path
) -> None:
    path = tmp_path / "c.toml"
    path.write_text(toml)
    for source in (path, tomllib.loads(toml)):  # the same rule for a file and for parsed data
        with pytest.raises(ConfigError) as info:
            STAGES[stage].from_toml(source)
        message = str(info.value)
        for part in expected:
            assert part in message, message
    with pytest.raises(ConfigError, match=str(path)):
        load_config(stage, path)


def test_one_file_may_configure_a_whole_pipeline(tmp_path: Path) -> None:
    path = tmp_path / "pipeline.toml"
    path.write_text(
        "[repertoire]\nruns = 2\n\n[env]\nlaser_range = 50.0\n\n[map-elites]\ncells = [10, 10]\n\n"
        "[train.transformer]\nn_embd = 64\n\n[deploy]\nn_rollouts = 2\n"
    )
    rep = load_config("repertoire", path)
    assert rep.runs == 2 and rep.env.laser_range == 50.0 and rep.map_elites.cells == (10, 10)
    assert load_config("train", path).transformer.n_embd == 64
    assert load_config("deploy", path) == DeployStageConfig(n_rollouts=2)
    with pytest.raises(ConfigError, match="no table that the evaluate stage reads"):
        load_config("evaluate", path)
    only_env = tmp_path / "env.toml"
    only_env.write_text("[env]\nlaser_range = 50.0\n")  # a table the repertoire stage reads: enough
    assert load_config("repertoire", only_env, preset="cpu") == RepertoireStageConfig.cpu(env={"laser_range": 50.0})


def test_the_env_and_map_elites_tables_round_trip_and_agree_with_the_repertoire_table(tmp_path: Path) -> None:
    config = RepertoireStageConfig.cpu(
        algorithm="map-elites",
        episode_steps=60,
        generations=7,
        env={"laser_range": 50.0, "perturbation": {"step": 20, "distance": 10.0}},
        map_elites={"cells": [10, 10], "batch_size": 6, "fitness": "novelty"},
    )
    assert config.maze().episode_steps == 60 and config.maze().laser_range == 50.0
    assert config.map_elites.generations == 7 and config.map_elites.layer_sizes == config.layer_sizes
    text = config.to_toml()
    assert "[env]\n" in text and "[env.perturbation]\n" in text and "[map-elites]\n" in text
    assert "[repertoire.env]" not in text
    assert RepertoireStageConfig.from_toml(tomllib.loads(text)) == config
    assert RepertoireStageConfig.create(**config.to_json()) == config
    assert RepertoireStageConfig.create(**{**config.to_json(), "generations": 3}).map_elites.generations == 3
    assert "episode_steps" not in config.to_json()["env"]  # the stage's own field holds it
    # [env] episode_steps is the stage's episode_steps: either table, both must agree
    assert RepertoireStageConfig.from_toml({"env": {"episode_steps": 77}}).episode_steps == 77
    same = {"repertoire": {"episode_steps": 77}, "env": {"episode_steps": 77}}
    assert RepertoireStageConfig.from_toml(same).maze().episode_steps == 77
    with pytest.raises(
        ConfigError, match=r"episode_steps is set twice and differs: 60 in \[repertoire\], 61 in \[env\]"
    ):
        RepertoireStageConfig.from_toml({"repertoire": {"episode_steps": 60}, "env": {"episode_steps": 61}})
    with pytest.raises(ConfigError, match=r"\[map-elites\] generations = 5 differs from the \[repertoire\] table's"):
        RepertoireStageConfig.from_toml({"map-elites": {"generations": 5}})
    with pytest.raises(ConfigError, match=r"env\.lasr: unknown field; allowed fields are \['backend'"):
        RepertoireStageConfig.from_toml({"env": {"lasr": 1}})
    with pytest.raises(ConfigError, match=r"map-elites\.batch_size = 0"):
        RepertoireStageConfig.from_toml({"map-elites": {"batch_size": 0}})
    with pytest.raises(ConfigError, match=r"algorithm = 'cma-es'"):
        RepertoireStageConfig.from_toml({"repertoire": {"algorithm": "cma-es"}})
    with pytest.raises(ConfigError, match=r"env is set twice, as \[env\] and as \[repertoire\.env\]"):
        RepertoireStageConfig.from_toml({"repertoire": {"env": {"laser_range": 5.0}}, "env": {"laser_range": 5.0}})


def test_configs_are_frozen() -> None:
    config = DeployStageConfig()
    with pytest.raises(ValueError, match="frozen"):
        config.n_rollouts = 3  # type: ignore[misc]
