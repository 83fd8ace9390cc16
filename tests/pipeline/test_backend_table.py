"""The backend of ``describe`` and ``evaluate`` is the sub-table ``[<stage>.backend]``; flat keys are deprecated."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import pytest

from langqd.cli import build_parser, main
from langqd.cli._stages import _load_stage_config
from langqd.errors import ConfigError
from langqd.pipeline import (
    AnnotateStageConfig,
    BackendSettings,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    load_config,
    read_manifest,
    run_annotate,
    run_describe,
    run_repertoire,
)

OLLAMA = {"kind": "ollama", "model": "llama3", "base_url": "http://127.0.0.1:9"}


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny annotate stage directory (one small Novelty Search run)."""
    root = tmp_path_factory.mktemp("backend-table")
    config = RepertoireStageConfig.cpu(
        runs=1, pop_size=8, offspring=8, archive_add=4, generations=2, episode_steps=40, checkpoint_every=2
    )
    rep = run_repertoire(config, out=root / "repertoire", progress=False)
    return run_annotate(AnnotateStageConfig(), rep, out=root / "annotate", progress=False)


def _flat(recorded: dict[str, Any]) -> dict[str, Any]:
    """A configuration as manifests recorded it before the backend moved: its fields flat (``kind`` as ``backend``)."""
    backend = {("backend" if k == "kind" else k): v for k, v in recorded["backend"].items()}
    return {**{k: v for k, v in recorded.items() if k != "backend"}, **backend}


def test_the_backend_is_a_nested_table_written_and_read_back() -> None:
    config = DescribeStageConfig.create(backend=OLLAMA, temperature=0.5)
    assert isinstance(config.backend, BackendSettings) and config.backend.model == "llama3"
    assert config == DescribeStageConfig.create(backend=BackendSettings(**OLLAMA), temperature=0.5)
    data = tomllib.loads(config.to_toml())
    assert data["describe"]["temperature"] == 0.5 and "model" not in data["describe"]
    assert data["describe"]["backend"]["kind"] == "ollama"
    assert DescribeStageConfig.from_toml(data) == config
    judge = EvaluateStageConfig.create(judges=["event", "llm"], backend=OLLAMA)
    assert tomllib.loads(judge.to_toml())["evaluate"]["backend"]["model"] == "llama3"
    assert EvaluateStageConfig.from_toml(tomllib.loads(judge.to_toml())) == judge
    assert DescribeStageConfig().to_json()["backend"] == BackendSettings().model_dump(mode="json")


@pytest.mark.parametrize("stage", [DescribeStageConfig, EvaluateStageConfig])
def test_flat_backend_keys_still_work_with_a_deprecation_warning(stage: Any) -> None:
    extra = {"judges": ["event", "llm"]} if stage is EvaluateStageConfig else {}
    with pytest.warns(
        DeprecationWarning, match=rf"^\[{stage.stage}\] backend, base_url, model: .*\[{stage.stage}\.backend\]"
    ):
        old = stage.create(**extra, backend="ollama", base_url=OLLAMA["base_url"], model="llama3")
    assert old == stage.create(**extra, backend=OLLAMA)
    with pytest.warns(DeprecationWarning, match=rf"\[{stage.stage}\] probe: "):
        assert stage.create(probe=False).backend.probe is False


def test_a_flat_toml_table_is_read_with_a_warning_naming_the_new_table(tmp_path: Path) -> None:
    path = tmp_path / "describe.toml"
    path.write_text('[describe]\ntemperature = 0.3\nbackend = "ollama"\nmodel = "llama3"\n', encoding="utf-8")
    with pytest.warns(DeprecationWarning, match=r"moved to the table \[describe\.backend\]") as caught:
        config = load_config("describe", path)
    assert caught[0].filename == __file__, "the warning should point at the caller"
    assert config.temperature == 0.3 and config.backend.kind == "ollama" and config.backend.model == "llama3"
    nested = tmp_path / "nested.toml"
    nested.write_text('[describe]\ntemperature = 0.3\n\n[describe.backend]\nkind = "ollama"\nmodel = "llama3"\n')
    assert load_config("describe", nested) == config


def test_flat_keys_beside_a_backend_table_are_refused() -> None:
    with pytest.raises(ConfigError) as info:
        DescribeStageConfig.create(model="llama3", backend={"kind": "ollama"})
    message = str(info.value)
    assert message.startswith("invalid [describe] config: the backend is set twice: model in [describe]")
    assert "keep [describe.backend]" in message and "\n" not in message
    with pytest.raises(ConfigError, match=r"timeout_s in \[evaluate\] and the table \[evaluate\.backend\]"):
        EvaluateStageConfig.create(timeout_s=3.0, backend={})


def test_a_bad_backend_value_names_the_sub_table_and_never_echoes_the_table() -> None:
    with pytest.raises(ConfigError) as info:
        DescribeStageConfig.create(backend={"kind": "ollama", "model": "m", "api_key_env": "sk-live-secret"})
    assert "describe.backend: api_key_env must be the NAME" in str(info.value)
    assert "sk-live-secret" not in str(info.value)
    with pytest.raises(
        ConfigError, match=r"describe\.backend\.modle: unknown field; allowed fields are \['api_key_env'"
    ):
        DescribeStageConfig.create(backend={"modle": "m"})


def test_a_backend_key_inside_the_table_is_refused_naming_kind(tmp_path: Path) -> None:
    """``[describe.backend] backend = ...`` (the table's first, unreleased spelling) says to write ``kind``."""
    path = tmp_path / "describe.toml"
    path.write_text('[describe.backend]\nbackend = "ollama"\nmodel = "m"\n', encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config("describe", path)
    message = str(info.value)
    assert message.startswith("invalid [describe] config: describe.backend: no key 'backend' here")
    assert "the backend's name is `kind` (write kind = 'ollama'" in message and "\n" not in message
    with pytest.raises(ConfigError, match=r"evaluate\.backend: no key 'backend' here: .*`kind`"):
        EvaluateStageConfig.create(judges=["event", "llm"], backend={"backend": "ollama", "model": "m"})
    with pytest.raises(ValueError, match=r"no key 'backend' here: the backend's name is `kind`"):
        BackendSettings(backend="ollama", model="m")  # type: ignore[call-arg]


def test_the_cli_flag_sets_the_backend_of_the_table_keeping_its_other_keys(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "describe.toml"
    path.write_text('[describe.backend]\nkind = "ollama"\nmodel = "m"\nbase_url = "http://h:1/v1"\nprobe = false\n')
    args = build_parser().parse_args(
        ["describe", "--annotations", "a", "--out", "o", "--config", str(path), "--backend", "openai-compatible"]
    )
    config = _load_stage_config("describe", args)
    assert config.backend == BackendSettings(kind="openai-compatible", model="m", base_url="http://h:1/v1", probe=False)
    flat = tmp_path / "flat.toml"
    flat.write_text('[describe]\nbackend = "ollama"\nmodel = "llama3"\n')
    args = build_parser().parse_args(["describe", "--annotations", "a", "--out", "o", "--config", str(flat)])
    assert _load_stage_config("describe", args).backend.model == "llama3"  # the CLI says so, once, on stderr
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("langqd: warning: [describe] backend, model: ")
    assert "[describe.backend]" in err


def test_a_manifest_recorded_with_flat_backend_keys_resumes(annotated: Path, tmp_path: Path) -> None:
    """A directory written before the move: the same settings resume it, other ones are refused by their new name."""
    out = run_describe(DescribeStageConfig(), annotated, out=tmp_path / "describe", progress=False)
    manifest_file = out / "manifest.json"
    data = json.loads(manifest_file.read_text(encoding="utf-8"))
    data["config"] = _flat(data["config"])
    assert data["config"]["backend"] == "offline" and data["config"]["probe"] is True
    manifest_file.write_text(json.dumps(data), encoding="utf-8")
    assert run_describe(DescribeStageConfig(), annotated, out=out, resume=True, progress=False) == out  # done
    other = DescribeStageConfig.create(backend={"probe": False})
    with pytest.raises(ConfigError, match=r"config\.backend\.probe: True in the directory, False now"):
        run_describe(other, annotated, out=out, resume=True, progress=False)
    assert read_manifest(out).complete


def test_upgrade_recorded_moves_flat_keys_without_a_warning() -> None:
    for stage in (DescribeStageConfig, EvaluateStageConfig):
        recorded = stage().to_json()
        assert stage.upgrade_recorded(_flat(recorded)) == recorded  # filterwarnings=error: no warning either
        assert stage.upgrade_recorded(recorded) == recorded
    from langqd.demo import _DemoConfig

    stages = {"describe": DescribeStageConfig().to_json(), "evaluate-retrieval": EvaluateStageConfig().to_json()}
    old = {"quick": True, "stages": {name: _flat(values) for name, values in stages.items()}}
    assert _DemoConfig.upgrade_recorded(old) == {"quick": True, "stages": stages}


def test_config_show_prints_the_backend_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "show", "describe"]) == 0
    text = capsys.readouterr().out
    assert '\n[describe.backend]\nkind = "offline"\n' in text
    assert "backend" not in tomllib.loads(text)["describe"]["backend"]["backend_options"]
