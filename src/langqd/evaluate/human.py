"""Human scoring of trajectory/prompt pairs in a local web page (the judge calibration of SPEC section 7).

Everything for a human study, in one place:

* :class:`ScoringItem`: one pair to score (a prompt and the trajectory that should follow it).
* :class:`ScoringSession`: the items, each rater's seeded order and the append-only scores file
  (a restart on the same file resumes where each rater stopped).
* :func:`serve_scoring` / :class:`ScoringServer`: the page on a loopback address, one item at a
  time, scored 0..10 with a button or a key; every score is fsynced before the page hears back.
* :func:`read_scores` / :class:`HumanScores` / :class:`ScoreRecord` / :data:`HUMAN_SCORES_FORMAT`:
  the scores file read back for the agreement metrics (a later score of the same rater for the
  same item replaces the earlier one).
* :func:`render_trajectory` and :func:`encode_png`: the maze with a path drawn on it, as an
  array and as PNG bytes.

These names moved here from :mod:`langqd.evaluate`, where they still resolve for one release
with a :class:`DeprecationWarning`.
"""

from langqd.envs._render_paths import render_trajectory
from langqd.evaluate._human import HUMAN_SCORES_FORMAT, HumanScores, ScoreRecord, ScoringItem, read_scores
from langqd.evaluate._png import encode_png
from langqd.evaluate._scoring_server import ScoringServer, serve_scoring
from langqd.evaluate._scoring_session import ScoringSession

__all__ = [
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
]
