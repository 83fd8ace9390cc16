"""Dependency direction between stages and the public API surface (enforced with ``ast``)."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "langqd"
ORDER = ["envs", "qd", "annotate", "llm", "model", "evaluate", "pipeline"]
HEAVY = {"torch", "tokenizers", "sklearn"}  # allowed only in langqd.model (the pipeline reaches torch through it)
#: Allowed direct torch use outside langqd.model: the deploy stage sets the torch thread count.
TORCH_ALLOWED = {"pipeline/_deploy.py"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _stage_modules() -> list[tuple[str, Path]]:
    return [(stage, p) for stage in ORDER if (SRC / stage).is_dir() for p in sorted((SRC / stage).rglob("*.py"))]


@pytest.mark.parametrize(("stage", "path"), _stage_modules(), ids=lambda v: str(v).split("src/")[-1])
def test_no_stage_imports_a_later_stage(stage: str, path: Path) -> None:
    later = set(ORDER[ORDER.index(stage) + 1 :])
    for name in _imports(path):
        parts = name.split(".")
        if parts[0] == "langqd" and len(parts) > 1:
            assert parts[1] not in later, f"{path.name} ({stage}) imports later stage {name}"
            assert parts[1] != "demo" and parts[1] != "cli", f"{path.name} imports the CLI/demo"
        if stage != "model" and path.relative_to(SRC).as_posix() not in TORCH_ALLOWED:
            assert parts[0] not in HEAVY, f"{path.name} ({stage}) imports {parts[0]}: only langqd.model may"


def test_cli_and_demo_sit_on_top_of_everything() -> None:
    """Nothing imports the CLI or the demo (but ``__main__`` and the CLI); the demo uses the pipeline's public API."""
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC).as_posix()
        for name in _imports(path):
            if name in ("langqd.cli", "langqd.demo"):
                assert (rel, name) in {("__main__.py", "langqd.cli"), ("cli.py", "langqd.demo")}, (
                    f"{rel} imports {name}"
                )
    for name in _imports(SRC / "demo.py"):
        parts = name.split(".")
        if parts[0] == "langqd" and len(parts) > 2:
            assert parts[1] == "_core", f"demo.py imports the private module {name}: use the public API"
    pipeline_imports = {n for p in (SRC / "pipeline").rglob("*.py") for n in _imports(p)}
    for stage in ORDER[:-1]:
        assert any(n == f"langqd.{stage}" for n in pipeline_imports), f"the pipeline never uses langqd.{stage}"


def test_core_uses_only_stdlib_and_numpy() -> None:
    for path in (SRC / "_core").rglob("*.py"):
        for name in _imports(path):
            top = name.split(".")[0]
            assert top in sys.stdlib_module_names or top in {"numpy", "langqd", "tqdm"}, f"{path.name}: {name}"


@pytest.mark.parametrize("stage", [s for s in ORDER if (SRC / s).is_dir()])
def test_all_lists_exactly_the_public_names(stage: str) -> None:
    module = importlib.import_module(f"langqd.{stage}")
    public = {n for n, v in vars(module).items() if not n.startswith("_") and not _is_submodule(v, stage)}
    public -= {"annotations"}
    assert set(module.__all__) == public
    for name in module.__all__:
        assert getattr(module, name).__doc__, f"langqd.{stage}.{name} has no docstring"


def _is_submodule(value: object, stage: str) -> bool:
    return type(value).__name__ == "module"


def test_import_langqd_is_lazy_and_never_pulls_torch() -> None:
    code = (
        "import sys, langqd, langqd.envs, langqd.pipeline, langqd.cli; langqd.cli.build_parser(); "
        "assert 'torch' not in sys.modules, 'torch imported'; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    code = (
        "import sys, langqd; assert 'langqd.envs' not in sys.modules; langqd.envs; assert 'langqd.envs' in sys.modules"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
