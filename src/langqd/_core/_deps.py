"""The tested version range of each third-party package, checked where the package is imported.

A dependency's new major release can change its API under us (``tokenizers`` 1.0 removed
``Tokenizer.token_to_id`` and ``normalize_str``). ``pip`` honours the ranges of
``pyproject.toml``, but a user can still force another version into the environment; then
:func:`require` turns what would be an ``AttributeError`` from deep inside into one line
naming the package, the version found and the range supported.

The ranges are read from the installed package's own metadata (the ``Requires-Dist`` lines
that ``pyproject.toml`` produces), so there is one declaration of them. When langqd runs from a
source tree that was never installed, there is no metadata and nothing is checked.
"""

from __future__ import annotations

import functools
import importlib.metadata as metadata
import re

from langqd.errors import DependencyError

__all__ = ["Specifier", "check_version", "parse_requirement", "parse_version", "require", "supported_range"]

#: One version constraint: an operator (``>=``, ``<``, ...) and the version it compares with.
Specifier = tuple[str, tuple[int, ...]]

_OPERATORS = ("===", "==", "!=", "~=", ">=", "<=", ">", "<")
_NAME = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(\[[^\]]*\])?\s*(.*)$")
_RELEASE = re.compile(r"^\s*v?(\d+(?:\.\d+)*)")


def _canonical(name: str) -> str:
    """PEP 503 normal form of a distribution name: ``Scikit_Learn`` -> ``scikit-learn``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def parse_version(text: str) -> tuple[int, ...]:
    """The release numbers of a version string, without trailing zeros: ``"2.13.0+cpu"`` -> ``(2, 13)``.

    Pre-release, post-release and local parts are dropped: the ranges langqd declares are on
    release numbers only. Raises ``ValueError`` for a string that does not start with a number.
    """
    match = _RELEASE.match(text)
    if match is None:
        raise ValueError(f"not a version: {text!r}")
    parts = [int(p) for p in match.group(1).split(".")]
    while len(parts) > 1 and parts[-1] == 0:
        parts.pop()
    return tuple(parts)


def parse_requirement(line: str) -> tuple[str, list[Specifier], str]:
    """Split one ``Requires-Dist`` line into (canonical name, specifiers, marker).

    ``"tokenizers<1,>=0.15"`` -> ``("tokenizers", [("<", (1,)), (">=", (0, 15))], "")``;
    ``"numba>=0.60; extra == 'fast'"`` keeps ``"extra == 'fast'"`` as the marker.
    """
    requirement, _, marker = line.partition(";")
    match = _NAME.match(requirement)
    if match is None:
        raise ValueError(f"not a requirement: {line!r}")
    name, _extras, rest = match.groups()
    rest = rest.strip().strip("()")
    specifiers: list[Specifier] = []
    for clause in filter(None, (c.strip() for c in rest.split(","))):
        operator = next((op for op in _OPERATORS if clause.startswith(op)), None)
        if operator is None:
            raise ValueError(f"unsupported version clause {clause!r} in {line!r}")
        specifiers.append((operator, parse_version(clause[len(operator) :].strip())))
    return _canonical(name), specifiers, marker.strip()


def _satisfies(version: tuple[int, ...], operator: str, bound: tuple[int, ...]) -> bool:
    width = max(len(version), len(bound))
    left = version + (0,) * (width - len(version))
    right = bound + (0,) * (width - len(bound))
    if operator == ">=":
        return left >= right
    if operator == ">":
        return left > right
    if operator == "<=":
        return left <= right
    if operator == "<":
        return left < right
    if operator in ("==", "==="):
        return left == right
    if operator == "!=":
        return left != right
    # "~=": compatible release, >= bound and == bound on all but its last number.
    prefix = bound[:-1] if len(bound) > 1 else bound
    return left >= right and version[: len(prefix)] == prefix


def check_version(version: str, specifiers: list[Specifier]) -> bool:
    """Whether ``version`` (a version string) satisfies every specifier."""
    parsed = parse_version(version)
    return all(_satisfies(parsed, op, bound) for op, bound in specifiers)


def _format(specifiers: list[Specifier]) -> str:
    return ",".join(f"{op}{'.'.join(map(str, bound))}" for op, bound in sorted(specifiers, key=lambda s: s[0] != ">="))


@functools.cache
def _declared() -> dict[str, list[Specifier]]:
    """The ranges langqd's installed metadata declares, by canonical name (empty if not installed)."""
    try:
        lines = metadata.requires("langqd") or []
    except metadata.PackageNotFoundError:  # a source tree on sys.path, never installed
        return {}
    declared: dict[str, list[Specifier]] = {}
    for line in lines:
        name, specifiers, _marker = parse_requirement(line)
        # A package named by several extras carries the same range in each; keep them all.
        declared.setdefault(name, [])
        declared[name].extend(s for s in specifiers if s not in declared[name])
    return declared


def supported_range(package: str) -> str | None:
    """The range langqd declares for ``package`` (``">=0.15,<1"``), or ``None`` if it declares none."""
    specifiers = _declared().get(_canonical(package))
    return _format(specifiers) if specifiers else None


def require(*packages: str) -> None:
    """Raise :class:`~langqd.errors.DependencyError` if an installed package is outside its tested range.

    Called at the top of each subpackage (and of each module that imports an optional extra),
    before the imports that could fail. A package that is not installed is left to the import
    that follows (its ``ImportError`` is already clear); a version that cannot be parsed is
    accepted.
    """
    for package in packages:
        _require_one(package)


def _require_one(package: str) -> None:
    specifiers = _declared().get(_canonical(package))
    if not specifiers:
        return
    try:
        found = metadata.version(package)
    except metadata.PackageNotFoundError:
        return
    try:
        ok = check_version(found, specifiers)
    except ValueError:
        return
    if not ok:
        wanted = _format(specifiers)
        raise DependencyError(
            f"langqd supports {package}{wanted} (the tested range); {package} {found} is installed. "
            f"Install a supported version: pip install '{package}{wanted}'"
        )
