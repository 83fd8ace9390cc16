"""Evaluation of generative policies (stage 6): test cases, deployment, BD error, judges and reports.

* :class:`EvalCase`, :func:`cases_from_split`, :func:`load_cases`, :func:`save_cases`: test sets
  of (prompt, target BD) pairs, from held-out repertoire rows or JSON Lines files.
* :func:`bd_error`: distance to the target as a fraction of the maze diagonal.
* :class:`GenerativePolicy`, :func:`deploy`, :class:`Deployment`, :class:`RolloutResult`,
  :class:`BDErrorSummary`: every case x rollout in one batched simulator, best of n kept;
  :class:`RetrievalPolicy`, :class:`RandomElitePolicy` and :class:`RandomMLPPolicy` are prompt-blind
  baselines.
* :func:`build_report`, :func:`write_report`, :class:`EvalReport` (:class:`JudgeSummary`,
  :class:`StyleSummary`, :class:`CaseRow`): headline tables as JSON and Markdown.
* :class:`ScoringSession`, :func:`serve_scoring`, :func:`read_scores`, :class:`HumanScores`: human
  0..10 scores of trajectory/prompt pairs in a local web page, for judge calibration;
  :func:`render_trajectory` and :func:`encode_png` draw a path on the maze as PNG (all of them
  also in :mod:`langqd.evaluate.human`).
* Judges: the :class:`Judge` protocol, :class:`Judgement` records on the eleven-value scale
  :data:`SCORES` (a missing score is ``parsed=False``, ``nan``) and :func:`check_judge`;
  :class:`EventJudge` (prompt places against the event program, :func:`parse_prompt`),
  :class:`PathJudge` (nDTW against a reference; :func:`dtw`, :func:`ndtw`, :func:`sdtw`,
  :func:`cls_score`) and :class:`LLMJudge` (our SPEC section 7 prompt; :func:`parse_score`).
* :func:`agreement` (:class:`AgreementReport`) and :func:`compare_judges`
  (:class:`SelectionTable`, criteria f_0..f_5): judges against human scores, with bootstrap
  intervals.
* :mod:`langqd.evaluate.plots` (extra ``plot``): score and BD-error histograms, judge
  calibration and trajectory galleries.

This stage evaluates *any* policy with ``condition(prompts, target_bds)``: it never imports
``langqd.model``.
"""

from langqd.evaluate._agreement import AgreementReport, CalibrationBin, Estimate, agreement, as_scores
from langqd.evaluate._bd_error import bd_error
from langqd.evaluate._cases import EvalCase, cases_from_split, load_cases, save_cases
from langqd.evaluate._checks import CHECK_PROMPTS, check_judge, example_pair
from langqd.evaluate._deploy import (
    SUCCESS_RADIUS,
    BDErrorSummary,
    Deployment,
    GenerativePolicy,
    RandomElitePolicy,
    RandomMLPPolicy,
    RetrievalPolicy,
    RolloutResult,
    deploy,
)
from langqd.evaluate._event_judge import EventJudge, ParsedPrompt, Place, parse_prompt, route_places
from langqd.evaluate._judges import SCORES, Judge, Judgement, is_score, quantise_score
from langqd.evaluate._llm_judge import JUDGE_PROMPT_VERSION, JUDGE_RESPONSE_SCHEMA, PROMPT_VARIANTS, LLMJudge
from langqd.evaluate._path_metrics import PathJudge, PathScores, cls_score, dtw, ndtw, path_scores, sdtw
from langqd.evaluate._report import (
    REPORT_FORMAT,
    CaseRow,
    EvalReport,
    JudgeSummary,
    StyleSummary,
    build_report,
    write_report,
)
from langqd.evaluate._score_parse import parse_score, read_score_value
from langqd.evaluate._selection import CRITERIA, Criterion, SelectionTable, compare_judges
from langqd.evaluate.human import (
    HUMAN_SCORES_FORMAT,
    HumanScores,
    ScoreRecord,
    ScoringItem,
    ScoringServer,
    ScoringSession,
    encode_png,
    read_scores,
    render_trajectory,
    serve_scoring,
)

__all__ = [
    "CHECK_PROMPTS",
    "CRITERIA",
    "HUMAN_SCORES_FORMAT",
    "JUDGE_PROMPT_VERSION",
    "JUDGE_RESPONSE_SCHEMA",
    "PROMPT_VARIANTS",
    "REPORT_FORMAT",
    "SCORES",
    "SUCCESS_RADIUS",
    "AgreementReport",
    "BDErrorSummary",
    "CalibrationBin",
    "CaseRow",
    "Criterion",
    "Deployment",
    "Estimate",
    "EvalCase",
    "EvalReport",
    "EventJudge",
    "GenerativePolicy",
    "HumanScores",
    "Judge",
    "JudgeSummary",
    "Judgement",
    "LLMJudge",
    "ParsedPrompt",
    "PathJudge",
    "PathScores",
    "Place",
    "RandomElitePolicy",
    "RandomMLPPolicy",
    "RetrievalPolicy",
    "RolloutResult",
    "ScoreRecord",
    "ScoringItem",
    "ScoringServer",
    "ScoringSession",
    "SelectionTable",
    "StyleSummary",
    "agreement",
    "as_scores",
    "bd_error",
    "build_report",
    "cases_from_split",
    "check_judge",
    "cls_score",
    "compare_judges",
    "deploy",
    "dtw",
    "encode_png",
    "example_pair",
    "is_score",
    "load_cases",
    "ndtw",
    "parse_prompt",
    "parse_score",
    "path_scores",
    "quantise_score",
    "read_score_value",
    "read_scores",
    "render_trajectory",
    "route_places",
    "save_cases",
    "sdtw",
    "serve_scoring",
    "write_report",
]
