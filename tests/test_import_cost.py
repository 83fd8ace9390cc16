"""What each import leaves in ``sys.modules``: heavy libraries load where they are used, not at import.

Deterministic stand-ins for the import-time budget of ``docs/benchmarks.md`` (measured by
``bench/import_time.py``): each check runs in a fresh interpreter.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _loaded_after(statement: str, names: tuple[str, ...]) -> list[str]:
    """Which of ``names`` a fresh interpreter has in ``sys.modules`` after running ``statement``."""
    code = f"import json, sys\n{statement}\nprint(json.dumps([n for n in {names!r} if n in sys.modules]))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded: list[str] = json.loads(proc.stdout.strip().splitlines()[-1])
    return loaded


def test_import_langqd_envs_pulls_neither_torch_nor_sklearn() -> None:
    heavy = ("torch", "sklearn", "tokenizers", "scipy.ndimage", "matplotlib")
    assert _loaded_after("import langqd.envs", heavy) == []


def test_the_probe_sees_what_is_loaded() -> None:
    # the control: the same probe does report torch and sklearn once they are imported
    assert _loaded_after("import torch, sklearn.cluster", ("torch", "sklearn")) == ["torch", "sklearn"]


@pytest.mark.parametrize("module", ["langqd.model", "langqd.evaluate", "langqd.pipeline"])
def test_sklearn_and_scipy_stats_load_only_when_used(module: str) -> None:
    assert _loaded_after(f"import {module}", ("sklearn", "scipy.stats")) == []


def test_fitting_the_action_codec_loads_sklearn() -> None:
    statement = (
        "import numpy as np\n"
        "from langqd.model import KMeansActionCodec\n"
        "assert 'sklearn' not in sys.modules\n"
        "KMeansActionCodec(clusters=2, seed=0).fit(np.array([[0.0, 1.0], [0.1, 1.1], [3.0, -3.0], [3.1, -2.9]]))"
    )
    assert _loaded_after(statement, ("sklearn",)) == ["sklearn"]
