"""``langqd.model`` loads its names lazily (PEP 562): the configurations and the pipeline import no torch."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import langqd.model

INIT = Path(langqd.model.__file__)


def _modules_loaded_after(code: str) -> list[str]:
    heavy = ("torch", "tokenizers", "sklearn")
    probe = f"import sys\n{code}\nprint('loaded:' + ','.join(n for n in {heavy!r} if n in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return [n for n in out.stdout.strip().splitlines()[-1].removeprefix("loaded:").split(",") if n]


@pytest.mark.parametrize("statement", ["import langqd.model", "import langqd.model._configs", "import langqd.pipeline"])
def test_importing_the_configs_or_the_pipeline_imports_no_torch(statement: str) -> None:
    assert _modules_loaded_after(statement) == []


def test_the_configs_are_reached_without_torch_and_a_network_with_it() -> None:
    assert _modules_loaded_after("from langqd.model import TrainConfig, SteeringConfig, ActionGrid") == []
    assert "torch" in _modules_loaded_after("from langqd.model import LanguageBDTransformer")


def test_the_table_holds_exactly_the_public_names() -> None:
    homes = langqd.model._HOMES
    assert set(homes) == set(langqd.model.__all__)
    assert len(set(langqd.model.__all__)) == len(langqd.model.__all__)


@pytest.mark.parametrize("name", langqd.model.__all__)
def test_a_name_comes_from_its_home_and_is_cached(name: str) -> None:
    home = importlib.import_module(f"langqd.model.{langqd.model._HOMES[name]}")
    value = getattr(langqd.model, name)
    assert value is getattr(home, name)
    assert vars(langqd.model)[name] is value
    assert name in dir(langqd.model)


def test_the_type_checking_imports_match_the_table() -> None:
    """What mypy and IDEs see (the imports under ``if TYPE_CHECKING:``) is what ``__getattr__`` imports."""
    tree = ast.parse(INIT.read_text(encoding="utf-8"))
    seen: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) == "_typing.TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom) and imp.module is not None
                for alias in imp.names:
                    seen[alias.asname or alias.name] = imp.module.removeprefix("langqd.model.")
    assert seen == langqd.model._HOMES


def test_a_moved_name_still_warns_and_an_unknown_one_is_an_attribute_error() -> None:
    with pytest.warns(DeprecationWarning, match=r"^langqd\.model\.lr_at is deprecated"):
        langqd.model.lr_at  # type: ignore[attr-defined]  # noqa: B018
    with pytest.raises(AttributeError, match="no_such_name"):
        langqd.model.no_such_name  # type: ignore[attr-defined]  # noqa: B018
