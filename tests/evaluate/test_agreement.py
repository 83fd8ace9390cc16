"""Judge-versus-human agreement: values against scipy.stats, degenerate inputs, missing scores, bootstrap."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from langqd.errors import ConfigError, InputError
from langqd.evaluate import Judgement, agreement
from langqd.evaluate._agreement import _calibration_rows, _kendall_rows, _pearson_rows, _spearman_rows
from langqd.evaluate.judges import SCORES
from langqd.evaluate.selection import AgreementReport


def _pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    judge = rng.integers(0, 11, n) / 10.0
    human = np.clip(judge + rng.normal(0.0, 0.2, n), 0.0, 1.0).round(2)  # five raters averaged: steps of 0.02
    return judge, human


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_values_match_scipy(seed: int) -> None:
    judge, human = _pairs(200, seed)
    report = agreement(judge.tolist(), human.tolist(), n_boot=50, seed=seed)
    assert report.n == 200 and report.n_missing == 0
    assert report.mse.value == pytest.approx(np.mean((judge - human) ** 2), abs=1e-12)
    assert report.mae.value == pytest.approx(np.mean(np.abs(judge - human)), abs=1e-12)
    assert report.kendall_tau_b.value == pytest.approx(scipy.stats.kendalltau(judge, human).statistic, abs=1e-12)
    assert report.spearman.value == pytest.approx(scipy.stats.spearmanr(judge, human).statistic, abs=1e-12)
    assert report.pearson.value == pytest.approx(scipy.stats.pearsonr(judge, human).statistic, abs=1e-12)
    gaps = [abs(human[judge == v].mean() - v) for v in SCORES if np.any(judge == v)]
    assert report.calibration_error.value == pytest.approx(np.mean(gaps), abs=1e-12)
    for name in ("mse", "mae", "calibration_error", "kendall_tau_b", "spearman", "pearson"):
        est = report.metric(name)
        assert est.ci_low is not None and est.ci_high is not None and est.value is not None
        assert est.ci_low <= est.ci_high and est.boot_used == 50
        assert est.ci_low - 0.1 <= est.value <= est.ci_high + 0.1


def test_row_kernels_match_scipy_on_resamples() -> None:
    rng = np.random.default_rng(5)
    judge, human = _pairs(60, 3)
    idx = rng.integers(0, 60, size=(20, 60))
    jb, hb = judge[idx], human[idx]
    tau, rho, r = _kendall_rows(jb, hb), _spearman_rows(jb, hb), _pearson_rows(jb, hb)
    for k in range(20):
        assert tau[k] == pytest.approx(scipy.stats.kendalltau(jb[k], hb[k]).statistic, abs=1e-10)
        assert rho[k] == pytest.approx(scipy.stats.spearmanr(jb[k], hb[k]).statistic, abs=1e-10)
        assert r[k] == pytest.approx(scipy.stats.pearsonr(jb[k], hb[k]).statistic, abs=1e-10)
    # continuous values on both sides (many distinct codes), and heavy ties
    x = rng.normal(size=(4, 30))
    y = x + rng.normal(size=(4, 30))
    ties = np.round(y, 0)
    for k in range(4):
        assert _kendall_rows(x, y)[k] == pytest.approx(scipy.stats.kendalltau(x[k], y[k]).statistic, abs=1e-10)
        assert _kendall_rows(x, ties)[k] == pytest.approx(scipy.stats.kendalltau(x[k], ties[k]).statistic, abs=1e-10)
    wide_x = rng.normal(size=(2, 250))  # 500 x 500 distinct codes: the per-row scipy path
    wide_y = wide_x + rng.normal(size=(2, 250))
    wide = _kendall_rows(wide_x, wide_y)
    for k in range(2):
        assert wide[k] == pytest.approx(scipy.stats.kendalltau(wide_x[k], wide_y[k]).statistic, abs=1e-10)
    bins = np.clip(np.floor(jb * 10 + 0.5 + 1e-9), 0, 10).astype(np.int64)
    for k in range(3):
        report = agreement(jb[k].tolist(), hb[k].tolist(), n_boot=0)
        assert _calibration_rows(bins[k : k + 1], hb[k : k + 1])[0] == pytest.approx(report.calibration_error.value)


def test_constant_scores_give_no_correlation_and_no_warning() -> None:
    report = agreement([0.5] * 20, np.linspace(0, 1, 20).tolist(), n_boot=100)
    for name in ("kendall_tau_b", "spearman", "pearson"):
        est = report.metric(name)
        assert est.value is None and est.reason == "the judge scores are constant" and est.ci_low is None
    assert report.mse.value is not None and report.calibration_error.value is not None
    human_constant = agreement(np.linspace(0, 1, 11).tolist(), [0.3] * 11, n_boot=10)
    assert human_constant.pearson.value is None and human_constant.pearson.reason == "the human scores are constant"
    one = agreement([0.3], [0.4], n_boot=10)
    assert one.n == 1 and one.spearman.reason == "fewer than 2 scored pairs"
    assert one.mae.value == pytest.approx(0.1)


def test_empty_bins_are_reported() -> None:
    report = agreement([0.0, 0.0, 1.0, 0.5], [0.1, 0.3, 0.8, 0.5], n_boot=0)
    bins = {b.value: b for b in report.calibration_bins}
    assert [b.value for b in report.calibration_bins] == list(SCORES)
    assert bins[0.0].count == 2 and bins[0.0].mean_human == pytest.approx(0.2)
    assert bins[1.0].count == 1 and bins[1.0].mean_human == pytest.approx(0.8)
    assert bins[0.3].count == 0 and bins[0.3].mean_human is None
    # mean over the three used bins of |E[h | v] - v|: (0.2 + 0.2 + 0.0) / 3
    assert report.calibration_error.value == pytest.approx(0.4 / 3)
    assert report.mse.ci_low is None and report.mse.boot_used == 0  # n_boot=0: no intervals


def test_missing_values_are_skipped_not_zero() -> None:
    missing = Judgement.missing("llm:x", "no score")
    judge = [0.2, None, math.nan, 0.8, missing, 0.6, Judgement(0.4, "ok", "llm:x")]
    human = [0.2, 0.5, 0.5, 0.8, 0.5, None, 0.4]
    report = agreement(judge, human, n_boot=20)
    assert report.n == 3 and report.n_missing == 4
    assert report.n_missing_judge == 3 and report.n_missing_human == 1
    assert report.mse.value == 0.0 and report.mae.value == 0.0
    assert report.pearson.value == pytest.approx(1.0)
    empty = agreement([None, None], [0.1, 0.2])
    assert empty.n == 0 and empty.n_missing == 2
    assert empty.mse.value is None and empty.mse.reason == "no pair with both scores"
    assert all(b.count == 0 for b in empty.calibration_bins)


def test_bootstrap_is_seeded() -> None:
    judge, human = _pairs(80, 9)
    a = agreement(judge.tolist(), human.tolist(), n_boot=200, seed=4)
    b = agreement(judge.tolist(), human.tolist(), n_boot=200, seed=4)
    c = agreement(judge.tolist(), human.tolist(), n_boot=200, seed=5)
    assert a == b
    assert a.spearman.ci_low != c.spearman.ci_low
    narrow = agreement(judge.tolist(), human.tolist(), n_boot=200, seed=4, confidence=0.5)
    assert narrow.mae.ci_high is not None and a.mae.ci_high is not None and narrow.mae.ci_high <= a.mae.ci_high


def test_report_renders() -> None:
    judge, human = _pairs(30, 1)
    report = agreement(judge.tolist(), human.tolist(), n_boot=30)
    text = report.to_markdown()
    assert "| Kendall tau-b |" in text and "| 95% CI |" in text and "| 0.5 |" in text
    data = report.to_json()
    assert data["n"] == 30 and len(data["calibration_bins"]) == 11 and data["pearson"]["value"] is not None
    constant = agreement([0.5] * 5, [0.1, 0.2, 0.3, 0.4, 0.5], n_boot=5).to_markdown()
    assert "n/a (the judge scores are constant)" in constant
    assert isinstance(report, AgreementReport) and str(report) == text


def test_bad_inputs() -> None:
    with pytest.raises(InputError, match="outside"):
        agreement([1.5], [0.5])
    with pytest.raises(InputError, match="divide by 10"):
        agreement([0.5], [7])
    with pytest.raises(InputError, match="give one of each"):
        agreement([0.5, 0.5], [0.5])
    with pytest.raises(InputError, match="numbers"):
        agreement(["high"], [0.5])
    with pytest.raises(InputError, match="sequence"):
        agreement("0.5", "0.5")
    with pytest.raises(ConfigError):
        agreement([0.5], [0.5], n_boot=-1)
    with pytest.raises(ConfigError):
        agreement([0.5], [0.5], confidence=1.5)
    with pytest.raises(ConfigError, match="unknown metric"):
        agreement([0.5], [0.5]).metric("accuracy")
