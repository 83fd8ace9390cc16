"""Tests of the seeded maze generator and of reachable_mask."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.envs import BatchSimulator, MazeConfig, MazeLayout, Pose, generate_maze, paper_layout, reachable_mask
from langqd.envs._maze_layout import PAPER_OBJECTS, PAPER_TILE_COLORS
from langqd.errors import ConfigError, LayoutError

WORLD, BORDER = 600.0, 30.0


def cell_centres(rows: int, cols: int) -> np.ndarray:
    """(rows, cols, 2) world centres of the cells, row 0 at the top (y down)."""
    cw, ch = (WORLD - 2 * BORDER) / cols, (WORLD - 2 * BORDER) / rows
    xs = BORDER + (np.arange(cols) + 0.5) * cw
    ys = BORDER + (np.arange(rows) + 0.5) * ch
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def passages(layout: MazeLayout, rows: int, cols: int) -> list[tuple[int, int]]:
    """Open passages between side-adjacent cells, probed at the midpoint of their shared boundary."""
    cw, ch = (WORLD - 2 * BORDER) / cols, (WORLD - 2 * BORDER) / rows
    centres = cell_centres(rows, cols)
    out = []
    for r in range(rows):
        for c in range(cols):
            if c + 1 < cols:
                probe = np.array([BORDER + (c + 1) * cw, centres[r, c, 1]])
                if not layout.point_in_wall(probe):
                    out.append((r * cols + c, r * cols + c + 1))
            if r + 1 < rows:
                probe = np.array([centres[r, c, 0], BORDER + (r + 1) * ch])
                if not layout.point_in_wall(probe):
                    out.append((r * cols + c, (r + 1) * cols + c))
    return out


def connected(n: int, edges: list[tuple[int, int]]) -> bool:
    adjacency: dict[int, list[int]] = {i: [] for i in range(n)}
    for a, b in edges:
        adjacency[a].append(b)
        adjacency[b].append(a)
    seen = {0}
    queue = deque([0])
    while queue:
        for nxt in adjacency[queue.popleft()]:
            if nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return len(seen) == n


def mask_at(mask: np.ndarray, layout: MazeLayout, world_xy: np.ndarray) -> np.ndarray:
    res = layout.world_size / mask.shape[0]
    idx = np.floor(np.asarray(world_xy) / res).astype(int)
    return np.asarray(mask[idx[..., 1], idx[..., 0]])


# -- determinism -----------------------------------------------------------------------------
def test_same_seed_same_maze() -> None:
    a, b = generate_maze(seed=7, loops=3), generate_maze(seed=7, loops=3)
    np.testing.assert_array_equal(a.walls, b.walls)
    assert a.objects == b.objects
    assert a.start == b.start
    assert a.name == b.name == "maze-5x5-loops3-seed7"
    g1 = generate_maze(seed=np.random.default_rng(3))
    g2 = generate_maze(seed=np.random.default_rng(3))
    np.testing.assert_array_equal(g1.walls, g2.walls)


def test_different_seeds_differ() -> None:
    walls = {generate_maze(seed=s).walls.tobytes() for s in range(6)}
    assert len(walls) > 1
    assert generate_maze(seed=0).walls.tobytes() != generate_maze(seed=1).walls.tobytes()


# -- structure -------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(
    rows=st.integers(2, 7),
    cols=st.integers(2, 7),
    loop_fraction=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_every_cell_reachable_and_passage_count(rows: int, cols: int, loop_fraction: float, seed: int) -> None:
    loops = math.floor(loop_fraction * (rows - 1) * (cols - 1))
    layout = generate_maze(rows, cols, loops=loops, seed=seed, objects=min(12, rows * cols))
    mask = reachable_mask(layout)
    assert mask_at(mask, layout, cell_centres(rows, cols)).all()
    edges = passages(layout, rows, cols)
    assert len(edges) == rows * cols - 1 + loops
    assert connected(rows * cols, edges)


def test_perfect_maze_is_a_tree() -> None:
    layout = generate_maze(6, 4, loops=0, seed=11)
    edges = passages(layout, 6, 4)
    assert len(edges) == 6 * 4 - 1
    assert connected(6 * 4, edges)


def test_loops_add_passages() -> None:
    for k in (1, 5, 16):
        assert len(passages(generate_maze(loops=k, seed=2), 5, 5)) == 24 + k


def test_walls_on_pixel_grid_and_merged() -> None:
    layout = generate_maze(seed=5, loops=4)
    pixel = layout.world_size / 200
    np.testing.assert_allclose(layout.walls / pixel, np.round(layout.walls / pixel), atol=1e-9)
    # no two collinear wall rectangles touch end to end: they would have been merged
    w = layout.walls
    for i in range(len(w)):
        for j in range(i + 1, len(w)):
            same_row = w[i, 1] == w[j, 1] and w[i, 3] == w[j, 3] and (w[i, 2] >= w[j, 0] and w[j, 2] >= w[i, 0])
            same_col = w[i, 0] == w[j, 0] and w[i, 2] == w[j, 2] and (w[i, 3] >= w[j, 1] and w[j, 3] >= w[i, 1])
            assert not (same_row or same_col), (w[i], w[j])
    assert len(w) <= 4 + 2 * 4 * 5 - 24 - 4  # borders + closed interior walls, usually far fewer


def test_geometry_defaults() -> None:
    layout = generate_maze(seed=0)
    assert layout.world_size == 600.0 and layout.annotation_size == 200.0
    assert layout.tiles.colors == PAPER_TILE_COLORS
    # the inner area, inside the 30-unit border (world frame; (10, 10, 190, 190) in annotation units)
    assert layout.tiles.bounds == (30.0, 30.0, 570.0, 570.0)
    # start: centre of the bottom-left cell's free square, heading 45 degrees (down-right)
    assert 30.0 < layout.start.x < 138.0 and 462.0 < layout.start.y < 570.0
    assert layout.start.theta == pytest.approx(math.pi / 4)
    assert not layout.disc_overlaps_wall(np.array([layout.start.x, layout.start.y]), 10.0)
    # outer border: the four 30-unit-thick walls
    assert layout.point_in_wall(np.array([[15.0, 300.0], [585.0, 300.0], [300.0, 15.0], [300.0, 585.0]])).all()


def test_start_cell_parameter() -> None:
    layout = generate_maze(3, 3, start_cell=(0, 2), seed=1, objects=3)
    assert layout.start.x > 400 and layout.start.y < 200


def test_objects_in_distinct_free_cells() -> None:
    rows, cols = 5, 5
    layout = generate_maze(rows, cols, seed=9)
    assert [o.name for o in layout.objects] == [o.name for o in PAPER_OBJECTS]
    assert layout.object_named("couch").name == "sofa"  # the paper's aliases are kept
    world = layout.object_positions  # world frame
    assert not layout.disc_overlaps_wall(world, 10.0).any()
    cw = (WORLD - 2 * BORDER) / cols
    cells = {(int((y - BORDER) // cw), int((x - BORDER) // cw)) for x, y in world}
    assert len(cells) == len(layout.objects)
    assert all(0 <= r < rows and 0 <= c < cols for r, c in cells)
    x0, y0, x1, y1 = layout.tiles.bounds
    pos = layout.object_positions
    assert ((pos[:, 0] > x0) & (pos[:, 0] < x1) & (pos[:, 1] > y0) & (pos[:, 1] < y1)).all()
    assert mask_at(reachable_mask(layout), layout, world).all()


def test_object_names_and_counts() -> None:
    layout = generate_maze(seed=1, objects=["sofa", "lamp", "robot charger"])
    assert [o.name for o in layout.objects] == ["sofa", "lamp", "robot charger"]
    assert layout.object_named("couch").name == "sofa"
    assert generate_maze(seed=1, objects=0).objects == ()
    assert len(generate_maze(6, 6, seed=1, objects=30).objects) == 30
    different = {generate_maze(seed=s).object_positions.tobytes() for s in range(4)}
    assert len(different) > 1


def test_custom_geometry() -> None:
    layout = generate_maze(3, 4, seed=4, world_size=300.0, border=15.0, wall_thickness=9.0, objects=5)
    assert layout.world_size == 300.0
    assert layout.walls.max() == 300.0
    np.testing.assert_allclose(layout.walls / 1.5, np.round(layout.walls / 1.5), atol=1e-9)
    assert mask_at(reachable_mask(layout), layout, np.array([layout.start.x, layout.start.y]))
    BatchSimulator(layout, n=2)


# -- errors ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"loops": -1}, r"0 <= loops <= 16"),
        ({"loops": 17}, r"0 <= loops <= 16"),
        ({"rows": 2, "cols": 3, "loops": 3, "objects": 0}, r"0 <= loops <= 2"),
        ({"rows": 0}, r"rows >= 1"),
        ({"rows": 2.5}, r"rows must be an int"),
        ({"rows": 20, "cols": 20}, r"corridors are .* wide"),
        ({"wall_thickness": 86.0}, r"thinner walls"),
        ({"robot_radius": 60.0}, r"robot of radius 60"),
        ({"robot_radius": -1.0}, r"robot_radius must be a positive"),
        ({"border": 400.0}, r"border must lie in"),
        ({"world_size": 0.0}, r"world_size must be a positive"),
        ({"rows": 3, "cols": 3}, r"12 objects need as many distinct cells .* 3x3 maze has 9"),
        ({"objects": 999}, r"objects=999 is out of range"),
        ({"objects": ["sofa", "sofa"]}, r"distinct"),
        ({"objects": "sofa"}, r"sequence of names"),
        ({"start_cell": (5, 0)}, r"start_cell .* outside the maze"),
        ({"seed": -3}, r"non-negative"),
        ({"tile_colors": [["red", "green"], ["blue"]]}, r"same number of colours"),
    ],
)
def test_bad_parameters_raise_config_error(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        generate_maze(**kwargs)  # type: ignore[arg-type]


# -- simulation on a generated maze ----------------------------------------------------------
def _random_walk(layout: MazeLayout, config: MazeConfig, steps: int = 150, n: int = 64) -> list[np.ndarray]:
    sim = BatchSimulator(layout, config, n=n)
    rng = np.random.default_rng(0)
    positions = []
    for _ in range(steps):
        sim.step(rng.uniform(-4.0, 4.0, size=(n, 2)) + 1.5)
        positions.append(sim.positions)
    assert sim.ever_collided.any()  # the walk does press against walls
    return positions


def test_simulator_pixel_model_never_enters_walls() -> None:
    layout = generate_maze(4, 5, loops=3, seed=8, objects=5)
    pixel = layout.world_size / 200
    for pos in _random_walk(layout, MazeConfig()):
        assert not layout.point_in_wall(pos).any()
        # The original's collision disc is the 29 pixels within 3 px of round(centre / px): its
        # contact distance is ~3 px (9 units) against a wall face but only 1.5 px (4.5) against a
        # wall's end, where the offsets (3, 1) are not in the disc (also true of the paper's maze).
        assert not layout.disc_overlaps_wall(pos, 1.5 * pixel - 1e-6).any()


def test_simulator_disc_model_keeps_robot_radius() -> None:
    layout = generate_maze(4, 5, loops=3, seed=8, objects=5)
    for pos in _random_walk(layout, MazeConfig(collision="disc")):
        assert not layout.disc_overlaps_wall(pos, 10.0 - 1e-6).any()


# -- reachable_mask --------------------------------------------------------------------------
def test_reachable_mask_paper_layout() -> None:
    layout = paper_layout()
    mask = reachable_mask(layout)
    assert mask.shape == layout.occupancy().shape == (200, 200)
    assert mask.dtype == np.bool_
    assert mask_at(mask, layout, np.array([60.0, 450.0]))
    goal = np.stack(np.meshgrid(np.arange(50.0, 71.0, 5.0), np.arange(50.0, 71.0, 5.0)), axis=-1)
    assert mask_at(mask, layout, goal).all()
    assert not (mask & layout.occupancy()).any()
    # the band within the robot radius of a wall is excluded
    assert not mask_at(mask, layout, np.array([35.0, 300.0]))
    assert 0.3 < mask.mean() < 0.8


def test_reachable_mask_resolution_and_radius() -> None:
    layout = paper_layout()
    coarse = reachable_mask(layout, resolution=6.0)
    assert coarse.shape == layout.occupancy(6.0).shape == (100, 100)
    assert reachable_mask(layout, robot_radius=0.0).sum() > reachable_mask(layout, robot_radius=10.0).sum()


def test_reachable_mask_excludes_closed_rooms() -> None:
    walls = np.array(
        [
            [0, 0, 300, 20],
            [0, 280, 300, 300],
            [0, 20, 20, 280],
            [280, 20, 300, 280],
            [140, 20, 160, 280],  # splits the box in two sealed rooms
        ],
        dtype=np.float64,
    )
    base = paper_layout()
    layout = MazeLayout("two-rooms", walls, Pose(70.0, 150.0, 0.0), base.tiles, (), world_size=300.0)
    mask = reachable_mask(layout)
    assert mask_at(mask, layout, np.array([70.0, 150.0]))
    assert not mask_at(mask, layout, np.array([220.0, 150.0]))


def test_reachable_mask_errors() -> None:
    base = paper_layout()
    near_wall = MazeLayout("near", base.walls, Pose(35.0, 300.0, 0.0), base.tiles, ())
    with pytest.raises(LayoutError, match="within robot_radius"):
        reachable_mask(near_wall)
    with pytest.raises(ConfigError, match="resolution"):
        reachable_mask(base, resolution=0.0)
    with pytest.raises(ConfigError, match="robot_radius"):
        reachable_mask(base, robot_radius=-1.0)
