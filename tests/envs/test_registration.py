"""Importing ``langqd.envs`` registers the maze with Gymnasium, and the action space is the applied range.

The import-time tests run in fresh interpreters: in this process ``langqd.envs`` is long imported.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest
from gymnasium.wrappers import RescaleAction

from langqd.envs import SEMANTIC_MAZE_ID, MazeConfig, SemanticMazeEnv, SemanticMazeVectorEnv


def _fresh(code: str) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a new interpreter with every warning an error."""
    return subprocess.run(
        [sys.executable, "-W", "error", "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def _assert_ok(proc: subprocess.CompletedProcess[str]) -> None:
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().endswith("ok"), proc.stdout


def test_fresh_interpreter_has_no_id_before_the_import() -> None:
    # the control for the tests below: gymnasium alone does not know the id
    proc = _fresh(f"""
        import gymnasium
        try:
            gymnasium.make({SEMANTIC_MAZE_ID!r})
        except gymnasium.error.NamespaceNotFound:
            print("ok")
        """)
    _assert_ok(proc)


def test_make_after_import() -> None:
    proc = _fresh(f"""
        import gymnasium
        import langqd.envs

        env = gymnasium.make({SEMANTIC_MAZE_ID!r})
        assert type(env.unwrapped).__name__ == "SemanticMazeEnv", env
        env.reset(seed=0)
        env.close()
        print("ok")
        """)
    _assert_ok(proc)


def test_attribute_access_through_lazy_langqd_registers() -> None:
    # ``import langqd`` stays fast (subpackages load on first use); naming ``langqd.envs`` imports it
    proc = _fresh(f"""
        import sys
        import gymnasium
        import langqd

        assert "langqd.envs" not in sys.modules
        gymnasium.register_envs(langqd.envs)
        gymnasium.make({SEMANTIC_MAZE_ID!r}).close()
        print("ok")
        """)
    _assert_ok(proc)


def test_register_envs_with_the_module() -> None:
    proc = _fresh(f"""
        import gymnasium
        import langqd.envs

        gymnasium.register_envs(langqd.envs)
        gymnasium.register_envs(langqd.envs)
        env = gymnasium.make({SEMANTIC_MAZE_ID!r})
        vec = gymnasium.make_vec({SEMANTIC_MAZE_ID!r}, num_envs=3, vectorization_mode="vector_entry_point")
        assert isinstance(env.unwrapped, langqd.envs.SemanticMazeEnv)
        assert isinstance(vec, langqd.envs.SemanticMazeVectorEnv)
        vec.close()
        env.close()
        print("ok")
        """)
    _assert_ok(proc)


def test_module_prefixed_id_imports_the_package() -> None:
    proc = _fresh(f"""
        import sys
        import gymnasium

        assert "langqd.envs" not in sys.modules
        env = gymnasium.make("langqd.envs:{SEMANTIC_MAZE_ID}")
        assert "langqd.envs" in sys.modules
        assert type(env.unwrapped).__name__ == "SemanticMazeEnv"
        assert env.spec.id == {SEMANTIC_MAZE_ID!r}
        env.close()
        print("ok")
        """)
    _assert_ok(proc)


def test_reimport_and_reregister_are_silent_and_keep_the_spec() -> None:
    # -W error: gymnasium's "Overriding environment ... already in registry" would fail this
    proc = _fresh(f"""
        import importlib
        import gymnasium
        import langqd.envs
        import langqd.envs._registration as reg

        spec = gymnasium.spec({SEMANTIC_MAZE_ID!r})
        importlib.reload(reg)
        importlib.reload(langqd.envs)
        assert langqd.envs.register_envs() is spec
        assert gymnasium.spec({SEMANTIC_MAZE_ID!r}) is spec
        print("ok")
        """)
    _assert_ok(proc)


def test_import_with_the_id_taken_warns_instead_of_failing() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
                import warnings
                import gymnasium
                gymnasium.register(id={SEMANTIC_MAZE_ID!r}, entry_point="gymnasium.envs.classic_control:CartPoleEnv")
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    import langqd.envs
                assert [w.category for w in caught] == [RuntimeWarning], [str(w.message) for w in caught]
                assert "already registered" in str(caught[0].message)
                assert gymnasium.spec({SEMANTIC_MAZE_ID!r}).entry_point.endswith("CartPoleEnv")
                print("ok")
                """),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    _assert_ok(proc)


@pytest.mark.parametrize("speed", [4.0, 2.5])
def test_action_space_is_the_clip_the_simulator_applies(speed: float) -> None:
    config = MazeConfig(max_wheel_speed=speed)
    space = SemanticMazeEnv(config=config).action_space
    np.testing.assert_array_equal(space.high, [speed, speed])
    np.testing.assert_array_equal(space.low, [-speed, -speed])
    assert SemanticMazeVectorEnv(2, config=config).single_action_space == space

    def first_pose(action: list[float]) -> np.ndarray:
        env = SemanticMazeEnv(config=config)
        env.reset()
        return env.step(np.array(action, dtype=np.float32))[4]["pose"]

    # beyond the bounds nothing changes (the simulator clips exactly there) ...
    np.testing.assert_array_equal(first_pose([speed, speed]), first_pose([3 * speed, 50 * speed]))
    np.testing.assert_array_equal(first_pose([-speed, speed]), first_pose([-9 * speed, 9 * speed]))
    # ... and inside them every value counts (no tighter hidden clip)
    assert not np.array_equal(first_pose([speed, speed]), first_pose([0.99 * speed, 0.99 * speed]))
    moved = np.linalg.norm(first_pose([speed, speed])[:2] - first_pose([0.0, 0.0])[:2])
    assert moved == pytest.approx(speed)


def test_rescaled_actions_pass_check_env_without_the_normalisation_warning() -> None:
    from gymnasium.utils.env_checker import check_env

    env = RescaleAction(gymnasium.make(SEMANTIC_MAZE_ID), np.float32(-1.0), np.float32(1.0))
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    with pytest.warns(UserWarning) as caught:  # check_env always notes the wrapper; nothing else may come
        check_env(env)
    messages = [str(w.message) for w in caught]
    assert not [m for m in messages if "normalized" in m or "precision" in m], messages
    with pytest.warns(UserWarning, match="normalized"):  # the unwrapped env states raw wheel speeds
        check_env(env.unwrapped)
    env.close()
