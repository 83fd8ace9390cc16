"""Optional compiled step kernel (numba) for the batched simulator.

NumPy pays about a microsecond per array operation whatever the batch size, so with the
~100 operations of one step a batch of 50 robots (one Novelty Search generation) costs
~150 us per step. This kernel runs the same step as one compiled loop over the robots:
exact arc kinematics, the original's pixel collision test and bumpers, and the same
cell/quadrant ray-casting tables. It is used when ``MazeConfig(backend="numba")``; the
NumPy path stays the reference. The two agree to floating-point rounding (their sin/cos
come from different math libraries), so each backend is deterministic on its own but
long trajectories with many wall contacts may differ between them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from langqd._core._deps import require

__all__ = ["numba_available", "step_kernel"]


def numba_available() -> bool:
    """Whether numba can be imported (the ``fast`` extra)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    require("numba")
    return True


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _cast(
    x: float, y: float, c: float, s: float, planes: np.ndarray, n_cells: int, inv_cell: float, max_range: float
) -> float:
    ci = min(max(int(x * inv_cell), 0), n_cells - 1)
    cj = min(max(int(y * inv_cell), 0), n_cells - 1)
    neg_c = math.copysign(1.0, c) < 0.0
    neg_s = math.copysign(1.0, s) < 0.0
    row = (int(neg_c) + 2 * int(neg_s)) * (n_cells * n_cells) + cj * n_cells + ci
    ac = max(abs(c), 1e-12)
    as_ = max(abs(s), 1e-12)
    inv_x = 1.0 / math.copysign(ac, c)
    inv_y = 1.0 / math.copysign(as_, s)
    best = max_range
    for k in range(planes.shape[1]):
        t_near = (planes[0, k, row] - x) * inv_x
        t_far = (planes[1, k, row] - x) * inv_x
        ty_near = (planes[2, k, row] - y) * inv_y
        ty_far = (planes[3, k, row] - y) * inv_y
        if ty_near > t_near:
            t_near = ty_near
        if ty_far < t_far:
            t_far = ty_far
        if t_far >= t_near and t_far >= 0.0:
            t = max(t_near, 0.0)
            if t < best:
                best = t
    return best


def _step(
    pose: np.ndarray,
    actions: np.ndarray,
    out_pose: np.ndarray,
    obs: np.ndarray,
    bumpers: np.ndarray,
    ever: np.ndarray,
    vmax: float,
    inv_wheel_base: float,
    inv_pixel: float,
    pad: int,
    grid_width: int,
    contact_flat: np.ndarray,
    occupied_flat: np.ndarray,
    flat_offsets: np.ndarray,
    offset_angles: np.ndarray,
    offset_nonzero: np.ndarray,
    laser_cos: np.ndarray,
    laser_sin: np.ndarray,
    planes: np.ndarray,
    n_cells: int,
    inv_cell: float,
    max_range: float,
) -> None:
    """One step of every robot: clipped arc kinematics, pixel collision and bumpers, then the lasers.

    Long on purpose: it is the simulator's compiled hot loop (numba), kept as one loop body over
    the robots so that no per-robot call or tuple return sits in it; the NumPy path in ``_sim.py``
    is the readable reference. Results go into ``out_pose``, ``obs``, ``bumpers`` and ``ever``.
    """
    half_pi = 0.5 * math.pi
    for i in range(pose.shape[0]):
        d_l = min(max(actions[i, 0], -vmax), vmax)
        d_r = min(max(actions[i, 1], -vmax), vmax)
        alpha = (d_r - d_l) * inv_wheel_base
        half = 0.5 * alpha
        safe = 1e-300 if half == 0.0 else half
        chord = (0.5 * (d_l + d_r)) * (math.sin(safe) / safe)
        theta = pose[i, 2]
        heading = theta + half
        nx = pose[i, 0] + chord * math.cos(heading)
        ny = pose[i, 1] + chord * math.sin(heading)
        nt = _wrap(theta + alpha)
        ci = min(max(int(math.floor(nx * inv_pixel + (0.5 + pad))), 0), grid_width - 1)  # noqa: RUF046 (numba)
        cj = min(max(int(math.floor(ny * inv_pixel + (0.5 + pad))), 0), grid_width - 1)  # noqa: RUF046 (numba)
        cell = cj * grid_width + ci
        left = False
        right = False
        if contact_flat[cell]:
            for k in range(flat_offsets.shape[0]):
                if offset_nonzero[k] and occupied_flat[cell + flat_offsets[k]]:
                    rel = _wrap(offset_angles[k] - nt)
                    if 0.0 < rel < half_pi:
                        right = True
                    elif -half_pi < rel < 0.0:
                        left = True
            nx = pose[i, 0]
            ny = pose[i, 1]
            ever[i] = True
        bumpers[i, 0] = left
        bumpers[i, 1] = right
        out_pose[i, 0] = nx
        out_pose[i, 1] = ny
        out_pose[i, 2] = nt
        c_t = math.cos(nt)
        s_t = math.sin(nt)
        n_lasers = laser_cos.shape[0]
        for k in range(n_lasers):
            c = c_t * laser_cos[k] - s_t * laser_sin[k]
            s = s_t * laser_cos[k] + c_t * laser_sin[k]
            obs[i, k] = _cast(nx, ny, c, s, planes, n_cells, inv_cell, max_range)
        obs[i, n_lasers] = 1.0 if left else 0.0
        obs[i, n_lasers + 1] = 1.0 if right else 0.0


@functools.cache
def step_kernel() -> Callable[..., Any]:
    """The compiled step (compiled on first use, cached on disk by numba).

    The helpers are compiled first and bound to the module names that ``_step`` calls, so
    numba resolves them as compiled functions.
    """
    import numba

    jit = numba.njit(cache=True, nogil=True)
    module = globals()
    module["_wrap"] = jit(_wrap)
    module["_cast"] = jit(_cast)
    return jit(_step)
