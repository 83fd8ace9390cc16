"""Dead reckoning (Odometry, dead_reckon) and the push perturbation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.envs import (
    BatchSimulator,
    MazeConfig,
    Odometry,
    Perturbation,
    dead_reckon,
    odometry_drift,
    rollout,
)
from langqd.errors import ConfigError, InputError
from langqd.qd import MLPPolicy, genome_size


def _drive(actions: np.ndarray, config: MazeConfig | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observations before each step, true poses after each step, for (n, T, 2) open-loop actions."""
    n, steps = actions.shape[:2]
    sim = BatchSimulator(config=config, n=n)
    obs = sim.reset()
    observations = np.empty((n, steps, 5), np.float32)
    poses = np.empty((n, steps, 3))
    for t in range(steps):
        observations[:, t] = obs
        obs = sim.step(actions[:, t])
        poses[:, t] = sim.poses
    return observations, poses, obs


def test_map_odometry_follows_the_simulator_exactly_for_repertoire_policies() -> None:
    genomes = np.random.default_rng(3).uniform(-1, 1, (64, genome_size()))
    runs = rollout(MLPPolicy(genomes), BatchSimulator(n=64))
    assert runs.poses[:, :, :2].std(axis=0).max() > 20  # the robots do spread and hit walls
    estimate = dead_reckon(runs.actions, runs.observations)
    assert np.array_equal(estimate[:, 1:], runs.poses[:, :-1])
    assert odometry_drift(estimate, runs.poses) == {
        "median": 0.0,
        "p95": 0.0,
        "max": 0.0,
        "share_over_10": 0.0,
        "heading_p95": 0.0,
    }


def test_reversing_into_a_wall_fires_no_bumper_and_only_the_map_catches_it() -> None:
    # from the start (60, 450) heading down-right, straight backwards reaches the wall behind;
    # the contact is behind the robot, so no bumper fires while the move is refused
    actions = np.full((1, 60, 2), -3.0)
    observations, poses, _ = _drive(actions)
    assert not observations[:, :, 3:].any()
    assert np.allclose(poses[0, -1, :2], poses[0, -20, :2])  # blocked for the last 20 steps at least
    bumpers = dead_reckon(actions, observations, walls="bumpers")
    walls = dead_reckon(actions, observations, walls="map")
    assert np.array_equal(walls[0, 1:], poses[0, :-1])
    drift = np.linalg.norm(bumpers[0, -1, :2] - poses[0, -2, :2])
    assert drift > 40  # the bumper-only estimate drives on through the wall
    assert odometry_drift(bumpers, poses)["max"] == pytest.approx(drift)


def test_dead_reckon_is_the_step_by_step_odometry() -> None:
    rng = np.random.default_rng(0)
    actions = np.round(rng.uniform(-4.5, 4.5, (8, 50, 2)), 1)
    observations, _, _ = _drive(actions)
    batch = dead_reckon(actions, observations, walls="bumpers")
    odo = Odometry(walls="bumpers")
    odo.reset(8)
    for t in range(49):
        assert np.array_equal(odo.poses, batch[:, t])
        odo.update(actions[:, t], observations[:, t + 1])
    assert np.array_equal(odo.poses, batch[:, 49])


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(-45, 45), st.integers(-45, 45)),
        min_size=1,
        max_size=40,
    )
)
def test_map_odometry_equals_the_simulator_for_any_command_sequence(commands: list[tuple[int, int]]) -> None:
    actions = np.asarray(commands, dtype=np.float64)[None] / 10.0  # the 0.1 grid, beyond the +-4 clip too
    observations, poses, last = _drive(actions)
    odo = Odometry()
    odo.reset(1)
    for t in range(actions.shape[1]):
        nxt = observations[:, t + 1] if t + 1 < actions.shape[1] else last
        odo.update(actions[:, t], nxt)
        assert np.array_equal(odo.poses, poses[:, t])


def test_odometry_refuses_bad_input() -> None:
    with pytest.raises(ConfigError, match="walls"):
        Odometry(walls="lidar")  # type: ignore[arg-type]
    odo = Odometry()
    with pytest.raises(InputError, match="positive int"):
        odo.reset(0)
    odo.reset(2)
    with pytest.raises(InputError, match=r"actions must have shape \(2, 2\)"):
        odo.update(np.zeros((3, 2)), np.zeros((2, 5)))
    with pytest.raises(InputError, match="observations"):
        odo.update(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(InputError, match="same N and T"):
        dead_reckon(np.zeros((2, 5, 2)), np.zeros((2, 4, 5)))
    with pytest.raises(InputError, match="both be"):
        odometry_drift(np.zeros((2, 5, 3)), np.zeros((2, 4, 3)))


def test_odometry_starts_where_told() -> None:
    odo = Odometry()
    odo.reset(2, start=np.array([[100.0, 100.0, 0.0], [200.0, 300.0, 1.0]]))
    assert np.array_equal(odo.poses[:, :2], [[100.0, 100.0], [200.0, 300.0]])
    odo.update(np.array([[2.0, 2.0], [0.0, 0.0]]), np.zeros((2, 5)))
    assert odo.poses[0, :2] == pytest.approx([102.0, 100.0])


# -- the push -------------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_push_displaces_every_robot_once_by_its_distance_off_the_walls(backend: str) -> None:
    pytest.importorskip("numba") if backend == "numba" else None
    push = Perturbation(step=30, distance=25.0, seed=4)
    config = MazeConfig(perturbation=push, backend=backend)
    rng = np.random.default_rng(1)
    actions = np.round(rng.uniform(-1, 3, (16, 40, 2)), 1)
    _, pushed, _ = _drive(actions, config)
    _, calm, _ = _drive(actions, MazeConfig(backend=backend))
    assert np.array_equal(pushed[:, :29], calm[:, :29])
    jump = np.linalg.norm(pushed[:, 29, :2] - calm[:, 29, :2], axis=1)
    assert np.all((np.isclose(jump, 25.0)) | np.isclose(jump, 12.5) | (jump == 0.0))
    assert (jump > 0).mean() > 0.8
    assert np.array_equal(pushed[:, 29, 2], calm[:, 29, 2])  # the heading is kept
    layout = BatchSimulator(n=1).layout
    assert not layout.disc_overlaps_wall(pushed[:, 29, :2], 10.0).any()


def test_the_push_is_the_same_for_both_backends_and_seeds_and_the_odometry_misses_it() -> None:
    pytest.importorskip("numba")
    push = Perturbation(step=10, distance=30.0, seed=7)
    actions = np.full((6, 20, 2), 1.0)
    obs_a, poses_a, _ = _drive(actions, MazeConfig(perturbation=push, backend="numpy"))
    obs_b, poses_b, _ = _drive(actions, MazeConfig(perturbation=push, backend="numba"))
    assert np.allclose(poses_a, poses_b) and np.allclose(obs_a, obs_b, atol=1e-3)
    estimate = dead_reckon(actions, obs_a)
    drift = np.linalg.norm(estimate[:, -1, :2] - poses_a[:, -2, :2], axis=1)
    assert np.allclose(drift[drift > 0], 30.0, atol=1e-6) or np.allclose(drift[drift > 0], 15.0, atol=1e-6)


def test_the_observation_after_a_push_is_read_at_the_new_place() -> None:
    push = Perturbation(step=1, distance=30.0, seed=0)
    sim = BatchSimulator(config=MazeConfig(perturbation=push), n=3)
    sim.reset()
    obs = sim.step(np.zeros((3, 2)))
    fresh = BatchSimulator(n=3)
    fresh.reset(sim.poses)
    assert np.allclose(obs[:, :3], fresh.reset(sim.poses)[:, :3])


def test_perturbation_validates() -> None:
    with pytest.raises(ValueError, match="step"):
        Perturbation(step=0)
    with pytest.raises(ValueError, match="distance"):
        Perturbation(distance=-1.0)
