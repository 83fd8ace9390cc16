"""Judge selection with the paper's criteria f_0..f_5."""

from __future__ import annotations

import numpy as np
import pytest

from langqd.errors import ConfigError, InputError
from langqd.evaluate import agreement, compare_judges
from langqd.evaluate.selection import CRITERIA, SelectionTable


def _human(n: int = 120) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 51, n) / 50.0


def _judges(human: np.ndarray) -> dict[str, list[float | None]]:
    rng = np.random.default_rng(1)
    good = np.clip(np.round(human + rng.normal(0, 0.05, human.size), 1), 0, 1)
    noisy = np.clip(np.round(human + rng.normal(0, 0.3, human.size), 1), 0, 1)
    biased = np.clip(np.round(human * 0.5, 1), 0, 1)  # well ordered, badly calibrated
    with_missing: list[float | None] = [float(v) for v in good]
    with_missing[::10] = [None] * len(with_missing[::10])
    return {
        "noisy": noisy.tolist(),
        "good": good.tolist(),
        "biased": biased.tolist(),
        "good-missing": with_missing,
        "constant": [0.5] * human.size,
    }


def test_criteria_are_the_papers() -> None:
    assert [c.key for c in CRITERIA] == ["f_0", "f_1", "f_2", "f_3", "f_4", "f_5"]
    assert [c.metric for c in CRITERIA] == [
        "mse",
        "mae",
        "calibration_error",
        "kendall_tau_b",
        "pearson",
        "spearman",
    ]
    assert [c.better for c in CRITERIA] == ["lower"] * 3 + ["higher"] * 3


def test_compare_and_best() -> None:
    human = _human()
    table = compare_judges(_judges(human), human.tolist(), n_boot=50, seed=0)
    assert isinstance(table, SelectionTable)
    assert table.judges == ("noisy", "good", "biased", "good-missing", "constant")
    for criterion in ("f_0", "f_1"):
        assert table.best(criterion) in {"good", "good-missing"}
        assert table.ranking(criterion)[-1] in {"noisy", "biased", "constant"}
    # a constant judge at the humans' mean is perfectly calibrated: f_2 alone cannot pick a judge
    ranked = table.ranking("f_2")
    assert ranked.index("good") < ranked.index("biased") and ranked.index("good") < ranked.index("noisy")
    for criterion in ("f_3", "f_4", "f_5"):
        assert table.best(criterion) in {"good", "good-missing"}
        assert "constant" not in table.ranking(criterion)  # undefined correlation: not ranked
    assert table.ranking("f_4").index("biased") < table.ranking("f_4").index("noisy")
    # spellings of a criterion
    assert table.best("f_0") == table.best("f0") == table.best(0) == table.best("mse") == table.best("F_0")
    report = table.report("good-missing")
    assert report.n == human.size - len(range(0, human.size, 10)) and report.n_missing == 12
    assert table.value("good", "f_3") == table.report("good").kendall_tau_b
    expected = agreement(_judges(human)["good"], human.tolist(), n_boot=50, seed=0)
    assert table.report("good") == expected  # same seed, same resamples


def test_markdown_and_json() -> None:
    human = _human(40)
    table = compare_judges(_judges(human), human.tolist(), n_boot=20)
    text = table.to_markdown()
    lines = text.splitlines()
    assert lines[0].startswith("| judge | n | missing | f_0 MSE (↓)") and "f_5 Spearman rho (↑)" in lines[0]
    assert len(lines) == 2 + 5
    assert text.count("**") >= 12  # one bold best value per criterion
    assert "| constant | 40 | 0 |" in text and "n/a" in text
    plain = table.to_markdown(intervals=False, digits=2)
    assert "[" not in plain
    data = table.to_json()
    assert set(data["judges"]) == set(table.judges) and data["criteria"]["f_2"]["metric"] == "calibration_error"
    assert str(table) == text


def test_errors() -> None:
    human = _human(10)
    table = compare_judges({"constant": [0.5] * 10}, human.tolist(), n_boot=0)
    with pytest.raises(InputError, match="no judge has a value for f_3"):
        table.best("f_3")
    assert table.best("f_1") == "constant"
    with pytest.raises(ConfigError, match="unknown criterion"):
        table.best("f_9")
    with pytest.raises(ConfigError):
        table.ranking(True)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="no judge named"):
        table.report("other")
    with pytest.raises(InputError, match="non-empty mapping"):
        compare_judges({}, human.tolist())
    with pytest.raises(InputError, match="give one of each"):
        compare_judges({"a": [0.5]}, human.tolist())
