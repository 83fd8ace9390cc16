"""Registration of the semantic maze with Gymnasium: done when ``langqd.envs`` is imported, idempotent.

As Gymnasium's own environments (and third-party packages such as ``ale_py``) do, importing the
package registers its ids, so every form a Gymnasium user or RL tool writes works:

* ``import langqd.envs`` then ``gymnasium.make("langqd/SemanticMaze-v0")``;
* ``gymnasium.register_envs(langqd.envs)`` (a no-op that keeps linters from removing the import);
* ``gymnasium.make("langqd.envs:langqd/SemanticMaze-v0")``: Gymnasium imports ``langqd.envs`` first
  (the ``module:id`` form of RL-Zoo's ``--env`` and CleanRL's ``--env-id``).

:func:`register_envs` stays public: calling it again (or re-importing the package) does nothing.
"""

from __future__ import annotations

import warnings

import gymnasium
from gymnasium.envs.registration import EnvSpec

from langqd.errors import ConfigError

__all__ = ["SEMANTIC_MAZE_ID", "register_envs"]

SEMANTIC_MAZE_ID = "langqd/SemanticMaze-v0"
"""Gymnasium id of :class:`SemanticMazeEnv` (and, through ``make_vec``, :class:`SemanticMazeVectorEnv`)."""

_ENTRY_POINT = "langqd.envs._maze_env:SemanticMazeEnv"
_VECTOR_ENTRY_POINT = "langqd.envs._vector_env:SemanticMazeVectorEnv"


def register_envs() -> EnvSpec:
    """Register ``"langqd/SemanticMaze-v0"`` with Gymnasium; calling it again does nothing.

    Importing :mod:`langqd.envs` already calls it, so user code rarely needs to; it is the way
    back after ``del gymnasium.registry["langqd/SemanticMaze-v0"]``.
    Afterwards ``gymnasium.make("langqd/SemanticMaze-v0")`` builds a :class:`SemanticMazeEnv`
    and ``gymnasium.make_vec(..., num_envs=B, vectorization_mode="vector_entry_point")`` a
    :class:`SemanticMazeVectorEnv`. No ``TimeLimit`` is added: the env truncates itself after
    ``MazeConfig.episode_steps``. Keyword arguments of ``make`` (``layout=``, ``config=``,
    ``render_mode=``) go to the constructors. Returns the registered spec; raises
    :class:`~langqd.errors.ConfigError` if the id is taken by another entry point.
    """
    existing = gymnasium.registry.get(SEMANTIC_MAZE_ID)
    if existing is not None:
        if existing.entry_point != _ENTRY_POINT or existing.vector_entry_point != _VECTOR_ENTRY_POINT:
            raise ConfigError(
                f"{SEMANTIC_MAZE_ID!r} is already registered with entry point {existing.entry_point!r}; "
                f"remove it first (del gymnasium.registry[{SEMANTIC_MAZE_ID!r}]) and call register_envs() again"
            )
        return existing
    gymnasium.register(
        id=SEMANTIC_MAZE_ID,
        entry_point=_ENTRY_POINT,
        vector_entry_point=_VECTOR_ENTRY_POINT,
        max_episode_steps=None,
        nondeterministic=False,
    )
    return gymnasium.registry[SEMANTIC_MAZE_ID]


def _register_on_import() -> None:
    """Register at import time; an id already taken by someone else is kept, with a warning (never an error)."""
    try:
        register_envs()
    except ConfigError as exc:
        warnings.warn(f"langqd.envs did not register its envs: {exc}", RuntimeWarning, stacklevel=2)


_register_on_import()
