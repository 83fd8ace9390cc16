"""Dead reckoning: where a robot believes it is, from its own actions and observations only.

A policy that must end at a target has to know, at every step, where it stands relative to
it; the maze's sensors (three lasers, two bumpers) do not say. The robot's own commands do:
the kinematics of ENV.md section 1.3 turn each wheel displacement into a known move, except
that a move into a wall is *refused* (the position stays, the heading still turns).
:class:`Odometry` integrates the commands and decides, per step, whether the move happened:

* ``walls="bumpers"``: the move was refused iff a bumper fires in the next observation. A
  refused move with the contact straight ahead, exactly sideways or behind (reversing into a
  wall) fires no bumper (ENV.md section 1.4), so the estimate drifts there.
* ``walls="map"`` (default): additionally, the move is refused when the layout's walls say the
  robot would touch one at the *estimated* tentative pose (the simulator's collision rule
  applied to the belief, :meth:`BatchSimulator.collides`). This catches the refusals that fire
  no bumper. The map is the layout the policy was trained on; the robot's true pose is never
  read, so a robot pushed by someone (:class:`~langqd.envs.Perturbation`) keeps a wrong belief.

:func:`dead_reckon` runs the very same update over stored trajectories (for training), so the
estimates a policy is trained on equal the ones it computes while deployed.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from langqd._core._types import BoolArray, Float64Array, FloatArray
from langqd._core._validate import is_int
from langqd.envs._geometry import wrap_angle
from langqd.envs._maze_config import MazeConfig
from langqd.envs._maze_layout import MazeLayout, paper_layout
from langqd.envs._sim import BatchSimulator, tentative_poses
from langqd.errors import ConfigError, InputError

__all__ = ["Odometry", "OdometryWalls", "dead_reckon", "odometry_drift"]

OdometryWalls = Literal["bumpers", "map"]


class Odometry:
    """Pose estimates of ``n`` robots, updated from each step's actions and the observations that follow.

    Args:
        layout: the maze (start pose, and the walls for ``walls="map"``); default the paper's.
        config: robot geometry, wheel clip and sensor layout (default :class:`MazeConfig`).
        walls: how a refused move is recognised, see the module docstring.

    >>> odo = Odometry()
    >>> odo.reset(2)
    >>> sim = BatchSimulator(n=2)
    >>> _ = sim.reset()
    >>> obs = sim.step(np.array([[2.0, 2.0], [1.0, 3.0]]))
    >>> bool(np.allclose(odo.update(np.array([[2.0, 2.0], [1.0, 3.0]]), obs), sim.poses))
    True
    """

    def __init__(
        self, layout: MazeLayout | None = None, config: MazeConfig | None = None, *, walls: OdometryWalls = "map"
    ) -> None:
        if walls not in ("bumpers", "map"):
            raise ConfigError(f"walls must be 'bumpers' or 'map', got {walls!r}")
        self.layout = layout if layout is not None else paper_layout()
        self.config = config if config is not None else MazeConfig()
        self.walls: OdometryWalls = walls
        self._map = BatchSimulator(self.layout, self.config, n=1)  # its collision tables only
        self._inv_wheel_base = 1.0 / self.config.effective_wheel_base
        self._n_lasers = self.config.n_lasers
        self._poses: Float64Array = np.zeros((0, 3))
        #: (n,) robots whose last move the estimate counts as refused.
        self.refused: BoolArray = np.zeros(0, dtype=bool)

    @property
    def poses(self) -> Float64Array:
        """(n, 3) estimated ``[x, y, theta]`` (world frame, y down) after the last update."""
        return self._poses.copy()

    @property
    def n(self) -> int:
        """Robots tracked."""
        return int(self._poses.shape[0])

    def reset(self, n: int, start: FloatArray | None = None) -> None:
        """Start ``n`` estimates at the layout's start pose (or at ``start``, (3,) or (n, 3))."""
        if not is_int(n, numpy=True) or n < 1:
            raise InputError(f"n must be a positive int, got {n!r}")
        if start is None:
            s = self.layout.start
            start = np.array([s.x, s.y, s.theta])
        p = np.broadcast_to(np.asarray(start, dtype=np.float64), (int(n), 3)).copy()
        if not np.isfinite(p).all():
            raise InputError("start poses must be finite")
        self._poses = p
        self.refused = np.zeros(int(n), dtype=bool)

    def update(self, actions: FloatArray, observations: FloatArray) -> Float64Array:
        """Apply one step: ``actions`` (n, 2) as commanded, ``observations`` (n, D) as seen after them.

        Returns the new (n, 3) estimates. The actions are clipped to the wheel limit as the
        simulator does, so the policy's raw outputs can be passed.
        """
        act = np.asarray(actions, dtype=np.float64)
        obs = np.asarray(observations)
        n = self.n
        if act.shape != (n, 2):
            raise InputError(f"actions must have shape ({n}, 2), got {act.shape}; call reset(n) first")
        if obs.ndim != 2 or obs.shape[0] != n or obs.shape[1] < self._n_lasers + 2:
            raise InputError(
                f"observations must have shape ({n}, {self._n_lasers + 2}) (lasers then bumpers), got {obs.shape}"
            )
        new = tentative_poses(self._poses, act, self.config.max_wheel_speed, self._inv_wheel_base)
        refused: BoolArray = np.asarray((obs[:, self._n_lasers : self._n_lasers + 2] > 0.5).any(axis=1), dtype=bool)
        if self.walls == "map":
            refused = refused | self._map.collides(new)
        new[refused, :2] = self._poses[refused, :2]  # the position stays, the heading turns (non-sticky walls)
        self._poses = new
        self.refused = refused
        return new.copy()


def dead_reckon(
    actions: FloatArray,
    observations: FloatArray,
    *,
    layout: MazeLayout | None = None,
    config: MazeConfig | None = None,
    walls: OdometryWalls = "map",
    start: FloatArray | None = None,
) -> Float64Array:
    """(N, T, 3) estimated poses *before* each step of N stored trajectories, with :class:`Odometry`.

    ``actions`` (N, T, 2) and ``observations`` (N, T, D) are a repertoire's or a rollout's:
    ``observations[:, t]`` is what the policy saw before action ``t``, so the bumpers of
    ``observations[:, t + 1]`` say whether action ``t`` was refused. Entry ``[:, 0]`` is the start
    pose, entry ``[:, t]`` the estimate after ``t`` actions: exactly what a deployed policy
    computes before choosing action ``t``.
    """
    act = np.asarray(actions, dtype=np.float64)
    obs = np.asarray(observations)
    if act.ndim != 3 or act.shape[2] != 2 or obs.ndim != 3 or obs.shape[:2] != act.shape[:2]:
        raise InputError(
            f"actions must be (N, T, 2) and observations (N, T, D) with the same N and T, got {act.shape} "
            f"and {obs.shape}"
        )
    n, steps = act.shape[:2]
    odometry = Odometry(layout, config, walls=walls)
    out = np.empty((n, steps, 3), dtype=np.float64)
    if n == 0:
        return out
    odometry.reset(n, start)
    for t in range(steps):
        out[:, t] = odometry.poses
        if t + 1 < steps:
            odometry.update(act[:, t], obs[:, t + 1])
    return out


def odometry_drift(estimated: FloatArray, true_poses: FloatArray) -> dict[str, float]:
    """How far dead reckoning ends from the truth: median, 95th percentile and max over trajectories.

    ``estimated`` (N, T, 3) from :func:`dead_reckon` (poses before each step), ``true_poses``
    (N, T, 3) the simulator's poses *after* each step (a repertoire's ``poses``); the last
    estimate (before step T - 1) is compared with the true pose after step T - 2. Distances in
    world units; ``heading_p95`` in radians; ``share_over_10`` the fraction of trajectories off by
    more than 10 units.
    """
    est = np.asarray(estimated, dtype=np.float64)
    true = np.asarray(true_poses, dtype=np.float64)
    if est.shape != true.shape or est.ndim != 3 or est.shape[1] < 2:
        raise InputError(f"estimated and true_poses must both be (N, T >= 2, 3), got {est.shape} and {true.shape}")
    d = np.linalg.norm(est[:, -1, :2] - true[:, -2, :2], axis=1)
    dh = np.abs(wrap_angle(est[:, -1, 2] - true[:, -2, 2]))
    return {
        "median": float(np.median(d)),
        "p95": float(np.percentile(d, 95)),
        "max": float(d.max()),
        "share_over_10": float((d > 10).mean()),
        "heading_p95": float(np.percentile(dh, 95)),
    }
