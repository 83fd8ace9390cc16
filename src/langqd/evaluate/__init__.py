"""Evaluation of generative policies (stage 6): test cases, deployment, BD error, judges and reports.

The names here are what an evaluation script writes; the building blocks behind them live in
public submodules:

* :mod:`langqd.evaluate.judges`: the judge toolkit (the score scale :data:`~langqd.evaluate.judges.SCORES`,
  :func:`~langqd.evaluate.judges.example_pair`, the event-program parser, the path metrics
  ``dtw`` / ``ndtw`` / ``sdtw`` / ``cls_score``, the LLM judge's prompt variants and score parser).
* :mod:`langqd.evaluate.selection`: the records of :func:`agreement` and :func:`compare_judges`
  (:class:`~langqd.evaluate.selection.AgreementReport`, criteria f_0..f_5).
* :mod:`langqd.evaluate.report`: the report's row and summary records and its constants.
* :mod:`langqd.evaluate.human`: the human study (a scoring page on a loopback address, the
  scores file read back, PNG rendering of a path on the maze).
* :mod:`langqd.evaluate.plots` (extra ``plot``): score and BD-error histograms, judge
  calibration and trajectory galleries.

This stage evaluates *any* policy with ``condition(prompts, target_bds)`` (the
:class:`GenerativePolicy` protocol; :func:`check_generative_policy` tests one): it never imports
``langqd.model``. Names that moved to a submodule still resolve here for one release, with a
:class:`DeprecationWarning`.
"""

import typing as _typing

from langqd._core._deprecation import moved_attribute as _moved_attribute
from langqd.evaluate._agreement import agreement
from langqd.evaluate._baselines import RandomElitePolicy, RandomMLPPolicy, RetrievalPolicy
from langqd.evaluate._bd_error import bd_error
from langqd.evaluate._cases import EvalCase, cases_from_split, load_cases, save_cases
from langqd.evaluate._checks import check_generative_policy
from langqd.evaluate._deploy import deploy
from langqd.evaluate._deployment import BDErrorSummary, Deployment, RolloutResult
from langqd.evaluate._event_judge import EventJudge
from langqd.evaluate._judgement import Judgement
from langqd.evaluate._llm_judge import LLMJudge
from langqd.evaluate._path_metrics import PathJudge
from langqd.evaluate._protocols import GenerativePolicy, Judge
from langqd.evaluate.judges import check_judge
from langqd.evaluate.report import EvalReport, build_report, write_report
from langqd.evaluate.selection import compare_judges

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # Test cases: (prompt, target BD) pairs from held-out repertoire rows or JSON Lines files
    "EvalCase",
    "cases_from_split",
    "load_cases",
    "save_cases",
    # Deployment: every case x rollout in one batched simulator, best of n kept; BD error is the
    # distance to the target as a fraction of the maze diagonal
    "GenerativePolicy",
    "deploy",
    "Deployment",
    "RolloutResult",
    "BDErrorSummary",
    "bd_error",
    # Prompt-blind baselines: policies to compare against
    "RetrievalPolicy",
    "RandomElitePolicy",
    "RandomMLPPolicy",
    # Judges: the protocol and its record, the conformance check and the three judges
    "Judge",
    "Judgement",
    "check_generative_policy",
    "check_judge",
    "EventJudge",
    "PathJudge",
    "LLMJudge",
    # Judge selection: judges against human scores, with bootstrap intervals
    "agreement",
    "compare_judges",
    # Reports: headline tables as JSON and Markdown
    "EvalReport",
    "build_report",
    "write_report",
]

#: Names that moved to a submodule in 0.1, by their new home: still importable from here, with a
#: DeprecationWarning, until the next release.
_MOVED: dict[str, str] = {
    **dict.fromkeys(
        (
            "SCORES",
            "is_score",
            "quantise_score",
            "CHECK_PROMPTS",
            "example_pair",
            "ParsedPrompt",
            "Place",
            "parse_prompt",
            "route_places",
            "JUDGE_PROMPT_VERSION",
            "JUDGE_RESPONSE_SCHEMA",
            "PROMPT_VARIANTS",
            "parse_score",
            "read_score_value",
            "PathScores",
            "path_scores",
            "dtw",
            "ndtw",
            "sdtw",
            "cls_score",
        ),
        "langqd.evaluate.judges",
    ),
    **dict.fromkeys(
        ("AgreementReport", "CalibrationBin", "Estimate", "as_scores", "SelectionTable", "Criterion", "CRITERIA"),
        "langqd.evaluate.selection",
    ),
    **dict.fromkeys(
        ("REPORT_FORMAT", "SUCCESS_RADIUS", "CaseRow", "JudgeSummary", "StyleSummary"),
        "langqd.evaluate.report",
    ),
    **dict.fromkeys(
        (
            "HUMAN_SCORES_FORMAT",
            "HumanScores",
            "ScoreRecord",
            "ScoringItem",
            "ScoringServer",
            "ScoringSession",
            "encode_png",
            "read_scores",
            "render_trajectory",
            "serve_scoring",
        ),
        "langqd.evaluate.human",
    ),
}


if not _typing.TYPE_CHECKING:  # type checkers see only the new homes

    def __getattr__(name: str) -> object:
        """Resolve a name that moved to a submodule, with a :class:`DeprecationWarning` (one release)."""
        return _moved_attribute(__name__, name, _MOVED)
