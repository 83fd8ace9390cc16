"""Agreement between a judge and human raters (SPEC section 7), with bootstrap confidence intervals.

:func:`agreement` compares paired scores in [0, 1]: a judge's (ideally on the eleven-value
scale) and the humans' (e.g. the mean of five 0..10 ratings divided by 10). A pair where
either score is missing (``None``, NaN, or a missing :class:`~langqd.evaluate.Judgement`)
is skipped and counted in ``n_missing``, never read as 0.

Metrics (on the ``n`` complete pairs, judge score ``S_j``, human score ``S_h``):

* ``mse = mean((S_j - S_h)^2)``, ``mae = mean(|S_j - S_h|)``;
* ``calibration_error = mean over v of |E[S_h | S_j = v] - v|``, over the values ``v`` of
  :data:`~langqd.evaluate.SCORES` that the judge used at least once (judge scores are
  rounded to the nearest tenth to find their bin); ``calibration_bins`` lists all eleven
  bins, the empty ones with ``count=0`` and ``mean_human=None``;
* ``kendall_tau_b``, ``spearman``, ``pearson``: the correlation coefficients as computed by
  :func:`scipy.stats.kendalltau` (variant b, which corrects for ties),
  :func:`scipy.stats.spearmanr` and :func:`scipy.stats.pearsonr`. They are ``None`` (with
  the reason) for fewer than two pairs or when either side is constant.

Each metric comes with a percentile bootstrap confidence interval: ``n_boot`` resamples of
the pairs with replacement, drawn from ``numpy.random.default_rng(seed)``; resamples on
which a correlation is undefined (constant) are left out of its interval.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from langqd._core._validate import check_int, is_number
from langqd.errors import ConfigError, InputError
from langqd.evaluate._judgement import SCORES

__all__ = ["AgreementReport", "CalibrationBin", "Estimate", "agreement", "as_scores"]

_METRICS = ("mse", "mae", "calibration_error", "kendall_tau_b", "spearman", "pearson")
_LABELS = {
    "mse": "MSE",
    "mae": "MAE",
    "calibration_error": "calibration error",
    "kendall_tau_b": "Kendall tau-b",
    "spearman": "Spearman rho",
    "pearson": "Pearson r",
}


@dataclass(frozen=True, slots=True)
class Estimate:
    """One metric: its ``value`` and bootstrap interval ``[ci_low, ci_high]``.

    ``value`` is ``None`` when the metric is undefined, and ``reason`` then says why;
    ``ci_low``/``ci_high`` are ``None`` without bootstrap (``n_boot=0``) or when fewer than two
    resamples gave a value. ``boot_used`` counts the resamples the interval comes from.
    """

    value: float | None
    ci_low: float | None = None
    ci_high: float | None = None
    reason: str | None = None
    boot_used: int = 0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {
            "value": self.value,
            "ci_low": self.ci_low,
            "ci_high": self.ci_high,
            "reason": self.reason,
            "boot_used": self.boot_used,
        }

    def text(self, digits: int = 3) -> str:
        """``"0.123 [0.100, 0.150]"``, ``"0.123"`` or ``"n/a (reason)"``."""
        if self.value is None:
            return f"n/a ({self.reason})" if self.reason else "n/a"
        out = f"{self.value:.{digits}f}"
        if self.ci_low is not None and self.ci_high is not None:
            out += f" [{self.ci_low:.{digits}f}, {self.ci_high:.{digits}f}]"
        return out


@dataclass(frozen=True, slots=True)
class CalibrationBin:
    """The pairs whose judge score rounds to ``value``: their ``count`` and mean human score (None if empty)."""

    value: float
    count: int
    mean_human: float | None

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {"value": self.value, "count": self.count, "mean_human": self.mean_human}


@dataclass(frozen=True, slots=True)
class AgreementReport:
    """Judge-versus-human agreement on ``n`` complete pairs (``n_missing`` pairs skipped).

    ``n_missing_judge`` / ``n_missing_human`` count the pairs whose judge / human score was
    missing (a pair missing both counts in both). See the module docstring for the metrics.
    """

    n: int
    n_missing: int
    n_missing_judge: int
    n_missing_human: int
    mse: Estimate
    mae: Estimate
    calibration_error: Estimate
    calibration_bins: tuple[CalibrationBin, ...]
    kendall_tau_b: Estimate
    spearman: Estimate
    pearson: Estimate
    n_boot: int
    seed: int
    confidence: float

    def metric(self, name: str) -> Estimate:
        """The estimate called ``name``: ``"mse"``, ``"mae"``, ``"calibration_error"``, ``"kendall_tau_b"``, ..."""
        if name not in _METRICS:
            raise ConfigError(f"unknown metric {name!r}; metrics are {list(_METRICS)}")
        estimate: Estimate = getattr(self, name)
        return estimate

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {
            "n": self.n,
            "n_missing": self.n_missing,
            "n_missing_judge": self.n_missing_judge,
            "n_missing_human": self.n_missing_human,
            **{name: self.metric(name).to_json() for name in _METRICS},
            "calibration_bins": [b.to_json() for b in self.calibration_bins],
            "n_boot": self.n_boot,
            "seed": self.seed,
            "confidence": self.confidence,
        }

    def to_markdown(self) -> str:
        """Two Markdown tables: the metrics with their intervals, and the calibration bins."""
        level = f"{self.confidence:.0%}"
        lines = [
            f"{self.n} pairs ({self.n_missing} skipped: missing scores); bootstrap: {self.n_boot} resamples, "
            f"seed {self.seed}",
            "",
            f"| metric | value | {level} CI |",
            "|---|---|---|",
        ]
        for name in _METRICS:
            est = self.metric(name)
            value = f"{est.value:.3f}" if est.value is not None else f"n/a ({est.reason})"
            ci = f"[{est.ci_low:.3f}, {est.ci_high:.3f}]" if est.ci_low is not None and est.ci_high is not None else ""
            lines.append(f"| {_LABELS[name]} | {value} | {ci} |")
        lines += ["", "| judge score | pairs | mean human score |", "|---|---|---|"]
        for b in self.calibration_bins:
            mean = f"{b.mean_human:.3f}" if b.mean_human is not None else "-"
            lines.append(f"| {b.value:.1f} | {b.count} | {mean} |")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_markdown()


# -- inputs --------------------------------------------------------------------------------
def as_scores(values: Sequence[Any], what: str = "scores") -> np.ndarray:
    """A float array of scores in [0, 1] with NaN for the missing ones.

    Accepts numbers, ``None`` and NaN (missing), and objects with a ``parsed`` flag and a
    ``score`` (:class:`~langqd.evaluate.Judgement`: a missing one gives NaN). Anything else, or
    a score outside [0, 1], raises :class:`~langqd.errors.InputError`.
    """
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise InputError(f"{what} must be a sequence of scores, got {type(values).__name__}")
    out = np.empty(len(values), dtype=np.float64)
    for i, item in enumerate(values):
        if item is None:
            out[i] = math.nan
            continue
        if hasattr(item, "score") and hasattr(item, "parsed"):
            item = item.score if item.parsed else None
            if item is None:
                out[i] = math.nan
                continue
        if isinstance(item, (bool, np.bool_)) or not isinstance(item, (int, float, np.integer, np.floating)):
            raise InputError(f"{what}[{i}] is a {type(item).__name__}; give numbers in [0, 1], None or NaN")
        value = float(item)
        if not math.isnan(value) and not (0.0 <= value <= 1.0):
            raise InputError(
                f"{what}[{i}] = {value} lies outside [0, 1]; normalise first (human 0..10 ratings: divide by 10)"
            )
        out[i] = value
    return out


# -- metric kernels (row-wise over (B, n) resamples) ----------------------------------------
def _bins(judge: np.ndarray) -> np.ndarray:
    bins: np.ndarray = np.clip(np.floor(judge * 10.0 + 0.5 + 1e-9), 0, 10).astype(np.int64)
    return bins


def _calibration_rows(bins: np.ndarray, human: np.ndarray) -> np.ndarray:
    """Calibration error of each row of (B, n) bin indices and human scores."""
    rows = bins.shape[0]
    flat = (bins + 11 * np.arange(rows)[:, None]).ravel()
    counts = np.bincount(flat, minlength=11 * rows).reshape(rows, 11)
    sums = np.bincount(flat, weights=human.ravel(), minlength=11 * rows).reshape(rows, 11)
    used = counts > 0
    means = np.divide(sums, counts, out=np.zeros_like(sums), where=used)
    gaps = np.abs(means - np.asarray(SCORES)) * used
    return np.asarray(gaps.sum(axis=1) / used.sum(axis=1))


def _pearson_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Pearson r of each row; NaN where a row is constant."""
    xc = x - x.mean(axis=1, keepdims=True)
    yc = y - y.mean(axis=1, keepdims=True)
    sx = np.sqrt((xc * xc).sum(axis=1))
    sy = np.sqrt((yc * yc).sum(axis=1))
    den = sx * sy
    ok = (np.ptp(x, axis=1) > 0) & (np.ptp(y, axis=1) > 0) & (den > 0)
    r = np.divide((xc * yc).sum(axis=1), den, out=np.full(len(x), np.nan), where=ok)
    return np.asarray(np.clip(r, -1.0, 1.0))


def _spearman_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Spearman rho of each row (Pearson r of average ranks); NaN where a row is constant."""
    import scipy.stats  # here, not at import: scipy.stats takes about 0.5 s to load

    return _pearson_rows(scipy.stats.rankdata(x, axis=1), scipy.stats.rankdata(y, axis=1))


def _kendall_rows(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Kendall tau-b of each row, from contingency tables of the value codes; NaN where a row is constant."""
    rows, n = x.shape
    _, xc = np.unique(x, return_inverse=True)
    _, yc = np.unique(y, return_inverse=True)
    xc = xc.reshape(rows, n)
    yc = yc.reshape(rows, n)
    kx, ky = int(xc.max()) + 1, int(yc.max()) + 1
    out = np.full(rows, np.nan)
    if kx * ky > 40_000:  # many distinct values on both sides: scipy's O(n log n) per row is faster
        import scipy.stats

        for k in range(rows):
            if np.ptp(x[k]) > 0 and np.ptp(y[k]) > 0:
                out[k] = scipy.stats.kendalltau(x[k], y[k], variant="b").statistic
        return np.asarray(np.clip(out, -1.0, 1.0))
    chunk = max(1, 500_000 // (kx * ky))
    n0 = n * (n - 1) / 2.0
    for lo in range(0, rows, chunk):
        hi = min(rows, lo + chunk)
        m = hi - lo
        flat = (xc[lo:hi] * ky + yc[lo:hi] + (kx * ky) * np.arange(m)[:, None]).ravel()
        table = np.bincount(flat, minlength=m * kx * ky).reshape(m, kx, ky).astype(np.float64)
        # above[i, j] = sum of table[i' > i, j' > j]; below[i, j] = sum of table[i' > i, j' < j]
        tail = table[:, ::-1, :].cumsum(axis=1)[:, ::-1, :]  # rows i' >= i
        strict = np.zeros_like(tail)
        strict[:, :-1, :] = tail[:, 1:, :]  # rows i' > i
        right = strict[:, :, ::-1].cumsum(axis=2)[:, :, ::-1]  # columns j' >= j
        above = np.zeros_like(right)
        above[:, :, :-1] = right[:, :, 1:]
        left = strict.cumsum(axis=2)
        below = np.zeros_like(left)
        below[:, :, 1:] = left[:, :, :-1]
        concordant = (table * above).sum(axis=(1, 2))
        discordant = (table * below).sum(axis=(1, 2))
        rx = table.sum(axis=2)
        ry = table.sum(axis=1)
        tx = (rx * (rx - 1) / 2.0).sum(axis=1)
        ty = (ry * (ry - 1) / 2.0).sum(axis=1)
        den = np.sqrt(np.maximum(n0 - tx, 0.0) * np.maximum(n0 - ty, 0.0))
        ok = den > 0
        out[lo:hi] = np.divide(concordant - discordant, den, out=np.full(m, np.nan), where=ok)
    return np.asarray(np.clip(out, -1.0, 1.0))


_ROW_KERNELS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "mse": lambda j, h: np.asarray(((j - h) ** 2).mean(axis=1)),
    "mae": lambda j, h: np.asarray(np.abs(j - h).mean(axis=1)),
    "calibration_error": lambda j, h: _calibration_rows(_bins(j), h),
    "kendall_tau_b": _kendall_rows,
    "spearman": _spearman_rows,
    "pearson": _pearson_rows,
}


def _correlation(name: str, judge: np.ndarray, human: np.ndarray) -> tuple[float | None, str | None]:
    if len(judge) < 2:
        return None, "fewer than 2 scored pairs"
    if np.ptp(judge) == 0:
        return None, "the judge scores are constant"
    if np.ptp(human) == 0:
        return None, "the human scores are constant"
    import scipy.stats

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if name == "kendall_tau_b":
            value = scipy.stats.kendalltau(judge, human, variant="b").statistic
        elif name == "spearman":
            value = scipy.stats.spearmanr(judge, human).statistic
        else:
            value = scipy.stats.pearsonr(judge, human).statistic
    value = float(value)
    if caught or not math.isfinite(value):
        message = str(caught[0].message) if caught else "not a finite number"
        return None, f"undefined ({message})"
    return float(np.clip(value, -1.0, 1.0)), None


def _calibration(j: np.ndarray, h: np.ndarray) -> list[CalibrationBin]:
    """One bin per score level: how many pairs the judge put there and their mean human score."""
    bins = _bins(j)
    calibration = []
    for v, level in enumerate(SCORES):
        members = h[bins == v]
        calibration.append(CalibrationBin(level, int(members.size), float(members.mean()) if members.size else None))
    return calibration


def _point_estimates(
    j: np.ndarray, h: np.ndarray, calibration: Sequence[CalibrationBin]
) -> dict[str, tuple[float | None, str | None]]:
    """Each metric's value on the complete pairs (or None and the reason it is undefined)."""
    points: dict[str, tuple[float | None, str | None]] = {}
    if len(j) == 0:
        return dict.fromkeys(_METRICS, (None, "no pair with both scores"))
    points["mse"] = (float(np.mean((j - h) ** 2)), None)
    points["mae"] = (float(np.mean(np.abs(j - h))), None)
    gaps = [abs(b.mean_human - b.value) for b in calibration if b.mean_human is not None]
    points["calibration_error"] = (float(np.mean(gaps)), None)
    for name in ("kendall_tau_b", "spearman", "pearson"):
        points[name] = _correlation(name, j, h)
    return points


def _with_intervals(
    points: dict[str, tuple[float | None, str | None]],
    j: np.ndarray,
    h: np.ndarray,
    *,
    n_boot: int,
    seed: int,
    confidence: float,
) -> dict[str, Estimate]:
    """Each metric's :class:`Estimate`: its value with a bootstrap percentile interval over ``n_boot`` resamples."""
    n = len(j)
    estimates: dict[str, Estimate] = {}
    boot: dict[str, np.ndarray] = {}
    if n_boot > 0 and n >= 1:
        rng = np.random.default_rng(seed)
        idx = rng.integers(0, n, size=(n_boot, n))
        jb, hb = j[idx], h[idx]
        boot = {name: kernel(jb, hb) for name, kernel in _ROW_KERNELS.items()}
    tail = (1.0 - float(confidence)) / 2.0
    for name in _METRICS:
        value, reason = points[name]
        low: float | None = None
        high: float | None = None
        used_count = 0
        if value is not None and name in boot:
            finite = boot[name][np.isfinite(boot[name])]
            used_count = int(finite.size)
            if used_count >= 2:
                low, high = (float(q) for q in np.quantile(finite, [tail, 1.0 - tail]))
        estimates[name] = Estimate(value, low, high, reason, used_count)
    return estimates


def agreement(
    judge_scores: Sequence[Any],
    human_scores: Sequence[Any],
    *,
    n_boot: int = 1000,
    seed: int = 0,
    confidence: float = 0.95,
) -> AgreementReport:
    """Agreement of ``judge_scores`` with ``human_scores`` (paired, same length): an :class:`AgreementReport`.

    Scores are numbers in [0, 1], ``None``/NaN for missing ones, or
    :class:`~langqd.evaluate.Judgement` records (see :func:`as_scores`). ``n_boot``
    resamples (0: no intervals) give ``confidence`` percentile intervals; the same ``seed``
    gives the same intervals, and the same resamples for every judge compared on the same
    pairs.
    """
    check_int(n_boot, "n_boot", minimum=0)
    check_int(seed, "seed")
    if not is_number(confidence) or not 0 < confidence < 1:
        raise ConfigError(f"confidence must be a number in (0, 1), got {confidence!r}")
    judge = as_scores(judge_scores, "judge_scores")
    human = as_scores(human_scores, "human_scores")
    if judge.shape != human.shape:
        raise InputError(
            f"judge_scores has {len(judge)} scores but human_scores has {len(human)}; give one of each per pair"
        )
    miss_j, miss_h = np.isnan(judge), np.isnan(human)
    keep = ~(miss_j | miss_h)
    j, h = judge[keep], human[keep]
    n = int(keep.sum())
    calibration = _calibration(j, h)
    points = _point_estimates(j, h, calibration)
    estimates = _with_intervals(points, j, h, n_boot=n_boot, seed=seed, confidence=confidence)
    return AgreementReport(
        n=n,
        n_missing=int(len(judge) - n),
        n_missing_judge=int(miss_j.sum()),
        n_missing_human=int(miss_h.sum()),
        mse=estimates["mse"],
        mae=estimates["mae"],
        calibration_error=estimates["calibration_error"],
        calibration_bins=tuple(calibration),
        kendall_tau_b=estimates["kendall_tau_b"],
        spearman=estimates["spearman"],
        pearson=estimates["pearson"],
        n_boot=n_boot,
        seed=seed,
        confidence=float(confidence),
    )
