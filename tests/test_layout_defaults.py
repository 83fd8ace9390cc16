"""No module outside ``langqd.envs`` assumes the paper's maze by calling ``paper_layout()`` (issue 14).

The pipeline takes the layout its repertoire stage recorded; library classes whose
``layout=None`` means the paper's maze go through :func:`langqd.envs.layout_or_paper`, the one
documented place. The few modules allowed to call ``paper_layout()`` are named here with why.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "langqd"

#: Modules (relative to ``src/langqd``) that may call ``paper_layout()``, with the reason.
ALLOWED: dict[str, str] = {
    "pipeline/_layout.py": "the configuration default [env] layout = 'paper', and old repertoires without a layout",
    "qd/_minari.py": "the Minari export names the paper maze's dataset id (under rework by the Minari worker)",
}
#: Modules other work in progress converts (issue 14 item 3: the consumers typed against SemanticLayout).
PENDING: dict[str, str] = {
    "annotate/_annotator.py": "Annotator(layout=None): the paper maze (to go through layout_or_paper)",
    "annotate/_synthetic.py": "synthetic annotations default to the paper maze (to go through layout_or_paper)",
    "llm/_batch.py": "batch requests default to the paper maze (to go through layout_or_paper)",
    "llm/_describer.py": "describe(layout=None): the paper maze (to go through layout_or_paper)",
    "llm/_paraphrase.py": "paraphrases default to the paper maze (to go through layout_or_paper)",
    "evaluate/_checks.py": "the judges' self-check runs on the paper maze",
    "evaluate/_event_judge.py": "EventJudge(layout=None): the paper maze (to go through layout_or_paper)",
    "evaluate/_human.py": "the human-study tooling defaults to the paper maze (to go through layout_or_paper)",
    "evaluate/_llm_judge.py": "LLMJudge(layout=None): the paper maze (to go through layout_or_paper)",
    "evaluate/_path_metrics.py": "PathJudge(layout=None): the paper maze (to go through layout_or_paper)",
    "pipeline/_score.py": "the human scoring page (report worker, in progress): to take run_world(deploy_dir).layout",
}


def _calls_paper_layout(path: Path) -> list[int]:
    """Line numbers where ``path`` calls ``paper_layout()`` (by name or as an attribute)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else ""
            if name == "paper_layout":
                lines.append(node.lineno)
    return lines


def _modules() -> list[str]:
    return sorted(p.relative_to(SRC).as_posix() for p in SRC.rglob("*.py") if not p.is_relative_to(SRC / "envs"))


@pytest.mark.parametrize("module", _modules())
def test_no_module_outside_envs_calls_paper_layout(module: str) -> None:
    lines = _calls_paper_layout(SRC / module)
    if module in ALLOWED or module in PENDING:
        return
    assert not lines, (
        f"src/langqd/{module} calls paper_layout() at line(s) {lines}: take the layout from the run "
        "(langqd.pipeline.run_world) or from the caller, or use langqd.envs.layout_or_paper(layout) for a "
        "documented layout=None default"
    )


def test_the_allowed_modules_exist_and_the_checker_sees_calls(tmp_path: Path) -> None:
    for module in (*ALLOWED, *PENDING):
        assert (SRC / module).is_file(), f"{module} no longer exists: drop it from the list"
    assert _calls_paper_layout(SRC / "pipeline/_layout.py"), "the configuration default should be found"
    probe = tmp_path / "probe.py"
    probe.write_text("import langqd.envs as e\nx = e.paper_layout()\ny = layout or paper_layout()\n", encoding="utf-8")
    assert _calls_paper_layout(probe) == [2, 3]
