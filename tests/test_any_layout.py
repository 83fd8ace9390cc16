"""Every consumer after the simulator works on any layout (issue 14, item 3): a generated maze with its own objects.

The maze has a lamp, a piano, an aquarium and a bookshelf on 2 x 2 teal / maroon / olive / navy
tiles, in a 900-unit world: none of the paper's object names, tile colours or sizes. Each
test checks that one consumer speaks of this maze only, never of the paper's.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd._core._types import FloatArray
from langqd.annotate import Annotation, Annotator, event_program, synthetic_annotations
from langqd.envs import (
    MazeLayout,
    SemanticLayout,
    SemanticObject,
    Trajectory,
    check_semantic_layout,
    generate_maze,
    paper_layout,
)
from langqd.evaluate import EventJudge, LLMJudge, PathJudge
from langqd.evaluate.judges import parse_prompt
from langqd.llm import STYLES, TemplateBackend, Validator, build_request, system_prompt
from langqd.llm.offline import realise
from langqd.qd import coverage

OBJECTS = ["lamp", "piano", "aquarium", "bookshelf"]
COLORS = [["teal", "maroon"], ["olive", "navy"]]
PALETTE = {"teal", "maroon", "olive", "navy"}


def _maze(seed: int = 5, objects: Sequence[str] = tuple(OBJECTS)) -> MazeLayout:
    return generate_maze(
        4,
        4,
        seed=seed,
        world_size=900.0,
        wall_thickness=27.0,
        border=45.0,
        objects=list(objects),
        tile_colors=COLORS,
    )


MAZE = _maze()
PAPER = paper_layout()
#: Every name of the paper's maze: object names, aliases and tile colours (none may leak into the maze's text).
PAPER_WORDS = sorted(
    {w for o in PAPER.objects for w in (o.name, *o.aliases)} | set(PAPER.tiles.palette), key=len, reverse=True
)
_PAPER_RE = re.compile(r"\b(?:" + "|".join(map(re.escape, PAPER_WORDS)) + r")\b")


def _paper_words(text: str) -> list[str]:
    return _PAPER_RE.findall(text.lower())


class _Facade:
    """The maze seen through the SemanticLayout protocol only: no walls, no start, no MazeLayout."""

    def __init__(self, layout: MazeLayout) -> None:
        self._layout = layout

    name = property(lambda self: self._layout.name)
    objects = property(lambda self: self._layout.objects)
    tiles = property(lambda self: self._layout.tiles)
    world_size = property(lambda self: self._layout.world_size)
    annotation_size = property(lambda self: self._layout.annotation_size)
    diagonal = property(lambda self: self._layout.diagonal)
    bd_bounds = property(lambda self: self._layout.bd_bounds)

    def tile_at(self, point: Sequence[float] | FloatArray) -> str:
        return self._layout.tile_at(point)

    def object_named(self, name: str) -> SemanticObject:
        return self._layout.object_named(name)

    def to_annotation_frame(self, points: FloatArray) -> FloatArray:
        return self._layout.to_annotation_frame(points)

    def from_annotation_frame(self, points: FloatArray) -> FloatArray:
        return self._layout.from_annotation_frame(points)


FACADE = _Facade(MAZE)


def _visit(layout: SemanticLayout, names: Sequence[str], steps: int = 400) -> Trajectory:
    """A trajectory that sits on each named object in turn (walls ignored: the annotator never reads them)."""
    world = np.array([layout.object_named(n).position for n in names], dtype=np.float64)  # world frame
    idx = np.minimum(np.arange(steps) * len(names) // steps, len(names) - 1)
    poses = np.concatenate([world[idx], np.zeros((steps, 1))], axis=1)
    return Trajectory(np.zeros((steps, 5), np.float32), np.zeros((steps, 2), np.float32), poses, layout.name)


def _route_annotation(names: Sequence[str], layout: SemanticLayout = MAZE) -> Annotation:
    return Annotator(layout=layout).annotate(_visit(layout, names))


def test_the_maze_shares_nothing_with_the_paper() -> None:
    check_semantic_layout(MAZE)
    check_semantic_layout(FACADE)
    assert isinstance(FACADE, SemanticLayout) and not isinstance(FACADE, MazeLayout)
    assert MAZE.world_size == 900.0 and MAZE.tiles.shape == (2, 2)
    assert {o.name for o in MAZE.objects} == set(OBJECTS)
    assert {"light", "fish tank", "bookcase"} <= {a for o in MAZE.objects for a in o.aliases}
    for obj in MAZE.objects:
        assert not _paper_words(" ".join((obj.name, *obj.aliases)))


# -- the annotator -----------------------------------------------------------------------------
def test_annotations_name_the_maze_objects_and_palette() -> None:
    for layout in (MAZE, FACADE):
        annotation = _route_annotation(["lamp", "piano", "bookshelf"], layout)
        named = [entry.split()[-1] for point in annotation.points for entry in point.semantics]
        assert [n for n in dict.fromkeys(named)] == ["lamp", "piano", "bookshelf"]
        assert {p.color for p in annotation.points} <= PALETTE
        assert annotation.points[0].semantics[0] == "on lamp"
        assert not _paper_words(annotation.to_json_str())
    # the frame comes from the layout's own sizes (900 world units, 200 annotation units):
    # annotation records stay in the annotation frame, object positions are world
    piano = MAZE.to_annotation_frame(np.array(MAZE.object_named("piano").position))
    assert _route_annotation(["piano"]).points[-1].position == pytest.approx(tuple(piano), abs=0.1)


def test_the_annotator_refuses_trajectories_of_another_layout() -> None:
    with pytest.raises(Exception, match="recorded in layout 'paper-maze'"):
        Annotator(layout=FACADE).annotate(_visit(PAPER, ["sofa"]))


# -- the describers: prompts and the offline grammar -------------------------------------------
@pytest.mark.parametrize("style", STYLES)
def test_system_prompt_lists_the_maze_objects_and_tiles(style: str) -> None:
    prompt = system_prompt(style, FACADE)  # type: ignore[arg-type]
    assert prompt == system_prompt(style, MAZE)  # type: ignore[arg-type]
    for obj in MAZE.objects:
        assert obj.name in prompt
        for alias in obj.aliases:
            assert alias in prompt
    assert "2 x 2 coloured tiles" in prompt and "teal, maroon; olive, navy" in prompt
    assert not _paper_words(prompt), _paper_words(prompt)


@pytest.mark.parametrize("style", STYLES)
def test_system_prompt_of_a_maze_without_objects_names_no_object(style: str) -> None:
    empty = _maze(objects=[])
    prompt = system_prompt(style, empty)  # type: ignore[arg-type]
    assert "There are no objects in the maze." in prompt
    assert "teal" in prompt and "navy" in prompt  # its examples are tiles
    assert not _paper_words(prompt), _paper_words(prompt)  # was "fridge", "table", "bed"
    for name in OBJECTS:
        assert name not in prompt


def test_offline_descriptions_use_the_maze_names_and_synonyms() -> None:
    annotations = synthetic_annotations(80, seed=2, layout=MAZE, radius=40.0)
    backend = TemplateBackend(seed=0)
    validator = Validator(MAZE)
    texts = []
    for annotation in annotations:
        for style in STYLES:
            request = build_request(annotation, event_program(annotation), style, layout=FACADE, seed=0)
            text = backend.complete(request).text
            texts.append(text)
            assert not _paper_words(text), (text, _paper_words(text))
            result = validator.validate(text, annotation)
            assert not result.hallucinated_objects and not result.hallucinated_colors, (text, result)
    words = " ".join(texts).lower()
    for name in ("lamp", "piano", "aquarium", "bookshelf", "light", "fish tank", "bookcase"):
        assert re.search(rf"\b{name}\b", words), name
    assert re.search(r"\b(?:teal|maroon|olive|navy) (?:tile|floor)\b", words)


# -- the validator ------------------------------------------------------------------------------
def test_validator_flags_objects_the_maze_lacks() -> None:
    annotation = _route_annotation(["lamp", "piano", "aquarium"])
    validator = Validator(FACADE)
    ok = validator.validate("Go from the light past the piano to the fish tank on the olive tile.", annotation)
    assert ok.objects == ("lamp", "piano", "aquarium") and not ok.hallucinated_objects
    sofa = validator.validate("Go from the lamp to the sofa.", annotation)
    assert sofa.hallucinated_objects == ("sofa",) and "hallucinated_object:sofa" in sofa.issues
    couch = validator.validate("The robot passes the piano and ends by the couch.", annotation)
    assert couch.hallucinated_objects == ("sofa",)
    # a maze object the route does not visit is still a hallucination; so is a colour of the paper's
    assert validator.validate("Stop at the bookshelf.", annotation).hallucinated_objects == ("bookshelf",)
    colors = {p.color for p in annotation.points}
    absent = sorted(PALETTE - colors)[0]
    assert validator.validate(f"Stop at the piano on the {absent} tile.", annotation).hallucinated_colors == (absent,)
    assert validator.validate("Stop on the red tile.", annotation).valid  # "red" is no colour of this maze
    # with other_objects=() only the layout's own names can be hallucinated
    assert Validator(FACADE, other_objects=()).validate("Go to the sofa.", annotation).valid


def test_validator_on_the_paper_maze_flags_the_maze_objects() -> None:
    annotation = _route_annotation(["sofa"], PAPER)
    assert Validator(PAPER).validate("Go to the couch.", annotation).valid
    assert Validator(PAPER).validate("Go to the piano.", annotation).hallucinated_objects == ("piano",)


# -- the judges ---------------------------------------------------------------------------------
def test_event_judge_scores_a_prompt_in_the_maze_names() -> None:
    annotation = _route_annotation(["lamp", "piano", "bookshelf"])
    judge = EventJudge(FACADE)
    good = judge.judge("Start next to the light, pass the piano and stop next to the bookcase.", annotation)
    assert good.parsed and good.score == 1.0, good.reasoning
    assert list(good.details["asked"]) == ["lamp", "piano", "bookshelf"]
    wrong = judge.judge("Start next to the bookshelf, pass the piano and stop next to the lamp.", annotation)
    assert wrong.parsed and wrong.score < good.score
    # the paper's names are not words of this maze: the prompt is not understood
    paper = judge.judge("Start next to the fridge and stop next to the sofa.", annotation)
    assert not paper.parsed and "fridge" in (paper.details["unparsed_reason"] or "")


def test_event_judge_on_a_maze_without_objects() -> None:
    empty = _maze(objects=())
    route = _visit(MAZE, ["lamp", "piano"])
    trajectory = Trajectory(route.observations, route.actions, route.poses, empty.name)
    annotation = Annotator(layout=empty).annotate(trajectory)
    assert all(not p.semantics for p in annotation.points)
    final = annotation.points[-1].color
    judge = EventJudge(empty)
    parsed = judge.parse(f"Go to the {final} tile.")
    assert parsed.parsed and parsed.final is not None and parsed.final.name == final
    assert judge.judge(f"Go to the {final} tile.", annotation).details["final"] == 1.0
    assert not judge.parse("Go next to the lamp.").parsed


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), style=st.sampled_from(STYLES), wording=st.sampled_from(["train", "test"]))
def test_grammar_sentences_of_the_maze_parse_back_to_its_places(seed: int, style: str, wording: str) -> None:
    annotation = synthetic_annotations(1, seed=seed, layout=MAZE, radius=40.0)[0]
    program = event_program(annotation)
    aliases = {o.name: o.aliases for o in MAZE.objects}
    sentence = realise(program, style, wording=wording, seed=seed, aliases=aliases)  # type: ignore[arg-type]
    parsed = parse_prompt(sentence.text, FACADE)
    assert parsed.parsed, (sentence.text, parsed.unparsed_reason)
    named = [p.name for p in parsed.places]
    assert set(named) <= set(OBJECTS) | PALETTE
    assert set(named) == set(sentence.places) - {"<DESCRIPTOR>"}


def test_path_judge_uses_the_maze_frame() -> None:
    trajectory = _visit(MAZE, ["lamp", "piano", "aquarium"])
    annotation = Annotator(layout=MAZE).annotate(trajectory)
    judge = PathJudge(layout=FACADE)
    reference = judge.reference_points(annotation, trajectory)
    assert reference == pytest.approx(np.array(annotation.positions), abs=0.06)
    assert judge.judge("", annotation, reference=trajectory).score == 1.0
    away = _visit(MAZE, ["bookshelf"])
    assert judge.judge("", annotation, reference=away).score < 1.0


def test_llm_judge_prompt_carries_the_maze_names() -> None:
    judge = LLMJudge(TemplateBackend(seed=0), FACADE)
    text = judge.system_prompt
    assert "200 x 200 square" in text and "2 x 2 coloured tiles" in text
    assert "teal | maroon\nolive | navy" in text
    for obj in MAZE.objects:
        # the prompt speaks of the annotation frame (the 200 square); positions are world
        x, y = (round(float(v), 6) for v in MAZE.to_annotation_frame(np.array(obj.position)))
        assert f"| {obj.name}" in text and f"[{x:g}, {y:g}] | {MAZE.tile_at(obj.position)} |" in text
    assert '"north west of bookshelf"' in text  # the example is the layout's own (last) object
    assert not _paper_words(text), _paper_words(text)
    empty = LLMJudge(TemplateBackend(seed=0), _maze(objects=[])).system_prompt
    assert "| (none) | | |" in empty and "the maze has no objects" in empty and not _paper_words(empty)
    # the paper's prompt keeps its own example object (the sofa, its last)
    assert '"north west of sofa"' in LLMJudge(TemplateBackend(seed=0), PAPER).system_prompt


# -- coverage ----------------------------------------------------------------------------------
def test_coverage_on_the_maze_uses_its_bounds() -> None:
    start = np.array([[MAZE.start.x, MAZE.start.y]])
    far = np.array([MAZE.object_named("piano").position])  # world frame, like the start
    one = coverage(start, MAZE, cells=(4, 4))
    assert 0.0 < one <= 1.0 / 16 + 1e-9 and math.isclose(one, 1.0 / 16)
    assert math.isclose(coverage(np.vstack([start, far]), MAZE, cells=(4, 4)), 2.0 / 16)
    with pytest.raises(Exception, match="outside the layout's BD bounds"):
        coverage(np.array([[950.0, 10.0]]), MAZE)
