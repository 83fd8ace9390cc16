"""The batched simulator: B differential-drive robots stepped in lockstep with vectorized NumPy.

Dynamics follow the original libfastsim simulator (ENV.md sections 1-3) on analytic
geometry: exact arc kinematics, collision tested at the tentative pose with the move
rejected but the new heading kept (non-sticky walls), bumpers from the contact angle,
and laser range finders measured analytically to the wall rectangles.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from langqd._core._types import BoolArray, Float32Array, Float64Array, FloatArray
from langqd.envs._geometry import (
    RayCaster,
    closest_points,
    disc_hits_boxes,
    points_in_boxes,
    wrap_angle,
)
from langqd.envs._kernel import numba_available, step_kernel
from langqd.envs._maze_config import MazeConfig
from langqd.envs._maze_layout import MazeLayout, paper_layout
from langqd.errors import ConfigError, InputError, LayoutError

__all__ = ["BatchSimulator", "check_actions", "tentative_poses"]


def _disc_offsets(radius_px: int) -> Float64Array:
    """Integer offsets (di, dj) with di^2 + dj^2 <= r^2: the original's pixel disc (29 for r = 3)."""
    r = int(radius_px)
    return np.array(
        [(i, j) for j in range(-r, r + 1) for i in range(-r, r + 1) if i * i + j * j <= r * r],
        dtype=np.float64,
    )


def check_actions(actions: FloatArray, n: int) -> Float64Array:
    """Validate a batch of wheel commands: shape (n, 2), finite. Returns them as float64 (never modified)."""
    arr = np.asarray(actions, dtype=np.float64)
    if arr.shape != (n, 2):
        if arr.shape == (2,) and n == 1:
            arr = arr.reshape(1, 2)
        else:
            raise InputError(f"actions must have shape ({n}, 2) = (robots, [v_left, v_right]), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InputError(
            f"action of robot {int(bad[0])} is not finite ({arr[bad[0]].tolist()}); "
            "policies must output finite wheel speeds"
        )
    return arr


def tentative_poses(
    poses: Float64Array, actions: Float64Array, max_speed: float, inv_wheel_base: float
) -> Float64Array:
    """(n, 3) poses after the wheel displacements ``actions`` (n, 2), clipped to +-``max_speed``, ignoring walls.

    The exact arc of ENV.md section 1.3 in its numerically stable chord form; the simulator
    tests this *tentative* pose for a collision, and :class:`~langqd.envs.Odometry` integrates
    it, so both move a robot by the same numbers.
    """
    act = np.minimum(np.maximum(actions, -max_speed), max_speed)  # np.clip costs ~10 us
    d_l = act[:, 0]
    d_r = act[:, 1]
    alpha = (d_r - d_l) * inv_wheel_base
    half = 0.5 * alpha
    # |chord| = distance * sin(a/2) / (a/2); sin(h) / h is exact for tiny h, only h == 0 needs a
    # stand-in (1e-300 gives exactly 1.0)
    safe = np.where(half == 0.0, 1e-300, half)
    chord = (0.5 * (d_l + d_r)) * (np.sin(safe) / safe)
    heading = poses[:, 2] + half
    new = np.empty_like(poses)
    np.cos(heading, out=new[:, 0])
    np.sin(heading, out=new[:, 1])
    new[:, :2] *= chord[:, None]
    new[:, :2] += poses[:, :2]
    new[:, 2] = wrap_angle(poses[:, 2] + alpha)
    return new


class _StaticMaze:
    """Everything a simulator precomputes from (layout, config): built once, shared, read-only."""

    def __init__(self, layout: MazeLayout, cfg: MazeConfig) -> None:
        self.walls = np.ascontiguousarray(layout.walls, dtype=np.float64)
        start = layout.start
        if layout.disc_overlaps_wall(np.array([start.x, start.y]), cfg.robot_radius):
            raise LayoutError(
                f"start pose ({start.x:g}, {start.y:g}) of layout {layout.name!r} puts the robot "
                f"(radius {cfg.robot_radius:g}) against a wall; move the start into a free corridor"
            )
        offsets_rad = np.radians(np.asarray(cfg.laser_angles_deg, dtype=np.float64))
        self.laser_cos = np.cos(offsets_rad)
        self.laser_sin = np.sin(offsets_rad)
        self.rays = RayCaster(self.walls, cfg.laser_range, layout.world_size)
        self.inv_wheel_base = 1.0 / cfg.effective_wheel_base
        p = self.pixel = cfg.pixel_size if cfg.pixel_size is not None else 1.0 / layout.scale
        radius_px = max(1, round(cfg.robot_radius / p))
        offsets = _disc_offsets(radius_px)  # (P, 2) integer pixel offsets, the centre included
        self.offset_int = offsets.astype(np.int64)
        self.offset_angles = np.arctan2(offsets[:, 1], offsets[:, 0])
        self.offset_nonzero = np.any(offsets != 0, axis=1)
        pad = self.pad = radius_px + 2
        m = self.grid_width = math.ceil(layout.world_size / p) + 2 * pad
        idx = np.arange(m) - pad
        # wall pixels: pixel i spans [i p, (i + 1) p); it is a wall if its centre is in a wall box
        centres = (idx + 0.5) * p
        xx, yy = np.meshgrid(centres, centres)
        occ = points_in_boxes(np.stack([xx, yy], axis=-1), self.walls).any(axis=-1)
        outside = (xx < 0) | (yy < 0) | (xx > layout.world_size) | (yy > layout.world_size)
        self.occupied = occ | outside
        if cfg.collision == "pixel":
            # the original's rule: a collision iff a wall pixel lies in the pixel disc around round(centre / p)
            contact = np.zeros_like(self.occupied)
            for di, dj in self.offset_int:
                contact[pad:-pad, pad:-pad] |= self.occupied[pad + dj : m - pad + dj, pad + di : m - pad + di]
            self.disc_points = offsets * p
        else:
            # conservative: a wall within radius + half a pixel diagonal of the pixel's reference point
            ref = np.stack(np.meshgrid(idx * p, idx * p), axis=-1)
            contact = layout.disc_overlaps_wall(ref, cfg.robot_radius + p * math.sqrt(0.5) + 1e-9)
            self.disc_points = offsets * (cfg.robot_radius / radius_px)
        self.contact_flat = np.ascontiguousarray(contact).ravel()
        self.occupied_flat = np.ascontiguousarray(self.occupied).ravel()
        self.flat_offsets = self.offset_int[:, 1] * m + self.offset_int[:, 0]
        self.cell_scale = np.array([1.0 / p, 1.0 / p])
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)


@functools.lru_cache(maxsize=32)
def _static_maze(layout: MazeLayout, config: MazeConfig) -> _StaticMaze:
    """Cached per (layout object, config): building the tables costs ~30 ms, a step ~0.1 ms."""
    return _StaticMaze(layout, config)


class BatchSimulator:
    """Steps ``n`` robots of one layout in lockstep; everything downstream uses this core.

    All per-step work is a handful of whole-batch NumPy operations: the collision test is
    one gather from a precomputed contact grid, the lasers use :class:`RayCaster`. The
    tables are built once per (layout, config) and shared by every simulator of that pair,
    so creating simulators is cheap. With numba installed (``pip install 'langqd[fast]'``)
    the same step runs as one compiled loop (``MazeConfig.backend``), with identical results.

    :attr:`backend` tells which path a simulator uses.

    >>> sim = BatchSimulator(n=4)
    >>> obs = sim.reset()
    >>> obs = sim.step(np.full((4, 2), 2.0))
    >>> sim.poses.shape
    (4, 3)
    """

    def __init__(self, layout: MazeLayout | None = None, config: MazeConfig | None = None, n: int = 1) -> None:
        self.layout = layout if layout is not None else paper_layout()
        self.config = config if config is not None else MazeConfig()
        if n < 1:
            raise InputError(f"the number of robots n must be >= 1, got {n}")
        self.n = int(n)
        self._static = _static_maze(self.layout, self.config)
        self._kernel: Callable[..., Any] | None = None
        if self.config.backend == "auto" and self.config.collision == "pixel" and numba_available():
            self._kernel = step_kernel()
        elif self.config.backend == "numba":
            if self.config.collision != "pixel":
                raise ConfigError("backend='numba' implements collision='pixel' only; use backend='numpy' for 'disc'")
            if not numba_available():
                raise ConfigError("backend='numba' needs numba: pip install 'langqd[fast]' (or use backend='numpy')")
            self._kernel = step_kernel()
        self._pose: Float64Array = np.zeros((self.n, 3))  # columns x, y, theta (world frame)
        self.bumpers: BoolArray = np.zeros((0, 2), dtype=bool)
        self.ever_collided: BoolArray = np.zeros(0, dtype=bool)
        #: (n,) robots whose last move was refused by a wall (their heading still turned).
        self.blocked: BoolArray = np.zeros(0, dtype=bool)
        self.steps = 0
        self.reset()

    @property
    def backend(self) -> str:
        """'numba' or 'numpy': the step implementation in use (see ``MazeConfig.backend``)."""
        return "numba" if self._kernel is not None else "numpy"

    # -- state ------------------------------------------------------------------------------
    @property
    def poses(self) -> Float64Array:
        """(n, 3) current poses ``[x, y, theta]`` in the world frame (y down)."""
        return self._pose.copy()

    @property
    def positions(self) -> Float64Array:
        """(n, 2) current positions in the world frame."""
        return self._pose[:, :2].copy()

    @property
    def x(self) -> Float64Array:
        """(n,) x coordinates: a writable view of the state (assigning into it moves robots)."""
        return self._pose[:, 0]

    @property
    def y(self) -> Float64Array:
        """(n,) y coordinates (world frame, y down): a writable view of the state."""
        return self._pose[:, 1]

    @property
    def theta(self) -> Float64Array:
        """(n,) headings in radians, measured from +x towards +y: a writable view of the state."""
        return self._pose[:, 2]

    def set_poses(self, poses: FloatArray, robots: np.ndarray | None = None) -> None:
        """Teleport robots (all, or those selected by the index/mask ``robots``) to ``poses`` (m, 3).

        Sensors are not recomputed until the next :meth:`step`; use :meth:`reset` for a fresh
        episode. Poses inside a wall are refused.
        """
        sel = np.arange(self.n) if robots is None else np.asarray(robots)
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        count = int(sel.sum()) if sel.dtype == bool else int(sel.size)
        if p.shape[0] not in (1, count) or not np.all(np.isfinite(p)):
            raise InputError(f"poses must be a finite (1 or {count}, 3) array of [x, y, theta], got {p.shape}")
        if np.any(self.layout.disc_overlaps_wall(p[:, :2], 1e-9)):
            raise InputError("some poses lie inside a wall")
        self._pose[sel, :2] = p[:, :2]
        self._pose[sel, 2] = wrap_angle(p[:, 2])

    def reset(self, poses: FloatArray | None = None) -> Float32Array:
        """Put every robot at the layout's start pose (or at ``poses`` (n, 3)); return observations."""
        if poses is None:
            start = self.layout.start
            self._pose = np.tile(np.array([start.x, start.y, start.theta], dtype=np.float64), (self.n, 1))
        else:
            p = np.asarray(poses, dtype=np.float64)
            if p.shape != (self.n, 3) or not np.all(np.isfinite(p)):
                raise InputError(f"poses must be a finite ({self.n}, 3) array of [x, y, theta], got {p.shape}")
            if np.any(self.layout.disc_overlaps_wall(p[:, :2], self.config.robot_radius)):
                raise InputError("some reset poses put the robot inside or against a wall")
            self._pose = p.copy()
            self._pose[:, 2] = wrap_angle(p[:, 2])
        self.bumpers = np.zeros((self.n, 2), dtype=bool)
        self.ever_collided = np.zeros(self.n, dtype=bool)
        self.blocked = np.zeros(self.n, dtype=bool)
        self.steps = 0
        if self.config.first_observation == "stale":
            obs = np.zeros((self.n, self.config.obs_dim), dtype=np.float32)
            obs[:, : self.config.n_lasers] = self.config.laser_range
            return obs
        return self._observe()

    # -- dynamics -----------------------------------------------------------------------------
    def step(self, actions: FloatArray) -> Float32Array:
        """Apply wheel displacements ``[v_left, v_right]`` (n, 2), clipped to +-max speed."""
        if self._kernel is not None:
            return self._step_compiled(check_actions(actions, self.n))
        st = self._static
        pose = self._pose
        new = tentative_poses(pose, check_actions(actions, self.n), self.config.max_wheel_speed, st.inv_wheel_base)

        candidates = np.flatnonzero(st.contact_flat.take(self._cells(new[:, :2])))
        self.bumpers[:] = False
        self.blocked = np.zeros(self.n, dtype=bool)
        if candidates.size:
            collided, bumpers = self._contacts(new[candidates])
            idx = candidates[collided]
            self.bumpers[idx] = bumpers[collided]
            new[idx, :2] = pose[idx, :2]  # a blocked move is rejected, its new heading kept
            self.blocked[idx] = True
            self.ever_collided[idx] = True
        self._pose = new
        self.steps += 1
        if self._push_now():
            self._push()
        return self._observe()

    def _push_now(self) -> bool:
        push = self.config.perturbation
        return push is not None and self.steps == push.step

    def _push(self) -> None:
        """Displace every robot as ``config.perturbation`` says (see :class:`~langqd.envs.Perturbation`)."""
        push = self.config.perturbation
        assert push is not None
        first = np.random.default_rng(push.seed).uniform(0.0, 2.0 * math.pi, self.n)
        todo = np.ones(self.n, dtype=bool)
        radius = self.config.robot_radius
        for scale in (1.0, 0.5):
            for k in range(16):
                if not todo.any():
                    return
                idx = np.flatnonzero(todo)
                angle = first[idx] + k * (math.pi / 8)
                target = self._pose[idx, :2] + (scale * push.distance) * np.stack(
                    [np.cos(angle), np.sin(angle)], axis=1
                )
                inside = (target >= radius).all(axis=1) & (target <= self.layout.world_size - radius).all(axis=1)
                ok: BoolArray = np.array(inside, dtype=bool)
                ok[inside] = ~self.layout.disc_overlaps_wall(target[inside], radius + 1.0)
                if ok.any():
                    self._pose[idx[ok], :2] = target[ok]
                    todo[idx[ok]] = False

    def collides(self, poses: FloatArray) -> BoolArray:
        """(m,) whether a robot at each of the (m, 3) ``poses`` would touch a wall: the rule that refuses a move.

        The simulator tests the tentative pose of every move with this; :class:`~langqd.envs.Odometry`
        uses it to predict refused moves from a map, without knowing where the robot really is.
        """
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(p.shape[0], dtype=bool)
        candidates = np.flatnonzero(self._static.contact_flat.take(self._cells(p[:, :2])))
        if candidates.size:
            collided, _ = self._contacts(p[candidates])
            out[candidates[collided]] = True
        return out

    def kernel_tables(self) -> tuple[Any, ...]:
        """The static arguments of the compiled kernels (internal: used by ``langqd.qd``'s fused rollout)."""
        st = self._static
        rays = st.rays
        return (
            float(self.config.max_wheel_speed),
            st.inv_wheel_base,
            1.0 / st.pixel,
            st.pad,
            st.grid_width,
            st.contact_flat,
            st.occupied_flat,
            st.flat_offsets,
            st.offset_angles,
            st.offset_nonzero,
            st.laser_cos,
            st.laser_sin,
            rays.planes,
            rays.n_cells,
            1.0 / rays.cell_size,
            rays.max_range,
        )

    def _step_compiled(self, actions: Float64Array) -> Float32Array:
        """One step with the numba kernel (same model as the NumPy path, one loop over robots)."""
        assert self._kernel is not None
        new = np.empty_like(self._pose)
        obs = np.empty((self.n, self._static.laser_cos.shape[0] + 2), dtype=np.float32)
        blocked = np.zeros(self.n, dtype=bool)
        self._kernel(self._pose, np.ascontiguousarray(actions), new, obs, self.bumpers, blocked, *self.kernel_tables())
        self.blocked = blocked
        self.ever_collided |= blocked
        self._pose = new
        self.steps += 1
        if self._push_now():
            self._push()
            return self._observe()
        return obs

    def _cells(self, xy: FloatArray) -> np.ndarray:
        """Flat padded grid index of the pixel ``round(position / pixel)`` (the original's rounding)."""
        st = self._static
        ij = np.floor(xy * st.cell_scale + (0.5 + st.pad)).astype(np.int64)
        np.minimum(np.maximum(ij, 0, out=ij), st.grid_width - 1, out=ij)
        return np.asarray(ij[:, 1] * st.grid_width + ij[:, 0])

    def _contacts(self, tentative: FloatArray) -> tuple[BoolArray, BoolArray]:
        """Collision flags (m,) and [left, right] bumpers (m, 2) at tentative poses near a wall.

        A contact point at angle ``a`` from the heading presses the right bumper if
        0 < a < pi/2 and the left one if -pi/2 < a < 0 (strict), as in the original.
        """
        st = self._static
        centres = tentative[:, :2]
        theta = tentative[:, 2]
        if self.config.collision == "pixel":
            cell = self._cells(centres)
            inside = st.occupied_flat.take(cell[:, None] + st.flat_offsets)
            collided: BoolArray = np.ones(len(tentative), dtype=bool)  # the contact grid is exact here
        else:
            collided = np.asarray(disc_hits_boxes(centres, self.config.robot_radius, st.walls).any(axis=1))
            inside = points_in_boxes(centres[:, None, :] + st.disc_points[None], st.walls).any(axis=-1)
        rel = wrap_angle(st.offset_angles[None, :] - theta[:, None])
        contact = inside & st.offset_nonzero[None, :]
        right = (contact & (rel > 0) & (rel < math.pi / 2)).any(axis=1)
        left = (contact & (rel < 0) & (rel > -math.pi / 2)).any(axis=1)
        if self.config.collision == "disc":
            # a contact too shallow for any sample point: use the direction of the nearest wall point
            shallow = collided & ~contact.any(axis=1)
            if shallow.any():
                centres_s = centres[shallow]
                cp = closest_points(centres_s, st.walls)  # (s, W, 2)
                d2 = ((cp - centres_s[:, None, :]) ** 2).sum(-1)
                vec = cp[np.arange(cp.shape[0]), d2.argmin(axis=1)] - centres_s
                a = wrap_angle(np.arctan2(vec[:, 1], vec[:, 0]) - theta[shallow])
                right[shallow] = (a > 0) & (a < math.pi / 2)
                left[shallow] = (a < 0) & (a > -math.pi / 2)
        return collided, np.stack([left, right], axis=-1)

    def _observe(self) -> Float32Array:
        """Lasers at the current pose, then the bumpers, as float32 (n, n_lasers + 2)."""
        st = self._static
        theta = self._pose[:, 2]
        c_t = np.cos(theta)[:, None]
        s_t = np.sin(theta)[:, None]
        cos = c_t * st.laser_cos - s_t * st.laser_sin
        sin = s_t * st.laser_cos + c_t * st.laser_sin
        k = st.laser_cos.shape[0]
        obs = np.empty((self.n, k + 2), dtype=np.float32)
        obs[:, :k] = st.rays.distances(self._pose[:, :2], cos, sin)
        obs[:, k:] = self.bumpers
        return obs
