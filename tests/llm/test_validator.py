"""The validator: digits, coordinates, data references, timesteps and hallucinated places (hypothesis)."""

from __future__ import annotations

import functools
import json
import pickle

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from langqd.annotate import AnnotatedPoint, Annotation
from langqd.envs import SemanticObject, paper_layout
from langqd.errors import InputError
from langqd.llm import Validator
from langqd.llm.validation import HallucinationReport, ValidationIssue
from langqd.llm.validation import _result_from_issues as result_from_issues
from langqd.llm.validation import _summarise as summarise

LAYOUT = paper_layout()
NAMES = [o.name for o in LAYOUT.objects]
COLORS = list(LAYOUT.tiles.palette)


@functools.cache
def validator() -> Validator:
    return Validator(LAYOUT)


def _annotation(objects: list[str], colors: list[str]) -> Annotation:
    colors = colors or ["pink"]
    points = []
    for k, color in enumerate(colors):
        semantics = tuple(f"north of {o}" for o in objects) if k == 0 else ()
        points.append(AnnotatedPoint(40 * k, (20.0, 50.0), semantics, color))
    return Annotation(0, tuple(points))


words = st.sampled_from(["the", "robot", "goes", "past", "then", "and", "stops", "near", "north", "of", "a", "quickly"])
plain_text = st.lists(words, min_size=1, max_size=12).map(" ".join)


@settings(max_examples=60, deadline=None)
@given(text=plain_text, digit=st.integers(0, 9), at=st.integers(0, 100))
def test_any_digit_is_flagged(text: str, digit: int, at: int) -> None:
    at = at % (len(text) + 1)
    bad = text[:at] + str(digit) + text[at:]
    result = validator().validate(bad, _annotation([], ["pink"]))
    assert "digits" in result.issues and not result.valid


@settings(max_examples=60, deadline=None)
@given(text=plain_text)
def test_plain_text_without_places_is_valid(text: str) -> None:
    result = validator().validate(text, _annotation([], ["pink"]))
    assert result.valid and result.issues == ()


@settings(max_examples=80, deadline=None)
@given(
    present=st.lists(st.sampled_from(NAMES), unique=True, max_size=4),
    mentioned=st.lists(st.sampled_from(NAMES), min_size=1, max_size=4),
    colors=st.lists(st.sampled_from(COLORS), min_size=1, max_size=3),
    said_colors=st.lists(st.sampled_from(COLORS), max_size=3),
)
def test_hallucinations_are_exactly_the_places_the_annotation_lacks(
    present: list[str], mentioned: list[str], colors: list[str], said_colors: list[str]
) -> None:
    text = "The robot passes " + ", then ".join(f"the {m}" for m in mentioned)
    text += "".join(f" and crosses the {c} tile" for c in said_colors) + "."
    result = validator().validate(text, _annotation(present, colors))
    # "cabinet" alone is never produced here: every name is unambiguous
    expected_objects = list(dict.fromkeys(m for m in mentioned if m not in present))
    expected_colors = list(dict.fromkeys(c for c in said_colors if c not in colors))
    assert list(result.hallucinated_objects) == expected_objects
    assert list(result.hallucinated_colors) == expected_colors
    assert list(result.objects) == mentioned
    assert list(result.colors) == said_colors
    assert result.valid == (not expected_objects and not expected_colors)


@settings(max_examples=60, deadline=None)
@given(order=st.permutations(NAMES))
def test_mentions_come_in_text_order(order: list[str]) -> None:
    text = " then ".join(f"the {name}" for name in order)
    assert [m.name for m in validator().mentions(text)] == order


@given(obj=st.sampled_from([o for o in LAYOUT.objects if o.aliases]), k=st.integers(0, 3))
def test_aliases_denote_their_object(obj: SemanticObject, k: int) -> None:
    alias = obj.aliases[k % len(obj.aliases)]
    mentions = validator().mentions(f"Go to the {alias}.")
    assert len(mentions) == 1 and obj.name in mentions[0].candidates


def test_longest_match_and_ambiguous_aliases() -> None:
    v = validator()
    # "file cabinet" is one object, never "cabinet" (the wood cabinet's alias) plus a stray word
    assert [m.name for m in v.mentions("past the file cabinet")] == ["file cabinet"]
    only_file = _annotation(["file cabinet"], ["orange"])
    assert v.validate("Stop by the cabinet.", only_file).valid  # ambiguous: may mean the file cabinet
    assert not v.validate("Stop by the cupboard.", only_file).valid  # the wood cabinet, absent
    assert v.validate("Stop by the filing cabinet.", only_file).valid
    assert v.validate("Pass the chairs.", _annotation(["chair"], ["gray"])).valid  # plural
    assert not v.validate("Pass the fancy chair.", _annotation([], ["gray"])).valid
    assert v.validate("Pass the fancy stuff.", _annotation([], ["gray"])).valid  # "fan" inside "fancy"
    assert v.validate("Cross the grey tile.", _annotation([], ["gray"])).valid  # spelling variant
    assert "hallucinated_color:gray" in v.validate("Cross the grey tile.", _annotation([], ["red"])).issues


@pytest.mark.parametrize(
    ("text", "issue"),
    [
        ("According to the dictionary, the robot goes north.", "data_reference"),
        ("The semantics key says it is near the fridge.", "data_reference"),
        ("Based on the JSON data, it moves.", "data_reference"),
        ("The data structure shows a move to the east.", "data_reference"),
        ("At timestep forty the robot turns.", "timestep"),
        ("At timestep forty the robot turns.", "number_word"),
        ("The robot moves to x = twenty.", "coordinates"),
        ("It reaches the coordinates of the fridge.", "coordinates"),
        ("It goes to (12.5, 40).", "coordinates"),
        ("It goes to (12.5, 40).", "digits"),
        ("   ", "empty"),
    ],
)
def test_forbidden_content_is_flagged(text: str, issue: str) -> None:
    result = validator().validate(text, _annotation(["fridge"], ["pink"]))
    assert issue in result.issues and not result.valid


def test_report_counts_rates_and_issue_kinds() -> None:
    v = validator()
    ann = _annotation(["fridge"], ["pink"])
    items = [
        ("The robot stays by the fridge.", ann),
        ("The robot goes to the bed.", ann),
        ("The robot crosses the green tile at timestep forty.", ann),
        ("It passes the sofa on the blue tile.", ann),
    ]
    report = v.report(items)
    assert isinstance(report, HallucinationReport)
    assert (report.n, report.n_valid) == (4, 1)
    assert report.hallucination_rate == pytest.approx(3 / 4)
    assert report.object_hallucination_rate == pytest.approx(2 / 4)
    assert report.color_hallucination_rate == pytest.approx(2 / 4)
    counts = dict(report.issue_counts)
    assert counts == {"hallucinated_color": 2, "hallucinated_object": 2, "number_word": 1, "timestep": 1}
    assert report.to_json()["invalid_rate"] == pytest.approx(0.75)
    assert "hallucinations: 75.0%" in str(report)
    empty = summarise([])
    assert empty.n == 0 and empty.hallucination_rate == 0.0 and empty.invalid_rate == 0.0


@settings(max_examples=30, deadline=None)
@given(text=st.text(max_size=80))
def test_never_crashes_and_issues_match_validity(text: str) -> None:
    assume("\x00" not in text)
    result = validator().validate(text, _annotation(["fridge"], ["pink"]))
    assert result.valid == (result.issues == ())


@settings(max_examples=300, deadline=None)
@given(
    text=st.lists(
        st.sampled_from(
            [
                "the",
                "x",
                "=",
                "y",
                ":",
                "co-ordinates",
                "(",
                "[",
                "1",
                ".",
                ",",
                "dictionary",
                "data",
                "structure",
                "json",
                "keys",
                "semantics",
                "annotation",
                "time",
                "step",
                "-",
                "timestep",
                "at",
                "forty",
                "robot",
                "colors",
                "field",
                "value",
                "list",
                "given",
                "number",
                "and",
                "pos",
                "set",
            ]
        ),
        max_size=10,
    ).map(" ".join)
    | st.text(alphabet="xy=:(,[ 1.-abcdefghijklmnopqrstuvwxyz", max_size=30)
)
def test_the_fast_path_never_hides_an_issue(text: str) -> None:
    from langqd.llm.validation import _CHECKS, _check_issues

    assert _check_issues(text) == [name for name, pattern in _CHECKS if pattern.search(text)]


def test_issues_are_typed_records_that_read_as_their_old_strings() -> None:
    text = "At timestep forty the robot reaches the sofa."
    result = Validator(paper_layout()).validate(text, _annotation([], ["red"]))
    sofa = next(i for i in result.issues if i.kind == "hallucinated_object")
    assert isinstance(sofa, ValidationIssue) and sofa.detail == "sofa" and sofa == "hallucinated_object:sofa"
    assert ValidationIssue("digits") == "digits" and ValidationIssue("digits").detail == ""
    assert json.loads(json.dumps(list(result.issues))) == [str(i) for i in result.issues]
    assert pickle.loads(pickle.dumps(sofa)) == sofa and pickle.loads(pickle.dumps(sofa)).kind == "hallucinated_object"
    assert ValidationIssue.parse("hallucinated_color:red").detail == "red"
    rebuilt = result_from_issues(list(map(str, result.issues)))
    assert rebuilt.issues == result.issues and rebuilt.hallucinated_objects == ("sofa",)
    with pytest.raises(InputError):
        ValidationIssue("a:b")
