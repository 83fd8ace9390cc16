"""The evaluation report and its records.

* :func:`build_report` -> :class:`EvalReport`, :func:`write_report`: the headline tables as
  JSON (format :data:`REPORT_FORMAT`) and Markdown.
* :class:`CaseRow` (one test case), :class:`JudgeSummary` (one judge's scores),
  :class:`StyleSummary` (one prompt style): the rows and summaries of a report.
* :data:`SUCCESS_RADIUS`: a rollout "reaches" its target when it ends within this fraction of
  the maze diagonal (the success rates of :class:`~langqd.evaluate.BDErrorSummary`).

:class:`EvalReport`, :func:`build_report` and :func:`write_report` are also in
:mod:`langqd.evaluate`.

An :class:`EvalReport` condenses a :class:`~langqd.evaluate.Deployment` and, optionally, the
judges' scores of its best rollouts: the paper's headline numbers (median and mean BD error of
the best of n and over all rollouts, their spread, the median and mean judge score), a
per-style breakdown and one row per case. ``report.md`` comes with PNG histograms when
matplotlib, the ``plot`` extra, is installed.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from langqd import __version__
from langqd._core._io import atomic_write_json, atomic_write_text
from langqd._core._validate import is_number
from langqd.errors import InputError
from langqd.evaluate._cases import readable_prompt
from langqd.evaluate._deployment import SUCCESS_RADIUS, BDErrorSummary, Deployment
from langqd.evaluate._report_text import is_paper_maze, markdown_text

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The report
    "build_report",
    "write_report",
    "EvalReport",
    "REPORT_FORMAT",
    # Its records
    "CaseRow",
    "JudgeSummary",
    "StyleSummary",
    # What counts as reaching a target
    "SUCCESS_RADIUS",
]

#: ``format`` field of ``report.json``.
REPORT_FORMAT = "langqd.eval-report"
_REPORT_VERSION = 1
_NO_STYLE = "(none)"
#: The paper's headline numbers (SPEC section 8), shown next to ours in the Markdown table (on the paper's maze).
_PAPER = {
    "median_best": "≈ 7 %",
    "mean_all": "11.2 %",
    "std_all": "14.6 %",
    "judge_median": "≈ 0.74",
}


class _Scored(Protocol):
    """Anything with a ``score`` in [0, 1]: ``langqd.evaluate.Judgement`` conforms."""

    @property
    def score(self) -> float: ...


@dataclass(frozen=True, slots=True)
class JudgeSummary:
    """One judge's scores over the test set: count, median, mean, std (ddof=0) and unparsed answers.

    ``n`` counts the scored cases; ``n_unparsed`` the judgements whose ``parsed`` attribute is
    False or whose score is NaN (the judge's answer held no readable score). Those are
    *missing* scores: left out of the statistics, never counted as 0. Statistics are NaN
    when every score is missing.
    """

    judge: str
    n: int
    median: float
    mean: float
    std: float
    n_unparsed: int = 0


@dataclass(frozen=True, slots=True)
class StyleSummary:
    """The headline numbers of the cases of one prompt style (``"(none)"`` for cases without a style).

    ``judge_medians`` / ``judge_means`` are ``(judge, value)`` pairs, one per judge.
    """

    style: str
    n_cases: int
    median_best: float
    mean_best: float
    mean_all: float
    judge_medians: tuple[tuple[str, float], ...] = ()
    judge_means: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True, slots=True)
class CaseRow:
    """One case of a report: its prompt, target, the BD error of every rollout, the best one, and judge scores.

    ``target_bd`` is in the world frame; BD errors are fractions of the maze diagonal;
    ``scores`` are ``(judge, score)`` pairs for the case's best rollout (NaN: a missing score).
    """

    case_id: str
    prompt: str
    style: str | None
    target_bd: tuple[float, float]
    best_index: int
    best_bd_error: float
    bd_errors: tuple[float, ...]
    scores: tuple[tuple[str, float], ...] = ()

    def to_json_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the row."""
        return {
            "case_id": self.case_id,
            "prompt": self.prompt,
            "style": self.style,
            "target_bd": list(self.target_bd),
            "best_index": self.best_index,
            "best_bd_error": self.best_bd_error,
            "bd_errors": list(self.bd_errors),
            "scores": {name: _json_float(score) for name, score in self.scores},
        }


@dataclass(frozen=True, slots=True)
class EvalReport:
    """The results of one evaluation: headline numbers, per-judge and per-style summaries, and per-case rows.

    * ``bd``: the :class:`BDErrorSummary` (fractions of the maze diagonal);
    * ``judges``: one :class:`JudgeSummary` per judge (empty without judgements);
    * ``by_style``: one :class:`StyleSummary` per prompt style, sorted by name;
    * ``cases``: one :class:`CaseRow` per case, in deployment order;
    * ``layout_name``: the maze the policy was deployed in.
    """

    bd: BDErrorSummary
    judges: tuple[JudgeSummary, ...]
    by_style: tuple[StyleSummary, ...]
    cases: tuple[CaseRow, ...]
    layout_name: str = "paper-maze"

    def judge(self, name: str) -> JudgeSummary:
        """The summary of judge ``name``."""
        for summary in self.judges:
            if summary.judge == name:
                return summary
        raise KeyError(f"no judge named {name!r} in this report; judges: {[j.judge for j in self.judges]}")

    def to_json_dict(self) -> dict[str, Any]:
        """The whole report as a JSON-ready dict (what ``report.json`` holds), with a format header."""
        return {
            "format": REPORT_FORMAT,
            "version": _REPORT_VERSION,
            "langqd_version": __version__,
            "layout_name": self.layout_name,
            "bd_error": self.bd.to_json_dict(),
            "judges": [
                {
                    "judge": j.judge,
                    "n": j.n,
                    "median": _json_float(j.median),
                    "mean": _json_float(j.mean),
                    "std": _json_float(j.std),
                    "n_unparsed": j.n_unparsed,
                }
                for j in self.judges
            ],
            "by_style": [
                {
                    "style": s.style,
                    "n_cases": s.n_cases,
                    "median_best": s.median_best,
                    "mean_best": s.mean_best,
                    "mean_all": s.mean_all,
                    "judge_medians": {k: _json_float(v) for k, v in s.judge_medians},
                    "judge_means": {k: _json_float(v) for k, v in s.judge_means},
                }
                for s in self.by_style
            ],
            "cases": [row.to_json_dict() for row in self.cases],
        }

    def to_markdown(self, *, worst: int = 5) -> str:
        """The report as Markdown: headline table (with the paper's numbers), judges, styles, worst cases."""
        return _markdown(self, worst=worst)

    def __repr__(self) -> str:
        judges = ", ".join(f"{j.judge}={_num(j.median)}" for j in self.judges)
        return (
            f"EvalReport(cases={self.bd.n_cases}, rollouts={self.bd.n_rollouts}, "
            f"median_best_bd_error={self.bd.median_best:.2%}" + (f", median_scores: {judges})" if judges else ")")
        )


def _scores(name: str, judgements: Sequence[_Scored], n_cases: int) -> np.ndarray:
    """The (n_cases,) scores of one judge, NaN where a judgement is unparsed (a missing score), validated."""
    given: Any = judgements
    if isinstance(given, (str, bytes)) or not isinstance(given, Sequence):
        raise InputError(f"judgements[{name!r}] must be a sequence of judgements (one per case)")
    if len(judgements) != n_cases:
        raise InputError(
            f"judge {name!r} has {len(judgements)} judgements but the deployment has {n_cases} cases; "
            "give one judgement per case, for its best rollout, in case order"
        )
    values = np.empty(n_cases, dtype=np.float64)
    for i, item in enumerate(judgements):
        score = getattr(item, "score", None)
        if not is_number(score, numpy=True):
            raise InputError(
                f"judgement {i} of judge {name!r} has no numeric .score (got {type(item).__name__}); "
                "pass Judgement records or objects with a float score attribute"
            )
        value = float(score)
        if getattr(item, "parsed", True) is False or math.isnan(value):
            values[i] = math.nan  # a missing score: left out of the statistics, never counted as 0
            continue
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise InputError(f"judgement {i} of judge {name!r} has score {value}; scores must lie in [0, 1]")
        values[i] = value
    return values


def _stat(values: np.ndarray, kind: str) -> float:
    """Median, mean or std (ddof=0) of the non-missing values; NaN when all are missing."""
    kept = values[~np.isnan(values)]
    if kept.size == 0:
        return math.nan
    if kind == "median":
        return float(np.median(kept))
    return float(kept.mean() if kind == "mean" else kept.std())


def _json_float(value: float) -> float | None:
    """A float for JSON: NaN (a missing score or statistic) becomes null."""
    return None if math.isnan(value) else value


def _judge_summaries(
    judgements: Mapping[str, Sequence[_Scored]] | None, n: int
) -> tuple[dict[str, np.ndarray], list[JudgeSummary]]:
    """Each judge's scores (NaN: missing) and its :class:`JudgeSummary`, in the order given."""
    judged: dict[str, np.ndarray] = {}
    judges: list[JudgeSummary] = []
    for name, items in (judgements or {}).items():
        if not isinstance(name, str) or not name:
            raise InputError(f"judge names must be non-empty strings, got {name!r}")
        values = _scores(name, items, n)
        judged[name] = values
        missing = int(np.isnan(values).sum())
        judges.append(
            JudgeSummary(
                judge=name,
                n=n - missing,
                median=_stat(values, "median"),
                mean=_stat(values, "mean"),
                std=_stat(values, "std"),
                n_unparsed=missing,
            )
        )
    return judged, judges


def _style_summaries(deployment: Deployment, judged: Mapping[str, np.ndarray]) -> list[StyleSummary]:
    """One :class:`StyleSummary` per description style (sorted), with the judges' statistics on it."""
    best = deployment.best_bd_errors
    styles = np.array([case.style if case.style is not None else _NO_STYLE for case in deployment.cases])
    by_style: list[StyleSummary] = []
    for style in sorted(set(styles.tolist())):
        mask = styles == style
        by_style.append(
            StyleSummary(
                style=style,
                n_cases=int(mask.sum()),
                median_best=float(np.median(best[mask])),
                mean_best=float(best[mask].mean()),
                mean_all=float(deployment.bd_errors[mask].mean()),
                judge_medians=tuple((name, _stat(v[mask], "median")) for name, v in judged.items()),
                judge_means=tuple((name, _stat(v[mask], "mean")) for name, v in judged.items()),
            )
        )
    return by_style


def build_report(
    deployment: Deployment,
    judgements: Mapping[str, Sequence[_Scored]] | None = None,
) -> EvalReport:
    """Summarise ``deployment`` (and the judges' ``judgements``) into an :class:`EvalReport`.

    ``judgements`` maps a judge name to one judgement per case, in case order, scoring the
    case's **best** rollout (``deployment.best()``, the paper's protocol). A judgement is
    anything with a ``score`` attribute in [0, 1] (duck typing: the judges' ``Judgement``
    records, or your own); one whose ``parsed`` attribute is False or whose score is NaN is a
    missing score, counted in ``n_unparsed`` and left out of the statistics.
    """
    if not isinstance(deployment, Deployment):
        raise InputError(f"build_report needs a Deployment (from deploy), got {type(deployment).__name__}")
    judged, judges = _judge_summaries(judgements, deployment.n_cases)
    best = deployment.best_bd_errors
    by_style = _style_summaries(deployment, judged)
    rows = tuple(
        CaseRow(
            case_id=case.case_id,
            prompt=case.prompt,
            style=case.style,
            target_bd=(float(case.target[0]), float(case.target[1])),
            best_index=int(deployment.best_index[i]),
            best_bd_error=float(best[i]),
            bd_errors=tuple(float(e) for e in deployment.bd_errors[i]),
            scores=tuple((name, float(v[i])) for name, v in judged.items()),
        )
        for i, case in enumerate(deployment.cases)
    )
    return EvalReport(
        bd=deployment.summary(),
        judges=tuple(judges),
        by_style=tuple(by_style),
        cases=rows,
        layout_name=deployment.layout_name,
    )


def _pct(value: float) -> str:
    """A fraction as a percentage with one decimal."""
    return f"{100.0 * value:.1f} %"


def _num(value: float) -> str:
    """A score with two decimals, or "n/a" when missing (NaN)."""
    return "n/a" if math.isnan(value) else f"{value:.2f}"


def _cell(text: str) -> str:
    """Text safe inside a Markdown table cell (see :func:`markdown_text`)."""
    return markdown_text(text)


def _markdown(report: EvalReport, *, worst: int) -> str:
    """Render ``report`` as Markdown (the paper's column only on the paper's maze)."""
    bd, r = report.bd, report.bd.n_rollouts
    paper = is_paper_maze(report.layout_name)
    metrics = [
        (f"median BD error, best of {r}", _pct(bd.median_best), _PAPER["median_best"]),
        (f"mean BD error, best of {r}", _pct(bd.mean_best), ""),
        (f"std BD error, best of {r}", _pct(bd.std_best), ""),
        ("median BD error, all rollouts", _pct(bd.median_all), ""),
        ("mean BD error, all rollouts", _pct(bd.mean_all), _PAPER["mean_all"]),
        ("std BD error, all rollouts", _pct(bd.std_all), _PAPER["std_all"]),
        ("mean std over a case's rollouts", _pct(bd.mean_case_std), ""),
        ("success in one rollout (within 5 % of the diagonal)", _pct(bd.success_one), ""),
        (f"success, best of {r}", _pct(bd.success_best), ""),
    ]
    for j in report.judges:
        metrics.append((f"median judge score ({_cell(j.judge)})", _num(j.median), _PAPER["judge_median"]))
        metrics.append((f"mean judge score ({_cell(j.judge)})", _num(j.mean), ""))
    lines = [
        f"# Evaluation report ({markdown_text(report.layout_name)})",
        "",
        f"{bd.n_cases} test cases x {r} rollouts; BD errors are fractions of the maze diagonal, "
        f"'best of {r}' keeps each case's rollout with the smallest BD error.",
        "",
        "| metric | value | paper |" if paper else "| metric | value |",
        "|---|---|---|" if paper else "|---|---|",
    ]
    lines += [f"| {m} | {v} | {p} |" if paper else f"| {m} | {v} |" for m, v, p in metrics]
    if report.judges:
        lines += ["", "## Judges", "", "| judge | n | median | mean | std | unparsed |", "|---|---|---|---|---|---|"]
        lines += [
            f"| {_cell(j.judge)} | {j.n} | {_num(j.median)} | {_num(j.mean)} | {_num(j.std)} | {j.n_unparsed} |"
            for j in report.judges
        ]
    # a judge column that is n/a for every style says nothing (the judges table gives its unparsed count)
    names = [
        j.judge for j in report.judges if any(not math.isnan(dict(st.judge_medians)[j.judge]) for st in report.by_style)
    ]
    header = "| style | cases | median BD error (best) | mean BD error (best) | mean BD error (all) |"
    header += "".join(f" median score ({_cell(n)}) |" for n in names)
    lines += ["", "## By style", "", header, "|---" * (5 + len(names)) + "|"]
    for s in report.by_style:
        medians = dict(s.judge_medians)
        row = f"| {_cell(s.style)} | {s.n_cases} | {_pct(s.median_best)} | {_pct(s.mean_best)} | {_pct(s.mean_all)} |"
        row += "".join(f" {_num(medians[n])} |" for n in names)
        lines.append(row)
    if worst > 0 and report.cases:
        ranked = sorted(report.cases, key=lambda c: (-c.best_bd_error, c.case_id))[:worst]
        lines += [
            "",
            f"## Worst {len(ranked)} cases (best-of-{r} BD error)",
            "",
            "| case | style | BD error | prompt |",
            "|---|---|---|---|",
        ]
        lines += [
            f"| {_cell(c.case_id)} | {_cell(c.style or '')} | {_pct(c.best_bd_error)} "
            f"| {_cell(readable_prompt(c.prompt, c.target_bd))} |"
            for c in ranked
        ]
    return "\n".join(lines) + "\n"


def _png(fig: Any, path: Path) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    from langqd.evaluate.plots import save_png

    return save_png(fig, path, dpi=120)


def write_report(report: EvalReport, out_dir: str | os.PathLike[str], *, figures: bool = True) -> dict[str, Path]:
    """Write ``report`` into ``out_dir``: ``report.json``, ``report.md`` and, with ``figures``, PNG histograms.

    Figures (``bd_errors.png``, and ``judge_scores.png`` when the report has judges) need
    matplotlib, the ``plot`` extra: with ``figures=True`` and no matplotlib an ImportError
    says to ``pip install 'langqd[plot]'`` or pass ``figures=False``. Every file is written
    atomically. Returns ``{"json": ..., "markdown": ..., "bd_errors": ..., "judge_scores": ...}``
    (the figure keys only when written).
    """
    if not isinstance(report, EvalReport):
        raise InputError(f"write_report needs an EvalReport (from build_report), got {type(report).__name__}")
    directory = Path(out_dir)
    if directory.exists() and not directory.is_dir():
        raise InputError(f"out_dir {directory} is a file; pass a directory to write the report into")
    paths: dict[str, Path] = {}
    if figures:
        from langqd.evaluate import plots
        from langqd.evaluate._plot_parts import _pyplot

        _pyplot()  # raises the install hint before anything is written
    paths["json"] = atomic_write_json(directory / "report.json", report.to_json_dict())
    paths["markdown"] = atomic_write_text(directory / "report.md", report.to_markdown())
    if figures:
        best = np.array([c.best_bd_error for c in report.cases])
        every = np.array([e for c in report.cases for e in c.bd_errors])
        paths["bd_errors"] = _png(plots.plot_bd_errors(best, every), directory / "bd_errors.png")
        if report.judges:
            scores = {j.judge: [dict(c.scores)[j.judge] for c in report.cases] for j in report.judges}
            paths["judge_scores"] = _png(plots.plot_judge_scores(scores), directory / "judge_scores.png")
    return paths
