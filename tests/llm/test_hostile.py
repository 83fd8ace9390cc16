"""The hostile-server probe (bench/hostile_llm.py) with tiny budgets: every mode x target holds."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _probe() -> ModuleType:
    name = "langqd_bench_hostile_llm"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / "hostile_llm.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


PROBE = _probe()
TINY = PROBE.Budget(
    n=1,
    timeout_s=0.3,
    attempts=2,
    drip_s=0.05,
    drip_max_s=1.5,
    huge_chars=300_000,
    max_answer_chars=2_000,
    max_seconds=10.0,
)


@pytest.mark.parametrize("mode", PROBE.MODES)
@pytest.mark.parametrize("target", PROBE.TARGETS)
def test_every_hostile_mode_holds(mode: str, target: str) -> None:
    cell = PROBE.run_cell(mode, target, TINY)
    assert cell.held, f"{mode} x {target}: {cell.outcome}; {cell.problems}"
    if mode == "newline_key":
        assert cell.outcome == "clear error: ConfigError" and cell.requests == 0
    if mode == "drip":
        assert "LLMTimeout" in cell.outcome or "failed" in cell.outcome
    if mode in ("surrogate", "huge") and target == "describe":
        assert "flagged" in cell.outcome


def test_the_table_lists_every_cell() -> None:
    cells = [PROBE.Cell("drip", "judge", True, "x", 0.1, 1), PROBE.Cell("huge", "planner", False, "y", 0.2, 2, ["z"])]
    text = PROBE.table(cells)
    assert "| drip | judge | held |" in text and "**failed**: z" in text and "1 of 2 held." in text
