"""The base of every stage configuration: presets, TOML in and out, errors that name the field."""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from langqd._core._toml import dumps_toml
from langqd.errors import ConfigError

__all__ = ["PRESETS", "BackendKind", "BackendSettings", "Preset", "StageConfig", "config_error"]

Preset = Literal["paper", "cpu"]
#: The presets every stage configuration offers (:meth:`StageConfig.preset`).
PRESETS: tuple[Preset, ...] = ("paper", "cpu")

BackendKind = Literal["offline", "openai-compatible", "ollama"]

_ENV_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _describe_error(err: Mapping[str, Any], table: str, fields: Any) -> str:
    loc = ".".join(str(p) for p in err.get("loc", ()))
    where = f"{table}.{loc}" if loc else table
    message = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
    if err.get("type") == "extra_forbidden":
        return f"{where}: unknown field; allowed fields are {sorted(fields)}"
    if "input" in err and loc:
        return f"{where} = {err['input']!r}: {message}"
    return f"{where}: {message}" if loc else message


def config_error(exc: ValidationError, table: str, model: type[BaseModel]) -> ConfigError:
    """A :class:`ConfigError` naming each bad field of ``[table]``, its value and what is allowed."""
    problems = "; ".join(_describe_error(err, table, model.model_fields) for err in exc.errors())
    return ConfigError(f"invalid [{table}] config: {problems}")


class StageConfig(BaseModel):
    """Settings of one pipeline stage: a frozen pydantic model whose defaults are the paper's (SPEC).

    Every stage configuration has the presets :meth:`paper` (the defaults) and :meth:`cpu`
    (a budget for a laptop CPU, where the stage has one), reads itself from a TOML table
    (:meth:`from_toml`, table ``[<stage>]``, nested tables such as ``[train.transformer]``
    for dictionary fields) and writes itself back (:meth:`to_toml`). Invalid values raise a
    :class:`~langqd.errors.ConfigError` that names the field, the value and what is allowed.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: The stage's name: its TOML table, its directory in a run and its CLI subcommand.
    stage: ClassVar[str] = ""
    #: Values of the ``cpu`` preset that differ from the defaults.
    CPU_PRESET: ClassVar[Mapping[str, Any]] = {}
    #: Values of the ``paper`` preset that differ from the defaults (normally none).
    PAPER_PRESET: ClassVar[Mapping[str, Any]] = {}

    @classmethod
    def create(cls, **values: Any) -> Self:
        """``cls(**values)``, with a validation error turned into a :class:`ConfigError` naming the field."""
        try:
            return cls(**values)
        except ValidationError as exc:
            raise config_error(exc, cls.stage or cls.__name__, cls) from None

    @classmethod
    def paper(cls, **overrides: Any) -> Self:
        """The paper's settings (SPEC), with ``overrides``."""
        return cls.create(**{**cls.PAPER_PRESET, **overrides})

    @classmethod
    def cpu(cls, **overrides: Any) -> Self:
        """A budget that runs on a laptop CPU (the defaults where the stage has no other budget)."""
        return cls.create(**{**cls.CPU_PRESET, **overrides})

    @classmethod
    def from_preset(cls, name: str | None = None, **overrides: Any) -> Self:
        """The preset ``name`` (``"paper"``, ``"cpu"``; None: the defaults) with ``overrides``."""
        if name is None:
            return cls.create(**overrides)
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r} for [{cls.stage}]; choose one of {list(PRESETS)}")
        return cls.paper(**overrides) if name == "paper" else cls.cpu(**overrides)

    @classmethod
    def from_toml(
        cls,
        source: str | os.PathLike[str] | Mapping[str, Any],
        *,
        table: str | None = None,
        preset: str | None = None,
    ) -> Self:
        """Read the ``[table]`` (default: the stage name) of a TOML file, or of already parsed TOML data.

        Fields absent from the table keep the value of ``preset`` (default: the paper's). A
        missing table gives the preset itself. Unknown fields and invalid values raise a
        :class:`ConfigError` naming them.
        """
        name = table or cls.stage
        if isinstance(source, Mapping):
            data: Mapping[str, Any] = source
        else:
            path = Path(source)
            try:
                data = tomllib.loads(path.read_text(encoding="utf-8"))
            except OSError as exc:
                raise ConfigError(f"cannot read config file {path}: {exc.strerror or exc}") from None
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
        values = data.get(name, {})
        if not isinstance(values, Mapping):
            raise ConfigError(f"[{name}] must be a TOML table, got {type(values).__name__}")
        return cls.from_preset(preset, **dict(values))

    def to_json(self) -> dict[str, Any]:
        """The settings as JSON-ready data (what manifests record)."""
        return self.model_dump(mode="json")

    def to_toml(self) -> str:
        """The settings as a TOML ``[stage]`` table (dictionary fields as sub-tables); ``from_toml`` reads it back."""
        data = self.to_json()
        flat = {k: v for k, v in data.items() if not isinstance(v, dict)}
        tables: dict[str, Mapping[str, Any]] = {self.stage: flat}
        for key, value in data.items():
            if isinstance(value, dict):
                tables[f"{self.stage}.{key}"] = value
        return dumps_toml(tables)


class BackendSettings(BaseModel):
    """Which LLM serves a stage (describe, or the LLM judge of evaluate): the offline grammar or a server.

    * ``backend``: ``"offline"`` (:class:`~langqd.llm.TemplateBackend`: no network, no key),
      ``"openai-compatible"`` (OpenAI, vLLM, llama.cpp, LM Studio, ...) or ``"ollama"``.
    * ``base_url``: the server, e.g. ``"http://127.0.0.1:8000/v1"``; required for
      ``openai-compatible``, ``"http://127.0.0.1:11434"`` by default for ``ollama``.
    * ``model``: the model name the server knows (required for a server).
    * ``api_key_env``: the **name** of the environment variable holding the API key (never
      the key itself; None: a server without authentication).
    * ``timeout_s``: per-request timeout; ``probe``: check that the server answers (and takes
      the key) before the job starts.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    backend: BackendKind = Field("offline", description="offline, openai-compatible or ollama")
    base_url: str | None = Field(None, description="server URL (openai-compatible: required)")
    model: str | None = Field(None, description="model name on the server")
    api_key_env: str | None = Field(None, description="name of the environment variable holding the API key")
    timeout_s: float = Field(120.0, gt=0, allow_inf_nan=False, description="per-request timeout in seconds")
    probe: bool = Field(True, description="check the server before the job starts")

    @model_validator(mode="after")
    def _check_backend(self) -> Self:
        if self.api_key_env is not None and not _ENV_NAME.match(self.api_key_env):
            raise ValueError(
                f"api_key_env must be the NAME of an environment variable (letters, digits, _), such as "
                f"'OPENAI_API_KEY', never the key itself; got a value of {len(self.api_key_env)} characters"
            )
        if self.backend == "offline":
            used = [f for f in ("base_url", "model", "api_key_env") if getattr(self, f) is not None]
            if used:
                raise ValueError(
                    f"backend = 'offline' does not use {', '.join(used)}; set backend = 'openai-compatible' "
                    "or 'ollama' to talk to a server, or remove them"
                )
            return self
        if not self.model or not self.model.strip():
            raise ValueError(f"backend = {self.backend!r} needs model = '<name of the model on the server>'")
        if self.backend == "openai-compatible" and not self.base_url:
            raise ValueError(
                "backend = 'openai-compatible' needs base_url, e.g. 'https://api.openai.com/v1' or "
                "'http://127.0.0.1:8000/v1' (a local vLLM server)"
            )
        if self.base_url is not None and not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must start with http:// or https://, got {self.base_url!r}")
        return self

    @property
    def server_url(self) -> str | None:
        """The server's base URL (with the Ollama default), or None for the offline backend."""
        if self.backend == "offline":
            return None
        if self.base_url is None:
            return "http://127.0.0.1:11434"
        return self.base_url.rstrip("/")
