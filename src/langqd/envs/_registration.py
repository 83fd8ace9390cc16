"""Registration of the semantic maze with Gymnasium: done when ``langqd.envs`` is imported, idempotent.

As Gymnasium's own environments (and third-party packages such as ``ale_py``) do, importing the
package registers its ids, so every form a Gymnasium user or RL tool writes works:

* ``import langqd.envs`` then ``gymnasium.make("langqd/SemanticMaze-v0")`` (or
  ``"langqd/SemanticMazeGoal-v0"``, the goal-conditioned form);
* ``gymnasium.register_envs(langqd.envs)`` (a no-op that keeps linters from removing the import);
* ``gymnasium.make("langqd.envs:langqd/SemanticMaze-v0")``: Gymnasium imports ``langqd.envs`` first
  (the ``module:id`` form of RL-Zoo's ``--env`` and CleanRL's ``--env-id``).

:func:`register_envs` stays public: calling it again (or re-importing the package) does nothing.
"""

from __future__ import annotations

import warnings

import gymnasium
from gymnasium.envs.registration import EnvSpec

from langqd.envs._maze_config import MazeConfig
from langqd.errors import ConfigError

__all__ = ["SEMANTIC_MAZE_GOAL_ID", "SEMANTIC_MAZE_ID", "register_envs"]

SEMANTIC_MAZE_ID = "langqd/SemanticMaze-v0"
"""Gymnasium id of :class:`SemanticMazeEnv` (and, through ``make_vec``, :class:`SemanticMazeVectorEnv`)."""

SEMANTIC_MAZE_GOAL_ID = "langqd/SemanticMazeGoal-v0"
"""Gymnasium id of :class:`GoalMazeEnv`, the goal-conditioned form; its spec has ``max_episode_steps=400``."""

_ENTRY_POINT = "langqd.envs._maze_env:SemanticMazeEnv"
_VECTOR_ENTRY_POINT = "langqd.envs._vector_env:SemanticMazeVectorEnv"
_GOAL_ENTRY_POINT = "langqd.envs._goal_env:GoalMazeEnv"
_GOAL_MAX_EPISODE_STEPS: int = MazeConfig.model_fields["episode_steps"].default  # 400, the default episode length

#: id -> (entry point, vector entry point, max_episode_steps) of every id langqd registers.
_SPECS: dict[str, tuple[str, str | None, int | None]] = {
    # no TimeLimit on the original id: the env truncates itself after MazeConfig.episode_steps, and
    # make_vec would pass max_episode_steps to SemanticMazeVectorEnv, which takes no such argument
    SEMANTIC_MAZE_ID: (_ENTRY_POINT, _VECTOR_ENTRY_POINT, None),
    SEMANTIC_MAZE_GOAL_ID: (_GOAL_ENTRY_POINT, None, _GOAL_MAX_EPISODE_STEPS),
}


def register_envs() -> EnvSpec:
    """Register ``"langqd/SemanticMaze-v0"`` and ``"langqd/SemanticMazeGoal-v0"`` with Gymnasium; again does nothing.

    Importing :mod:`langqd.envs` already calls it, so user code rarely needs to; it is the way
    back after ``del gymnasium.registry["langqd/SemanticMaze-v0"]``.
    Afterwards ``gymnasium.make("langqd/SemanticMaze-v0")`` builds a :class:`SemanticMazeEnv`
    and ``gymnasium.make_vec(..., num_envs=B, vectorization_mode="vector_entry_point")`` a
    :class:`SemanticMazeVectorEnv`. No ``TimeLimit`` is added to that id: the env truncates itself
    after ``MazeConfig.episode_steps``. ``gymnasium.make("langqd/SemanticMazeGoal-v0")`` builds a
    :class:`GoalMazeEnv` whose spec has ``max_episode_steps=400`` (the default episode length, so
    gymnasium's ``TimeLimit`` and the env truncate together; with another ``episode_steps`` pass
    ``max_episode_steps=`` to ``make`` too). Keyword arguments of ``make`` (``layout=``, ``config=``,
    ``render_mode=``, ...) go to the constructors. Returns the spec of ``"langqd/SemanticMaze-v0"``;
    raises :class:`~langqd.errors.ConfigError` if an id is taken by another entry point (the other
    id is still registered).
    """
    taken = []
    for env_id, (entry_point, vector_entry_point, max_episode_steps) in _SPECS.items():
        existing = gymnasium.registry.get(env_id)
        if existing is not None:
            if existing.entry_point != entry_point or existing.vector_entry_point != vector_entry_point:
                taken.append(
                    f"{env_id!r} is already registered with entry point {existing.entry_point!r}; "
                    f"remove it first (del gymnasium.registry[{env_id!r}]) and call register_envs() again"
                )
            continue
        gymnasium.register(
            id=env_id,
            entry_point=entry_point,
            vector_entry_point=vector_entry_point,
            max_episode_steps=max_episode_steps,
            nondeterministic=False,
        )
    if taken:
        raise ConfigError("; ".join(taken))
    return gymnasium.registry[SEMANTIC_MAZE_ID]


def _register_on_import() -> None:
    """Register at import time; an id already taken by someone else is kept, with a warning (never an error)."""
    try:
        register_envs()
    except ConfigError as exc:
        warnings.warn(f"langqd.envs did not register its envs: {exc}", RuntimeWarning, stacklevel=2)


_register_on_import()
