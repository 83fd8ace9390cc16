"""Reading ``score==<value>`` out of LLM answers: the rules of langqd.evaluate._score_parse."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.evaluate.judges import SCORES, is_score, parse_score, quantise_score, read_score_value


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("score==0.7", 0.7),
        ("The robot reached the sofa.\nscore==0.7", 0.7),
        ("SCORE == 0.7", 0.7),
        ("Score==0.7.", 0.7),
        ("score==0.7!", 0.7),
        ("score==.7", 0.7),
        ("score==1", 1.0),
        ("score==1.0", 1.0),
        ("score==0", 0.0),
        ("score==7", 0.7),  # (1, 10]: tenths
        ("score==10", 1.0),
        ("score==7.5", 0.8),  # 0.75 rounds up
        ("score==7/10", 0.7),
        ("score==70%", 0.7),
        ("score==0.7/1", 0.7),
        ("score==70/100", 0.7),
        ("score==0.74", 0.7),
        ("score==0.75", 0.8),
        ("score==0.25", 0.3),
        ("score = 0.4", 0.4),
        ("Score: 0.4", 0.4),
        ('{"reasoning": "fine", "score": 0.9}', 0.9),
        ("**Score==0.6**", 0.6),
        ("final_score==0.2", 0.2),
        ("score==<0.6>", 0.6),
        ("score==[0.6]", 0.6),
        ("score==1e-1", 0.1),
        ("score==<float>\n...\nscore==0.3", 0.3),  # a restated format is not an occurrence
        ("score==0.2 at first, but on reflection score==0.9", 0.9),  # the last occurrence wins
    ],
)
def test_examples(text: str, expected: float) -> None:
    assert parse_score(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "",
        "no score here",
        "score==<float>",
        "score==",
        "score==high",
        "score==-0.1",
        "score==11",
        "score==150%",
        "score==12/10",
        "the score of 7 is fine",  # no separator
        "score==0.4 ... score==42",  # the last one is out of range: no score, not the 0.4
        "underscore==0.5 is not a score",
    ],
)
def test_no_score(text: str) -> None:
    assert parse_score(text) is None


def test_quantise_and_is_score() -> None:
    assert SCORES == (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    assert quantise_score(0.75) == 0.8 and quantise_score(0.749) == 0.7 and quantise_score(0.65) == 0.7
    assert quantise_score(-3) == 0.0 and quantise_score(1.7) == 1.0 and math.isnan(quantise_score(math.nan))
    assert all(is_score(s) for s in SCORES)
    assert not is_score(0.05) and not is_score(math.nan) and not is_score(True) and not is_score("0.5")


def test_read_score_value() -> None:
    assert read_score_value(0.7) == 0.7 and read_score_value(7) == 0.7 and read_score_value("0.7") == 0.7
    assert (
        read_score_value("7/10") == 0.7 and read_score_value("score==0.4") == 0.4 and read_score_value(" 0.5. ") == 0.5
    )
    for bad in (True, None, "high", -1, 11, [0.5], math.nan, math.inf):
        assert read_score_value(bad) is None


words = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=60).filter(
    lambda t: "score" not in t.lower()
)
tenths = st.integers(min_value=0, max_value=10)


@settings(max_examples=150, deadline=None)
@given(before=words, after=st.sampled_from(["", ".", "!", " ", "\n", ".\n", ")", " Thanks."]), k=tenths)
def test_decimal_scores_round_trip(before: str, after: str, k: int) -> None:
    value = SCORES[k]
    assert parse_score(f"{before}\nscore=={value}{after}") == value
    assert parse_score(f"{before}\nScore == {value:.1f}{after}") == value


@settings(max_examples=150, deadline=None)
@given(k=st.integers(min_value=2, max_value=10), sep=st.sampled_from(["==", "=", ":", " == "]))
def test_integers_above_one_are_tenths(k: int, sep: str) -> None:
    assert parse_score(f"score{sep}{k}") == SCORES[k]


@settings(max_examples=150, deadline=None)
@given(first=tenths, last=tenths, middle=words)
def test_last_occurrence_wins(first: int, last: int, middle: str) -> None:
    assert parse_score(f"score=={SCORES[first]} {middle} score=={SCORES[last]}") == SCORES[last]


@settings(max_examples=200, deadline=None)
@given(text=st.text(max_size=80))
def test_any_text_gives_a_scale_value_or_none(text: str) -> None:
    result = parse_score(text)
    assert result is None or result in SCORES


@settings(max_examples=150, deadline=None)
@given(value=st.floats(min_value=0.0, max_value=1.0, allow_nan=False))
def test_floats_in_unit_interval_round_to_nearest(value: float) -> None:
    result = parse_score(f"score=={value!r}")
    assert result is not None
    if "e" not in repr(value):
        assert abs(result - value) <= 0.05 + 1e-9
