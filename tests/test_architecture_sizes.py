"""The numbers docs/architecture.md gives (modules, lines, public names per package, long files) are the code's.

Run ``python tests/test_architecture_sizes.py`` to print the table and the long-file sentence
the page must hold after a change.
"""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "langqd"
PAGE = ROOT / "docs" / "architecture.md"
#: Over this many lines a module needs a ``# long file: <reason>`` line near its top.
LIMIT = 500
LONG_MARK = "# long file:"
BEGIN = "<!-- sizes: begin (tests/test_architecture_sizes.py) -->"
END = "<!-- sizes: end -->"


@dataclass(frozen=True)
class PackageSize:
    """The size of one package (or of the top-level modules) as the page's table writes it."""

    name: str
    modules: int
    lines: int
    public: str
    largest: str


def _lines(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").splitlines())


def _public(module: str) -> str:
    names = getattr(importlib.import_module(module), "__all__", None)
    return "-" if names is None else str(len(names))


def _largest(files: list[Path], base: Path) -> str:
    top = max(files, key=lambda p: (_lines(p), p.as_posix()))
    return f"`{top.relative_to(base).as_posix()}` ({_lines(top)})"


def package_sizes() -> list[PackageSize]:
    """One row per subpackage of ``langqd`` (sorted by name), then one for the top-level modules."""
    rows = []
    for pkg in sorted(p.parent for p in SRC.glob("*/__init__.py")):
        files = sorted(pkg.rglob("*.py"))
        name = f"langqd.{pkg.name}"
        public = "-" if pkg.name.startswith("_") else _public(name)
        rows.append(PackageSize(name, len(files), sum(map(_lines, files)), public, _largest(files, pkg)))
    top = sorted(SRC.glob("*.py"))
    rows.append(
        PackageSize(
            "langqd (top-level modules)", len(top), sum(map(_lines, top)), _public("langqd"), _largest(top, SRC)
        )
    )
    return rows


def long_files() -> list[Path]:
    """Every module of ``src/langqd`` over :data:`LIMIT` lines."""
    return sorted(p for p in SRC.rglob("*.py") if _lines(p) > LIMIT)


def expected_block() -> str:
    """The text the page must hold between its two size markers."""
    out = [
        "| package | modules | lines | public names | largest module (lines) |",
        "|---|---:|---:|---:|---|",
    ]
    for r in package_sizes():
        out.append(f"| `{r.name}` | {r.modules} | {r.lines} | {r.public} | {r.largest} |")
    longs = long_files()
    if longs:
        listed = ", ".join(f"`{p.relative_to(SRC).as_posix()}` ({_lines(p)})" for p in longs)
        out.append("")
        out.append(f"Modules over {LIMIT} lines, each with its reason in a `{LONG_MARK}` line at its top: {listed}.")
    else:
        out.append("")
        out.append(f"No module is over {LIMIT} lines.")
    return "\n".join(out)


def _page_block() -> str:
    text = PAGE.read_text(encoding="utf-8")
    match = re.search(re.escape(BEGIN) + r"\n(.*?)\n" + re.escape(END), text, flags=re.S)
    assert match, f"{PAGE.name} has no size block between {BEGIN!r} and {END!r}"
    return match.group(1).strip()


def test_the_architecture_page_gives_the_real_sizes() -> None:
    expected = expected_block()
    assert _page_block() == expected, (
        "docs/architecture.md's sizes are out of date; replace its size block with:\n" + expected
    )


def test_every_long_module_says_why_at_its_top() -> None:
    for path in long_files():
        head = path.read_text(encoding="utf-8").splitlines()[:40]
        assert any(line.startswith(LONG_MARK) and len(line) > len(LONG_MARK) + 10 for line in head), (
            f"{path.relative_to(SRC)} has {_lines(path)} lines (over {LIMIT}) and no '{LONG_MARK} <reason>' line "
            "in its first 40 lines: split it by job, or say why it is one job"
        )


def test_the_size_table_counts_what_it_says(tmp_path: Path) -> None:
    """The counting itself: lines are text lines, the largest module wins, a tie goes to the later path."""
    (tmp_path / "a.py").write_text("x = 1\ny = 2\n", encoding="utf-8")
    (tmp_path / "b.py").write_text("x = 1\ny = 2\n", encoding="utf-8")
    (tmp_path / "c.py").write_text("x = 1\n", encoding="utf-8")
    files = sorted(tmp_path.glob("*.py"))
    assert [_lines(p) for p in files] == [2, 2, 1]
    assert _largest(files, tmp_path) == "`b.py` (2)"


if __name__ == "__main__":
    print(BEGIN)
    print(expected_block())
    print(END)
