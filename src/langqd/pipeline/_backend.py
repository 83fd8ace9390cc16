"""LLM backends chosen by configuration, and a cheap probe that fails before any job starts."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Protocol

import httpx

from langqd._core._plugins import build, resolve
from langqd.errors import ConfigError
from langqd.llm import LLMBackend, LLMError, OllamaBackend, OpenAICompatibleBackend, RetryPolicy, TemplateBackend
from langqd.llm._grammar import Wording
from langqd.pipeline._stage_config import BUILTIN_BACKENDS, BackendSettings

__all__ = ["close_backend", "make_backend", "probe_backend"]


class _HasBackend(Protocol):
    """A stage configuration with a ``backend`` sub-table (``describe``, ``evaluate``)."""

    @property
    def backend(self) -> BackendSettings: ...


def _backend_settings(settings: BackendSettings | _HasBackend) -> BackendSettings:
    """``settings`` itself, or the ``backend`` of a stage configuration."""
    return settings if isinstance(settings, BackendSettings) else settings.backend


#: The built-in backends by name (``make_backend`` builds them from the settings).
_BUILTINS: dict[str, str] = {name: name for name in BUILTIN_BACKENDS}


def _key_problem(settings: BackendSettings, table: str) -> str | None:
    env = settings.api_key_env
    if env is not None and not os.environ.get(env, "").strip():
        return (
            f"[{table}] api_key_env = {env!r}, but the environment variable {env} is not set or empty: "
            f"export {env}=<your API key>, or remove api_key_env for a server without authentication"
        )
    return None


def make_backend(
    settings: BackendSettings | _HasBackend,
    *,
    seed: int = 0,
    wording: Wording = "train",
    table: str = "describe",
    retry: RetryPolicy | None = None,
) -> LLMBackend:
    """The :class:`~langqd.llm.LLMBackend` that ``settings`` names (nothing is sent yet).

    ``settings`` is a :class:`BackendSettings` or a stage configuration with one as its
    ``backend`` (:class:`~langqd.pipeline.DescribeStageConfig`, ``EvaluateStageConfig``).

    ``offline`` gives a :class:`~langqd.llm.TemplateBackend` seeded with ``seed`` and using
    ``wording``; the servers give an :class:`~langqd.llm.OpenAICompatibleBackend` or an
    :class:`~langqd.llm.OllamaBackend`, retrying transient failures per ``retry`` (None: the
    default :class:`~langqd.llm.RetryPolicy`, 3 attempts). A missing API key raises
    :class:`ConfigError` naming the variable.

    A plugin (``"package.module:Factory"`` or an entry point of the group ``langqd.backends``)
    is built by calling its factory with ``settings.backend_options`` as keyword arguments,
    plus ``seed=seed`` when its signature takes a ``seed``; the result must be an
    :class:`~langqd.llm.LLMBackend` with a non-empty ``name``. Every failure (module or
    attribute missing, arguments refused, the factory raising, a result of another kind) is a
    one-line :class:`ConfigError` naming ``[table.backend] kind``.
    """
    settings = _backend_settings(settings)
    setting = f"[{table}.backend] kind"
    chosen = resolve("backends", settings.kind, _BUILTINS, setting=setting)
    if settings.kind == "offline":
        return TemplateBackend(seed=seed, wording=wording)
    if settings.kind in BUILTIN_BACKENDS:
        return _server_backend(settings, table=table, retry=retry)
    return _plugin_backend(chosen, settings, seed=seed, setting=setting)


def _plugin_backend(
    factory: Callable[..., object], settings: BackendSettings, *, seed: int, setting: str
) -> LLMBackend:
    """The backend a plugin ``factory`` builds from ``settings.backend_options`` (and ``seed``), checked."""
    backend: LLMBackend = build(
        factory,
        spec=settings.kind,
        setting=setting,
        protocol=LLMBackend,
        what="langqd.llm.LLMBackend (it needs a `name` property and `complete(request)`)",
        offered={"seed": seed},
        options=settings.backend_options,
        named="backend",
    )
    return backend


def _server_backend(
    settings: BackendSettings, *, table: str, retry: RetryPolicy | None = None, client: httpx.Client | None = None
) -> OpenAICompatibleBackend | OllamaBackend:
    """The HTTP backend of a server ``settings`` (on ``client`` when given); ConfigError naming ``[table]``."""
    problem = _key_problem(settings, table)
    if problem is not None:
        raise ConfigError(problem)
    url, model = settings.server_url, settings.model
    assert url is not None and model is not None  # checked by BackendSettings
    try:
        if settings.kind == "openai-compatible":
            return OpenAICompatibleBackend(
                url, model, api_key_env=settings.api_key_env, timeout=settings.timeout_s, retry=retry, client=client
            )
        return OllamaBackend(
            url, model, api_key_env=settings.api_key_env, timeout=settings.timeout_s, retry=retry, client=client
        )
    except LLMError as exc:
        raise ConfigError(f"[{table}.backend] kind = {settings.kind!r}: {exc}") from None


def probe_backend(
    settings: BackendSettings | _HasBackend,
    *,
    table: str = "describe",
    client: httpx.Client | None = None,
    backend: LLMBackend | None = None,
) -> None:
    """Check that the server of ``settings`` answers and accepts the key; :class:`ConfigError` if not.

    The backend's own :meth:`~langqd.llm.OpenAICompatibleBackend.probe` does the work (one
    cheap ``GET`` of its model list, with a 5-second timeout, on ``client`` when given); this
    turns its errors into a :class:`ConfigError` naming the ``[table]`` of the configuration.
    It fails for an unreachable server, a missing API key variable, a rejected key (401/403)
    and, when the server lists its models, a model it does not serve. The offline backend
    needs no probe. A plugin backend is probed through the ``probe()`` method of ``backend``
    (the one :func:`make_backend` built) when it has one; an ``LLMError`` it raises becomes the
    :class:`ConfigError`. ``settings`` is as :func:`make_backend` takes it.
    """
    settings = _backend_settings(settings)
    if settings.kind == "offline":
        return
    if settings.plugin_backend:
        probe = getattr(backend, "probe", None)
        if callable(probe):
            try:
                probe()
            except LLMError as exc:
                raise ConfigError(f"[{table}.backend] kind = {settings.kind!r}: {exc}") from None
        return
    with _server_backend(settings, table=table, client=client) as backend:
        try:
            backend.probe()
        except LLMError as exc:
            raise ConfigError(f"[{table}] {exc}") from None


def close_backend(backend: object) -> None:
    """Call ``backend.close()`` when the backend has one (HTTP backends hold a connection pool)."""
    close = getattr(backend, "close", None)
    if callable(close):
        close()
