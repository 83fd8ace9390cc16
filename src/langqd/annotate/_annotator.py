"""The annotator (the function eta of SPEC section 4): trajectories -> :class:`Annotation` records.

A trajectory stores ``poses[t]``, the world pose *after* step ``t`` (as the original's
``info["robot_pos"]`` list). The annotator samples ``t = 0, every, 2 * every, ...`` (and the
last index), converts those positions to the annotation frame of the layout and records,
for each, the objects within ``radius`` with their compass relation and the floor tile.
So the point with timestep 0 is the position after the first step (at most one step, 4
world units, from the start pose) and the last point is the final position: the
behaviour descriptor.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from langqd._core._types import FloatArray
from langqd._core._validate import check_int
from langqd.annotate._directions import RELATIONS, relation_codes
from langqd.annotate._records import AnnotatedPoint, Annotation, _round1
from langqd.envs import Rollouts, SemanticLayout, TileGrid, Trajectory, layout_or_paper
from langqd.errors import InputError

__all__ = ["Annotator", "AnnotatorConfig", "HasTrajectories", "sample_timesteps"]


class AnnotatorConfig(BaseModel):
    """Annotator settings; the defaults are the original annotation's (SPEC section 4).

    For 400-step trajectories they sample t = 0, 40, ..., 360 and 399 (eleven points), call
    an object near when it is within 30 annotation units (inclusive) and treat an offset of
    at most 6 units on an axis as aligned on it.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    every: int = Field(40, ge=1, description="sampling period in steps: t = 0, every, 2 * every, ...")
    radius: float = Field(
        30.0, gt=0.0, allow_inf_nan=False, description="objects within this Euclidean distance (inclusive) are near"
    )
    align_tol: float = Field(
        6.0, ge=0.0, allow_inf_nan=False, description="an axis offset of at most this much counts as aligned"
    )
    include_last: bool = Field(True, description="also sample the last timestep T - 1 (the BD) if not already sampled")


@runtime_checkable
class HasTrajectories(Protocol):
    """Anything holding trajectories, such as a :class:`langqd.qd.Repertoire`."""

    def trajectories(self) -> Rollouts:
        """All trajectories, column-wise."""
        ...


def sample_timesteps(steps: int, *, every: int = 40, include_last: bool = True) -> tuple[int, ...]:
    """The pose indices the annotator samples in a trajectory of ``steps`` poses.

    ``0, every, 2 * every, ...`` below ``steps``, plus ``steps - 1`` when ``include_last``
    and it is not already on the grid: ``(0, 40, ..., 360, 399)`` for 400 steps.
    """
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps < 1:
        raise InputError(f"steps must be an int >= 1, got {steps!r}")
    if not isinstance(every, (int, np.integer)) or isinstance(every, bool) or every < 1:
        raise InputError(f"every must be an int >= 1, got {every!r}")
    ts = list(range(0, int(steps), int(every)))
    if include_last and ts[-1] != steps - 1:
        ts.append(int(steps) - 1)
    return tuple(ts)


class Annotator:
    """Turns trajectories into :class:`Annotation` records (nearby objects, directions, tiles).

    ``layout`` (default: the paper's maze) supplies the objects, the tiles and the world ->
    annotation frame conversion; a trajectory recorded in a differently named layout is
    refused, since its annotation would name the wrong places. The constructor only stores
    its arguments; :meth:`annotate` handles one trajectory and :meth:`annotate_many` a
    whole batch with array operations.
    """

    def __init__(self, config: AnnotatorConfig | None = None, layout: SemanticLayout | None = None) -> None:
        self.config = config if config is not None else AnnotatorConfig()
        self.layout: SemanticLayout = layout_or_paper(layout)

    def __repr__(self) -> str:
        c = self.config
        name = self.layout.name
        return (
            f"Annotator(layout={name!r}, every={c.every}, radius={c.radius:g}, align_tol={c.align_tol:g}, "
            f"include_last={c.include_last})"
        )

    def timesteps(self, steps: int) -> tuple[int, ...]:
        """The pose indices sampled in a trajectory of ``steps`` poses (see :func:`sample_timesteps`)."""
        return sample_timesteps(steps, every=self.config.every, include_last=self.config.include_last)

    def annotate(self, trajectory: Trajectory, index: int = 0) -> Annotation:
        """Annotate one trajectory; ``index`` becomes the record's ``trajectory_index``."""
        if not isinstance(trajectory, Trajectory):
            raise InputError(
                f"annotate() takes one langqd.envs.Trajectory, got {type(trajectory).__name__}; "
                "use annotate_many() for Rollouts, repertoires and lists"
            )
        return self._annotate_poses(trajectory.poses[None], trajectory.layout_name, int(index))[0]

    def annotate_many(
        self, source: Rollouts | HasTrajectories | Sequence[Trajectory], *, start_index: int = 0
    ) -> list[Annotation]:
        """Annotate every trajectory of ``source``, vectorized over the batch.

        ``source`` is a :class:`~langqd.envs.Rollouts`, anything with a ``trajectories()``
        method returning one (a :class:`langqd.qd.Repertoire`), or a sequence of
        :class:`~langqd.envs.Trajectory` (lengths may differ). The i-th record gets
        ``trajectory_index = start_index + i``. 16 000 trajectories of 400 steps take about 1.5 s.
        """
        start = check_int(start_index, "start_index", minimum=0, numpy=True, error=InputError)
        if isinstance(source, Trajectory):
            raise InputError("annotate_many() takes a batch; wrap the trajectory in a list or call annotate()")
        if isinstance(source, Rollouts):
            return self._annotate_poses(source.poses, source.layout_name, start)
        if isinstance(source, HasTrajectories):
            rollouts = source.trajectories()
            if not isinstance(rollouts, Rollouts):
                raise InputError(
                    f"{type(source).__name__}.trajectories() returned {type(rollouts).__name__}, expected Rollouts"
                )
            return self._annotate_poses(rollouts.poses, rollouts.layout_name, start)
        if isinstance(source, Sequence):
            trajectories = list(source)
            for i, traj in enumerate(trajectories):
                if not isinstance(traj, Trajectory):
                    raise InputError(f"item {i} of the sequence is a {type(traj).__name__}, not a Trajectory")
            # stack trajectories of equal length and layout, annotate each group at once
            groups: dict[tuple[int, str], list[int]] = {}
            for i, traj in enumerate(trajectories):
                groups.setdefault((len(traj), traj.layout_name), []).append(i)
            out: list[Annotation | None] = [None] * len(trajectories)
            for (_, layout_name), members in groups.items():
                poses = np.stack([trajectories[i].poses for i in members])
                for i, ann in zip(members, self._annotate_poses(poses, layout_name, 0), strict=True):
                    out[i] = Annotation(start + i, ann.points, ann.layout_name)
            return [a for a in out if a is not None]
        raise InputError(
            f"cannot annotate a {type(source).__name__}: pass Rollouts, an object with .trajectories() "
            "(a Repertoire) or a sequence of Trajectory"
        )

    # -- the vectorized core --------------------------------------------------------------
    def _check_layout(self, layout_name: str) -> str:
        name = self.layout.name
        if name != layout_name:
            raise InputError(
                f"the trajectories were recorded in layout {layout_name!r} but this Annotator uses {name!r}; "
                "pass the matching layout: Annotator(layout=...)"
            )
        return layout_name

    def _tile_names(self, points: FloatArray) -> list[list[str]]:
        """Tile colours of (B, K, 2) world-frame points, as nested lists."""
        tiles = self.layout.tiles
        if isinstance(tiles, TileGrid):  # a TileGrid's tile_at is index_at: look all points up at once
            rows, cols = tiles.index_at(points)
            n_cols = tiles.shape[1]
            table = [color for row in tiles.colors for color in row]
            flat = (rows * n_cols + cols).tolist()
            return [[table[i] for i in row] for row in flat]
        return [[self.layout.tile_at(p) for p in traj] for traj in points]

    def _annotate_poses(self, poses: FloatArray, layout_name: str, start: int) -> list[Annotation]:
        """Annotate (B, T, 3) world poses; record i gets ``trajectory_index = start + i``."""
        layout_name = self._check_layout(layout_name)
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[-1] < 2:
            raise InputError(f"poses must have shape (B, T, 3), got {poses.shape}")
        n, steps = poses.shape[:2]
        if n == 0:
            return []
        cfg = self.config
        ts = list(self.timesteps(steps))
        world = poses[:, ts, :2]
        if not np.all(np.isfinite(world)):
            bad = int(np.flatnonzero(~np.isfinite(world).all(axis=(1, 2)))[0])
            raise InputError(f"trajectory {start + bad} has NaN or infinite positions; repair or drop it")
        points = self.layout.to_annotation_frame(world)  # (B, K, 2)
        objects = list(self.layout.objects)
        m = len(objects)
        obj_xy = self.layout.to_annotation_frame(
            np.array([o.position for o in objects], dtype=np.float64).reshape(m, 2)
        )
        diff = points[:, :, None, :] - obj_xy  # (B, K, M, 2)
        dist = np.sqrt(np.einsum("bkmi,bkmi->bkm", diff, diff))
        near = dist <= cfg.radius
        counts = near.sum(axis=-1).tolist()
        order = np.argsort(np.where(near, dist, np.inf), axis=-1, kind="stable")
        codes = relation_codes(points, obj_xy, align_tol=cfg.align_tol).astype(np.int64)
        sem_ids = (np.take_along_axis(codes, order, axis=-1) * m + order).tolist()
        table = [f"{rel} {obj.name}" for rel in RELATIONS for obj in objects]  # index: code * M + object
        colors = self._tile_names(world)
        xy = points.tolist()

        out: list[Annotation] = []
        for b in range(n):
            pts = tuple(
                AnnotatedPoint(
                    t,
                    (_round1(xy[b][k][0]), _round1(xy[b][k][1])),
                    tuple(table[i] for i in sem_ids[b][k][: counts[b][k]]),
                    colors[b][k],
                )
                for k, t in enumerate(ts)
            )
            out.append(Annotation(start + b, pts, layout_name))
        return out
