"""Path metrics against textbook cases: DTW by hand, nDTW/SDTW (Ilharco et al. 2019), CLS (Jain et al. 2019)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from langqd.errors import ConfigError, InputError
from langqd.evaluate import PathJudge, check_judge
from langqd.evaluate.judges import cls_score, dtw, example_pair, ndtw, path_scores, sdtw


def _dtw_reference(r: np.ndarray, q: np.ndarray) -> float:
    """The textbook O(NM) recursion, for comparison."""
    n, m = len(r), len(q)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            cost = float(np.linalg.norm(r[i - 1] - q[j - 1]))
            acc[i, j] = cost + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    return float(acc[n, m])


def test_dtw_by_hand_on_three_points() -> None:
    r = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    q = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    # cost matrix |r_i - q_j|: rows r, columns q
    #   [0, 2, 2]
    #   [1, 1, 1]
    #   [2, 0, 0]
    # best path (0,0) -> (1,1) -> (2,2): 0 + 1 + 0 = 1
    assert dtw(r, q) == pytest.approx(1.0)
    # a query that lags: q = (0,0), (0,0), (2,0): (0,0)-(0,0), (0,0)-(1,0)... best = 0 + 0 + 1 + 0 = 1
    lag = np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0]])
    assert dtw(r, lag) == pytest.approx(1.0)
    # different lengths: r (3 points) against a 2-point query (0,0), (2,0): 0 + 1 + 0 = 1
    assert dtw(r, np.array([[0.0, 0.0], [2.0, 0.0]])) == pytest.approx(1.0)
    # diagonal offsets: q = r + (0, 1): every matched pair costs 1, three pairs
    assert dtw(r, r + [0.0, 1.0]) == pytest.approx(3.0)
    # single points
    assert dtw([[0.0, 0.0]], [[3.0, 4.0]]) == pytest.approx(5.0)


@settings(max_examples=40, deadline=None)
@given(
    r=arrays(np.float64, st.tuples(st.integers(1, 7), st.just(2)), elements=st.floats(-50, 50)),
    q=arrays(np.float64, st.tuples(st.integers(1, 7), st.just(2)), elements=st.floats(-50, 50)),
)
def test_dtw_matches_the_recursion(r: np.ndarray, q: np.ndarray) -> None:
    assert dtw(r, q) == pytest.approx(_dtw_reference(r, q), rel=1e-9, abs=1e-9)
    assert dtw(r, q) == pytest.approx(dtw(q, r), rel=1e-9, abs=1e-9)


def _wiggle(n: int = 25) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    return np.stack([100.0 * t, 20.0 * np.sin(6.0 * t)], axis=1)


def test_identical_paths() -> None:
    path = _wiggle()
    assert ndtw(path, path, d_th=3.0) == 1.0
    assert sdtw(path, path, d_th=3.0) == 1.0
    assert cls_score(path, path, d_th=3.0) == pytest.approx(1.0)
    scores = path_scores(path, path, d_th=3.0)
    assert scores.dtw == 0.0 and scores.success and scores.final_distance == 0.0


@pytest.mark.parametrize("offset", [0.5, 2.0, 7.0])
def test_constant_offset_gives_exp_minus_offset_over_threshold(offset: float) -> None:
    # a straight path along x shifted by a constant offset perpendicular to it: every match costs the offset
    n, d_th = 30, 3.0
    path = np.stack([np.linspace(0.0, 290.0, n), np.zeros(n)], axis=1)
    shifted = path + [0.0, offset]
    assert dtw(path, shifted) == pytest.approx(n * offset)
    assert ndtw(path, shifted, d_th=d_th) == pytest.approx(math.exp(-offset / d_th))
    expected_sdtw = math.exp(-offset / d_th) if offset <= d_th else 0.0
    assert sdtw(path, shifted, d_th=d_th) == pytest.approx(expected_sdtw)
    # CLS: coverage exp(-offset/d_th), same lengths: LS = PC L / (PC L + (1 - PC) L) = PC
    pc = math.exp(-offset / d_th)
    assert cls_score(path, shifted, d_th=d_th) == pytest.approx(pc * pc)


def test_success_radius_is_inclusive_and_a_parameter() -> None:
    r = np.array([[0.0, 0.0], [10.0, 0.0]])
    q = np.array([[0.0, 0.0], [10.0, 4.0]])
    assert path_scores(r, q, d_th=4.0).success
    assert not path_scores(r, q, d_th=3.9).success and sdtw(r, q, d_th=3.9) == 0.0
    assert sdtw(r, q, d_th=4.0) == pytest.approx(ndtw(r, q, d_th=4.0))


def test_cls_length_score() -> None:
    r = np.array([[0.0, 0.0], [10.0, 0.0]])
    # the query covers the reference and goes on as far again: PC = 1, EPL = 10, PL(Q) = 20: LS = 10 / 20
    q = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    assert cls_score(r, q, d_th=1.0) == pytest.approx(0.5)
    # two stationary paths at the same point: LS = 1
    assert cls_score([[1.0, 1.0]], [[1.0, 1.0]], d_th=1.0) == 1.0
    # a stationary reference against a moving query: LS = 0
    assert cls_score([[0.0, 0.0]], q, d_th=1.0) == 0.0


def test_metrics_are_in_range_and_decrease_with_distance() -> None:
    path = _wiggle()
    near, far = path + [0.0, 2.0], path + [0.0, 20.0]
    for metric in (ndtw, sdtw, cls_score):
        a, b = metric(path, near, d_th=5.0), metric(path, far, d_th=5.0)
        assert 0.0 <= b < a <= 1.0


def test_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="d_th"):
        ndtw([[0.0, 0.0]], [[0.0, 0.0]], d_th=0.0)
    with pytest.raises(ConfigError, match="d_th"):
        sdtw([[0.0, 0.0]], [[0.0, 0.0]], d_th=math.inf)
    with pytest.raises(InputError, match="same dimension"):
        dtw([[0.0, 0.0]], [[0.0, 0.0, 0.0]])
    with pytest.raises(InputError, match="non-empty"):
        dtw(np.zeros((0, 2)), [[0.0, 0.0]])
    with pytest.raises(InputError, match="NaN"):
        dtw([[math.nan, 0.0]], [[0.0, 0.0]])


def test_path_judge() -> None:
    annotation, trajectory = example_pair()
    judge = PathJudge(d_th=15.0)
    assert judge.name == "path-ndtw(d_th=15)"
    same = judge.judge("anything", annotation, reference=trajectory)
    # annotated positions carry one decimal: nDTW is 1 up to that rounding
    assert same.parsed and same.score == 1.0 and same.details["ndtw"] == pytest.approx(1.0, abs=0.005)
    # a reference shifted by 10 annotation units north (30 world units up the screen, i.e. -30 in world y)
    poses = trajectory.poses.copy()
    poses[:, 1] -= 30.0
    shifted = type(trajectory)(trajectory.observations, trajectory.actions, poses, trajectory.layout_name)
    result = judge.judge("anything", annotation, reference=shifted)
    # the diagonal alignment costs 10 per point, so nDTW >= exp(-10/15) = 0.513; parts of the path run north,
    # where a better alignment exists
    assert math.exp(-10.0 / 15.0) - 0.005 <= result.details["ndtw"] < 0.6
    assert result.score == 0.5
    assert result.details["success"] is True and "nDTW 0.5" in result.reasoning
    missing = judge.judge("anything", annotation)
    assert not missing.parsed and math.isnan(missing.score) and "reference" in missing.reasoning
    check_judge(judge)
    with pytest.raises(InputError, match="Trajectory"):
        judge.judge("x", annotation, reference="not a trajectory")  # type: ignore[arg-type]
