"""The tested version ranges: parsed from the metadata, checked at import, kept in step with the lock files."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from langqd._core import _deps
from langqd._core._deps import check_version, parse_requirement, parse_version, require, supported_range
from langqd.errors import DependencyError, LangQDError

ROOT = Path(__file__).resolve().parents[2]

releases = st.lists(st.integers(0, 3000), min_size=1, max_size=4).map(tuple)


def _text(release: tuple[int, ...]) -> str:
    return ".".join(map(str, release))


def _padded(a: tuple[int, ...], b: tuple[int, ...]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    width = max(len(a), len(b))
    return a + (0,) * (width - len(a)), b + (0,) * (width - len(b))


@given(releases, st.sampled_from(["", "+cpu", "rc1", ".post2", "a3", ".dev0"]))
def test_parse_version_keeps_the_release_numbers(release: tuple[int, ...], suffix: str) -> None:
    parsed = parse_version(_text(release) + suffix)
    assert _padded(parsed, release)[0] == _padded(parsed, release)[1]


@given(releases, releases)
def test_range_checks_order_like_tuples(version: tuple[int, ...], bound: tuple[int, ...]) -> None:
    left, right = _padded(version, bound)
    text, b = _text(version), bound
    assert check_version(text, [(">=", b)]) == (left >= right)
    assert check_version(text, [("<", b)]) == (left < right)
    assert check_version(text, [("==", b)]) == (left == right)
    assert check_version(text, [(">=", b), ("<", b)]) is False


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("tokenizers<1,>=0.15", ("tokenizers", [("<", (1,)), (">=", (0, 15))], "")),
        ("numba>=0.60,<1; extra == 'fast'", ("numba", [(">=", (0, 60)), ("<", (1,))], "extra == 'fast'")),
        ("dask[distributed]<2028,>=2023.1", ("dask", [("<", (2028,)), (">=", (2023, 1))], "")),
        ("Scikit_Learn (>=1.3,<2)", ("scikit-learn", [(">=", (1, 3)), ("<", (2,))], "")),
        ("pytest", ("pytest", [], "")),
    ],
)
def test_parse_requirement(line: str, expected: tuple[str, list[tuple[str, tuple[int, ...]]], str]) -> None:
    assert parse_requirement(line) == expected


def test_a_bad_clause_is_refused() -> None:
    with pytest.raises(ValueError, match="unsupported version clause"):
        parse_requirement("numpy@1.0")


def test_the_installed_metadata_declares_the_tokenizers_range() -> None:
    assert supported_range("tokenizers") == ">=0.15,<1"
    assert supported_range("no-such-package") is None


def test_an_untested_major_is_one_clear_line(monkeypatch: pytest.MonkeyPatch) -> None:
    real = _deps.metadata.version
    monkeypatch.setattr(_deps.metadata, "version", lambda name: "1.0.0" if name == "tokenizers" else real(name))
    with pytest.raises(DependencyError) as info:
        require("numpy", "tokenizers")
    message = str(info.value)
    assert "\n" not in message
    assert "tokenizers 1.0.0 is installed" in message
    assert "tokenizers>=0.15,<1" in message
    assert isinstance(info.value, ImportError) and isinstance(info.value, LangQDError)


def test_versions_in_range_pass() -> None:
    require("numpy", "scipy", "gymnasium", "pydantic", "httpx", "torch", "tokenizers", "scikit-learn", "safetensors")


def test_importing_the_model_with_tokenizers_1_fails_with_the_range() -> None:
    """The real import path: a fresh interpreter whose metadata says tokenizers 1.0.0."""
    code = (
        "import importlib.metadata as m\n"
        "real = m.version\n"
        "m.version = lambda name: '1.0.0' if name == 'tokenizers' else real(name)\n"
        "try:\n"
        "    import langqd.model\n"
        "except ImportError as exc:\n"
        "    print(type(exc).__name__, exc)\n"
        "else:\n"
        "    print('imported')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("DependencyError langqd supports tokenizers>=0.15,<1"), out


def test_every_requirement_has_an_upper_bound() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    lines = list(project["dependencies"]) + [r for extra in project["optional-dependencies"].values() for r in extra]
    unbounded = [line for line in lines if not any(op in ("<", "<=", "==") for op, _ in parse_requirement(line)[1])]
    assert unbounded == []


def test_the_lock_files_match_pyproject() -> None:
    """``constraints.txt`` pins every declared package inside its range; the minima are the lower bounds."""
    run = subprocess.run([sys.executable, str(ROOT / ".ci" / "deps.py"), "check"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
