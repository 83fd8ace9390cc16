"""The evaluation report and its records.

* :func:`build_report` -> :class:`EvalReport`, :func:`write_report`: the headline tables as
  JSON (format :data:`REPORT_FORMAT`) and Markdown.
* :class:`CaseRow` (one test case), :class:`JudgeSummary` (one judge's scores),
  :class:`StyleSummary` (one prompt style): the rows and summaries of a report.
* :data:`SUCCESS_RADIUS`: a rollout "reaches" its target when it ends within this fraction of
  the maze diagonal (the success rates of :class:`~langqd.evaluate.BDErrorSummary`).

:class:`EvalReport`, :func:`build_report` and :func:`write_report` are also in
:mod:`langqd.evaluate`.
"""

from langqd.evaluate._deploy import SUCCESS_RADIUS
from langqd.evaluate._report import (
    REPORT_FORMAT,
    CaseRow,
    EvalReport,
    JudgeSummary,
    StyleSummary,
    build_report,
    write_report,
)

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
