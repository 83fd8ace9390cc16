"""Annotation records read back from a file: every error names the file, the line and the field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from langqd.annotate import AnnotatedPoint, Annotation
from langqd.errors import FormatError
from langqd.pipeline import read_annotations


def _row(index: int) -> dict[str, object]:
    return Annotation(index, (AnnotatedPoint(0, (1.0, 2.0), ("north of sofa",), "red"),)).to_dict()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"points": "[]"}, r"'points' must be a list of point objects, got str"),
        ({"points": 7}, r"'points' must be a list of point objects, got int"),
        ({"trajectory_index": "1"}, r"'trajectory_index' must be an integer >= 0, got '1'"),
        (
            {"points": [{"timestep": "0", "pos": [1.0, 2.0], "semantics": [], "colors": "red"}]},
            r"point 0: 'timestep' must be an integer >= 0, got '0'",
        ),
    ],
)
def test_a_row_with_a_wrong_field_type_names_the_file_line_and_field(
    tmp_path: Path, change: dict[str, object], message: str
) -> None:
    path = tmp_path / "annotations.jsonl"
    bad = {**_row(1), **change}
    path.write_text("".join(json.dumps(r) + "\n" for r in (_row(0), bad, _row(2))), encoding="utf-8")
    with pytest.raises(FormatError, match=rf"^annotations file {path}, line 2: {message}") as info:
        read_annotations(path)
    assert "not valid JSON" not in str(info.value) and "to_json_str" not in str(info.value)


def test_good_rows_read_back(tmp_path: Path) -> None:
    path = tmp_path / "annotations.jsonl"
    path.write_text(json.dumps(_row(0)) + "\n\n" + json.dumps(_row(3)) + "\n", encoding="utf-8")
    assert [a.trajectory_index for a in read_annotations(path)] == [0, 3]
