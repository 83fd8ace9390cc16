from __future__ import annotations

import numpy as np
import pytest

from langqd.envs import MazeLayout, Pose, Rollouts, TileGrid, paper_layout, reachable_mask
from langqd.errors import ConfigError, InputError
from langqd.qd import CoverageGrid, coverage, coverage_grid


def split_box() -> MazeLayout:
    """A 600 x 600 box (30-unit border) cut in two by a wall at x in [290, 310]; the start is on the left."""
    walls = np.array(
        [
            [0, 0, 600, 30],
            [0, 570, 600, 600],
            [0, 30, 30, 570],
            [570, 30, 600, 570],
            [290, 30, 310, 570],
        ],
        dtype=np.float64,
    )
    return MazeLayout(
        name="split-box",
        walls=walls,
        start=Pose(100.0, 300.0, 0.0),
        tiles=TileGrid((("gray",),), bounds=(0.0, 0.0, 600.0, 600.0)),  # world frame, like the walls
        objects=(),
    )


def test_hand_checked_split_box() -> None:
    layout = split_box()
    grid = coverage_grid([[100.0, 100.0], [100.0, 110.0], [200.0, 500.0]], layout, cells=(2, 4))
    # columns are 150 wide: the left two lie in the reachable half, the right two behind the wall
    np.testing.assert_array_equal(grid.reachable, [[True, True, False, False], [True, True, False, False]])
    np.testing.assert_array_equal(grid.counts, [[2, 0, 0, 0], [0, 1, 0, 0]])
    assert grid.n_reachable == 4 and grid.n_covered == 2 and grid.coverage == 0.5
    assert grid.shape == (2, 4) and grid.bounds == (0.0, 0.0, 600.0, 600.0)
    assert coverage([[100.0, 100.0], [200.0, 500.0]], layout, cells=(2, 4)) == 0.5
    assert coverage([[100.0, 300.0]], layout, cells=(1, 2)) == 1.0  # the whole reachable (left) half
    assert "coverage=0.500" in repr(grid)
    assert not grid.counts.flags.writeable and not grid.reachable.flags.writeable


def test_bds_in_unreachable_cells_do_not_count() -> None:
    grid = coverage_grid([[500.0, 300.0]], split_box(), cells=(1, 2))
    assert grid.counts.tolist() == [[0, 1]] and grid.coverage == 0.0


def test_edges_join_the_last_cell() -> None:
    grid = coverage_grid([[0.0, 0.0], [600.0, 600.0]], split_box(), cells=(2, 2), reachable=np.ones((2, 2), bool))
    np.testing.assert_array_equal(grid.counts, [[1, 0], [0, 1]])


def test_explicit_reachable_mask_and_int_cells() -> None:
    mask = np.array([[True, False], [True, True]])
    bds = np.array([[10.0, 10.0], [400.0, 10.0], [10.0, 400.0]])
    grid = coverage_grid(bds, paper_layout(), cells=2, reachable=mask)
    np.testing.assert_array_equal(grid.counts, [[1, 1], [1, 0]])
    assert grid.n_reachable == 3 and grid.n_covered == 2  # (0, 1) holds a BD but is not reachable
    assert coverage(bds, paper_layout(), cells=2, reachable=mask) == pytest.approx(2 / 3)


def test_reachable_cells_follow_reachable_mask() -> None:
    layout = paper_layout()
    grid = coverage_grid(np.zeros((0, 2)), layout)
    pixels = reachable_mask(layout, robot_radius=10.0)
    assert grid.coverage == 0.0 and grid.counts.sum() == 0
    # a 200 x 200 pixel mask in 20 x 20 cells: 10 x 10 pixels per cell
    expected = pixels.reshape(20, 10, 20, 10).any(axis=(1, 3))
    np.testing.assert_array_equal(grid.reachable, expected)
    assert 0 < grid.n_reachable < 400
    start_row, start_col = 450 // 30, 60 // 30
    assert grid.reachable[start_row, start_col]
    assert coverage([[60.0, 450.0]], layout, cells=(2, 2)) == 0.25  # the start's quadrant of four


def test_accepts_anything_with_bds() -> None:
    poses = np.zeros((2, 3, 3))
    poses[:, -1, :2] = [[100.0, 100.0], [200.0, 500.0]]
    rollouts = Rollouts(np.zeros((2, 3, 5)), np.zeros((2, 3, 2)), poses, "split-box")
    assert coverage(rollouts, split_box(), cells=(2, 4)) == 0.5


def test_bad_inputs() -> None:
    layout = split_box()
    with pytest.raises(InputError, match="outside the layout's BD bounds"):
        coverage([[700.0, 10.0]], layout)
    with pytest.raises(InputError, match=r"\(N, 2\)"):
        coverage([1.0, 2.0, 3.0], layout)
    with pytest.raises(InputError, match="NaN"):
        coverage([[np.nan, 1.0]], layout)
    with pytest.raises(ConfigError, match="cells"):
        coverage([[1.0, 1.0]], layout, cells=(0, 3))
    with pytest.raises(InputError, match="boolean grid of shape"):
        coverage([[1.0, 1.0]], layout, cells=(2, 2), reachable=np.ones((3, 3), bool))
    with pytest.raises(InputError, match="no cell"):
        coverage([[1.0, 1.0]], layout, cells=(2, 2), reachable=np.zeros((2, 2), bool))
    with pytest.raises(InputError, match="one shape"):
        CoverageGrid(np.zeros((2, 2)), np.zeros((2, 3), bool), (0.0, 0.0, 1.0, 1.0))
