"""Tests of EvalCase, cases_from_split and the JSONL test-set files."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from langqd.envs import MazeConfig, generate_maze
from langqd.errors import FormatError, InputError
from langqd.evaluate import EvalCase, cases_from_split, load_cases, save_cases
from langqd.llm import Description
from langqd.qd import Repertoire, evaluate_genomes, genome_size, uniform_genomes


@dataclass(frozen=True)
class Desc:
    trajectory_index: int
    text: str
    style: str = "request"


@pytest.fixture(scope="module")
def repertoire() -> Repertoire:
    genomes = uniform_genomes(6, genome_size(), rng=3)
    rollouts = evaluate_genomes(genomes, config=MazeConfig(episode_steps=20, backend="numpy"))
    return Repertoire.from_rollouts(genomes, rollouts, generation=0, novelty=0.0, algorithm="random")


def test_eval_case_is_frozen_and_validated() -> None:
    case = EvalCase("go to the fridge", [100.0, 200.0], "c1", style="request")
    assert case.target_bd.dtype == np.float64 and not case.target_bd.flags.writeable
    assert case.reference is None
    assert "c1" in repr(case)
    with pytest.raises(AttributeError):
        case.prompt = "x"  # type: ignore[misc]
    with pytest.raises(InputError, match="non-empty"):
        EvalCase("  ", [1.0, 2.0], "c")
    with pytest.raises(InputError, match="case_id"):
        EvalCase("go", [1.0, 2.0], "")
    with pytest.raises(InputError, match="two finite numbers"):
        EvalCase("go", [1.0, np.nan], "c")
    with pytest.raises(InputError, match="two finite numbers"):
        EvalCase("go", [1.0, 2.0, 3.0], "c")
    with pytest.raises(InputError, match="Trajectory"):
        EvalCase("go", [1.0, 2.0], "c", reference="not a trajectory")  # type: ignore[arg-type]


def test_cases_from_split(repertoire: Repertoire) -> None:
    descriptions = [
        Description(1, "request", "Go north.", "offline", "m", "h", 0),
        Desc(3, "Walk east.", "narrative"),
        Desc(3, "Head east.", "instruction"),
        Desc(4, "Unused."),
    ]
    cases = cases_from_split(repertoire, descriptions, np.array([3, 1, 5]))
    assert [c.case_id for c in cases] == ["3", "3:1", "1"]  # row 5 has no description: skipped
    assert [c.prompt for c in cases] == ["Walk east.", "Head east.", "Go north."]
    assert [c.style for c in cases] == ["narrative", "instruction", "request"]
    for case, row in zip(cases, [3, 3, 1], strict=True):
        np.testing.assert_array_equal(case.target_bd, repertoire.poses[row, -1, :2])
        assert case.reference is not None
        np.testing.assert_array_equal(case.reference.poses, repertoire.poses[row])
    with pytest.raises(InputError, match="row 5 has no description"):
        cases_from_split(repertoire, descriptions, [5], missing="error")
    with pytest.raises(InputError, match="none of the rows"):
        cases_from_split(repertoire, descriptions, [5])
    with pytest.raises(InputError, match="rows must lie"):
        cases_from_split(repertoire, descriptions, [6])
    with pytest.raises(InputError, match="empty"):
        cases_from_split(repertoire, descriptions, [])
    with pytest.raises(InputError, match="missing"):
        cases_from_split(repertoire, descriptions, [1], missing="drop")


def test_jsonl_round_trip_drops_references(tmp_path: Path, repertoire: Repertoire) -> None:
    cases = cases_from_split(repertoire, [Desc(0, "Go to the sofa."), Desc(2, "Visit the bed.", "narrative")], [0, 2])
    extra = EvalCase("Ünïcode prompt", [12.5, 300.0], "hand-made", style=None)
    path = save_cases((*cases, extra), tmp_path / "sub" / "cases.jsonl")
    lines = path.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 3 and set(json.loads(lines[0])) == {"case_id", "prompt", "target_bd", "style"}
    loaded = load_cases(path)
    assert [c.case_id for c in loaded] == ["0", "2", "hand-made"]
    for a, b in zip((*cases, extra), loaded, strict=True):
        assert (a.prompt, a.style) == (b.prompt, b.style)
        np.testing.assert_array_equal(a.target_bd, b.target_bd)
        assert b.reference is None


def _write(tmp_path: Path, *lines: str) -> Path:
    path = tmp_path / "cases.jsonl"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_load_fills_ids_and_skips_blank_lines(tmp_path: Path) -> None:
    path = _write(tmp_path, '{"prompt": "a", "target_bd": [1, 2]}', "", '{"prompt": "b", "target_bd": [3.5, 4]}')
    cases = load_cases(path)
    assert [c.case_id for c in cases] == ["1", "3"]
    assert cases[1].style is None


@pytest.mark.parametrize(
    ("line", "match"),
    [
        ('{"prompt": "a", "target_bd": [1, 2]', r"cases.jsonl:2: not valid JSON"),
        ('["prompt"]', r":2: expected a JSON object"),
        ('{"target_bd": [1, 2]}', r":2: missing field\(s\) \['prompt'\]"),
        ('{"prompt": "", "target_bd": [1, 2]}', r":2: .*non-empty"),
        ('{"prompt": "a", "target_bd": [1]}', r":2: target_bd must be null or a list of two finite numbers"),
        ('{"prompt": "a", "target_bd": [1, true]}', r":2: target_bd"),
        ('{"prompt": "a", "target_bd": [1, 2], "colour": "red"}', r":2: unknown field\(s\) \['colour'\]"),
        ('{"prompt": "a", "target_bd": [700, 2]}', r":2: .*outside the world"),
        ('{"prompt": "a", "target_bd": [1, 2], "case_id": "x"}', r":2: case_id 'x' was already used on line 1"),
        ('{"prompt": "a", "target_bd": [1, 2], "style": 3}', r":2: style must be a string"),
    ],
)
def test_load_errors_name_the_line(tmp_path: Path, line: str, match: str) -> None:
    path = _write(tmp_path, '{"prompt": "first", "target_bd": [10, 20], "case_id": "x"}', line)
    with pytest.raises(FormatError, match=match):
        load_cases(path)


def test_load_file_level_errors(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not found"):
        load_cases(tmp_path / "missing.jsonl")
    with pytest.raises(FormatError, match="no test cases"):
        load_cases(_write(tmp_path, "", "  "))


def test_load_checks_the_given_layout(tmp_path: Path) -> None:
    small = generate_maze(3, 3, seed=0, world_size=300.0, objects=4)
    path = _write(tmp_path, '{"prompt": "a", "target_bd": [400, 100]}')
    assert len(load_cases(path)) == 1  # inside the paper maze (600)
    with pytest.raises(FormatError, match="outside the world"):
        load_cases(path, layout=small)


def test_save_rejects_bad_sets(tmp_path: Path) -> None:
    case = EvalCase("go", [1.0, 2.0], "a")
    with pytest.raises(InputError, match="appears twice"):
        save_cases([case, case], tmp_path / "c.jsonl")
    with pytest.raises(InputError, match="non-empty"):
        save_cases([], tmp_path / "c.jsonl")


def test_a_prompt_only_case_round_trips_with_a_null_target(tmp_path: Path) -> None:
    case = EvalCase("go to the sofa, passing by the statue", None, case_id="p")
    assert case.target_bd is None and "target_bd=None" in repr(case)
    path = save_cases([case], tmp_path / "cases.jsonl")
    assert json.loads(path.read_text())["target_bd"] is None
    (loaded,) = load_cases(path)
    assert loaded.target_bd is None and loaded.prompt == case.prompt
