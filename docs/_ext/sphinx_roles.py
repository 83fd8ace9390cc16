"""Griffe extension for the mkdocs API pages: Sphinx-style cross-reference roles as links.

langqd's docstrings name other objects the Sphinx way (``:class:`MazeLayout```,
``:func:`~langqd.qd.run```). mkdocstrings renders Markdown, where such roles would show
up literally; this extension rewrites each one, once the package is loaded, into an
*optional* autorefs link: a link where the target is rendered on some API page, plain code
where it is not (so an unresolvable name never becomes a ``mkdocs build --strict`` warning).
Only the docs build uses this file; it is not part of the package.
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

__all__ = ["SphinxRoles"]

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|obj|exc|const):`(?P<target>[^`]+)`")


def _public(path: str, pkg: griffe.Module) -> str:
    """The documented path of ``path``: private modules dropped when the object is re-exported there."""
    parts = [p for p in path.split(".") if not (p.startswith("_") and not p.startswith("__"))]
    public = ".".join(parts)
    if public != path and public.startswith(pkg.path + "."):
        try:
            pkg[public[len(pkg.path) + 1 :]]
        except (KeyError, griffe.AliasResolutionError, griffe.CyclicAliasError):
            return path
    return public


def _resolve(obj: griffe.Object, target: str, pkg: griffe.Module) -> str | None:
    """The full path ``target`` names in the scope of ``obj``, or None."""
    if target == pkg.path or target.startswith(pkg.path + "."):
        return _public(target, pkg)
    head, _, rest = target.partition(".")
    try:
        path = obj.resolve(head)
    except griffe.NameResolutionError:
        return None
    return _public(f"{path}.{rest}" if rest else path, pkg)


def _rewrite(obj: griffe.Object, pkg: griffe.Module) -> None:
    docstring = obj.docstring
    if docstring is None or ":`" not in docstring.value:
        return

    def link(match: re.Match[str]) -> str:
        target = match["target"].strip()
        short = target.startswith("~")
        target = target.lstrip("~.")
        text = html.escape(target.rsplit(".", 1)[-1] if short else target)
        path = _resolve(obj, target, pkg)
        if path is None:
            return f"<code>{text}</code>"
        return f'<autoref identifier="{html.escape(path)}" optional><code>{text}</code></autoref>'

    docstring.value = _ROLE.sub(link, docstring.value)


def _walk(obj: griffe.Object, pkg: griffe.Module) -> None:
    _rewrite(obj, pkg)
    for member in obj.members.values():
        if not member.is_alias:
            _walk(member, pkg)  # type: ignore[arg-type]


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in every docstring of a package once the whole package is loaded."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        """Rewrite the roles of ``pkg`` and of everything it defines."""
        _walk(pkg, pkg)
