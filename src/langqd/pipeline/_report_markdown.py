"""The report stage's ``report.md``: the pipeline and policy tables, examples and agreement, escaped."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from langqd.evaluate._cases import readable_prompt
from langqd.evaluate._report_text import (
    PAPER_MAZE,
    is_paper_maze,
    markdown_link_target,
    markdown_text,
)

if TYPE_CHECKING:
    from langqd.pipeline._report_stage import ReportStageConfig

__all__ = ["report_markdown"]


def _fmt_pct(value: Any) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * float(value):.1f} %"


def _fmt_num(value: Any) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{float(value):.2f}"


#: The agreement table's metrics (AgreementReport names) and their column headings.
_AGREEMENT_COLUMNS = (
    ("mse", "MSE"),
    ("mae", "MAE"),
    ("kendall_tau_b", "Kendall tau-b"),
    ("pearson", "Pearson r"),
    ("spearman", "Spearman rho"),
)


def _pipeline_rows(pipe: dict[str, Any]) -> list[tuple[str, str]]:
    """The rows (quantity, value) of the report's pipeline table, from the upstream stage summaries."""
    rows: list[tuple[str, str]] = []
    if "repertoire" in pipe:
        r = pipe["repertoire"]
        rows += [
            (
                "MAP-Elites" if r.get("algorithm") == "map-elites" else "Novelty Search",
                f"{r['runs']} run(s) x {r['generations']} generations, {r['episode_steps']} steps",
            ),
            ("elites in the repertoire", str(r["elites"])),
            ("coverage of reachable 20x20 cells", _fmt_pct(r["coverage"])),
        ]
    if "describe" in pipe:
        d = pipe["describe"]
        styles = ", ".join(f"{markdown_text(k)} {v}" for k, v in d["styles"].items())
        rows += [
            ("descriptions (valid / all)", f"{d['valid']} / {d['descriptions']} ({markdown_text(d['backend'])})"),
            ("styles", styles),
        ]
    if "train" in pipe:
        t = pipe["train"]
        rows += [
            ("rows train / val / test", f"{t['train_rows']} / {t['val_rows']} / {t['test_rows']}"),
            (
                markdown_text(t.get("model", "transformer")),
                f"{t['parameters']:,} parameters, {t['steps']} steps, vocabulary {t['vocab_size']}",
            ),
        ]
        if t.get("model") == "steering":
            best = _fmt_pct(t.get("best_val_error")) + f" (step {t['best_step']})"
            rows.append(("best closed-loop validation BD error", best))
        else:
            rows.append(("best validation criterion", _fmt_num(t["best_val_loss"]) + f" (step {t['best_step']})"))
    return rows


def _policies_markdown(policies: list[dict[str, Any]]) -> list[str]:
    """The report's policies section: one row per policy, with each judge's median (a judge n/a for all: none)."""
    judges = sorted({name for p in policies for name, j in p["judges"].items() if _fmt_num(j.get("median")) != "n/a"})
    header = "| policy | cases x rollouts | median BD error (best) | mean BD error (all) |"
    header += "".join(f" median {markdown_text(j)} |" for j in judges)
    lines = ["## Policies", "", header, "|---" * (4 + len(judges)) + "|"]
    for p in policies:
        row = (
            f"| [{markdown_text(p['label'])}]({markdown_link_target(p['report'])}) | {p['cases']} x {p['rollouts']} "
            f"| {_fmt_pct(p['bd']['median_best'])} "
            f"| {_fmt_pct(p['bd']['mean_all'])} |"
        )
        row += "".join(f" {_fmt_num(p['judges'].get(j, {}).get('median'))} |" for j in judges)
        lines.append(row)
    return lines


def report_markdown(config: ReportStageConfig, data: dict[str, Any]) -> str:
    """The top-level ``report.md``: pipeline, policies, examples, agreement, figures and notes."""
    layout = str(data.get("layout", {}).get("name", PAPER_MAZE))
    lines = [f"# {markdown_text(config.title)} ({markdown_text(layout)})", ""]
    pipe = data["pipeline"]
    rows = _pipeline_rows(pipe)
    if rows:
        lines += ["## Pipeline", "", "| quantity | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in rows]
        lines.append("")
    lines += _policies_markdown(data["policies"])
    lines.append("")
    if is_paper_maze(layout):  # the paper's numbers are of its maze: no comparison on another one
        lines += ["The paper: median BD error of the best of 5 about 7 %, median judge score about 0.74.", ""]
    if "describe" in pipe and pipe["describe"].get("examples"):
        lines += ["## Example descriptions", ""]
        lines += [
            f"- *{markdown_text(e['style'])}* (trajectory {markdown_text(e['trajectory_index'])}): "
            f"{markdown_text(readable_prompt(str(e['text'])))}"
            for e in pipe["describe"]["examples"]
        ]
        lines.append("")
    if data.get("human_agreement"):
        lines += _agreement_markdown(data["human_agreement"])
    if data["figures"]:
        lines += ["## Figures", ""]
        lines += [f"![{markdown_text(Path(f).stem)}]({markdown_link_target(f)})" for f in data["figures"]]
        lines.append("")
    for note in data["notes"]:
        lines += [f"> {note}", ""]  # the stage's own words, not data
    return "\n".join(lines)


def _code(text: str) -> str:
    """``text`` as a Markdown code span, or as escaped text when it holds anything a code span cannot show safely.

    Entities are not decoded inside a code span, so text that needs escaping (see
    :func:`~langqd.evaluate._report.markdown_text`) or holds a backtick is written as plain text.
    """
    if "`" in text or markdown_text(text) != text:
        return markdown_text(text)
    return f"`{text}`"


def _agreement_markdown(human: dict[str, Any]) -> list[str]:
    """The report's section on the judges against the human scores: one row per judge, value [CI] per metric."""
    judges = human["judges"]
    level = next((f"{j['confidence']:.0%}" for j in judges.values()), "95%")
    lines = [
        "## Agreement with human scores",
        "",
        f"Policy {markdown_text(human['policy'])}: {human['scored_cases']} cases scored by {human['raters']} "
        f"rater(s) ({_code(human['human_scores'])}; human score = mean rating / 10). "
        f"Values with {level} bootstrap intervals.",
        "",
        "| judge | pairs | " + " | ".join(name for _, name in _AGREEMENT_COLUMNS) + " |",
        "|---" * (2 + len(_AGREEMENT_COLUMNS)) + "|",
    ]
    for judge, report in judges.items():
        cells = []
        for key, _ in _AGREEMENT_COLUMNS:
            est = report[key]
            if est["value"] is None:
                cells.append("n/a")
            elif est["ci_low"] is None or est["ci_high"] is None:
                cells.append(f"{est['value']:.3f}")
            else:
                cells.append(f"{est['value']:.3f} [{est['ci_low']:.3f}, {est['ci_high']:.3f}]")
        lines.append(f"| {markdown_text(judge)} | {report['n']} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines
