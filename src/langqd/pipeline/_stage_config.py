"""The base of every stage configuration: presets, TOML in and out, errors that name the field."""

from __future__ import annotations

import difflib
import os
import re
import sys
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, Self, get_args

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from langqd._core._io import read_text_limited
from langqd._core._plugins import check_spec
from langqd._core._toml import dumps_toml
from langqd.errors import ConfigError

__all__ = [
    "BUILTIN_BACKENDS",
    "PRESETS",
    "BackendKind",
    "BackendSettings",
    "BackendStage",
    "Preset",
    "StageConfig",
    "check_tables",
    "config_error",
    "nest_backend",
]

#: Every stage's TOML tables, as the registry lists them: ``_registry.py`` (which imports every stage
#: module, each of which imports this one) hands its lister over when it is imported, so this base
#: module never imports the registry back (``import langqd.pipeline`` imports both).
_TABLE_LISTERS: list[Callable[[], dict[str, str]]] = []


def register_table_lister(lister: Callable[[], dict[str, str]]) -> None:
    """Let :meth:`StageConfig.from_toml` know every stage's tables (called once, by the registry)."""
    _TABLE_LISTERS[:] = [lister]


def _registered_tables() -> dict[str, str]:
    if not _TABLE_LISTERS:  # pragma: no cover - langqd.pipeline's __init__ imports the registry
        raise RuntimeError("the stage registry is not loaded: import langqd.pipeline")
    return _TABLE_LISTERS[0]()


Preset = Literal["paper", "cpu"]
#: The presets every stage configuration offers (:meth:`StageConfig.preset`).
PRESETS: tuple[Preset, ...] = ("paper", "cpu")

#: The built-in backend names; ``kind`` also takes a plugin (``"package.module:Factory"`` or an entry point).
BackendKind = Literal["offline", "openai-compatible", "ollama"]
#: :data:`BackendKind` as a tuple.
BUILTIN_BACKENDS: tuple[str, ...] = get_args(BackendKind)

_ENV_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _fields_at(model: type[BaseModel], loc: Sequence[Any]) -> Any:
    """The fields of the (nested) model that the error location ``loc`` points into."""
    fields: Any = model.model_fields
    for part in loc[:-1]:
        annotation = getattr(fields.get(part), "annotation", None) if isinstance(fields, Mapping) else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return fields
        fields = annotation.model_fields
    return fields


def _describe_error(err: Mapping[str, Any], table: str, model: type[BaseModel]) -> str:
    loc = [str(p) for p in err.get("loc", ())]
    extra_tables = getattr(model, "EXTRA_TABLES", {})
    tables = {field: name for name, field in extra_tables.items()} if isinstance(extra_tables, Mapping) else {}
    if loc and loc[0] in tables and len(loc) > 1:  # a field of [env] or [map-elites]
        where = f"{tables[loc[0]]}.{'.'.join(loc[1:])}"
    else:
        where = ".".join([table, *loc])
    message = str(err.get("msg", "invalid value")).removeprefix("Value error, ")
    if err.get("type") == "extra_forbidden":
        return f"{where}: unknown field; allowed fields are {sorted(_fields_at(model, loc))}"
    if "input" in err and loc and not isinstance(err["input"], Mapping | BaseModel):  # a sub-table: its own words
        return f"{where} = {err['input']!r}: {message}"
    return f"{where}: {message}" if loc else message


def config_error(exc: ValidationError, table: str, model: type[BaseModel]) -> ConfigError:
    """A :class:`ConfigError` naming each bad field of ``[table]``, its value and what is allowed."""
    problems = "; ".join(_describe_error(err, table, model) for err in exc.errors())
    return ConfigError(f"invalid [{table}] config: {problems}")


def _add_table(tables: dict[str, Mapping[str, Any]], name: str, data: Mapping[str, Any]) -> None:
    """``[name]`` with the scalar entries of ``data``, then each dictionary entry as ``[name.key]``."""
    tables[name] = {k: v for k, v in data.items() if not isinstance(v, dict)}
    for key, value in data.items():
        if isinstance(value, dict):
            _add_table(tables, f"{name}.{key}", value)


def _tables(names: Any) -> str:
    return ", ".join(f"[{n}]" for n in names) or "(none)"


def _entries(data: Mapping[str, Any]) -> str:
    return ", ".join(f"[{k}]" if isinstance(v, Mapping) else f"{k} = {v!r}" for k, v in data.items()) or "no table"


def check_tables(
    data: Mapping[str, Any], *, reads: Sequence[str], known: Mapping[str, str], command: str, where: str
) -> None:
    """Refuse TOML ``data`` whose top-level entries include none of ``reads``, or one outside ``known``.

    ``reads`` are the tables ``command`` reads, ``known`` every table some stage reads (one file
    may configure a whole pipeline) with the stage that reads it; ``where`` names the source in
    the message (``config file x.toml``). Raises :class:`ConfigError` listing the tables found,
    those ``command`` reads and, for a misspelled name, the nearest known one
    (:func:`difflib.get_close_matches`).
    """
    found = list(data)
    allowed = list(dict.fromkeys([*reads, *known]))
    for name in found:
        if name in allowed and not isinstance(data[name], Mapping):
            raise ConfigError(f"{where}: [{name}] must be a TOML table, got {type(data[name]).__name__}")
    unknown = [name for name in found if name not in allowed]
    read = [name for name in found if name in reads]
    if not unknown and read:
        return
    problems: list[str] = []
    for name in unknown:
        if not isinstance(data[name], Mapping):
            problem = f"unknown top-level key {name!r} (settings go inside a table such as [{reads[0]}])"
        else:
            problem = f"unknown table [{name}]"
        close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
        if close:
            problem += f" (did you mean [{close[0]}]?)"
        problems.append(problem)
    if not read:
        others = [f"[{name}] is read by the {known[name]} stage" for name in found if name in known]
        problems.append(f"no table that {command} reads" + (f" ({'; '.join(others)})" if others else ""))
    raise ConfigError(
        f"{where}: {'; '.join(problems)}; it holds {_entries(data)}, {command} reads {_tables(reads)} "
        f"(known tables: {_tables(allowed)})"
    )


class StageConfig(BaseModel):
    """Settings of one pipeline stage: a frozen pydantic model whose defaults are the paper's (SPEC).

    Every stage configuration has the presets :meth:`paper` (the defaults) and :meth:`cpu`
    (a budget for a laptop CPU, where the stage has one), reads itself from a TOML table
    (:meth:`from_toml`, table ``[<stage>]``, nested tables such as ``[train.transformer]``
    for dictionary fields) and writes itself back (:meth:`to_toml`). Invalid values raise a
    :class:`~langqd.errors.ConfigError` that names the field, the value and what is allowed.
    A stage may read more top-level tables than its own (:attr:`EXTRA_TABLES`: the repertoire
    stage reads ``[env]`` and ``[map-elites]``).

    One rule for every stage: its own settings are flat keys of ``[<stage>]``; the settings of
    a separate part it builds (the LLM backend, the model, the trainer) are a nested model
    field, the sub-table ``[<stage>.<field>]`` (``[describe.backend]``, ``[train.trainer]``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    #: The stage's name: its TOML table, its directory in a run and its CLI subcommand.
    stage: ClassVar[str] = ""
    #: Values of the ``cpu`` preset that differ from the defaults.
    CPU_PRESET: ClassVar[Mapping[str, Any]] = {}
    #: Values of the ``paper`` preset that differ from the defaults (normally none).
    PAPER_PRESET: ClassVar[Mapping[str, Any]] = {}
    #: Top-level TOML tables besides ``[<stage>]`` that the stage reads: table name -> the field it fills.
    EXTRA_TABLES: ClassVar[Mapping[str, str]] = {}
    #: Fields that say how the stage runs, never what it computes (e.g. the repertoire stage's executor):
    #: recorded in the manifest but left out of the settings a resume must match.
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def tables(cls) -> tuple[str, ...]:
        """The top-level TOML tables the stage reads: ``[<stage>]`` then :attr:`EXTRA_TABLES`."""
        return (cls.stage, *cls.EXTRA_TABLES)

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
        """The preset ``name`` (``"paper"``, ``"cpu"``; None: the defaults) with ``overrides``.

        A ``preset`` among ``overrides`` (a stage with a ``preset`` field) must name the same one.
        """
        if name is not None and "preset" in overrides and overrides["preset"] != name:
            raise ConfigError(
                f"[{cls.stage}] preset = {overrides['preset']!r} contradicts the preset {name!r} asked for "
                f"(--preset {name}); keep one of them"
            )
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

        Fields absent from the table keep the value of ``preset`` (default: the paper's).
        Nothing is silently ignored: a source whose top-level tables include none the stage
        reads (:meth:`tables`), or one that no stage reads (a misspelled ``[repertoir]``), raises
        a :class:`ConfigError` listing the tables found and read and suggesting the nearest name.
        Tables of other stages are allowed beside the stage's own, so one file can configure a
        whole pipeline. Unknown fields and invalid values raise a :class:`ConfigError` naming them.
        ``preset = "cpu"`` in the ``[table]`` (every stage accepts it) means the same as the
        ``preset`` argument (``--preset cpu``); the two naming different presets are refused.
        """
        name = table or cls.stage
        if isinstance(source, Mapping):
            data: Mapping[str, Any] = source
            where = "the TOML data"
        else:
            path = Path(source)
            where = f"config file {path}"
            try:
                data = tomllib.loads(read_text_limited(path, what="config file"))
            except OSError as exc:
                raise ConfigError(f"cannot read config file {path}: {exc.strerror or exc}") from None
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
        reads = (name, *cls.EXTRA_TABLES)
        check_tables(data, reads=reads, known=_registered_tables(), command=f"the {cls.stage} stage", where=where)
        values = dict(data.get(name, {}))
        if "preset" in values:  # the table's preset is --preset's: one meaning, in every stage table
            chosen = values["preset"] if "preset" in cls.model_fields else values.pop("preset")
            if preset is not None and chosen != preset:
                raise ConfigError(
                    f"{where}: [{name}] preset = {chosen!r} but --preset {preset} (the preset argument) was "
                    "given; they must agree: remove one of them"
                )
            preset = chosen
        for extra, field in cls.EXTRA_TABLES.items():
            if extra in data:
                if field in values:
                    raise ConfigError(
                        f"{where}: {field} is set twice, as [{extra}] and as [{name}.{field}]; keep one of them"
                    )
                values[field] = dict(data[extra])
        return cls.from_preset(preset, **values)

    @classmethod
    def upgrade_recorded(cls, recorded: Mapping[str, Any]) -> dict[str, Any]:
        """Settings a manifest recorded, in today's layout (what a resume compares with the new ones).

        The base class returns them as they are; a stage whose settings moved (the backend of
        ``describe`` and ``evaluate``, now ``[<stage>.backend]``) moves them, without a warning.
        """
        return dict(recorded)

    def to_json(self) -> dict[str, Any]:
        """The settings as JSON-ready data (what manifests record)."""
        return self.model_dump(mode="json")

    def to_toml(self) -> str:
        """The settings as TOML: ``[stage]`` (dictionary fields as sub-tables) and the :attr:`EXTRA_TABLES`.

        :meth:`from_toml` reads it back.
        """
        data = self.to_json()
        own = {field: extra for extra, field in self.EXTRA_TABLES.items()}
        tables: dict[str, Mapping[str, Any]] = {}
        _add_table(tables, self.stage, {k: v for k, v in data.items() if k not in own})
        for field, extra in own.items():
            _add_table(tables, extra, data[field])
        return dumps_toml(tables)


class BackendSettings(BaseModel):
    """Which LLM serves a stage (describe, or the LLM judge of evaluate): the offline grammar or a server.

    A stage holds it as its field ``backend``, the TOML sub-table ``[<stage>.backend]`` (a part
    the stage builds, so its settings are a sub-table, as ``[train.trainer]``).

    * ``kind``: ``"offline"`` (:class:`~langqd.llm.TemplateBackend`: no network, no key),
      ``"openai-compatible"`` (OpenAI, vLLM, llama.cpp, LM Studio, ...), ``"ollama"``, or a
      plugin: ``"package.module:Factory"`` or the name of an entry point in the group
      ``langqd.backends`` (see ``docs/extending/llm_backend.md``). A plugin's factory is called
      with ``backend_options`` as keyword arguments (plus ``seed=``, the stage seed, when its
      signature takes a ``seed``) and must return an :class:`~langqd.llm.LLMBackend`.
    * ``backend_options`` (TOML table ``[<stage>.backend.backend_options]``): a plugin's keyword
      arguments; recorded in the manifest, so never a secret (name an environment variable).
    * ``base_url``: the server, e.g. ``"http://127.0.0.1:8000/v1"``; required for
      ``openai-compatible``, ``"http://127.0.0.1:11434"`` by default for ``ollama``.
    * ``model``: the model name the server knows (required for a server).
    * ``api_key_env``: the **name** of the environment variable holding the API key (never
      the key itself; None: a server without authentication).
    * ``timeout_s``: per-request timeout; ``probe``: check that the server answers (and takes
      the key) before the job starts.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: str = Field(
        "offline", description="offline, openai-compatible, ollama, a plugin name or 'package.module:Factory'"
    )
    backend_options: dict[str, Any] = Field(
        default_factory=dict, description="keyword arguments of a plugin backend's factory (no secrets)"
    )
    base_url: str | None = Field(None, description="server URL (openai-compatible: required)")
    model: str | None = Field(None, description="model name on the server")
    api_key_env: str | None = Field(None, description="name of the environment variable holding the API key")
    timeout_s: float = Field(120.0, gt=0, allow_inf_nan=False, description="per-request timeout in seconds")
    probe: bool = Field(True, description="check the server before the job starts")

    @model_validator(mode="before")
    @classmethod
    def _refuse_backend_key(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "backend" in data:
            raise ValueError(
                f"no key 'backend' here: the backend's name is `kind` (write kind = {data['backend']!r}, "
                f"not backend = {data['backend']!r})"
            )
        return data

    @field_validator("kind")
    @classmethod
    def _check_backend_spec(cls, value: str) -> str:
        return check_spec("backends", value, BUILTIN_BACKENDS)

    @property
    def plugin_backend(self) -> bool:
        """Whether ``kind`` names a plugin (not one of :data:`BUILTIN_BACKENDS`)."""
        return self.kind not in BUILTIN_BACKENDS

    @model_validator(mode="after")
    def _check_backend(self) -> Self:
        if self.api_key_env is not None and not _ENV_NAME.match(self.api_key_env):
            raise ValueError(
                f"api_key_env must be the NAME of an environment variable (letters, digits, _), such as "
                f"'OPENAI_API_KEY', never the key itself; got a value of {len(self.api_key_env)} characters"
            )
        if self.backend_options and not self.plugin_backend:
            raise ValueError(
                f"backend_options are the keyword arguments of a plugin backend's factory; kind = {self.kind!r} "
                "takes base_url, model, api_key_env and timeout_s instead: remove backend_options"
            )
        if self.plugin_backend:
            used = [f for f in ("base_url", "model", "api_key_env") if getattr(self, f) is not None]
            if used:
                raise ValueError(
                    f"kind = {self.kind!r} is a plugin: it does not read {', '.join(used)}; pass what its "
                    "factory needs in backend_options (e.g. [describe.backend.backend_options])"
                )
            return self
        if self.kind == "offline":
            used = [f for f in ("base_url", "model", "api_key_env") if getattr(self, f) is not None]
            if used:
                raise ValueError(
                    f"kind = 'offline' does not use {', '.join(used)}; set kind = 'openai-compatible' "
                    "or 'ollama' to talk to a server, or remove them"
                )
            return self
        if not self.model or not self.model.strip():
            raise ValueError(f"kind = {self.kind!r} needs model = '<name of the model on the server>'")
        if self.kind == "openai-compatible" and not self.base_url:
            raise ValueError(
                "kind = 'openai-compatible' needs base_url, e.g. 'https://api.openai.com/v1' or "
                "'http://127.0.0.1:8000/v1' (a local vLLM server)"
            )
        if self.base_url is not None and not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must start with http:// or https://, got {self.base_url!r}")
        return self

    @property
    def server_url(self) -> str | None:
        """The server's base URL (with the Ollama default), or None for the offline backend."""
        if self.kind == "offline" or self.plugin_backend:
            return None
        if self.base_url is None:
            return "http://127.0.0.1:11434"
        return self.base_url.rstrip("/")


def _caller_level() -> int:
    """The ``stacklevel`` of the first frame outside langqd and pydantic: the code that passed the settings."""
    here = Path(__file__).resolve().parents[1]
    frame, level = sys._getframe(1), 1
    while frame.f_back is not None:
        name = Path(frame.f_code.co_filename)
        if not (name.is_relative_to(here) or "pydantic" in name.parts):
            break
        frame, level = frame.f_back, level + 1
    return level


#: The backend's keys as they sat flat in ``[describe]`` / ``[evaluate]`` before 0.1, with the
#: :class:`BackendSettings` field each is now (``backend``, the backend's name, is ``kind``).
_FLAT_BACKEND_KEYS: dict[str, str] = {
    "backend": "kind",
    **{key: key for key in ("backend_options", "base_url", "model", "api_key_env", "timeout_s", "probe")},
}


class BackendStage(BaseModel):
    """A stage that builds an LLM backend: the flat backend keys of before 0.1 read into its ``backend`` table.

    Put it first among the bases (``class S(BackendStage, StageConfig, ...)``) so that its
    :meth:`upgrade_recorded` replaces the base's; the stage declares its own ``backend`` field.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")
    stage: ClassVar[str]

    @model_validator(mode="before")
    @classmethod
    def _nest_flat_backend_keys(cls, data: Any) -> Any:
        return nest_backend(data, cls.stage)

    @classmethod
    def upgrade_recorded(cls, recorded: Mapping[str, Any]) -> dict[str, Any]:
        """The recorded settings with a flat backend (a manifest written before 0.1) moved to ``backend``."""
        return dict(nest_backend(recorded, cls.stage, warn=False))


def nest_backend(values: Any, stage: str, *, warn: bool = True) -> Any:
    """``values`` of a stage with a ``backend`` field, the backend's settings moved under ``backend``.

    Until 0.1 the :class:`BackendSettings` fields sat flat in ``[describe]`` / ``[evaluate]``
    (``backend = "ollama"``, ``model = ...``); they are read for one release, moved into the
    ``backend`` sub-table (the flat ``backend``, the backend's name, becoming its ``kind``) with
    a :class:`DeprecationWarning` naming ``[<stage>.backend]`` (none with ``warn=False``: a
    manifest recorded before the move). Flat keys beside a ``backend`` table raise a
    ``ValueError`` (the stage turns it into a :class:`ConfigError`). Anything else (not a
    mapping, or already nested) is returned as it is.
    """
    if not isinstance(values, Mapping):
        return values
    nested = values.get("backend")
    flat = [key for key in _FLAT_BACKEND_KEYS if key in values and (key != "backend" or isinstance(nested, str))]
    if not flat:
        return values
    if "backend" in values and "backend" not in flat:
        raise ValueError(
            f"the backend is set twice: {', '.join(flat)} in [{stage}] and the table [{stage}.backend]; "
            f"keep [{stage}.backend] (move {', '.join(flat)} into it)"
        )
    if warn:
        warnings.warn(
            f"[{stage}] {', '.join(flat)}: the backend's settings moved to the table [{stage}.backend] "
            f'(backend = ... is now its kind = ...; Python: backend={{"kind": ...}}); flat keys in [{stage}] '
            "are read until the next release",
            DeprecationWarning,
            stacklevel=_caller_level(),
        )
    moved = {key: value for key, value in values.items() if key not in flat}
    moved["backend"] = {_FLAT_BACKEND_KEYS[key]: values[key] for key in flat}
    return moved
