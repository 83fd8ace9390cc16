"""Our describer prompts, one per style (SPEC section 5).

* :data:`STYLES`: the three description styles; :func:`system_prompt` and
  :func:`build_request`: the system prompt of a style and the request for one annotation.
* :data:`PROMPT_VERSION`: bumped whenever the wording changes (part of every request, hence of
  cache keys).
* :func:`unambiguous_aliases`: the names of the maze's objects a description may use.
* :func:`describe_request`: a describer's request for one small annotation (the default
  request of :func:`~langqd.llm.check_backend`; what a backend's tests can send).

Each prompt asks a real LLM to describe one annotated trajectory; the wording is ours. Every
prompt explains the annotation frame, the keys of the point dictionaries and the floor tiles,
and forbids numbers, coordinates, timesteps and any mention of the data structure.
:func:`build_request` puts the annotation JSON in the user message and the same facts,
structured, in ``CompletionRequest.context`` so that offline backends
(:class:`~langqd.llm.TemplateBackend`) can answer without a model.

:data:`STYLES`, :func:`build_request` and :func:`system_prompt` are also in :mod:`langqd.llm`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from langqd._core._memo import cache_key
from langqd.annotate import Annotation, EventProgram, event_program, synthetic_annotations
from langqd.envs import SemanticLayout, paper_layout
from langqd.llm._programs import PROGRAMS
from langqd.llm._records import ChatMessage, CompletionRequest
from langqd.llm._vocabulary import STYLES, Style, check_style, object_aliases, unambiguous_aliases

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    "STYLES",
    "build_request",
    "system_prompt",
    "PROMPT_VERSION",
    "unambiguous_aliases",
    "describe_request",
]

#: Bumped whenever the wording of the prompts changes (it is part of every request, hence of cache keys).
PROMPT_VERSION = 1


_FRAME = """\
You write short English descriptions of the path that a small wheeled robot followed through a maze.

The maze is a square seen from above. Positions are given with x growing towards the east (right) \
and y growing towards the north (up); the origin is the south-west corner. The floor is covered \
with {shape} coloured tiles; from the northern row to the southern row they are: {tiles}. \
The objects in the maze are: {objects}.

The path comes as a JSON list of points in time order. In every point, "timestep" says when the \
robot was there, "pos" is its [x, y] position, "semantics" lists the objects close to the robot \
and where the robot is relative to each one ("north west of {example}" means that the robot is to \
the north-west of the {example}, "on {example}" that it is at the {example}), and "colors" is the \
colour of the tile under the robot.

Rules:
- Never write numbers, digits, coordinates or timesteps.
- Never mention the list, the points, JSON, a dictionary, its keys or any other data: talk about \
the robot and the places only.
- Mention only objects and tile colours that occur in the points, in the order in which the robot \
reaches them.
- Answer with the description only, in one or two sentences."""

#: The task paragraph of each style (``{first}``, ``{second}``, ``{third}`` are object names, ``{color}`` a tile).
_STYLE_TASKS: Mapping[str, str] = MappingProxyType(
    {
        "request": (
            "Write the description as a request that a user sends to an engineer who builds robot policies, "
            'for example: "Can you make a policy that goes from the {first} to the {third}, passing the '
            '{second}?". You may replace the final place with the exact placeholder <DESCRIPTOR>.'
        ),
        "instruction": (
            "Write the description as a concise instruction to the robot, in the imperative, for example: "
            '"Go past the {second} and stop just north of the {third}." If the robot hardly moves, say so '
            'with an instruction such as "Stay near the starting point."'
        ),
        "narrative": (
            "Write the description as a concise narrative, in the third person, of what the robot does, "
            'for example: "The robot starts next to the {first}, crosses the {color} tile and ends up south '
            'of the {third}."'
        ),
    }
)


#: ``_FRAME``'s sentences about objects, and what replaces them in a maze without objects.
_OBJECT_SENTENCES = (
    (" The objects in the maze are: {objects}.", " There are no objects in the maze."),
    (
        '"semantics" lists the objects close to the robot and where the robot is relative to each one '
        '("north west of {example}" means that the robot is to the north-west of the {example}, "on {example}" '
        "that it is at the {example}), and",
        '"semantics" lists the objects close to the robot (always empty here: the maze has no objects), and',
    ),
)

#: The task paragraph of each style for a maze without objects (``{first}``, ``{second}``, ``{third}``: tile colours).
_TILE_TASKS: Mapping[str, str] = MappingProxyType(
    {
        "request": (
            "Write the description as a request that a user sends to an engineer who builds robot policies, "
            'for example: "Can you make a policy that goes from the {first} tile to the {third} tile, crossing '
            'the {second} tile?". You may replace the final place with the exact placeholder <DESCRIPTOR>.'
        ),
        "instruction": (
            "Write the description as a concise instruction to the robot, in the imperative, for example: "
            '"Cross the {second} tile and stop on the {third} tile." If the robot hardly moves, say so '
            'with an instruction such as "Stay near the starting point."'
        ),
        "narrative": (
            "Write the description as a concise narrative, in the third person, of what the robot does, "
            'for example: "The robot starts on the {first} tile, crosses the {second} tile and ends up on '
            'the {third} tile."'
        ),
    }
)


def _without_objects(frame: str) -> str:
    """``frame`` with its object sentences replaced (each must occur exactly once)."""
    for with_objects, without in _OBJECT_SENTENCES:
        if frame.count(with_objects) != 1:  # pragma: no cover - guards edits of _FRAME
            raise AssertionError(f"_FRAME no longer holds {with_objects!r}; update _OBJECT_SENTENCES")
        frame = frame.replace(with_objects, without)
    return frame


#: ``_FRAME`` for a maze without objects: it names no object, not even as an example.
_FRAME_WITHOUT_OBJECTS = _without_objects(_FRAME)


def system_prompt(style: Style, layout: SemanticLayout) -> str:
    """The system message for ``style``: the frame, the keys, the tiles, the rules and the style's task."""
    style = check_style(style)
    key = cache_key(layout)
    return _system_prompt(style, layout) if key is None else _cached_system_prompt(style, key)


def _system_prompt(style: Style, layout: SemanticLayout) -> str:
    rows = [tuple(row) for row in layout.tiles.colors]
    tiles = "; ".join(", ".join(row) for row in rows)
    shape = f"{len(rows)} x {len(rows[0])}"
    palette = list(layout.tiles.palette)
    if not layout.objects:
        # no object to give as an example: the examples name tiles (never another maze's objects)
        colors = [palette[0], palette[len(palette) // 2], palette[-1]]
        frame = _FRAME_WITHOUT_OBJECTS.format(shape=shape, tiles=tiles)
        task = _TILE_TASKS[style].format(first=colors[0], second=colors[1], third=colors[2])
        return f"{frame}\n\n{task}"
    objects = []
    for obj in layout.objects:
        objects.append(f"{obj.name} (also called {' or '.join(obj.aliases)})" if obj.aliases else obj.name)
    names = [o.name for o in layout.objects]
    while len(names) < 3:
        names.append(names[-1])
    first, second, third = names[0], names[len(names) // 2], names[-1]
    frame = _FRAME.format(shape=shape, tiles=tiles, objects=", ".join(objects), example=first)
    task = _STYLE_TASKS[style].format(first=first, second=second, third=third, color=palette[0])
    return f"{frame}\n\n{task}"


_cached_system_prompt = functools.lru_cache(maxsize=64)(_system_prompt)


def _user_prompt(annotation_json: str) -> str:
    return "The robot's path:\n" + annotation_json


def build_request(
    annotation: Annotation,
    events: EventProgram,
    style: Style,
    *,
    layout: SemanticLayout,
    seed: int | None,
    temperature: float = 0.2,
    max_tokens: int = 160,
) -> CompletionRequest:
    """The request that asks for a ``style`` description of ``annotation``.

    The messages are the :func:`system_prompt` and a user message: ``"The robot's path:"``, a
    newline, then the annotation's canonical JSON (``annotation.to_json_str()``, a list of
    points). ``context`` carries, for offline backends (HTTP backends never send it):
    ``"task"`` (``"describe"``), ``"style"``, ``"events"`` (``events.to_json()``, a dict),
    ``"annotation"`` (``annotation.to_json_str()``, the text of the user message's list),
    ``"aliases"`` (the unambiguous aliases of the route's objects, ``{object: [alias, ...]}``)
    and ``"prompt_version"``. ``docs/extending/llm_backend.md`` documents every field.
    Equal inputs give equal requests, hence equal
    :meth:`~langqd.llm.CompletionRequest.hash` values.
    """
    style = check_style(style)
    annotation_json = annotation.to_json_str()
    PROGRAMS.remember(events.to_json_str(), events)
    table = object_aliases(layout)
    context: dict[str, Any] = {
        "task": "describe",
        "style": style,
        "events": events.to_json(),  # a dict; PROGRAMS spares the offline backend its parse
        "annotation": annotation_json,
        "aliases": {name: list(table[name]) for name in events.objects if table.get(name)},
        "prompt_version": PROMPT_VERSION,
    }
    messages = (
        ChatMessage("system", system_prompt(style, layout)),
        ChatMessage("user", _user_prompt(annotation_json)),
    )
    return CompletionRequest(messages, temperature=temperature, max_tokens=max_tokens, seed=seed, context=context)


@functools.lru_cache(maxsize=1)
def describe_request() -> CompletionRequest:
    """A describer's request for one small annotation: the default request of :func:`~langqd.llm.check_backend`.

    Built by :func:`~langqd.llm.build_request` exactly as the describer builds its requests:
    a ``"narrative"`` description of a seeded eleven-point walk through the paper's maze
    (:func:`~langqd.annotate.synthetic_annotations`), at temperature 0 with seed 0, the
    annotation as a JSON list after ``"The robot's path:"`` in the user message and the
    structured ``context`` (``task``, ``style``, ``events``, ``annotation``, ``aliases``,
    ``prompt_version``) of ``docs/extending/llm_backend.md``.
    """
    annotation = synthetic_annotations(1, seed=0, idle_fraction=0.0)[0]
    return build_request(
        annotation, event_program(annotation), "narrative", layout=paper_layout(), seed=0, temperature=0.0
    )
