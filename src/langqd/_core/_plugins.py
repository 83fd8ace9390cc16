"""Pluggable parts by name: a built-in name, ``"package.module:Attr"`` or an installed entry point.

A setting that picks a part (``[describe] backend``, ``[evaluate] judges``, ``[deploy] planner``,
``[repertoire] algorithm``) holds one *spec*:

* a **built-in name** (``"offline"``, ``"event"``, ``"rule"``, ``"novelty-search"``): the
  stage that builds the part keeps its own table of them and passes it in, so this module
  never imports a later stage;
* ``"package.module:Attr"``: ``Attr`` of the importable module (a dotted ``Attr`` reaches
  into it: ``"pkg.mod:Outer.make"``), imported with :func:`importlib.import_module`, as
  uvicorn and setuptools name objects;
* the **name of an entry point** in the group ``langqd.<kind>`` of an installed distribution
  (``langqd.backends``, ``langqd.judges``, ``langqd.planners``, ``langqd.qd_algorithms``), as
  pytest's ``pytest11`` and Minari's plugins are found.

:func:`check_spec` validates a spec when a configuration is read (without importing
anything), :func:`resolve` loads it, and :func:`build` calls the loaded factory with the
keyword arguments it accepts and checks the result against its Protocol. Every failure is a
one-line :class:`~langqd.errors.ConfigError` that names the setting and the spec.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.metadata as metadata
import inspect
import re
from collections.abc import Callable, Collection, Mapping
from typing import Any

from langqd.errors import ConfigError

__all__ = [
    "ENTRY_POINT_PREFIX",
    "KINDS",
    "build",
    "check_spec",
    "entry_point_group",
    "installed",
    "is_import_spec",
    "resolve",
]

#: The kinds of pluggable parts, each with its entry-point group ``langqd.<kind>``.
KINDS: tuple[str, ...] = ("backends", "judges", "planners", "qd_algorithms")
#: Entry-point groups are ``ENTRY_POINT_PREFIX + kind``.
ENTRY_POINT_PREFIX = "langqd."

_NOUNS = {"backends": "LLM backend", "judges": "judge", "planners": "planner", "qd_algorithms": "QD algorithm"}
_DOTTED = r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*"
_IMPORT_SPEC = re.compile(rf"^(?P<module>{_DOTTED}):(?P<attr>{_DOTTED})$")


def _lead(setting: str | None, spec: object) -> str:
    """``"<setting> = '<spec>': "`` (nothing without a setting: pydantic names the field itself)."""
    return f"{setting} = {spec!r}: " if setting else ""


def _one_line(text: object) -> str:
    """``text`` on one line (exceptions of user code may span several)."""
    return " ".join(str(text).split())


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise ConfigError(f"unknown plugin kind {kind!r}; choose one of {list(KINDS)}")
    return kind


def entry_point_group(kind: str) -> str:
    """The entry-point group of ``kind``: ``"langqd.backends"``, ``"langqd.judges"``, ..."""
    return ENTRY_POINT_PREFIX + _kind(kind)


def is_import_spec(spec: str) -> bool:
    """Whether ``spec`` names an object as ``"package.module:Attr"`` (a colon; checked by :func:`check_spec`)."""
    return ":" in spec


def installed(kind: str) -> dict[str, metadata.EntryPoint]:
    """The entry points of the group ``langqd.<kind>`` of the installed distributions, by name.

    Raises :class:`ConfigError` when two distributions register one name for different objects.
    """
    found: dict[str, metadata.EntryPoint] = {}
    for point in metadata.entry_points(group=entry_point_group(kind)):
        other = found.get(point.name)
        if other is not None and other.value != point.value:
            raise ConfigError(
                f"two installed plugins register {point.name!r} in the entry-point group {point.group}: "
                f"{other.value} and {point.value}; uninstall one, or name the object as 'package.module:Attr'"
            )
        found[point.name] = point
    return found


def _choices(kind: str, builtins: Collection[str], plugins: Collection[str]) -> str:
    names = ", ".join(repr(n) for n in builtins) or "none"
    extra = ", ".join(repr(n) for n in plugins) or f"none installed in {entry_point_group(kind)}"
    return f"built-in: {names}; plugins: {extra}; or 'package.module:Attr' for your own"


def _unknown(kind: str, spec: str, builtins: Collection[str], setting: str | None) -> ConfigError:
    plugins = installed(kind)
    close = difflib.get_close_matches(spec, [*builtins, *plugins], n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(
        f"{_lead(setting, spec)}unknown {_NOUNS[kind]}{hint}; choose one of {_choices(kind, builtins, plugins)}"
    )


def _form_error(spec: str, setting: str | None) -> ConfigError:
    return ConfigError(
        f"{_lead(setting, spec)}not of the form 'package.module:Attr' (dotted Python names around one colon, "
        "e.g. 'my_plugins.backends:EchoBackend')"
    )


def check_spec(kind: str, spec: object, builtins: Collection[str], *, setting: str | None = None) -> str:
    """``spec`` when it is a built-in name, a well-formed ``"package.module:Attr"`` or an installed plugin.

    Nothing is imported (a configuration is read long before a stage runs): a missing module
    or attribute is found by :func:`resolve`. ``setting`` names the field in the message
    (``"[describe.backend] kind"``; None: a pydantic validator, which names the field itself).
    Raises :class:`ConfigError` (a ``ValueError``) listing the choices.
    """
    _kind(kind)
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"{_lead(setting, spec)}must be a non-empty string")
    if spec in builtins:
        return spec
    if is_import_spec(spec):
        if not _IMPORT_SPEC.match(spec):
            raise _form_error(spec, setting)
        return spec
    if spec not in installed(kind):
        raise _unknown(kind, spec, builtins, setting)
    return spec


def _import(spec: str, setting: str) -> Any:
    match = _IMPORT_SPEC.match(spec)
    if match is None:
        raise _form_error(spec, setting)
    module_name, attr = match["module"], match["attr"]
    try:
        target: Any = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        if module_name == missing or module_name.startswith(missing + "."):
            raise ConfigError(
                f"{setting} = {spec!r}: no module named {missing!r}; install the package that holds it, or run "
                "from the folder that holds it (or add that folder to PYTHONPATH)"
            ) from None
        raise ConfigError(f"{setting} = {spec!r}: importing {module_name} failed: {_one_line(exc)}") from exc
    except Exception as exc:
        raise ConfigError(
            f"{setting} = {spec!r}: importing {module_name} raised {type(exc).__name__}: {_one_line(exc)}"
        ) from exc
    where = module_name
    for part in attr.split("."):
        if not hasattr(target, part):
            names = [n for n in dir(target) if not n.startswith("_")]
            close = difflib.get_close_matches(part, names, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{setting} = {spec!r}: {where} has no attribute {part!r}{hint}")
        target = getattr(target, part)
        where = f"{where}.{part}"
    return target


def _load_entry_point(kind: str, spec: str, builtins: Collection[str], setting: str) -> Any:
    point = installed(kind).get(spec)
    if point is None:
        raise _unknown(kind, spec, builtins, setting)
    dist = getattr(getattr(point, "dist", None), "name", None) or "an installed distribution"
    try:
        return point.load()
    except Exception as exc:
        raise ConfigError(
            f"{setting} = {spec!r}: loading the entry point {point.value!r} of {dist} ({point.group}) raised "
            f"{type(exc).__name__}: {_one_line(exc)}"
        ) from exc


def resolve(kind: str, spec: str, builtins: Mapping[str, Any] | None = None, *, setting: str | None = None) -> Any:
    """What ``spec`` names: ``builtins[spec]`` for a built-in name, else the imported callable.

    ``kind`` is one of :data:`KINDS`; ``builtins`` is the table of the stage that builds the
    part (this module knows no part itself); ``setting`` names the field in messages (default:
    ``kind``). ``"package.module:Attr"`` is imported, any other name is looked up among the
    entry points of the group ``langqd.<kind>``. Raises a one-line :class:`ConfigError` naming
    the spec when the module, the attribute or the entry point is missing, when importing
    fails, or when the object found is not callable (a class or a function that builds the part).
    """
    table = builtins or {}
    where = setting or kind
    check_spec(kind, spec, table, setting=where)
    if spec in table:
        return table[spec]
    target = _import(spec, where) if is_import_spec(spec) else _load_entry_point(kind, spec, table, where)
    if not callable(target):
        raise ConfigError(
            f"{where} = {spec!r} names an object of type {type(target).__name__}, which is not callable; name a class "
            "or a function that returns the part"
        )
    return target


def _accepted(factory: Callable[..., Any], offered: Mapping[str, Any]) -> dict[str, Any]:
    """The keywords of ``offered`` that ``factory``'s signature takes (all of them with ``**kwargs``)."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):  # no signature (some builtins): offer nothing
        return {}
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return dict(offered)
    keyword = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    names = {p.name for p in parameters if p.kind in keyword}
    return {k: v for k, v in offered.items() if k in names}


def build(
    factory: Callable[..., Any],
    *,
    spec: str,
    setting: str,
    protocol: type,
    what: str,
    offered: Mapping[str, Any] | None = None,
    required: Collection[str] = (),
    options: Mapping[str, Any] | None = None,
    named: str | None = None,
) -> Any:
    """Call a resolved ``factory`` and check that it gave a ``protocol`` instance; one-line ConfigError if not.

    The call passes ``options`` (the user's ``*_options`` table) as keyword arguments, plus the
    keywords of ``offered`` (what the stage can give, such as ``seed`` and ``layout``) that
    the factory's signature names (all of them when it takes ``**kwargs``); ``required`` of
    them must be accepted. ``what`` names the protocol in messages
    (``"langqd.llm.LLMBackend (a name property and complete(request))"``). Arguments the
    factory refuses, an exception it raises and an object that is not a ``protocol`` (a
    ``runtime_checkable`` Protocol) are reported naming ``setting`` and ``spec``; with ``named``
    (the part's kind: ``"backend"``, ``"planner"``, ...) so is a ``name`` that is not a non-empty str.
    """
    given = _accepted(factory, offered or {})
    refused = [name for name in required if name not in given]
    if refused:
        raise ConfigError(
            f"{setting} = {spec!r}: the factory must accept the keyword argument(s) {', '.join(refused)} "
            f"(it is called as factory({', '.join(f'{k}=...' for k in (offered or {}))}))"
        )
    overlap = sorted(set(given) & set(options or {}))
    if overlap:
        raise ConfigError(f"{setting} = {spec!r}: the options must not set {', '.join(overlap)} (the stage gives it)")
    kwargs = {**given, **(options or {})}
    try:
        signature: inspect.Signature | None = inspect.signature(factory)
    except (TypeError, ValueError):  # no signature to check against: the call itself will tell
        signature = None
    if signature is not None:
        try:
            signature.bind(**kwargs)
        except TypeError as exc:
            called = ", ".join(f"{k}=..." for k in kwargs)
            raise ConfigError(f"{setting} = {spec!r}: cannot call it as factory({called}): {_one_line(exc)}") from None
    try:
        part = factory(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{setting} = {spec!r}: {_one_line(exc)}") from exc
    except Exception as exc:
        raise ConfigError(f"{setting} = {spec!r}: building it raised {type(exc).__name__}: {_one_line(exc)}") from exc
    if not isinstance(part, protocol):
        raise ConfigError(f"{setting} = {spec!r} gave an object of type {type(part).__name__}, which is not a {what}")
    if named is not None:
        name = getattr(part, "name", None)
        if not isinstance(name, str) or not name.strip():
            raise ConfigError(f"{setting} = {spec!r}: its {named}'s name must be a non-empty str, got {name!r}")
    return part
