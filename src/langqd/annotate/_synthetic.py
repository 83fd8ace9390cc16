"""Synthetic annotations: seeded random walks through a layout, annotated like SPEC section 4.

For exercising describers, backends, caches and judges at scale without running a QD search
(benchmarks and tests use them); real pipelines annotate real trajectories with
:class:`~langqd.annotate.Annotator`.
"""

from __future__ import annotations

import math

import numpy as np

from langqd._core._rng import as_generator
from langqd.annotate._directions import relation
from langqd.annotate._records import AnnotatedPoint, Annotation
from langqd.envs import MazeLayout, layout_or_paper

__all__ = ["synthetic_annotations"]


def synthetic_annotations(
    n: int,
    seed: int | np.random.Generator | None = 0,
    *,
    idle_fraction: float = 0.15,
    layout: MazeLayout | None = None,
    radius: float = 30.0,
) -> list[Annotation]:
    """``n`` random-walk annotations (eleven points at t = 0, 40, ..., 360, 399) from the start.

    Walks ignore walls (they are annotation-frame random walks clipped to the maze's inner
    square); ``idle_fraction`` of them barely move, like idle trajectories. Same seed, same
    annotations.
    """
    layout = layout_or_paper(layout)
    rng = as_generator(seed)
    names = [o.name for o in layout.objects]
    positions = layout.to_annotation_frame(np.array([o.position for o in layout.objects]).reshape(-1, 2))
    start = layout.to_annotation_frame(np.array([layout.start.x, layout.start.y]))
    size = layout.annotation_size
    steps = [*range(0, 400, 40), 399]
    out = []
    for index in range(n):
        idle = rng.random() < idle_fraction
        point = start.copy()
        heading = rng.uniform(0, 2 * math.pi)
        points = []
        for t in steps:
            if t:
                heading += rng.normal(0, 0.8)
                step = rng.uniform(0, 3) if idle else rng.uniform(5, 35)
                point = np.clip(
                    point + step * np.array([math.cos(heading), math.sin(heading)]), 0.06 * size, 0.94 * size
                )
            dist = np.hypot(*(positions - point).T)
            near = [i for i in np.argsort(dist) if dist[i] <= radius]
            semantics = tuple(f"{relation(point, positions[i])} {names[i]}" for i in near)
            points.append(
                AnnotatedPoint(
                    t,
                    (float(point[0]), float(point[1])),
                    semantics,
                    layout.tile_at(layout.from_annotation_frame(point)),
                )
            )
        out.append(Annotation(index, tuple(points), layout.name))
    return out
