"""The annotator (eta) and its records: sampling, nearby objects, tiles, JSON and sources."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from langqd.annotate import (
    ANNOTATION_FORMAT,
    RELATIONS,
    AnnotatedPoint,
    Annotation,
    Annotator,
    AnnotatorConfig,
    relation,
    sample_timesteps,
)
from langqd.envs import MazeLayout, Pose, Rollouts, SemanticObject, TileGrid, Trajectory, paper_layout, rollout
from langqd.errors import FormatError, InputError

SRC = Path(__file__).resolve().parents[2] / "src" / "langqd" / "annotate"


def unit_layout() -> MazeLayout:
    """A 200 x 200 world whose annotation frame is exact: x_a = x_w, y_a = 200 - y_w."""
    return MazeLayout(
        name="unit",
        walls=np.array([[0.0, 0.0, 200.0, 2.0]]),
        start=Pose(100.0, 100.0, 0.0),
        tiles=TileGrid((("red", "blue"), ("pink", "gray")), bounds=(0.0, 0.0, 200.0, 200.0)),
        objects=(SemanticObject("box", (100.0, 100.0)), SemanticObject("lamp", (150.0, 100.0))),
        world_size=200.0,
    )


def make_trajectory(world_xy: np.ndarray, layout_name: str = "paper-maze") -> Trajectory:
    xy = np.asarray(world_xy, dtype=np.float64).reshape(-1, 2)
    t = len(xy)
    poses = np.concatenate([xy, np.zeros((t, 1))], axis=1)
    return Trajectory(np.zeros((t, 5), np.float32), np.zeros((t, 2), np.float32), poses, layout_name)


def at_annotation_points(layout: MazeLayout, ann_xy: list[tuple[float, float]], steps: int = 400) -> Trajectory:
    """A trajectory that sits at ann_xy[i] during the i-th equal slice of the episode."""
    world = layout.from_annotation_frame(np.array(ann_xy, dtype=np.float64))
    idx = np.minimum(np.arange(steps) * len(ann_xy) // steps, len(ann_xy) - 1)
    return make_trajectory(world[idx], layout.name)


class ConstantPolicy:
    """Drives every robot with the same wheel commands."""

    def __init__(self, left: float, right: float) -> None:
        self.action = np.array([left, right], dtype=np.float32)

    def reset(self, n: int) -> None:
        self.n = n

    def act(self, observations: np.ndarray) -> np.ndarray:
        return np.tile(self.action, (observations.shape[0], 1))


# -- sampling ------------------------------------------------------------------------------
def test_original_sampling_is_eleven_points() -> None:
    assert sample_timesteps(400) == (0, 40, 80, 120, 160, 200, 240, 280, 320, 360, 399)
    assert Annotator().timesteps(400) == sample_timesteps(400)
    assert sample_timesteps(400, include_last=False) == tuple(range(0, 400, 40))
    assert sample_timesteps(401) == tuple(range(0, 401, 40))  # 400 is already on the grid
    assert sample_timesteps(1) == (0,)
    assert sample_timesteps(5, every=2) == (0, 2, 4)


@given(st.integers(1, 2000), st.integers(1, 500), st.booleans())
def test_sampling_properties(steps: int, every: int, include_last: bool) -> None:
    ts = sample_timesteps(steps, every=every, include_last=include_last)
    assert ts[0] == 0
    assert list(ts) == sorted(set(ts))
    assert all(0 <= t < steps for t in ts)
    assert (ts[-1] == steps - 1) or not include_last
    assert set(range(0, steps, every)) <= set(ts)


@pytest.mark.parametrize(("steps", "every"), [(0, 40), (10, 0), (True, 40)])
def test_bad_sampling(steps: int, every: int) -> None:
    with pytest.raises(InputError):
        sample_timesteps(steps, every=every)


# -- config --------------------------------------------------------------------------------
def test_config_defaults_are_the_spec() -> None:
    cfg = AnnotatorConfig()
    assert (cfg.every, cfg.radius, cfg.align_tol, cfg.include_last) == (40, 30.0, 6.0, True)
    with pytest.raises(ValidationError):
        cfg.every = 10  # type: ignore[misc]
    bad_configs: list[dict[str, Any]] = [
        {"every": 0},
        {"radius": 0.0},
        {"radius": math.inf},
        {"align_tol": -1.0},
        {"colour": 1},
    ]
    for bad in bad_configs:
        with pytest.raises(ValidationError):
            AnnotatorConfig(**bad)
    assert "radius=30" in repr(Annotator())


# -- one trajectory ------------------------------------------------------------------------
def test_points_objects_relations_and_tiles_on_the_paper_maze() -> None:
    layout = paper_layout()
    spots = [(22.0, 28.0), (22.0, 48.0), (60.0, 120.0), (167.0, 160.0), (100.0, 100.0)]
    ann = Annotator().annotate(at_annotation_points(layout, spots, steps=400), index=7)
    assert ann.trajectory_index == 7 and ann.layout_name == "paper-maze"
    assert ann.timesteps == (0, 40, 80, 120, 160, 200, 240, 280, 320, 360, 399)
    first, second, last = ann.points[0], ann.points[2], ann.points[-1]
    assert first.position == pytest.approx((22.0, 28.0))
    assert first.semantics == ("on fridge",) and first.color == "pink"
    # 20 units north of the fridge: north (y up in the annotation frame), still near
    assert second.semantics == ("north of fridge",) and second.color == "pink"
    fan = ann.points[4]  # (60, 120): 20 south of the fan, 23 north of the bathtub
    assert fan.semantics == ("south of fan", "north of bathtub")
    assert fan.color == "yellow"
    sofa = ann.points[7]
    assert sofa.semantics == ("south of sofa",) and sofa.color == "blue"
    # (100, 100) vs the statue at (120, 105): 5 units south is within the tolerance, so only "west"
    assert last.semantics == ("west of statue",) and last.color == "orange"


def test_semantics_are_sorted_by_distance_and_radius_is_inclusive() -> None:
    layout = unit_layout()
    # box at (100, 100), lamp at (150, 100); this layout's frames convert exactly
    ann = Annotator(layout=layout).annotate(at_annotation_points(layout, [(130.0, 100.0), (120.0, 100.0)], 80))
    assert ann.points[0].semantics == ("west of lamp", "east of box")  # 20 vs 30 (inclusive)
    assert ann.points[-1].semantics == ("east of box", "west of lamp")  # 20 vs 30
    ann = Annotator(AnnotatorConfig(radius=29.99), layout=layout).annotate(
        at_annotation_points(layout, [(130.0, 100.0)], 10)
    )
    assert ann.points[0].semantics == ("west of lamp",)
    far = Annotator(layout=layout).annotate(at_annotation_points(layout, [(20.0, 180.0)], 10))
    assert far.points[0].semantics == () and far.points[0].color == "red"


def test_semantics_agree_with_relation() -> None:
    layout = paper_layout()
    rng = np.random.default_rng(3)
    xy = rng.uniform(10, 190, size=(50, 2))
    trajectory = at_annotation_points(layout, [tuple(p) for p in xy], steps=50 * 40)
    ann = Annotator(AnnotatorConfig(include_last=False)).annotate(trajectory)
    # the records and relations are in the annotation frame; object positions are world
    positions = {obj.name: tuple(layout.to_annotation_frame(np.array(obj.position))) for obj in layout.objects}
    for point, raw in zip(ann.points, xy, strict=True):
        expected = []
        for name, pos in positions.items():
            d = math.dist(raw, pos)
            if d <= 30.0:
                expected.append((d, f"{relation(raw, pos)} {name}"))
        assert point.semantics == tuple(s for _, s in sorted(expected, key=lambda e: e[0]))
        assert point.color == layout.tile_at(layout.from_annotation_frame(raw))


def test_a_real_rollout_starts_at_the_start_area() -> None:
    rollouts = rollout(ConstantPolicy(2.0, 2.2), n=3)
    anns = Annotator().annotate_many(rollouts)
    assert [a.trajectory_index for a in anns] == [0, 1, 2]
    first = anns[0].points[0]
    # timestep 0 is the pose after the first step: within one step (4 world units) of (20, 50)
    assert math.dist(first.position, (20.0, 50.0)) <= 4.0 / 3.0 + 0.1
    assert first.semantics == ("north of fridge",) and first.color == "pink"
    final = paper_layout().to_annotation_frame(rollouts.bds[0])
    assert anns[0].points[-1].position == pytest.approx(tuple(final), abs=0.05)
    assert len(anns[0].points) == 11


def test_annotate_refuses_batches_and_other_layouts() -> None:
    rollouts = rollout(ConstantPolicy(1.0, 1.0), n=2, steps=5)
    with pytest.raises(InputError, match="annotate_many"):
        Annotator().annotate(rollouts)  # type: ignore[arg-type]
    foreign = make_trajectory(np.full((5, 2), 100.0), layout_name="other-maze")
    with pytest.raises(InputError, match=r"Annotator\(layout=\.\.\.\)"):
        Annotator().annotate(foreign)
    bad = make_trajectory(np.array([[100.0, 100.0], [np.nan, 1.0]]))
    with pytest.raises(InputError, match="trajectory 0 has NaN"):
        Annotator().annotate(bad)


# -- many trajectories ---------------------------------------------------------------------
class FakeRepertoire:
    def __init__(self, rollouts: Rollouts) -> None:
        self._rollouts = rollouts

    def trajectories(self) -> Rollouts:
        return self._rollouts


def test_annotate_many_sources_agree_with_annotate() -> None:
    rollouts = rollout(ConstantPolicy(2.0, 2.4), n=4, steps=120)
    annotator = Annotator()
    single = [annotator.annotate(traj, index=i) for i, traj in enumerate(rollouts)]
    assert annotator.annotate_many(rollouts) == single
    assert annotator.annotate_many(FakeRepertoire(rollouts)) == single
    assert annotator.annotate_many(list(rollouts)) == single
    shifted = annotator.annotate_many(rollouts, start_index=100)
    assert [a.trajectory_index for a in shifted] == [100, 101, 102, 103]
    assert [a.points for a in shifted] == [a.points for a in single]
    assert annotator.annotate_many([]) == []


def test_annotate_many_with_mixed_lengths_keeps_the_order() -> None:
    layout = paper_layout()
    trajs = [
        at_annotation_points(layout, [(22.0, 28.0)], steps=10),
        at_annotation_points(layout, [(167.0, 180.0)], steps=400),
        at_annotation_points(layout, [(58.0, 97.0)], steps=10),
    ]
    anns = Annotator().annotate_many(trajs)
    assert [a.trajectory_index for a in anns] == [0, 1, 2]
    assert [a.points[0].semantics for a in anns] == [("on fridge",), ("on sofa",), ("on bathtub",)]
    assert [len(a) for a in anns] == [2, 11, 2]  # t = 0, 9 for ten steps


def test_annotate_many_rejects_other_things() -> None:
    traj = make_trajectory(np.full((5, 2), 100.0))
    with pytest.raises(InputError, match=r"annotate\(\)"):
        Annotator().annotate_many(traj)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="item 1"):
        Annotator().annotate_many([traj, "x"])  # type: ignore[list-item]
    with pytest.raises(InputError, match="cannot annotate"):
        Annotator().annotate_many(42)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="start_index"):
        Annotator().annotate_many([traj], start_index=-1)


# -- records and JSON ----------------------------------------------------------------------
def example_annotation() -> Annotation:
    return Annotation(
        3,
        (
            AnnotatedPoint(0, (20.04, 49.96), ("north of fridge",), "pink"),
            AnnotatedPoint(120, (15.6, 150.1), ("south west of wood cabinet", "north west of fan"), "red"),
        ),
        "paper-maze",
    )


def test_json_shape_is_the_spec() -> None:
    data = example_annotation().to_json()
    assert data[1] == {
        "timestep": 120,
        "pos": [15.6, 150.1],
        "semantics": ["south west of wood cabinet", "north west of fan"],
        "colors": "red",
    }
    assert data[0]["pos"] == [20.0, 50.0]  # rounded to one decimal
    text = example_annotation().to_json_str()
    assert text.startswith('[{"colors":"pink","pos":[20.0,50.0],"semantics":["north of fridge"],"timestep":0}')
    assert json.loads(text) == data
    assert AnnotatedPoint(0, (-0.01, 1.0), (), "red").to_json()["pos"] == [0.0, 1.0]  # no "-0.0"


def test_json_round_trips() -> None:
    ann = example_annotation()
    back = Annotation.from_json(ann.to_json(), trajectory_index=3)
    assert back.points[1] == ann.points[1]
    assert back.points[0].position == (20.0, 50.0)
    assert Annotation.from_json(ann.to_json_str(), trajectory_index=3) == back
    assert Annotation.from_dict(ann.to_dict()) == back
    assert ann.to_dict()["format"] == ANNOTATION_FORMAT
    # annotator output is already rounded: the round trip is exact
    real = Annotator().annotate_many(rollout(ConstantPolicy(2.0, 2.3), n=2))
    for a in real:
        assert Annotation.from_json(a.to_json_str(), trajectory_index=a.trajectory_index) == a


semantic = st.builds(lambda r, n: f"{r} {n}", st.sampled_from(RELATIONS), st.sampled_from(["fridge", "wood cabinet"]))
point_st = st.builds(
    AnnotatedPoint,
    st.integers(0, 10_000),
    st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    st.lists(semantic, max_size=3).map(tuple),
    st.sampled_from(["red", "pink", "gray"]),
)


@settings(max_examples=50)
@given(st.lists(point_st, min_size=1, max_size=8, unique_by=lambda p: p.timestep), st.integers(0, 99))
def test_json_round_trip_property(pts: list[AnnotatedPoint], index: int) -> None:
    ann = Annotation(index, tuple(sorted(pts, key=lambda p: p.timestep)))
    back = Annotation.from_json(ann.to_json_str(), trajectory_index=index)
    assert back.to_json_str() == ann.to_json_str()
    assert [p.semantics for p in back.points] == [p.semantics for p in ann.points]
    for a, b in zip(ann.points, back.points, strict=True):
        assert b.position == pytest.approx(a.position, abs=0.05 + 1e-9)


GOOD = {"timestep": 0, "pos": [1.0, 2.0], "semantics": ["on sofa"], "colors": "blue"}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"timestep": True}, "timestep"),
        ({"timestep": -1}, "timestep"),
        ({"timestep": 1.0}, "timestep"),
        ({"pos": [1.0]}, "pos"),
        ({"pos": [1.0, math.nan]}, "pos"),
        ({"pos": "1,2"}, "pos"),
        ({"semantics": "on sofa"}, "semantics"),
        ({"semantics": ["near sofa"]}, "relation"),
        ({"semantics": [3]}, "relation"),
        ({"colors": ""}, "colors"),
        ({"color": "blue"}, "keys"),
    ],
)
def test_from_json_is_strict(change: dict[str, object], match: str) -> None:
    with pytest.raises(FormatError, match=match):
        Annotation.from_json([{**GOOD, **change}])


def test_from_json_rejects_bad_documents() -> None:
    for bad, match in [
        ("not json", "valid JSON"),
        ("{}", "list"),
        ([], "at least one"),
        ([GOOD, GOOD], "increasing"),
        ([42], "JSON object"),
    ]:
        with pytest.raises(FormatError, match=match):
            Annotation.from_json(bad)  # type: ignore[arg-type]
    envelope = example_annotation().to_dict()
    changes: list[tuple[dict[str, Any], str]] = [
        ({"version": 2}, "version"),
        ({"format": "x"}, "format"),
        ({"trajectory_index": "1"}, "trajectory_index"),
        ({"layout_name": ""}, "layout_name"),
    ]
    for change, match in changes:
        with pytest.raises(FormatError, match=match):
            Annotation.from_dict({**envelope, **change})
    with pytest.raises(FormatError, match="keys"):
        Annotation.from_dict({"points": []})


def test_record_validation_and_helpers() -> None:
    with pytest.raises(InputError):
        AnnotatedPoint(-1, (0.0, 0.0), (), "red")
    with pytest.raises(InputError):
        AnnotatedPoint(0, (0.0, math.inf), (), "red")
    with pytest.raises(InputError):
        AnnotatedPoint(0, (0.0, 1.0), ("",), "red")
    with pytest.raises(InputError):
        AnnotatedPoint(0, (0.0, 1.0), (), "")
    with pytest.raises(InputError):
        Annotation(0, ())
    point = AnnotatedPoint(np.int64(4), (np.float32(1.5), 2), ["north east of fan"], "red")  # type: ignore[arg-type]
    assert point.timestep == 4 and type(point.timestep) is int
    assert point.position == (1.5, 2.0) and point.semantics == ("north east of fan",)
    assert point.near == (("north east of", "fan"),) and point.objects == ("fan",)
    ann = example_annotation()
    assert ann.positions.shape == (2, 2) and len(ann) == 2
    assert "points=2" in repr(ann)
    assert hash(ann) == hash(example_annotation())


def test_annotate_imports_only_envs_core_and_errors() -> None:
    allowed = {"langqd.envs", "langqd._core", "langqd.errors", "langqd.annotate"}
    for path in SRC.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                if name.startswith("langqd"):
                    assert any(name == a or name.startswith(a + ".") for a in allowed), f"{path.name}: {name}"
