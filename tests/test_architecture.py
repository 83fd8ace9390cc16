"""Dependency direction between stages and the public API surface (enforced with ``ast``)."""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
import unicodedata
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "langqd"
ORDER = ["envs", "qd", "annotate", "llm", "plan", "model", "evaluate", "pipeline"]
HEAVY = {"torch", "tokenizers", "sklearn"}  # allowed only in langqd.model (the pipeline reaches torch through it)
#: Allowed direct torch use outside langqd.model: the deploy stage sets the torch thread count.
TORCH_ALLOWED = {"pipeline/_deploy_stage.py"}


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
                assert (rel, name) in {("__main__.py", "langqd.cli"), ("cli/_commands.py", "langqd.demo")}, (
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
    for name in module.__all__:  # a lazy package (PEP 562) binds its names on first access
        getattr(module, name)
    public = {n for n, v in vars(module).items() if not n.startswith("_") and not _is_submodule(v, stage)}
    public -= {"annotations"}
    assert set(module.__all__) == public
    for name in module.__all__:
        assert getattr(module, name).__doc__, f"langqd.{stage}.{name} has no docstring"


def _is_submodule(value: object, stage: str) -> bool:
    return type(value).__name__ == "module"


#: The public submodules that hold what a stage's top level leaves out (``plots`` need the extra ``plot``).
SUBMODULES = [
    "langqd.evaluate.human",
    "langqd.evaluate.judges",
    "langqd.evaluate.report",
    "langqd.evaluate.selection",
    "langqd.llm.describer",
    "langqd.llm.errors",
    "langqd.llm.offline",
    "langqd.llm.prompts",
    "langqd.llm.validation",
    "langqd.model.training",
]


@pytest.mark.parametrize("stage", ["evaluate", "llm"])
def test_the_top_level_is_the_users_vocabulary(stage: str) -> None:
    """At most 25 names at the top of a stage; the rest lives in its public submodules."""
    module = importlib.import_module(f"langqd.{stage}")
    assert len(module.__all__) <= 25, f"langqd.{stage} exports {len(module.__all__)} names"
    assert len(set(module.__all__)) == len(module.__all__)


def test_every_public_submodule_is_listed() -> None:
    found = {
        f"langqd.{p.parent.name}.{p.stem}"
        for stage in ORDER
        for p in (SRC / stage).glob("*.py")
        if not p.stem.startswith("_") and p.stem != "plots"
    }
    assert found == set(SUBMODULES)


def _defined_at_top(path: Path) -> set[str]:
    """The names a module defines itself at its top level (functions, classes, assignments), not its imports."""
    names: set[str] = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return names


def _declared_all(path: Path) -> list[str] | None:
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        target = (
            node.targets[0]
            if isinstance(node, ast.Assign) and len(node.targets) == 1
            else getattr(node, "target", None)
        )
        if isinstance(target, ast.Name) and target.id == "__all__" and isinstance(node.value, ast.List | ast.Tuple):
            return [e.value for e in node.value.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
    return None


def test_a_private_module_lists_only_what_it_defines() -> None:
    """A private module's ``__all__`` is what it defines: a name is imported from its home, never through a relay."""
    relays = {}
    for path in sorted(SRC.rglob("_*.py")):
        if path.name in ("__init__.py", "__main__.py"):
            continue
        declared = _declared_all(path)
        passed_on = sorted(set(declared or ()) - _defined_at_top(path))
        if passed_on:
            relays[path.relative_to(SRC).as_posix()] = passed_on
    assert not relays, f"private modules re-export names defined elsewhere (import them from their homes): {relays}"


@pytest.mark.parametrize("name", SUBMODULES)
def test_a_submodules_all_is_importable_and_documented(name: str) -> None:
    module = importlib.import_module(name)
    assert module.__doc__, f"{name} has no docstring"
    defined = _defined_at_top(Path(module.__file__))
    missing = {n for n in defined if not n.startswith("_")} - set(module.__all__)
    assert not missing, f"{name} defines public names its __all__ does not list: {sorted(missing)}"
    assert set(module.__all__) <= set(vars(module)), f"{name}.__all__ names what it does not have"
    assert len(set(module.__all__)) == len(module.__all__)
    for attr in module.__all__:
        assert getattr(module, attr).__doc__, f"{name}.{attr} has no docstring"
    stage = importlib.import_module(name.rsplit(".", 1)[0])
    for attr in set(module.__all__) & set(stage.__all__):
        assert getattr(module, attr) is getattr(stage, attr), f"{name}.{attr} is not {stage.__name__}.{attr}"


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


# docs/architecture.md is kept true here: every Protocol and public check_* function is named on it, every
# file and link it names exists, and its stage orders are the code's. Names are found where they are
# *defined* (by ``ast`` over src/langqd), so moving a re-export between modules never breaks these tests.
ROOT = SRC.parents[1]
PAGE = ROOT / "docs" / "architecture.md"
CODE_SPAN = re.compile(r"`([^`\n]+)`")
PATH_SPAN = re.compile(r"(?:src|tests|docs|examples)/[\w./-]*")


def _page() -> str:
    return PAGE.read_text(encoding="utf-8")


def _named_on_page() -> set[str]:
    """Every identifier inside a code span of the page (``langqd.envs.rollout`` names ``rollout``, too)."""
    return {word for span in CODE_SPAN.findall(_page()) for word in re.findall(r"[A-Za-z_]\w*", span)}


def _is_public_module(path: Path) -> bool:
    parts = path.relative_to(SRC).with_suffix("").parts
    return not any(p.startswith("_") and p != "__init__" for p in parts)


def _module_all(tree: ast.Module) -> list[str]:
    for node in tree.body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 else None
        target = node.target if isinstance(node, ast.AnnAssign) else target
        if isinstance(target, ast.Name) and target.id == "__all__" and node.value is not None:
            elts = node.value.elts if isinstance(node.value, ast.List | ast.Tuple) else []
            return [e.value for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
    return []


def _base_name(base: ast.expr) -> str:
    if isinstance(base, ast.Subscript):
        base = base.value
    return base.attr if isinstance(base, ast.Attribute) else base.id if isinstance(base, ast.Name) else ""


def _definitions() -> tuple[dict[str, str], dict[str, str]]:
    """``({protocol: defining file}, {public check_* function: defining file})`` over src/langqd.

    A Protocol counts when its name is public (no leading underscore); a ``check_*`` function
    when a public module (one whose dotted path has no private part) lists it in ``__all__``.
    """
    protocols: dict[str, str] = {}
    checks: dict[str, str] = {}
    exported: set[str] = set()
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        rel = path.relative_to(ROOT).as_posix()
        if _is_public_module(path):
            exported.update(_module_all(tree))
        for node in tree.body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                if any(_base_name(b) == "Protocol" for b in node.bases):
                    protocols[node.name] = rel
            elif isinstance(node, ast.FunctionDef) and node.name.startswith("check_"):
                checks[node.name] = rel
    return protocols, {name: rel for name, rel in checks.items() if name in exported}


def test_architecture_page_names_every_protocol_and_public_check() -> None:
    protocols, checks = _definitions()
    assert {"SemanticLayout", "QDAlgorithm", "LLMBackend", "Judge"} <= set(protocols)  # the scan works
    assert {"check_semantic_env", "check_qd_algorithm", "check_backend", "check_judge"} <= set(checks)
    named = _named_on_page()
    missing = [f"{name} ({where})" for name, where in {**protocols, **checks}.items() if name not in named]
    assert not missing, f"docs/architecture.md does not name these extension points: {missing}"


def test_architecture_page_names_no_stale_protocol_or_check() -> None:
    protocols, checks = _definitions()
    text = _page()
    stale = sorted(set(re.findall(r"`(check_\w+)`", text)) - set(checks))
    assert not stale, f"docs/architecture.md names check functions that are not public (or gone): {stale}"
    # the "implement" column of the extension-point table and the "protocol" column of the smaller one
    cells = [row.split("|")[2] for row in _table_rows(text, "| to write a new ... |")]
    cells += [row.split("|")[1] for row in _table_rows(text, "| protocol |")]
    listed = {word for cell in cells for span in CODE_SPAN.findall(cell) for word in [span.split("(")[0]]}
    listed = {w for w in listed if re.fullmatch(r"[A-Z]\w*", w)}
    assert listed, "the extension-point tables of docs/architecture.md were not found"
    assert not listed - set(protocols), f"docs/architecture.md lists Protocols that are gone: {listed - set(protocols)}"


def _table_rows(text: str, header: str) -> list[str]:
    """The body rows of the Markdown table whose header line starts with ``header``."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows: list[str] = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(line)
    return rows


def test_architecture_page_names_only_existing_files() -> None:
    text = _page()
    paths = {p.rstrip(".") for span in CODE_SPAN.findall(text) for p in PATH_SPAN.findall(span) if "<" not in span}
    assert len(paths) > 10, "no file paths found on docs/architecture.md"
    gone = sorted(p for p in paths if not ((ROOT / p).is_dir() if p.endswith("/") else (ROOT / p).is_file()))
    assert not gone, f"docs/architecture.md names files that do not exist: {gone}"
    # links to other pages, and their anchors (the heading ids mkdocs' toc gives)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if "://" in target:
            continue
        page, _, anchor = target.partition("#")
        linked = (PAGE.parent / page).resolve()
        assert linked.is_file(), f"docs/architecture.md links to a missing page: {target}"
        if anchor:
            ids = {_slug(h) for h in re.findall(r"^#{1,6} (.+)$", linked.read_text(encoding="utf-8"), re.MULTILINE)}
            assert anchor in ids, f"docs/architecture.md links to a missing heading: {target}"


def _slug(heading: str) -> str:
    """The id Python-Markdown's toc extension gives a heading (its default ``slugify``)."""
    text = unicodedata.normalize("NFKD", heading).encode("ascii", "ignore").decode("ascii")
    return re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", text).strip().lower())


def test_architecture_page_stage_order_is_the_dependency_rule() -> None:
    text = _page()
    chain = re.search(r"^`(\w+(?: <- \w+)+)`$", text, re.MULTILINE)
    assert chain, "docs/architecture.md has no `envs <- qd <- ...` line"
    assert chain.group(1).split(" <- ") == [*ORDER, "cli"]
    table = [re.match(r"\| \d+ \| `langqd\.(\w+)` \|", row) for row in _table_rows(text, "| # | package |")]
    assert [m.group(1) for m in table if m] == [*ORDER, "cli"], "the stage table's order is not ORDER"


def test_architecture_page_pipeline_order_is_stages() -> None:
    from langqd.pipeline import STAGES

    text = _page()
    flow = re.search(r"^```text\n(.+)$", text, re.MULTILINE)
    assert flow, "docs/architecture.md has no record-flow diagram"
    assert re.split(r"\s*─>\s*", flow.group(1).strip()) == list(STAGES)
    rows = [re.match(r"\| `(\w+)` \| `(\w+)` \|", row) for row in _table_rows(text, "| stage | configuration |")]
    assert [(m.group(1), m.group(2)) for m in rows if m] == [(s, c.__name__) for s, c in STAGES.items()]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_import_graph() -> dict[str, set[str]]:
    """Module -> the langqd modules it imports when it runs: top-level and function-level imports alike.

    Imports under ``if TYPE_CHECKING:`` never run and are left out. ``from langqd.x import y``
    points at the module ``langqd.x.y`` when there is one, else at the package ``langqd.x``.
    """
    modules = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        typing_only = {
            id(n)
            for node in ast.walk(tree)
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
            for n in ast.walk(node)
        }
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [
                    f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module
                    for a in node.names
                ]
            else:
                continue
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def test_no_import_circles() -> None:
    """No module reaches itself through imports, function-level ones included (a circle closed inside a function
    only hides the tangle until that function runs)."""
    graph = _runtime_import_graph()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        path.append(module)
        for target in sorted(graph[module]):
            if state.get(target) == 1:
                circle = path[path.index(target) :] + [target]
                raise AssertionError("import circle: " + " -> ".join(circle))
            if target not in state:
                visit(target)
        path.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)


def test_the_model_configs_import_nothing_above_core() -> None:
    """``model/_configs.py`` is the model stage's torch-free half: the pipeline reads it without the networks."""
    for name in _imports(SRC / "model" / "_configs.py"):
        parts = name.split(".")
        if parts[0] == "langqd":
            assert parts[1] in {"_core", "errors"}, f"model/_configs.py imports {name}"
