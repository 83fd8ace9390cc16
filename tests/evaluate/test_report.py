"""Tests of build_report / write_report on a hand-made deployment with known BD errors."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from langqd.errors import InputError
from langqd.evaluate import Deployment, EvalCase, EvalReport, build_report, write_report
from langqd.evaluate.report import REPORT_FORMAT

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")


@dataclass(frozen=True)
class Scored:
    score: float
    parsed: bool = True


def hand_made() -> Deployment:
    """Diagonal 100; case a: errors 0.05, 0.10; case b: errors 0.0, 0.20; case c: 0.30, 0.40."""
    cases = (
        EvalCase("go to the sofa", [0.0, 0.0], "a", style="request"),
        EvalCase("visit | the bed", [10.0, 10.0], "b", style=None),
        EvalCase("wander around", [50.0, 50.0], "c", style="request"),
    )
    reached = np.array(
        [[[3.0, 4.0], [6.0, 8.0]], [[10.0, 10.0], [10.0, 30.0]], [[50.0, 80.0], [90.0, 50.0]]]
    )  # (3 cases, 2 rollouts, 2)
    poses = np.zeros((3, 2, 2, 3))
    poses[:, :, -1, :2] = reached
    return Deployment(cases, np.zeros((3, 2, 2, 5)), np.zeros((3, 2, 2, 2)), poses, diagonal=100.0, layout_name="toy")


def test_deployment_numbers_by_hand() -> None:
    dep = hand_made()
    np.testing.assert_allclose(dep.bd_errors, [[0.05, 0.10], [0.0, 0.20], [0.30, 0.40]])
    np.testing.assert_array_equal(dep.best_index, [0, 0, 0])
    s = dep.summary()
    assert s.median_best == pytest.approx(0.05)
    assert s.mean_best == pytest.approx(0.35 / 3)
    assert s.median_all == pytest.approx(0.15)
    assert s.mean_all == pytest.approx(1.05 / 6)
    assert s.std_all == pytest.approx(np.std([0.05, 0.10, 0.0, 0.20, 0.30, 0.40]))
    assert s.mean_case_std == pytest.approx((0.025 + 0.1 + 0.05) / 3)


def test_report_without_judges() -> None:
    report = build_report(hand_made())
    assert isinstance(report, EvalReport) and report.judges == ()
    assert report.bd.median_best == pytest.approx(0.05)
    assert [s.style for s in report.by_style] == ["(none)", "request"]
    request = report.by_style[1]
    assert request.n_cases == 2
    assert request.median_best == pytest.approx(0.175) and request.mean_all == pytest.approx(0.85 / 4)
    assert [r.case_id for r in report.cases] == ["a", "b", "c"]
    assert report.cases[1].bd_errors == pytest.approx((0.0, 0.2)) and report.cases[1].target_bd == (10.0, 10.0)


def test_report_with_judges_and_missing_scores() -> None:
    judgements = {
        "event": [Scored(0.8), Scored(0.4), Scored(0.6)],
        "llm": [Scored(1.0), Scored(math.nan, parsed=False), Scored(0.2)],
    }
    report = build_report(hand_made(), judgements)
    event, llm = report.judge("event"), report.judge("llm")
    assert (event.n, event.median, event.mean, event.n_unparsed) == (3, pytest.approx(0.6), pytest.approx(0.6), 0)
    assert (llm.n, llm.median, llm.n_unparsed) == (2, pytest.approx(0.6), 1)  # the missing score is not a 0
    assert dict(report.by_style[0].judge_medians)["event"] == pytest.approx(0.4)
    assert math.isnan(dict(report.by_style[0].judge_medians)["llm"])  # case b's only llm score is missing
    assert dict(report.cases[2].scores) == {"event": pytest.approx(0.6), "llm": pytest.approx(0.2)}
    with pytest.raises(KeyError, match="no judge named"):
        report.judge("human")
    assert "event=0.60" in repr(report)


def test_report_errors() -> None:
    dep = hand_made()
    with pytest.raises(InputError, match="one judgement per case"):
        build_report(dep, {"event": [Scored(0.5)]})
    with pytest.raises(InputError, match=r"in \[0, 1\]"):
        build_report(dep, {"event": [Scored(0.5), Scored(1.5), Scored(0.0)]})
    with pytest.raises(InputError, match=r"numeric \.score"):
        build_report(dep, {"event": [0.5, 0.5, 0.5]})  # type: ignore[list-item]
    with pytest.raises(InputError, match="Deployment"):
        build_report("nope")  # type: ignore[arg-type]


def test_write_report(tmp_path: Path) -> None:
    report = build_report(hand_made(), {"event": [Scored(0.8), Scored(math.nan, parsed=False), Scored(0.6)]})
    paths = write_report(report, tmp_path / "out")
    assert set(paths) == {"json", "markdown", "bd_errors", "judge_scores"}
    data = json.loads(paths["json"].read_text(encoding="utf-8"))
    assert data["format"] == REPORT_FORMAT and data["version"] == 1 and data["layout_name"] == "toy"
    assert data["bd_error"]["median_best"] == pytest.approx(0.05)
    assert data["cases"][1]["scores"] == {"event": None}  # missing score -> null
    assert data["judges"][0]["n_unparsed"] == 1
    md = paths["markdown"].read_text(encoding="utf-8")
    # the toy layout is not the paper's maze: no paper column (that is tests/test_small_fixes.py's)
    assert "| median BD error, best of 2 | 5.0 % |\n" in md
    assert "| median judge score (event) | 0.70 |\n" in md and "≈ 7 %" not in md
    assert "visit \\| the bed" in md  # table cells are escaped
    assert "## By style" in md and "## Worst 3 cases" in md
    for key in ("bd_errors", "judge_scores"):
        assert paths[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    only_text = write_report(build_report(hand_made()), tmp_path / "text", figures=False)
    assert set(only_text) == {"json", "markdown"}
    assert not (tmp_path / "text" / "bd_errors.png").exists()
    with pytest.raises(InputError, match="is a file"):
        write_report(report, paths["json"])


_EVIL = "<script>alert(1)</script> go | left & <img src=x onerror=alert(2)>\nsecond [link](javascript:x)"


def _cells(row: str) -> list[str]:
    """The cells of a Markdown table row, split at its unescaped pipes."""
    assert row.startswith("|") and row.endswith("|"), row
    return re.split(r"(?<!\\)\|", row)[1:-1]


def _assert_tables_well_formed(md: str) -> None:
    """Every row of every Markdown table in ``md`` has as many cells as its header."""
    width = None
    for line in md.splitlines():
        if not line.startswith("|"):
            width = None
            continue
        if width is None:
            width = len(_cells(line))
        assert len(_cells(line)) == width, line


def test_report_markdown_escapes_text_from_data(tmp_path: Path) -> None:
    cases = (
        EvalCase(_EVIL, np.array([0.0, 0.0]), "<b>case</b>|1", style="<i>style</i>"),
        EvalCase("plain", np.array([10.0, 10.0]), "b", style=None),
    )
    poses = np.zeros((2, 1, 2, 3))
    poses[0, 0, -1, :2] = [90.0, 0.0]
    dep = Deployment(cases, np.zeros((2, 1, 2, 5)), np.zeros((2, 1, 2, 2)), poses, diagonal=100.0, layout_name="<u>m")
    report = build_report(dep, {"<judge>|x": [Scored(0.5), Scored(0.7)]})
    md = write_report(report, tmp_path, figures=False)["markdown"].read_text(encoding="utf-8")
    for raw in ("<script", "<img", "<b>", "<i>", "<u>", "<judge>"):
        assert raw not in md, raw
    assert not re.search(r"(?<!\\)\]\(", md)  # no link made from data
    assert "&lt;script&gt;alert(1)&lt;/script&gt; go \\| left &amp; &lt;img" in md
    lines = md.splitlines()
    worst = next(i for i, line in enumerate(lines) if line.startswith("## Worst"))
    header, rows = lines[worst + 2], [line for line in lines[worst + 4 :] if line.startswith("|")]
    assert len(rows) == 2 and all(len(_cells(r)) == len(_cells(header)) == 4 for r in rows)
    assert "second" in rows[0]  # the description's newline did not end the row
    _assert_tables_well_formed(md)
    judges = next(i for i, line in enumerate(lines) if line == "## Judges")
    assert len(_cells(lines[judges + 4])) == 6


def test_write_report_without_matplotlib(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    with pytest.raises(ImportError, match=r"pip install 'langqd\[plot\]'"):
        write_report(build_report(hand_made()), tmp_path / "r")
    assert not (tmp_path / "r" / "report.json").exists()
    assert set(write_report(build_report(hand_made()), tmp_path / "r", figures=False)) == {"json", "markdown"}
