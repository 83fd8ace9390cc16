"""Choosing a judge: agreement with human scores and the selection criteria f_0..f_5.

* :func:`agreement` -> :class:`AgreementReport`: a judge against human scores (MSE, MAE,
  calibration error, Kendall, Spearman and Pearson correlations, each an :class:`Estimate` with a
  bootstrap interval; the calibration curve as :class:`CalibrationBin` rows); :func:`as_scores`
  turns judgements or numbers into an array of scores.
* :func:`compare_judges` -> :class:`SelectionTable`: several judges ranked by the
  :data:`CRITERIA` (each a :class:`Criterion`).

:func:`agreement` and :func:`compare_judges` are also in :mod:`langqd.evaluate`.

The criteria (SPEC section 7), for judge scores ``S_j`` and human scores ``S_h``:

* ``f_0``: mean squared error ``mean((S_j - S_h)^2)`` (lower is better);
* ``f_1``: mean absolute error ``mean(|S_j - S_h|)`` (lower is better);
* ``f_2``: calibration error ``mean over v of |E[S_h | S_j = v] - v|`` (lower is better);
* ``f_3``: Kendall's tau-b (higher is better);
* ``f_4``: Pearson's r (higher is better);
* ``f_5``: Spearman's rho (higher is better).

Read them together: a judge that always answers the humans' mean score is perfectly
calibrated (``f_2`` near 0) and has no correlation at all (``f_3``..``f_5`` undefined).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Literal

from langqd._core._validate import is_int
from langqd.errors import ConfigError, InputError
from langqd.evaluate._agreement import AgreementReport, CalibrationBin, Estimate, agreement, as_scores

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # One judge against the human scores
    "agreement",
    "AgreementReport",
    "Estimate",
    "CalibrationBin",
    "as_scores",
    # Several judges against the criteria
    "compare_judges",
    "SelectionTable",
    "Criterion",
    "CRITERIA",
]


@dataclass(frozen=True, slots=True)
class Criterion:
    """One selection criterion: its key (``"f_0"``), the :class:`AgreementReport` metric and the better direction."""

    key: str
    metric: str
    label: str
    better: Literal["lower", "higher"]


#: The paper's criteria f_0..f_5, in order.
CRITERIA: tuple[Criterion, ...] = (
    Criterion("f_0", "mse", "MSE", "lower"),
    Criterion("f_1", "mae", "MAE", "lower"),
    Criterion("f_2", "calibration_error", "calibration error", "lower"),
    Criterion("f_3", "kendall_tau_b", "Kendall tau-b", "higher"),
    Criterion("f_4", "pearson", "Pearson r", "higher"),
    Criterion("f_5", "spearman", "Spearman rho", "higher"),
)
_BY_KEY: Mapping[str, Criterion] = MappingProxyType({c.key: c for c in CRITERIA})


def _criterion(criterion: str | int) -> Criterion:
    if is_int(criterion) and 0 <= criterion < len(CRITERIA):
        return CRITERIA[criterion]
    if isinstance(criterion, str):
        key = criterion.strip().lower()
        if re.fullmatch(r"f_?[0-5]", key):
            key = "f_" + key[-1]
        if key in _BY_KEY:
            return _BY_KEY[key]
        for c in CRITERIA:
            if key == c.metric:
                return c
    names = ", ".join(f"{c.key} ({c.metric})" for c in CRITERIA)
    raise ConfigError(f"unknown criterion {criterion!r}; use one of {names}, or 0..5")


@dataclass(frozen=True, slots=True)
class SelectionTable:
    """Agreement of several judges with the same human scores, one :class:`AgreementReport` per judge.

    ``judges`` keeps the input order; ``reports[i]`` belongs to ``judges[i]``.
    """

    judges: tuple[str, ...]
    reports: tuple[AgreementReport, ...]

    def __post_init__(self) -> None:
        if len(self.judges) != len(self.reports):
            raise InputError("a SelectionTable needs one report per judge")

    def report(self, judge: str) -> AgreementReport:
        """The report of ``judge``."""
        try:
            return self.reports[self.judges.index(judge)]
        except ValueError:
            raise InputError(f"no judge named {judge!r}; judges are {list(self.judges)}") from None

    def value(self, judge: str, criterion: str | int) -> Estimate:
        """The estimate of ``criterion`` (``"f_0"``..``"f_5"``, a metric name, or 0..5) for ``judge``."""
        return self.report(judge).metric(_criterion(criterion).metric)

    def ranking(self, criterion: str | int) -> tuple[str, ...]:
        """The judges with a value for ``criterion``, best first (ties keep the input order)."""
        c = _criterion(criterion)
        scored = [(name, r.metric(c.metric).value) for name, r in zip(self.judges, self.reports, strict=True)]
        valued = [(name, v) for name, v in scored if v is not None]
        sign = 1.0 if c.better == "lower" else -1.0
        return tuple(name for name, v in sorted(valued, key=lambda item: sign * item[1]))

    def best(self, criterion: str | int) -> str:
        """The best judge on ``criterion``; :class:`~langqd.errors.InputError` when no judge has a value for it."""
        ranked = self.ranking(criterion)
        if not ranked:
            c = _criterion(criterion)
            reasons = {r.metric(c.metric).reason for r in self.reports}
            raise InputError(f"no judge has a value for {c.key} ({c.metric}): {'; '.join(sorted(map(str, reasons)))}")
        return ranked[0]

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary: the criteria and every judge's report."""
        return {
            "criteria": {c.key: {"metric": c.metric, "better": c.better} for c in CRITERIA},
            "judges": {name: r.to_json() for name, r in zip(self.judges, self.reports, strict=True)},
        }

    def to_markdown(self, *, digits: int = 3, intervals: bool = True) -> str:
        """A Markdown table, one row per judge and one column per criterion; the best value of each column in bold."""
        head = ["judge", "n", "missing"] + [
            f"{c.key} {c.label} ({'↓' if c.better == 'lower' else '↑'})" for c in CRITERIA
        ]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        best = {}
        for c in CRITERIA:
            ranked = self.ranking(c.key)
            best[c.key] = ranked[0] if ranked else None
        for name, report in zip(self.judges, self.reports, strict=True):
            cells = [name, str(report.n), str(report.n_missing)]
            for c in CRITERIA:
                est = report.metric(c.metric)
                if est.value is None:
                    cells.append("n/a")
                    continue
                text = f"{est.value:.{digits}f}"
                if best[c.key] == name:
                    text = f"**{text}**"
                if intervals and est.ci_low is not None and est.ci_high is not None:
                    text += f" [{est.ci_low:.{digits}f}, {est.ci_high:.{digits}f}]"
                cells.append(text)
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_markdown()


def compare_judges(
    judges_scores: Mapping[str, Sequence[Any]],
    human_scores: Sequence[Any],
    *,
    n_boot: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> SelectionTable:
    """:func:`~langqd.evaluate.agreement` of every judge's scores with ``human_scores``, as a :class:`SelectionTable`.

    ``judges_scores`` maps a judge name to its scores (numbers, ``None``/NaN, or
    Judgements), paired with ``human_scores``; each judge gets the same ``seed``.
    """
    if not isinstance(judges_scores, Mapping) or not judges_scores:
        raise InputError("judges_scores must be a non-empty mapping of judge name -> scores")
    names = tuple(judges_scores)
    for name in names:
        if not isinstance(name, str) or not name:
            raise InputError(f"judge names must be non-empty strings, got {name!r}")
    reports = tuple(
        agreement(judges_scores[name], human_scores, n_boot=n_boot, seed=seed, confidence=confidence) for name in names
    )
    return SelectionTable(names, reports)
