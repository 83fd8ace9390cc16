"""The single-robot Gymnasium env, its registration, the protocols and the conformance check."""

from __future__ import annotations

import math
import re
import runpy
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from langqd.envs import (
    SEMANTIC_MAZE_ID,
    MazeConfig,
    MazeLayout,
    Pose,
    SemanticEnv,
    SemanticLayout,
    SemanticMazeEnv,
    SemanticMazeVectorEnv,
    TileGrid,
    check_semantic_env,
    paper_layout,
    register_envs,
)
from langqd.errors import ConfigError, InputError

DOC = Path(__file__).resolve().parents[2] / "docs" / "extending" / "env.md"


def _actions(n: int, seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-4.0, 4.0, size=(n, 2)).astype(np.float32)


def test_check_semantic_env_passes() -> None:
    check_semantic_env(SemanticMazeEnv())
    check_semantic_env(SemanticMazeEnv(render_mode="rgb_array"))


def test_spaces() -> None:
    env = SemanticMazeEnv(config=MazeConfig(laser_range=80.0, max_wheel_speed=3.0))
    assert env.observation_space.shape == (5,)
    assert env.observation_space.dtype == np.float32
    np.testing.assert_array_equal(env.observation_space.high, [80, 80, 80, 1, 1])
    np.testing.assert_array_equal(env.observation_space.low, np.zeros(5))
    assert env.action_space.shape == (2,)
    np.testing.assert_array_equal(env.action_space.high, [3, 3])
    np.testing.assert_array_equal(env.action_space.low, [-3, -3])


def test_reset_and_info_pose() -> None:
    env = SemanticMazeEnv()
    obs, info = env.reset(seed=1)
    assert obs.shape == (5,) and obs.dtype == np.float32
    assert info["pose"].shape == (3,) and info["pose"].dtype == np.float64
    start = env.layout.start
    np.testing.assert_allclose(info["pose"], [start.x, start.y, start.theta])
    obs, reward, terminated, truncated, info = env.step(np.array([2.0, 2.0], dtype=np.float32))
    assert reward == 0.0 and terminated is False and truncated is False
    assert info["pose"].shape == (3,)
    np.testing.assert_array_equal(env.position, info["pose"][:2])
    assert env.position[1] > start.y  # heading +45 deg with y down: moves down-right
    lo, hi = env.bd_bounds
    np.testing.assert_array_equal(lo, [0, 0])
    np.testing.assert_array_equal(hi, [600, 600])
    assert env.simulator.n == 1


def test_reset_pose_option() -> None:
    env = SemanticMazeEnv()
    _, info = env.reset(options={"pose": [300.0, 300.0, 0.0]})
    np.testing.assert_allclose(info["pose"], [300.0, 300.0, 0.0])
    with pytest.raises(InputError, match="shape"):
        env.reset(options={"pose": [1.0, 2.0]})
    with pytest.raises(InputError, match="wall"):
        env.reset(options={"pose": [5.0, 5.0, 0.0]})
    with pytest.raises(InputError, match="unknown reset options"):
        env.reset(options={"start": [1.0, 2.0, 0.0]})


def test_same_seed_same_trajectory() -> None:
    actions = _actions(120)

    def run() -> tuple[np.ndarray, np.ndarray]:
        env = SemanticMazeEnv()
        obs, info = env.reset(seed=7)
        observations, poses = [obs], [info["pose"]]
        for a in actions:
            obs, _, _, _, info = env.step(a)
            observations.append(obs)
            poses.append(info["pose"])
        return np.stack(observations), np.stack(poses)

    o1, p1 = run()
    o2, p2 = run()
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(p1, p2)
    assert np.ptp(p1[:, 0]) > 0  # it moved


def test_truncation_at_episode_steps() -> None:
    env = SemanticMazeEnv(config=MazeConfig(episode_steps=7))
    env.reset()
    flags = [env.step(np.ones(2, dtype=np.float32))[3] for _ in range(7)]
    assert flags == [False] * 6 + [True]
    env.reset()
    assert env.step(np.ones(2, dtype=np.float32))[3] is False


def test_default_episode_length_is_400() -> None:
    env = SemanticMazeEnv()
    env.reset()
    truncated = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(400)]
    assert not any(truncated[:-1]) and truncated[-1]


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([np.nan, 1.0]), "not finite"),
        (np.array([1.0, np.inf]), "not finite"),
        (np.array([1.0, -np.inf]), "not finite"),
        (np.zeros(3), r"shape \(2,\)"),
        (np.zeros((1, 2)), r"shape \(2,\)"),
    ],
)
def test_bad_actions(action: np.ndarray, match: str) -> None:
    env = SemanticMazeEnv()
    env.reset()
    with pytest.raises(InputError, match=match):
        env.step(action)


def test_actions_are_clipped() -> None:
    a, b = SemanticMazeEnv(), SemanticMazeEnv()
    a.reset()
    b.reset()
    _, _, _, _, ia = a.step(np.array([100.0, 100.0], dtype=np.float32))
    _, _, _, _, ib = b.step(np.array([4.0, 4.0], dtype=np.float32))
    np.testing.assert_array_equal(ia["pose"], ib["pose"])


def test_returned_data_is_fresh() -> None:
    env = SemanticMazeEnv()
    obs, info = env.reset()
    obs2, _, _, _, info2 = env.step(np.ones(2, dtype=np.float32))
    assert not np.shares_memory(obs, obs2)
    assert not np.shares_memory(info["pose"], info2["pose"])


def test_bad_render_mode_and_render_without_mode() -> None:
    with pytest.raises(ConfigError, match="render_mode"):
        SemanticMazeEnv(render_mode="human")
    with pytest.raises(ConfigError, match="rgb_array"):
        SemanticMazeEnv().render()


def test_seeding_api() -> None:
    env = SemanticMazeEnv()
    env.reset(seed=5)
    a = env.np_random.random()
    env.reset(seed=5)
    assert env.np_random.random() == a
    assert env.np_random_seed == 5


def test_make_and_make_vec_after_register_twice() -> None:
    spec = register_envs()
    assert register_envs() is spec  # idempotent
    assert spec.id == SEMANTIC_MAZE_ID and spec.max_episode_steps is None
    env = gymnasium.make(SEMANTIC_MAZE_ID, config=MazeConfig(episode_steps=3))
    assert isinstance(env.unwrapped, SemanticMazeEnv)
    env.reset(seed=0)
    assert [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(3)] == [False, False, True]
    check_semantic_env(gymnasium.make(SEMANTIC_MAZE_ID, render_mode="rgb_array"))
    envs = gymnasium.make_vec(SEMANTIC_MAZE_ID, num_envs=4, vectorization_mode="vector_entry_point")
    assert isinstance(envs, gymnasium.vector.VectorEnv)
    assert isinstance(envs, SemanticMazeVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (4, 5) and info["pose"].shape == (4, 3)
    envs.close()
    env.close()


def test_register_conflict_is_a_config_error() -> None:
    register_envs()
    saved = gymnasium.registry.pop(SEMANTIC_MAZE_ID)
    try:
        gymnasium.register(id=SEMANTIC_MAZE_ID, entry_point="gymnasium.envs.classic_control:CartPoleEnv")
        with pytest.raises(ConfigError, match="already registered"):
            register_envs()
    finally:
        gymnasium.registry[SEMANTIC_MAZE_ID] = saved


def test_protocols() -> None:
    layout = paper_layout()
    assert isinstance(layout, SemanticLayout)
    env = SemanticMazeEnv()
    assert isinstance(env, SemanticEnv)
    assert isinstance(env.layout, SemanticLayout)
    assert not isinstance(object(), SemanticLayout)
    assert not isinstance(gymnasium.make("CartPole-v1").unwrapped, SemanticEnv)


class _NoPose(SemanticMazeEnv):
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, object]]:
        obs, reward, terminated, truncated, info = super().step(action)
        del info["pose"]
        return obs, reward, terminated, truncated, info


class _Noisy(SemanticMazeEnv):
    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, object]]:
        jitter = np.random.default_rng().uniform(-1.0, 1.0, 2).astype(np.float32)  # unseeded: non-deterministic
        return super().step(np.asarray(action, dtype=np.float32) + jitter)


def test_check_rejects_broken_envs() -> None:
    with pytest.raises(AssertionError, match="pose"):
        check_semantic_env(_NoPose())
    with pytest.raises(AssertionError):
        check_semantic_env(_Noisy())
    with pytest.raises(AssertionError, match="SemanticEnv"):
        check_semantic_env(gymnasium.make("CartPole-v1"))
    with pytest.raises(InputError, match=r"gymnasium\.Env"):
        check_semantic_env(object())  # type: ignore[arg-type]


def test_custom_layout_runs() -> None:
    layout = MazeLayout(
        name="box",
        walls=np.array([[0, 0, 300, 20], [0, 280, 300, 300], [0, 20, 20, 280], [280, 20, 300, 280]], dtype=float),
        start=Pose(150.0, 150.0, math.pi / 2),
        tiles=TileGrid((("red", "blue"),), bounds=(0.0, 0.0, 300.0, 300.0)),  # world frame: the whole square
        objects=(),
        world_size=300.0,
    )
    check_semantic_env(SemanticMazeEnv(layout=layout, config=MazeConfig(episode_steps=20)))


def test_docs_code_blocks_run(tmp_path: Path) -> None:
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.DOTALL)
    assert blocks, f"no python code blocks in {DOC}"
    script = tmp_path / "env_md.py"
    script.write_text("\n".join(blocks), encoding="utf-8")
    runpy.run_path(str(script), run_name="docs_env_md")
