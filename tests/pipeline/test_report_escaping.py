"""The pipeline's ``report.md`` escapes the text that comes from data (LLM descriptions, labels, judge names)."""

from __future__ import annotations

import json
import re

from langqd.pipeline import ReportStageConfig
from langqd.pipeline._report_markdown import report_markdown as _markdown
from tests.pipeline.conftest import Chain

EVIL = "<script>alert(1)</script> a | b & <img src=x onerror=alert(2)>\nnext line [x](javascript:y)"


def _cells(row: str) -> list[str]:
    """The cells of a Markdown table row, split at its unescaped pipes."""
    return re.split(r"(?<!\\)\|", row)[1:-1]


def _assert_tables_well_formed(md: str) -> None:
    """Every row of every Markdown table in ``md`` has as many cells as its header."""
    width = None
    for line in md.splitlines():
        if not line.startswith("|"):
            width = None
            continue
        assert line.endswith("|"), line
        if width is None:
            width = len(_cells(line))
        assert len(_cells(line)) == width, line


def test_report_markdown_escapes_descriptions_labels_and_judges(chain: Chain) -> None:
    data = json.loads((chain.report / "report.json").read_text(encoding="utf-8"))
    examples = data["pipeline"]["describe"]["examples"]
    assert examples, "the chain's describe stage keeps example descriptions"
    examples[0]["text"] = EVIL
    examples[0]["style"] = "<b>style</b>"
    data["pipeline"]["describe"]["styles"] = {"<i>s|t</i>": 3}
    data["pipeline"]["describe"]["backend"] = "<u>offline</u>"
    policy = data["policies"][0]
    policy["label"] = "<p>|x (y)"
    policy["report"] = "<p>|x (y)/report.md"
    policy["judges"] = {"<judge>|j": policy["judges"].get("event", {"median": 0.5})}
    estimate = {"value": 0.5, "ci_low": 0.4, "ci_high": 0.6}
    metrics = {k: estimate for k in ("mse", "mae", "kendall_tau_b", "pearson", "spearman")}
    data["human_agreement"] = {
        "policy": "<em>pol</em>",
        "human_scores": "../score`x/<scores>.jsonl",
        "scored_cases": 2,
        "raters": 1,
        "judges": {"<judge>|j": {"n": 2, "confidence": 0.95, **metrics}},
    }
    data["figures"] = ["figures/gallery-<p>|x (y).png"]
    md = _markdown(ReportStageConfig(title="<h1>T</h1>"), data)
    for raw in ("<script", "<img", "<b>", "<i>", "<u>", "<p>", "<judge>", "<em>", "<h1>", "<scores>"):
        assert raw not in md, raw
    assert "\\[x\\](javascript:y)" in md  # no link made from data
    assert "&lt;script&gt;alert(1)&lt;/script&gt; a \\| b &amp; &lt;img" in md
    line = next(x for x in md.splitlines() if "alert(1)" in x)
    assert line.startswith("- ") and "next line" in line  # the newline did not leave the list item
    _assert_tables_well_formed(md)
    assert "(%3Cp%3E%7Cx%20%28y%29/report.md)" in md  # the link target is percent-encoded
