"""LLM backends chosen by configuration: errors before any work, and a real loopback server."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from langqd.errors import ConfigError
from langqd.llm import OllamaBackend, OpenAICompatibleBackend, TemplateBackend, read_descriptions
from langqd.pipeline import (
    DescribeStageConfig,
    EvaluateStageConfig,
    make_backend,
    probe_backend,
    read_judgements,
    read_manifest,
    run_describe,
    run_evaluate,
)
from tests.llm.conftest import OPENAI_PATH, TEST_KEY_ENV, LLMServer
from tests.pipeline.conftest import Chain


def _server(port: int, **extra: object) -> DescribeStageConfig:
    return DescribeStageConfig.create(
        backend={"kind": "openai-compatible", "base_url": f"http://127.0.0.1:{port}/v1", "model": "m", **extra}
    )


def test_offline_and_server_backends_are_built_from_the_config(monkeypatch: pytest.MonkeyPatch) -> None:
    assert isinstance(make_backend(DescribeStageConfig(), seed=3), TemplateBackend)
    assert make_backend(DescribeStageConfig(), seed=3).name == "template:train:3"
    monkeypatch.setenv(TEST_KEY_ENV, "sk-test")
    openai = make_backend(_server(1, api_key_env=TEST_KEY_ENV))
    assert isinstance(openai, OpenAICompatibleBackend) and openai.url == "http://127.0.0.1:1/v1/chat/completions"
    ollama = make_backend(DescribeStageConfig.create(backend={"kind": "ollama", "model": "llama3"}))
    assert isinstance(ollama, OllamaBackend) and ollama.base_url == "http://127.0.0.1:11434"


def test_an_unreachable_server_fails_before_the_job(chain: Chain, closed_port: int, tmp_path: Path) -> None:
    out = tmp_path / "describe"
    with pytest.raises(
        ConfigError, match=rf"cannot reach the openai-compatible server at http://127.0.0.1:{closed_port}"
    ):
        run_describe(_server(closed_port), chain.annotate, out=out, progress=False)
    assert not out.exists()
    ollama = DescribeStageConfig.create(
        backend={"kind": "ollama", "model": "m", "base_url": f"http://127.0.0.1:{closed_port}"}
    )
    with pytest.raises(ConfigError, match="cannot reach the ollama server"):
        run_describe(ollama, chain.annotate, out=out, progress=False)
    assert not out.exists()


def test_a_missing_key_fails_before_the_job(
    chain: Chain, llm_server: LLMServer, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(TEST_KEY_ENV, raising=False)
    config = DescribeStageConfig.create(
        backend={
            "kind": "openai-compatible",
            "base_url": llm_server.openai_url,
            "model": "m",
            "api_key_env": TEST_KEY_ENV,
        }
    )
    with pytest.raises(ConfigError, match=rf"environment variable {TEST_KEY_ENV} is not set") as info:
        run_describe(config, chain.annotate, out=tmp_path / "d", progress=False)
    assert f"export {TEST_KEY_ENV}=" in str(info.value)
    assert llm_server.count() == 0 and not (tmp_path / "d").exists()
    monkeypatch.setenv(TEST_KEY_ENV, "   ")
    with pytest.raises(ConfigError, match="not set or empty"):
        probe_backend(config)


def test_the_probe_reads_auth_failures_and_the_model_list(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(TEST_KEY_ENV, "sk-test")
    config = _server(1, api_key_env=TEST_KEY_ENV)
    seen: list[httpx.Request] = []

    def answer(status: int, body: object) -> httpx.Client:
        def handler(request: httpx.Request) -> httpx.Response:
            seen.append(request)
            return httpx.Response(status, json=body)

        return httpx.Client(transport=httpx.MockTransport(handler))

    with pytest.raises(ConfigError, match=rf"refused the key in {TEST_KEY_ENV} \(HTTP 401\)"):
        probe_backend(config, client=answer(401, {"error": "bad key"}))
    assert seen[-1].url == "http://127.0.0.1:1/v1/models" and seen[-1].headers["authorization"] == "Bearer sk-test"
    with pytest.raises(ConfigError, match=r"does not serve model 'm'; it lists \['a', 'b'\]"):
        probe_backend(config, client=answer(200, {"data": [{"id": "a"}, {"id": "b"}]}))
    probe_backend(config, client=answer(200, {"data": [{"id": "m"}]}))
    probe_backend(config, client=answer(404, {}))  # a live server without /models
    ollama = DescribeStageConfig.create(backend={"kind": "ollama", "model": "llama3"})
    probe_backend(ollama, client=answer(200, {"models": [{"name": "llama3:latest"}]}))
    assert seen[-1].url == "http://127.0.0.1:11434/api/tags"
    with pytest.raises(ConfigError, match="ollama pull qwen"):
        probe_backend(
            ollama.backend.model_copy(update={"model": "qwen"}), client=answer(200, {"models": [{"name": "x"}]})
        )


def test_describe_through_a_real_openai_compatible_server(
    chain: Chain, llm_server: LLMServer, api_key: str, tmp_path: Path
) -> None:
    server = {
        "kind": "openai-compatible",
        "base_url": llm_server.openai_url,
        "model": "m",
        "api_key_env": TEST_KEY_ENV,
    }
    config = DescribeStageConfig.create(backend=server, concurrency=4)
    out = run_describe(config, chain.annotate, out=tmp_path / "d", progress=False)
    manifest = read_manifest(out)
    n = read_manifest(chain.annotate).summary["annotations"]
    assert manifest.summary["backend"] == "openai-compatible:m" and manifest.summary["descriptions"] == n
    chats = [r for r in llm_server.received if r.path == OPENAI_PATH]
    assert len(chats) == n and all(r.headers["authorization"] == f"Bearer {api_key}" for r in chats)
    descriptions = read_descriptions(manifest.output("descriptions"))
    assert all(d.text.startswith("echo: ") for d in descriptions)  # the server's answers, kept (marked invalid)
    for path in out.rglob("*"):
        if path.is_file():
            assert api_key not in path.read_text(encoding="utf-8", errors="replace")  # never written anywhere


def test_the_llm_judge_through_a_real_server(chain: Chain, llm_server: LLMServer, tmp_path: Path) -> None:
    config = EvaluateStageConfig.create(
        judges=["event", "llm"],
        backend={"kind": "openai-compatible", "base_url": llm_server.openai_url, "model": "judge"},
    )
    out = run_evaluate(config, chain.deploy, out=tmp_path / "e", progress=False)
    judgements = read_judgements(out)
    llm = judgements["llm:openai-compatible:judge:default"]
    assert len(llm) == 4 and all(not j.parsed for j in llm)  # an echo holds no score: missing, not 0
    assert llm_server.count() == 8  # one re-ask per unreadable answer
    summary = read_manifest(out).summary["judges"]
    assert summary["llm:openai-compatible:judge:default"]["unparsed"] == 4
    assert "event" in judgements
