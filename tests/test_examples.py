"""Every example script runs to completion on its --quick budget, and so does the quickstart notebook."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "examples"
EXAMPLES = sorted(EXAMPLES_DIR.glob("*.py"))
NOTEBOOK = EXAMPLES_DIR / "quickstart.ipynb"


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_quick(script: Path, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(script), "--quick", "--out", str(tmp_path)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert proc.stdout.strip(), "an example should say what it did"
    assert list(tmp_path.rglob("*.png")), "the example should save its figure"


def test_example_scripts_say_how_to_run_them() -> None:
    for script in EXAMPLES:
        text = script.read_text(encoding="utf-8")
        assert text.startswith('"""'), f"{script.name} should open with a docstring"
        assert f"python examples/{script.name}" in text, f"{script.name}'s docstring should say how to run it"
        assert "--quick" in text and "--out" in text, script.name


def test_deploy_example_reads_the_train_example(tmp_path: Path) -> None:
    """06_deploy_evaluate.py --from DIR loads what 05_train.py wrote instead of training again."""
    train_out, eval_out = tmp_path / "train", tmp_path / "evaluate"
    for args in (
        [EXAMPLES_DIR / "05_train.py", "--quick", "--out", train_out],
        [EXAMPLES_DIR / "06_deploy_evaluate.py", "--quick", "--out", eval_out, "--from", train_out],
    ):
        proc = subprocess.run(
            [sys.executable, *map(str, args)], cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False
        )
        assert proc.returncode == 0, proc.stderr[-4000:]
    assert "loaded" in proc.stdout
    assert not (eval_out / "run").exists(), "with --from, 06 must not train a model of its own"
    assert (eval_out / "report-transformer" / "report.md").exists()
    assert (eval_out / "06_trajectories.png").exists()


def _notebook() -> dict:
    return json.loads(NOTEBOOK.read_text(encoding="utf-8"))


def test_notebook_is_nbformat4_without_outputs() -> None:
    nb = _notebook()
    assert nb["nbformat"] == 4 and isinstance(nb["nbformat_minor"], int)
    assert nb["metadata"]["kernelspec"]["language"] == "python"
    kinds = [cell["cell_type"] for cell in nb["cells"]]
    assert set(kinds) <= {"markdown", "code"} and "markdown" in kinds and "code" in kinds
    ids = [cell["id"] for cell in nb["cells"]]
    assert len(set(ids)) == len(ids), "cell ids must be unique"
    for cell in nb["cells"]:
        assert isinstance(cell["source"], list) and all(isinstance(line, str) for line in cell["source"])
        assert cell["metadata"] == {}
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, "store the notebook without outputs"


def test_notebook_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every code cell, in order, in one fresh namespace, from an empty folder (as a fresh kernel would)."""
    matplotlib = pytest.importorskip("matplotlib")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()  # the notebook sets one thread; keep the rest of the session unaffected
    namespace: dict = {"__name__": "__main__"}
    try:
        for i, cell in enumerate(c for c in _notebook()["cells"] if c["cell_type"] == "code"):
            exec(compile("".join(cell["source"]), f"quickstart.ipynb[code cell {i}]", "exec"), namespace)
    finally:
        torch.set_num_threads(threads)
        plt.close("all")

    report = namespace["report"]
    assert len(report.cases) == len(namespace["cases"]) > 0
    assert 0.0 <= report.bd.median_best <= 1.0
    assert len(namespace["result"].history) > 0
    run = tmp_path / "quickstart-run"
    for name in ("descriptions.jsonl", "loss.png", "gallery.png", "report/report.md", "report/report.json"):
        assert (run / name).is_file(), name
