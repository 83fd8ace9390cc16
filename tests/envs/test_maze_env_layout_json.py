"""``SemanticMazeEnv`` takes a layout as JSON data (what an EnvSpec's kwargs, e.g. a Minari dataset's, can hold)."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

from langqd.envs import SEMANTIC_MAZE_ID, MazeConfig, SemanticMazeEnv, generate_maze, layout_to_json, register_envs
from langqd.errors import LayoutError

MAZE = generate_maze(3, 3, loops=1, seed=4, objects=["lamp", "piano"], name="small")


def test_make_with_a_json_layout_builds_that_maze() -> None:
    env = gymnasium.make(SEMANTIC_MAZE_ID, layout=layout_to_json(MAZE), config={"episode_steps": 12})
    assert layout_to_json(env.unwrapped.layout) == layout_to_json(MAZE)
    assert env.unwrapped.config == MazeConfig(episode_steps=12)
    direct = SemanticMazeEnv(MAZE, MazeConfig(episode_steps=12))
    obs, _ = env.reset(seed=0)
    expected, _ = direct.reset(seed=0)
    for _ in range(12):
        np.testing.assert_array_equal(obs, expected)
        obs, *_ = env.step(np.array([2.0, 1.5], dtype=np.float32))
        expected, *_ = direct.step(np.array([2.0, 1.5], dtype=np.float32))
    np.testing.assert_array_equal(env.unwrapped.pose, direct.pose)


def test_a_spec_with_the_layout_survives_json() -> None:
    """The spec's JSON (what Minari stores) gives back an env of the same maze."""
    spec = EnvSpec(
        id=SEMANTIC_MAZE_ID,
        entry_point=register_envs().entry_point,
        kwargs={"layout": layout_to_json(MAZE), "config": MazeConfig(episode_steps=5).model_dump(mode="json")},
    )
    again = EnvSpec.from_json(spec.to_json())
    assert json.loads(spec.to_json()) == json.loads(again.to_json())
    assert layout_to_json(gymnasium.make(again).unwrapped.layout) == layout_to_json(MAZE)


def test_a_bad_json_layout_names_the_field() -> None:
    data = layout_to_json(MAZE)
    data["walls"] = [[0, 0, -1, 5]]
    with pytest.raises(LayoutError, match=r"layout: walls\[0\]"):
        SemanticMazeEnv(data)
