"""Text both reports write (evaluation and pipeline): Markdown-safe text and link targets, and the paper's maze."""

from __future__ import annotations

import re
from urllib.parse import quote

__all__ = ["PAPER_MAZE", "is_paper_maze", "markdown_link_target", "markdown_text"]

#: The name of the paper's maze (``langqd.envs.paper_layout().name``): the paper's numbers compare only there.
PAPER_MAZE = "paper-maze"


#: What :func:`markdown_text` replaces: HTML's specials as entities; Markdown's table pipe, escape and
#: link brackets escaped with a backslash (so a cell stays one cell, and no link or image is made).
_MARKDOWN_ESCAPES = str.maketrans(
    {"&": "&amp;", "<": "&lt;", ">": "&gt;", "\\": "\\\\", "|": "\\|", "[": "\\[", "]": "\\]"}
)
_LINE_BREAKS = re.compile(r"[\r\n\v\f\x1c-\x1e\x85\u2028\u2029]+")


def markdown_text(text: object) -> str:
    """``text`` (from data: a prompt, description, judge name, case id...) safe inside Markdown, on one line.

    ``<``, ``>`` and ``&`` become HTML entities (no raw HTML reaches the page), ``|``, the
    backslash, ``[`` and ``]`` are backslash-escaped (a table cell stays one cell; no link or image is made)
    and line breaks become spaces (a table row or list item stays one line). It renders as the
    original text.
    """
    return _LINE_BREAKS.sub(" ", str(text)).translate(_MARKDOWN_ESCAPES)


def markdown_link_target(path: str) -> str:
    """A relative path as a Markdown link or image target: percent-encoded, ``/`` kept."""
    return quote(path, safe="/")


def is_paper_maze(layout_name: str) -> bool:
    """Whether ``layout_name`` is the paper's maze: only there are the paper's numbers a comparison."""
    return layout_name == PAPER_MAZE
