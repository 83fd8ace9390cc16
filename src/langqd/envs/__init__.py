"""The semantic maze: a 2D differential-drive robot with lasers and bumpers (stage 1).

* :class:`MazeLayout` and :func:`paper_layout`: walls, start pose, tiles and objects as data;
  :func:`save_layout` / :func:`load_layout`: layout files (JSON, checked field by field).
* :func:`generate_maze`: seeded cell mazes as layouts; :func:`reachable_mask`: where a robot can go.
* :class:`MazeConfig`: robot, sensor and episode settings (paper defaults); :class:`Perturbation`: a push.
* :class:`BatchSimulator`: B robots stepped in lockstep with vectorized NumPy.
* :class:`Odometry`, :func:`dead_reckon`, :func:`odometry_drift`: where a robot believes it is, from its
  own actions and bumpers (and the map), the same way in training and deployment.
* :func:`rollout`, :class:`Policy`, :class:`Trajectory`, :class:`Rollouts`: episodes and records.
* :class:`SemanticMazeEnv`, :class:`SemanticMazeVectorEnv`, :func:`register_envs`: the Gymnasium API;
  :class:`GoalMazeEnv` (``"langqd/SemanticMazeGoal-v0"``): its goal-conditioned form (``Dict`` observation,
  ``compute_reward``, a mission text), as gymnasium-robotics' goal envs.
* :class:`SemanticLayout` (with :class:`SemanticTiles`), :class:`SemanticEnv`, :func:`check_semantic_env`,
  :func:`check_semantic_layout`: extension points (every stage after the simulator reads a layout
  through ``SemanticLayout`` only).
* :func:`render_layout`: pure-NumPy RGB pictures of a maze and its robots.
"""

from langqd._core._deps import require as _require

# a clear error, before an import can fail on an untested major
_require("numpy", "scipy", "gymnasium")

from langqd.envs._checks import check_semantic_env, check_semantic_layout
from langqd.envs._generator import generate_maze, reachable_mask
from langqd.envs._geometry import RayCaster, ray_box_distance, wrap_angle
from langqd.envs._goal_env import GoalMazeEnv
from langqd.envs._layout_file import LAYOUT_FORMAT, layout_from_json, layout_to_json, load_layout, save_layout
from langqd.envs._maze_config import MazeConfig, Perturbation
from langqd.envs._maze_env import SemanticMazeEnv
from langqd.envs._maze_layout import MazeLayout, Pose, SemanticObject, TileGrid, layout_or_paper, paper_layout
from langqd.envs._odometry import Odometry, dead_reckon, odometry_drift
from langqd.envs._protocols import Policy, SemanticEnv, SemanticLayout, SemanticTiles
from langqd.envs._registration import SEMANTIC_MAZE_GOAL_ID, SEMANTIC_MAZE_ID, register_envs
from langqd.envs._render import render_layout
from langqd.envs._rollout import Rollouts, Trajectory, rollout
from langqd.envs._sim import BatchSimulator
from langqd.envs._vector_env import SemanticMazeVectorEnv

__all__ = [
    "LAYOUT_FORMAT",
    "SEMANTIC_MAZE_GOAL_ID",
    "SEMANTIC_MAZE_ID",
    "BatchSimulator",
    "GoalMazeEnv",
    "MazeConfig",
    "MazeLayout",
    "Odometry",
    "Perturbation",
    "Policy",
    "Pose",
    "RayCaster",
    "Rollouts",
    "SemanticEnv",
    "SemanticLayout",
    "SemanticMazeEnv",
    "SemanticMazeVectorEnv",
    "SemanticObject",
    "SemanticTiles",
    "TileGrid",
    "Trajectory",
    "check_semantic_env",
    "check_semantic_layout",
    "dead_reckon",
    "generate_maze",
    "layout_from_json",
    "layout_or_paper",
    "layout_to_json",
    "load_layout",
    "odometry_drift",
    "paper_layout",
    "ray_box_distance",
    "reachable_mask",
    "register_envs",
    "render_layout",
    "rollout",
    "save_layout",
    "wrap_angle",
]
