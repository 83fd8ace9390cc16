"""The judge toolkit: the score scale, the three judges and what they are built from.

* :class:`Judge` (the protocol), :class:`Judgement` (a score on the eleven-value scale
  :data:`SCORES`; a missing score is ``parsed=False``, ``nan``), :func:`is_score`,
  :func:`quantise_score`.
* :func:`check_judge`, the conformance check for a new judge, with its :data:`CHECK_PROMPTS` and
  :func:`example_pair` (an annotated path and its trajectory).
* :class:`EventJudge`: prompt places against the event program; :func:`parse_prompt` reads a
  prompt into a :class:`ParsedPrompt` of :class:`Place` steps, :func:`route_places` the places
  a trajectory visits.
* :class:`PathJudge`: nDTW against a reference trajectory; :func:`path_scores` /
  :class:`PathScores`, :func:`dtw`, :func:`ndtw`, :func:`sdtw`, :func:`cls_score`.
* :class:`LLMJudge`: our SPEC section 7 prompt (:data:`JUDGE_PROMPT_VERSION`,
  :data:`PROMPT_VARIANTS`, :data:`JUDGE_RESPONSE_SCHEMA`); :func:`parse_score` and
  :func:`read_score_value` read the score out of an answer.

:class:`Judge`, :class:`Judgement`, :func:`check_judge` and the three judges are also in
:mod:`langqd.evaluate`.
"""

from langqd.evaluate._checks import CHECK_PROMPTS, check_judge, example_pair
from langqd.evaluate._event_judge import EventJudge, ParsedPrompt, Place, parse_prompt, route_places
from langqd.evaluate._judges import SCORES, Judgement, is_score, quantise_score
from langqd.evaluate._llm_judge import JUDGE_PROMPT_VERSION, JUDGE_RESPONSE_SCHEMA, PROMPT_VARIANTS, LLMJudge
from langqd.evaluate._path_metrics import PathJudge, PathScores, cls_score, dtw, ndtw, path_scores, sdtw
from langqd.evaluate._protocols import Judge
from langqd.evaluate._score_parse import parse_score, read_score_value

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The protocol and the scale
    "Judge",
    "Judgement",
    "SCORES",
    "is_score",
    "quantise_score",
    # Conformance
    "check_judge",
    "CHECK_PROMPTS",
    "example_pair",
    # Event judge
    "EventJudge",
    "ParsedPrompt",
    "Place",
    "parse_prompt",
    "route_places",
    # Path judge
    "PathJudge",
    "PathScores",
    "path_scores",
    "dtw",
    "ndtw",
    "sdtw",
    "cls_score",
    # LLM judge
    "LLMJudge",
    "JUDGE_PROMPT_VERSION",
    "JUDGE_RESPONSE_SCHEMA",
    "PROMPT_VARIANTS",
    "parse_score",
    "read_score_value",
]
