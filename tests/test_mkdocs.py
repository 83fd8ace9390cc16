"""The documentation site builds with ``mkdocs build --strict`` and its API pages come from the docstrings."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mkdocs", reason="docs tools are in the dev extra")
pytest.importorskip("mkdocstrings_handlers.python", reason="docs tools are in the dev extra")

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "mkdocs.yml"
DOCS = ROOT / "docs"

# Public names each API page must document (one heading anchor per object).
API_NAMES = {
    "envs": ["BatchSimulator", "MazeConfig", "MazeLayout", "rollout", "SemanticMazeEnv", "plots.plot_layout"],
    "qd": ["Repertoire", "NoveltySearch", "MapElites", "MLPPolicy", "run", "plots.plot_repertoire"],
    "annotate": ["Annotator", "Annotation", "event_program"],
    "llm": [
        "TemplateBackend",
        "OpenAICompatibleBackend",
        "describe",
        "LLMBackend",
        "errors.LLMBadRequest",
        "offline.PHRASES",
    ],
    "model": ["TransformerPolicy", "Trainer", "TransformerConfig", "KMeansActionCodec", "training.lr_at"],
    "evaluate": [
        *("deploy", "bd_error", "EventJudge", "LLMJudge", "plots.plot_judge_scores", "judges.example_pair"),
        *("selection.AgreementReport", "report.CaseRow", "human.serve_scoring"),
    ],
    "errors": ["LangQDError", "ConfigError", "FormatError"],
}


def _nav_pages() -> list[str]:
    """Every ``*.md`` page named in the nav of mkdocs.yml (read as text: the file has custom YAML tags)."""
    text = CONFIG.read_text(encoding="utf-8")
    nav = text[text.index("\nnav:") :]
    return re.findall(r"^\s*-\s*[^:\n]+:\s*(\S+\.md)\s*$", nav, flags=re.MULTILINE)


def test_nav_pages_exist() -> None:
    pages = _nav_pages()
    assert "index.md" in pages
    assert {f"api/{name}.md" for name in API_NAMES} <= set(pages)
    missing = [p for p in pages if not (DOCS / p).is_file()]
    assert not missing, f"mkdocs.yml's nav names pages that do not exist under docs/: {missing}"


def test_every_page_is_in_nav() -> None:
    pages = set(_nav_pages())
    on_disk = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md") if "_ext" not in p.parts}
    assert not on_disk - pages, f"pages missing from mkdocs.yml's nav: {sorted(on_disk - pages)}"


@pytest.mark.slow
def test_mkdocs_build_strict(tmp_path: Path) -> None:
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(CONFIG), "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-6000:]}"
    assert (site / "index.html").is_file()
    for page, names in API_NAMES.items():
        html = (site / "api" / page / "index.html").read_text(encoding="utf-8")
        for name in names:
            assert f'id="langqd.{page}.{name}"' in html, f"api/{page}.md does not document langqd.{page}.{name}"
        # Sphinx roles in docstrings are rewritten into links (docs/_ext/sphinx_roles.py), never shown raw.
        assert not re.search(r":(class|func|meth|attr|data|mod):`", html), f"raw Sphinx role on api/{page}"
    envs = (site / "api" / "envs" / "index.html").read_text(encoding="utf-8")
    assert 'href="#langqd.envs.BatchSimulator"' in envs  # a role became a working cross-reference
