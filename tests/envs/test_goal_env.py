"""The goal-conditioned form of the maze: Dict observations, compute_reward, mission, registration, options."""

from __future__ import annotations

import functools
import math
import re
import subprocess
import sys
import textwrap
import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from langqd.envs import (
    SEMANTIC_MAZE_GOAL_ID,
    SEMANTIC_MAZE_ID,
    GoalMazeEnv,
    MazeConfig,
    SemanticMazeEnv,
    generate_maze,
    paper_layout,
    reachable_mask,
    register_envs,
)
from langqd.errors import ConfigError, InputError

NORMALISATION_WARNING = "recommend using a symmetric and normalized space"
WRAPPER_WARNING = "is different from the unwrapped version"
SPEC_WARNING = "Not able to test alternative render modes"
ANSI = re.compile(r"\x1b\[[0-9;]*m")


def _check_env_warnings(env: Any, **kwargs: Any) -> list[str]:
    """Run gymnasium's check_env and return the messages it warned."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **kwargs)
    return [ANSI.sub("", str(w.message)) for w in caught]


def _unexpected(messages: list[str], *allowed: str) -> list[str]:
    return [m for m in messages if not any(a in m for a in allowed)]


@functools.cache
def _env(reward_type: str = "sparse", threshold: float | None = None) -> GoalMazeEnv:
    """A shared env for the property tests (compute_reward reads no state but the settings)."""
    return GoalMazeEnv(reward_type=reward_type, distance_threshold=threshold)  # type: ignore[arg-type]


# -- conformance --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"normalize_actions": True},
        {"reward_type": "dense", "terminate_on_success": True, "goal": (500.0, 100.0)},
        {"render_mode": "rgb_array", "mission": "Go to the sofa."},
    ],
    ids=["default", "normalised", "dense-terminating", "render"],
)
def test_check_env_passes_on_the_raw_env(kwargs: dict[str, Any]) -> None:
    env = GoalMazeEnv(**kwargs)
    messages = _check_env_warnings(env, skip_render_check=env.render_mode is None)
    allowed = [SPEC_WARNING] if env.render_mode else []
    if not env.normalize_actions:
        allowed.append(NORMALISATION_WARNING)
    assert not _unexpected(messages, *allowed), messages
    if env.normalize_actions:
        assert messages == []  # [-1, 1] actions: nothing at all to say


@pytest.mark.parametrize("kwargs", [{}, {"normalize_actions": True}, {"render_mode": "rgb_array"}])
def test_check_env_passes_through_gymnasium_make(kwargs: dict[str, Any]) -> None:
    env = gymnasium.make(SEMANTIC_MAZE_GOAL_ID, **kwargs)
    assert isinstance(env.unwrapped, GoalMazeEnv)
    messages = _check_env_warnings(env, skip_render_check=env.render_mode is None)
    allowed = [WRAPPER_WARNING] + ([] if kwargs.get("normalize_actions") else [NORMALISATION_WARNING])
    assert not _unexpected(messages, *allowed), messages
    env.close()


def test_spec_has_max_episode_steps_and_truncation_agrees() -> None:
    spec = gymnasium.spec(SEMANTIC_MAZE_GOAL_ID)
    assert spec.max_episode_steps == 400 == MazeConfig().episode_steps
    assert spec.entry_point == "langqd.envs._goal_env:GoalMazeEnv"
    # the original id is left without a TimeLimit (its env truncates itself; make_vec would pass the
    # limit to SemanticMazeVectorEnv): unchanged behaviour
    assert gymnasium.spec(SEMANTIC_MAZE_ID).max_episode_steps is None
    env = gymnasium.make(SEMANTIC_MAZE_GOAL_ID, goal=(500.0, 100.0))
    assert env.spec is not None and env.spec.max_episode_steps == 400
    env.reset(seed=0)
    ends = []
    for _ in range(400):
        _, _, terminated, truncated, _ = env.step(np.array([2.0, 1.5], dtype=np.float32))
        ends.append((terminated, truncated))
    assert ends[-1] == (False, True)
    assert all(e == (False, False) for e in ends[:-1])
    env.close()


def test_make_vec_batches_the_dict_observations() -> None:
    envs = gymnasium.make_vec(SEMANTIC_MAZE_GOAL_ID, num_envs=3, vectorization_mode="sync", normalize_actions=True)
    obs, info = envs.reset(seed=0)
    assert obs["observation"].shape == (3, 5) and obs["desired_goal"].shape == (3, 2)
    assert len(set(map(tuple, obs["desired_goal"].tolist()))) == 3  # one seed per sub-env: distinct goals
    assert list(info["mission"]) and all(isinstance(m, str) for m in info["mission"])
    _, reward, terminated, truncated, _ = envs.step(np.zeros((3, 2), dtype=np.float32))
    assert reward.shape == (3,) and set(reward.tolist()) <= {0.0, -1.0}
    assert not terminated.any() and not truncated.any()
    envs.close()


def test_registration_is_idempotent_and_in_a_fresh_interpreter() -> None:
    spec = gymnasium.spec(SEMANTIC_MAZE_GOAL_ID)
    register_envs()
    assert gymnasium.spec(SEMANTIC_MAZE_GOAL_ID) is spec
    code = f"""
        import gymnasium
        env = gymnasium.make("langqd.envs:{SEMANTIC_MAZE_GOAL_ID}", normalize_actions=True)
        assert type(env.unwrapped).__name__ == "GoalMazeEnv", env
        assert env.spec.max_episode_steps == 400
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
        print("ok")
        """
    proc = subprocess.run(
        [sys.executable, "-W", "error", "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok")


def test_a_taken_goal_id_is_reported_and_the_other_id_kept() -> None:
    original = gymnasium.registry.pop(SEMANTIC_MAZE_GOAL_ID)
    try:
        gymnasium.register(id=SEMANTIC_MAZE_GOAL_ID, entry_point="gymnasium.envs.classic_control:CartPoleEnv")
        with pytest.raises(ConfigError, match=r"SemanticMazeGoal-v0.*already registered"):
            register_envs()
        assert gymnasium.spec(SEMANTIC_MAZE_ID).entry_point.endswith("SemanticMazeEnv")
    finally:
        gymnasium.registry[SEMANTIC_MAZE_GOAL_ID] = original


# -- observations and the reuse of the base env -------------------------------------------------
def test_dict_observation_keys_shapes_and_dtypes() -> None:
    env = GoalMazeEnv(goal=(500.0, 100.0))
    space = env.observation_space
    assert isinstance(space, gymnasium.spaces.Dict)
    assert set(space.keys()) == {"observation", "achieved_goal", "desired_goal"}
    assert space["observation"] == SemanticMazeEnv().observation_space
    for key in ("achieved_goal", "desired_goal"):
        box = space[key]
        assert box.shape == (2,) and box.dtype == np.float64
        np.testing.assert_array_equal(box.low, [0, 0])
        np.testing.assert_array_equal(box.high, [600, 600])
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert obs["observation"].shape == (5,) and obs["observation"].dtype == np.float32
    assert obs["achieved_goal"].shape == (2,) and obs["achieved_goal"].dtype == np.float64
    np.testing.assert_array_equal(obs["achieved_goal"], [60.0, 450.0])
    np.testing.assert_array_equal(obs["desired_goal"], [500.0, 100.0])
    assert space.contains(obs)
    assert set(info) >= {"pose", "mission", "is_success", "distance"}


def test_the_simulation_is_the_base_envs() -> None:
    actions = np.random.default_rng(0).uniform(-4.0, 4.0, size=(120, 2)).astype(np.float32)
    goal_env, base = GoalMazeEnv(), SemanticMazeEnv()
    obs, _ = goal_env.reset(seed=3)
    base_obs, _ = base.reset(seed=3)
    np.testing.assert_array_equal(obs["observation"], base_obs)
    for action in actions:
        obs, _, _, truncated, info = goal_env.step(action)
        base_obs, _, _, base_truncated, base_info = base.step(action)
        np.testing.assert_array_equal(obs["observation"], base_obs)
        np.testing.assert_array_equal(info["pose"], base_info["pose"])
        np.testing.assert_array_equal(obs["achieved_goal"], base_info["pose"][:2])
        assert truncated == base_truncated
    assert goal_env.maze_env.simulator.steps == 120


def test_reset_pose_option_reaches_the_base_env() -> None:
    env = GoalMazeEnv(goal=(500.0, 100.0))
    obs, info = env.reset(options={"pose": [300.0, 300.0, 0.0]})
    np.testing.assert_allclose(info["pose"], [300.0, 300.0, 0.0])
    np.testing.assert_array_equal(obs["achieved_goal"], [300.0, 300.0])


def test_same_seed_same_episode() -> None:
    actions = np.random.default_rng(1).uniform(-1.0, 1.0, size=(50, 2)).astype(np.float32)

    def episode(seed: int) -> list[Any]:
        env = GoalMazeEnv(normalize_actions=True, reward_type="dense")
        obs, info = env.reset(seed=seed)
        out: list[Any] = [obs["desired_goal"].tolist(), info["mission"]]
        for a in actions:
            obs, reward, *_ = env.step(a)
            out.append((obs["achieved_goal"].tolist(), reward))
        return out

    assert episode(7) == episode(7)
    assert episode(7)[0] != episode(8)[0]


# -- rewards ---------------------------------------------------------------------------------------
points = arrays(np.float64, st.tuples(st.integers(1, 16), st.just(2)), elements=st.floats(0.0, 600.0))


@settings(max_examples=60, deadline=None)
@given(achieved=points, data=st.data(), reward_type=st.sampled_from(["sparse", "dense"]))
def test_compute_reward_batched_equals_per_sample_and_matches_the_definition(
    achieved: np.ndarray, data: st.DataObject, reward_type: str
) -> None:
    desired = data.draw(arrays(np.float64, achieved.shape, elements=st.floats(0.0, 600.0)))
    env = _env(reward_type)
    batch = env.compute_reward(achieved, desired, [{}] * len(achieved))
    assert isinstance(batch, np.ndarray) and batch.shape == (len(achieved),)
    single = np.array([env.compute_reward(a, d, {}) for a, d in zip(achieved, desired, strict=True)])
    np.testing.assert_array_equal(batch, single)
    distance = np.linalg.norm(achieved - desired, axis=-1)
    if reward_type == "sparse":
        expected = np.where(distance <= env.distance_threshold, 0.0, -1.0)
        np.testing.assert_array_equal(batch, expected)
        assert set(np.unique(batch)) <= {0.0, -1.0}
    else:
        np.testing.assert_allclose(batch, -distance, rtol=1e-12, atol=1e-9)
    # one goal against a batch broadcasts
    np.testing.assert_array_equal(
        env.compute_reward(achieved, desired[0], None),
        env.compute_reward(achieved, np.broadcast_to(desired[0], achieved.shape), None),
    )
    success = env.compute_terminated(achieved, desired, None)
    assert success.shape == batch.shape and not success.any()  # terminate_on_success is False
    assert not env.compute_truncated(achieved, desired, None).any()


def test_sparse_reward_boundary_and_scalar_results() -> None:
    env = _env("sparse", 10.0)
    assert env.compute_reward([0.0, 0.0], [6.0, 8.0], {}) == 0.0  # exactly on the radius: success
    assert env.compute_reward([0.0, 0.0], [6.0, 8.001], {}) == -1.0
    assert isinstance(env.compute_reward([0.0, 0.0], [1.0, 1.0], {}), np.floating)
    assert _env("dense").compute_reward([0.0, 0.0], [3.0, 4.0], {}) == -5.0


def test_default_threshold_is_the_evaluation_success_radius() -> None:
    from langqd.evaluate.report import SUCCESS_RADIUS

    env = GoalMazeEnv()
    assert env.distance_threshold == pytest.approx(SUCCESS_RADIUS * paper_layout().diagonal)
    assert env.distance_threshold == pytest.approx(42.43, abs=0.01)
    small = generate_maze(seed=0, world_size=300.0)
    assert GoalMazeEnv(layout=small).distance_threshold == pytest.approx(0.05 * small.diagonal)


def test_step_reward_is_compute_reward_of_the_observation() -> None:
    for reward_type in ("sparse", "dense"):
        env = GoalMazeEnv(reward_type=reward_type, goal=(120.0, 520.0))
        env.reset(seed=0)
        for _ in range(60):
            obs, reward, _, _, info = env.step(np.array([2.0, 2.0], dtype=np.float32))
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            assert isinstance(reward, float)
            assert info["distance"] == pytest.approx(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
            assert info["is_success"] == (
                reward == 0.0 if reward_type == "sparse" else -reward <= env.distance_threshold
            )


@pytest.mark.parametrize("flag", [False, True])
def test_success_terminates_only_with_the_flag(flag: bool) -> None:
    # driving (2, 2) from the start goes down-right, to (130.7, 520.7) at step 50
    env = GoalMazeEnv(goal=(130.0, 520.0), terminate_on_success=flag)
    obs, info = env.reset(seed=0)
    assert not info["is_success"]
    steps, rewards, terminated = 0, [], False
    while not terminated and steps < 100:
        obs, reward, terminated, truncated, info = env.step(np.array([2.0, 2.0], dtype=np.float32))
        rewards.append(reward)
        steps += 1
        assert not truncated
        if info["is_success"] and not flag:
            assert not terminated
    assert 0.0 in rewards and -1.0 in rewards  # the sparse reward is not always 0
    first_success = rewards.index(0.0) + 1
    if flag:
        assert terminated and steps == first_success
        assert env.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info)
    else:
        assert not terminated and steps == 100
        assert not env.compute_terminated(obs["achieved_goal"], obs["desired_goal"], info)


# -- missions ----------------------------------------------------------------------------------------
def test_mission_in_info_from_construction_reset_or_default() -> None:
    env = GoalMazeEnv(mission="Go to the sofa.", goal=(500.0, 100.0))
    _, info = env.reset(seed=0)
    assert info["mission"] == env.mission == "Go to the sofa."
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["mission"] == "Go to the sofa."
    _, info = env.reset(options={"mission": "Stop near the bed.", "goal": (490.0, 530.0)})
    assert info["mission"] == "Stop near the bed."
    np.testing.assert_array_equal(env.goal, [490.0, 530.0])
    _, info = env.reset()  # reset options hold for their episode only
    assert info["mission"] == "Go to the sofa."
    np.testing.assert_array_equal(env.goal, [500.0, 100.0])

    free = GoalMazeEnv()
    _, info = free.reset(options={"goal": (500.0, 60.0)})
    assert info["mission"] == "Go to the blue tile, near the sofa." == free.default_mission((500.0, 60.0))
    _, info = free.reset(seed=4)  # a sampled goal gets its own default mission
    assert info["mission"] == free.default_mission(free.goal)
    assert info["mission"].startswith("Go to the ") and "tile" in info["mission"]


def test_default_mission_names_a_near_object_only() -> None:
    env = GoalMazeEnv()
    assert env.default_mission((500.0, 60.0)) == "Go to the blue tile, near the sofa."
    # (300, 190) is 37.5 annotation units from the statue, the nearest object: farther than "near" (30)
    assert env.default_mission((300.0, 190.0)) == "Go to the green tile."
    layout = generate_maze(seed=2, objects=0)
    _, info = GoalMazeEnv(layout=layout).reset(seed=0)
    assert re.fullmatch(r"Go to the \w+ tile\.", info["mission"]), info["mission"]


# -- actions ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [4.0, 2.5])
def test_normalised_actions_scale_to_the_wheel_limit(speed: float) -> None:
    config = MazeConfig(max_wheel_speed=speed)
    env = GoalMazeEnv(config=config, normalize_actions=True, goal=(500.0, 100.0))
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    raw = GoalMazeEnv(config=config, goal=(500.0, 100.0))
    assert raw.action_space == SemanticMazeEnv(config=config).action_space
    base = SemanticMazeEnv(config=config)
    rng = np.random.default_rng(0)
    normalised = [np.array([1.0, 1.0]), np.array([-1.0, 1.0]), np.array([0.5, -0.25])]
    normalised += list(rng.uniform(-1.0, 1.0, size=(40, 2)))
    env.reset(seed=0)
    base.reset(seed=0)
    for a in normalised:
        obs, *_ = env.step(a.astype(np.float32))
        base_obs, *_, info = base.step(a.astype(np.float32).astype(np.float64) * speed)
        np.testing.assert_array_equal(env.pose, info["pose"])
        np.testing.assert_array_equal(obs["observation"], base_obs)
    # 1.0 is exactly the wheel limit: the same next pose as the raw command
    for first in (env, raw, base):
        first.reset(seed=0)
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    raw.step(np.array([speed, speed], dtype=np.float32))
    np.testing.assert_array_equal(env.pose, raw.pose)
    assert np.linalg.norm(env.position - [60.0, 450.0]) == pytest.approx(speed)


# -- goal sampling ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout_name", ["paper", "generated"])
def test_seeded_goals_are_deterministic_and_reachable(layout_name: str) -> None:
    layout = paper_layout() if layout_name == "paper" else generate_maze(rows=4, cols=6, loops=2, seed=5)
    env = GoalMazeEnv(layout=layout)
    radius = env.config.robot_radius
    mask = reachable_mask(layout, radius)
    cell = 1.0 / layout.scale
    start = np.array([layout.start.x, layout.start.y])
    goals = []
    for seed in range(60):
        obs, _ = env.reset(seed=seed)
        goal = obs["desired_goal"]
        again, _ = GoalMazeEnv(layout=layout).reset(seed=seed)
        np.testing.assert_array_equal(again["desired_goal"], goal)
        assert not layout.point_in_wall(goal)
        assert not layout.disc_overlaps_wall(goal, radius), goal
        assert mask[int(goal[1] // cell), int(goal[0] // cell)], f"goal {goal} is not reachable from the start"
        assert np.linalg.norm(goal - start) > env.distance_threshold
        goals.append(goal)
    spread = np.array(goals)
    assert len({tuple(g) for g in spread.tolist()}) == 60
    assert spread.std(axis=0).min() > 0.15 * layout.world_size  # spread over the maze, not one corner


def test_unseeded_resets_continue_the_seeded_stream() -> None:
    env = GoalMazeEnv()
    first, _ = env.reset(seed=11)
    second, _ = env.reset()
    assert not np.array_equal(first["desired_goal"], second["desired_goal"])
    replay = GoalMazeEnv()
    replay.reset(seed=11)
    again, _ = replay.reset()
    np.testing.assert_array_equal(again["desired_goal"], second["desired_goal"])


# -- rendering --------------------------------------------------------------------------------------------
def test_render_draws_the_goal_on_the_base_picture() -> None:
    env = GoalMazeEnv(render_mode="rgb_array", goal=(500.0, 100.0))
    env.reset(seed=0)
    frame = env.render()
    base = env.maze_env.render()
    assert frame.shape == base.shape == (600, 600, 3) and frame.dtype == np.uint8
    changed = np.argwhere(np.any(frame != base, axis=-1))
    assert len(changed) > 0
    assert np.all(np.abs(np.linalg.norm(changed[:, ::-1] + 0.5 - [500.0, 100.0], axis=-1)) <= 44.0)
    with pytest.raises(ConfigError, match="render_mode"):
        GoalMazeEnv().render()


# -- bad arguments ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"reward_type": "shaped"}, "reward_type must be one of"),
        ({"distance_threshold": 0.0}, "distance_threshold must be a positive"),
        ({"distance_threshold": -3.0}, "distance_threshold must be a positive"),
        ({"distance_threshold": math.nan}, "distance_threshold must be a positive"),
        ({"distance_threshold": "42"}, "distance_threshold must be a positive"),
        ({"distance_threshold": True}, "distance_threshold must be a positive"),
        ({"mission": ""}, "mission must be a non-empty"),
        ({"mission": 3}, "mission must be a non-empty"),
        ({"goal": (5.0, 5.0)}, "inside a wall"),
        ({"goal": (700.0, 100.0)}, "outside the maze"),
        ({"goal": (1.0, 2.0, 3.0)}, r"shape \(2,\)"),
        ({"goal": ("a", "b")}, "two numbers"),
        ({"goal": (math.inf, 100.0)}, "finite"),
        ({"normalize_actions": "yes"}, "normalize_actions must be True or False"),
        ({"terminate_on_success": 1}, "terminate_on_success must be True or False"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_constructor_arguments_raise_config_error(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        GoalMazeEnv(**kwargs)


def test_bad_reset_options_step_and_goals_raise_input_error() -> None:
    env = GoalMazeEnv()
    with pytest.raises(InputError, match="call reset"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(InputError, match="unknown reset options"):
        env.reset(options={"target": (1.0, 2.0)})
    with pytest.raises(InputError, match="inside a wall"):
        env.reset(options={"goal": (10.0, 10.0)})
    with pytest.raises(InputError, match="mission"):
        env.reset(options={"mission": ""})
    with pytest.raises(InputError, match="wall"):
        env.reset(options={"pose": [5.0, 5.0, 0.0]})
    env.reset(seed=0)
    with pytest.raises(InputError, match=r"shape \(2,\)"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(InputError, match="axis of 2"):
        env.compute_reward(np.zeros((4, 3)), np.zeros((4, 3)), None)
    with pytest.raises(InputError, match="do not broadcast"):
        env.compute_reward(np.zeros((4, 2)), np.zeros((3, 2)), None)


def test_too_large_a_threshold_leaves_no_goal_to_sample() -> None:
    env = GoalMazeEnv(distance_threshold=5000.0)
    with pytest.raises(InputError, match="found no reachable goal"):
        env.reset(seed=0)
    _, info = env.reset(options={"goal": (500.0, 100.0)})  # a given goal is always fine
    assert info["is_success"]
