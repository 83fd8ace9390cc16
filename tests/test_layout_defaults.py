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
    "pipeline/_world.py": "the configuration default [env] layout = 'paper', and old repertoires without a layout",
    "evaluate/judges.py": "the judges' self-check is a hand-made trajectory through the paper maze's objects "
    "(fridge, bathtub, fan, sofa waypoints): it is the paper's maze by construction",
    "qd/_minari.py": "compares with the paper's maze to leave it out of the dataset's env_spec",
    "llm/prompts.py": "describe_request(), check_backend's default, describes synthetic_annotations' walk, "
    "which is through the paper maze by construction",
    "cli/_commands.py": "`langqd layout show paper`: the name 'paper' means the paper's maze, "
    "as [env] layout = 'paper'",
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
    if module in ALLOWED:
        return
    assert not lines, (
        f"src/langqd/{module} calls paper_layout() at line(s) {lines}: take the layout from the run "
        "(langqd.pipeline.run_world) or from the caller, or use langqd.envs.layout_or_paper(layout) for a "
        "documented layout=None default"
    )


def test_the_allowed_modules_exist_and_the_checker_sees_calls(tmp_path: Path) -> None:
    for module in ALLOWED:
        assert (SRC / module).is_file(), f"{module} no longer exists: drop it from the list"
        assert _calls_paper_layout(SRC / module), f"{module} no longer calls paper_layout(): drop it from the list"
    probe = tmp_path / "probe.py"
    probe.write_text("import langqd.envs as e\nx = e.paper_layout()\ny = layout or paper_layout()\n", encoding="utf-8")
    assert _calls_paper_layout(probe) == [2, 3]
