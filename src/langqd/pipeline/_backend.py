"""LLM backends chosen by configuration, and a cheap probe that fails before any job starts."""

from __future__ import annotations

import os
from typing import Any, Literal

import httpx

from langqd.errors import ConfigError
from langqd.llm import LLMBackend, LLMError, OllamaBackend, OpenAICompatibleBackend, RetryPolicy, TemplateBackend
from langqd.pipeline._config import BackendSettings

__all__ = ["make_backend", "probe_backend"]

_PROBE_TIMEOUT = 5.0


def _key_problem(settings: BackendSettings, table: str) -> str | None:
    env = settings.api_key_env
    if env is not None and not os.environ.get(env, "").strip():
        return (
            f"[{table}] api_key_env = {env!r}, but the environment variable {env} is not set or empty: "
            f"export {env}=<your API key>, or remove api_key_env for a server without authentication"
        )
    return None


def make_backend(
    settings: BackendSettings,
    *,
    seed: int = 0,
    wording: Literal["train", "test", "all"] = "train",
    table: str = "describe",
    retry: RetryPolicy | None = None,
) -> LLMBackend:
    """The :class:`~langqd.llm.LLMBackend` that ``settings`` names (nothing is sent yet).

    ``offline`` gives a :class:`~langqd.llm.TemplateBackend` seeded with ``seed`` and using
    ``wording``; the servers give an :class:`~langqd.llm.OpenAICompatibleBackend` or an
    :class:`~langqd.llm.OllamaBackend`, retrying transient failures per ``retry`` (None: the
    default :class:`~langqd.llm.RetryPolicy`, 3 attempts). A missing API key raises
    :class:`ConfigError` naming the variable.
    """
    if settings.backend == "offline":
        return TemplateBackend(seed=seed, wording=wording)
    problem = _key_problem(settings, table)
    if problem is not None:
        raise ConfigError(problem)
    url, model = settings.server_url, settings.model
    assert url is not None and model is not None  # checked by BackendSettings
    try:
        if settings.backend == "openai-compatible":
            return OpenAICompatibleBackend(
                url, model, api_key_env=settings.api_key_env, timeout=settings.timeout_s, retry=retry
            )
        return OllamaBackend(url, model, api_key_env=settings.api_key_env, timeout=settings.timeout_s, retry=retry)
    except LLMError as exc:
        raise ConfigError(f"[{table}] backend = {settings.backend!r}: {exc}") from None


def _listed_models(body: Any, kind: str) -> list[str]:
    if not isinstance(body, dict):
        return []
    items = body.get("data") if kind == "openai-compatible" else body.get("models")
    if not isinstance(items, list):
        return []
    key = "id" if kind == "openai-compatible" else "name"
    return [str(item[key]) for item in items if isinstance(item, dict) and key in item]


def probe_backend(settings: BackendSettings, *, table: str = "describe", client: httpx.Client | None = None) -> None:
    """Check that the server of ``settings`` answers and accepts the key; :class:`ConfigError` if not.

    The probe is one cheap ``GET``: ``<base_url>/models`` for an OpenAI-compatible server,
    ``<base_url>/api/tags`` for Ollama, with a 5-second timeout. It fails for an unreachable
    server, a missing API key variable, a rejected key (401/403) and, when the server lists
    its models, a model it does not serve. Any other answer counts as a live server. The
    offline backend needs no probe.
    """
    if settings.backend == "offline":
        return
    problem = _key_problem(settings, table)
    if problem is not None:
        raise ConfigError(problem)
    url = settings.server_url
    assert url is not None
    endpoint = url + ("/models" if settings.backend == "openai-compatible" else "/api/tags")
    headers = {"Accept": "application/json"}
    if settings.api_key_env is not None:
        headers["Authorization"] = f"Bearer {os.environ[settings.api_key_env].strip()}"
    own = client is None
    http = client if client is not None else httpx.Client(timeout=_PROBE_TIMEOUT)
    try:
        response = http.get(endpoint, headers=headers)
    except httpx.TransportError as exc:
        raise ConfigError(
            f"[{table}] cannot reach the {settings.backend} server at {url} ({type(exc).__name__}: {exc}); "
            "start the server, or fix base_url"
        ) from None
    finally:
        if own:
            http.close()
    if response.status_code in (401, 403):
        where = f"the key in {settings.api_key_env}" if settings.api_key_env else "requests without a key"
        raise ConfigError(
            f"[{table}] the server at {url} refused {where} (HTTP {response.status_code}); "
            "check the key, or set api_key_env to the variable that holds it"
        )
    if response.status_code == 200:
        try:
            listed = _listed_models(response.json(), settings.backend)
        except ValueError:
            listed = []
        model = str(settings.model)
        names = {m for name in listed for m in (name, name.split(":")[0])}
        if listed and model not in names:
            hint = f"ollama pull {model}" if settings.backend == "ollama" else "pick one of them"
            raise ConfigError(
                f"[{table}] the server at {url} does not serve model {model!r}; it lists "
                f"{sorted(listed)[:10]}: {hint}, or fix model"
            )
