"""Choosing a judge: agreement with human scores and the selection criteria f_0..f_5.

* :func:`agreement` -> :class:`AgreementReport`: a judge against human scores (MSE, MAE,
  calibration error, Kendall, Spearman and Pearson correlations, each an :class:`Estimate` with a
  bootstrap interval; the calibration curve as :class:`CalibrationBin` rows); :func:`as_scores`
  turns judgements or numbers into an array of scores.
* :func:`compare_judges` -> :class:`SelectionTable`: several judges ranked by the
  :data:`CRITERIA` (each a :class:`Criterion`).

:func:`agreement` and :func:`compare_judges` are also in :mod:`langqd.evaluate`.
"""

from langqd.evaluate._agreement import AgreementReport, CalibrationBin, Estimate, agreement, as_scores
from langqd.evaluate._selection import CRITERIA, Criterion, SelectionTable, compare_judges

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
