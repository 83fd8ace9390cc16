"""A rule judge: the places a prompt asks for against the places the trajectory's event program visits.

:class:`EventJudge` reads the prompt with :func:`~langqd.evaluate._prompt_parser.parse_prompt`
(the describer's grammar into a :class:`~langqd.evaluate._prompt_parser.ParsedPrompt`) and
scores it against :func:`~langqd.annotate.event_program` of the annotation: recall,
precision, order, final place and movement, combined into one of the eleven scores (see
:class:`EventJudge` for the definitions). :func:`route_places` lists the places a route visits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from langqd._core._validate import is_number
from langqd.annotate import Annotation, EventProgram, event_program, parse_semantic
from langqd.envs import SemanticLayout, Trajectory, layout_or_paper
from langqd.errors import ConfigError, InputError
from langqd.evaluate._judgement import Judgement, quantise_score
from langqd.evaluate._prompt_parser import ParsedPrompt, Place, _lexicon, parse_prompt

__all__ = ["EventJudge", "route_places"]


# -- scoring -------------------------------------------------------------------------------
def route_places(program: EventProgram) -> tuple[Place, ...]:
    """The places of a route in visiting order, as :class:`Place` records.

    The start tile, the start object (if any), every ``"object"`` and ``"tile"`` event, the
    end object (if any) and the other objects near the last point. Objects appear once
    (first visit) except that the end object is listed again when the route returns to it.
    """
    out: list[Place] = [Place("tile", program.start_tile)]
    if program.start.is_object:
        out.append(Place("object", program.start.name, program.start.relation))
    for event in program.events[1:-1]:
        if event.kind == "tile":
            out.append(Place("tile", event.name))
        else:
            out.append(Place("object", event.name, event.relation))
    end = program.end
    if end.is_object:
        out.append(Place("object", end.name, end.relation))
    elif out[-1] != Place("tile", end.name):
        out.append(Place("tile", end.name))
    listed = {p.name for p in out[-1:]}
    for entry in program.end_objects:
        relation, name = parse_semantic(entry)
        if name not in listed:
            out.append(Place("object", name, relation))
            listed.add(name)
    return tuple(out)


def _lcs(a: Sequence[tuple[str, str]], b: Sequence[tuple[str, str]]) -> int:
    """Length of the longest common subsequence of two sequences."""
    if not a or not b:
        return 0
    prev = [0] * (len(b) + 1)
    for x in a:
        row = [0]
        for j, y in enumerate(b):
            row.append(prev[j] + 1 if x == y else max(prev[j + 1], row[j]))
        prev = row
    return prev[-1]


def _key(place: Place) -> tuple[str, str]:
    return (place.kind, place.name)


_COMPONENTS = ("recall", "precision", "order", "final", "moved")


def _checked_weights(weights: Mapping[str, Any]) -> dict[str, float]:
    """The component weights as floats; :class:`ConfigError` unless each is finite and >= 0 and one is > 0."""
    for key, value in weights.items():
        if not is_number(value) or not math.isfinite(value) or value < 0:
            raise ConfigError(f"{key}_weight must be a finite number >= 0, got {value!r}")
    if sum(weights.values()) <= 0:
        raise ConfigError("at least one weight must be > 0")
    return {k: float(v) for k, v in weights.items()}


class EventJudge:
    """Scores a prompt against the event program of the trajectory's annotation (a deterministic rule judge).

    The prompt is read with :func:`parse_prompt`; the trajectory's route is
    :func:`route_places` of :func:`~langqd.annotate.event_program` (``idle_radius`` is passed
    on). Places compare by kind and canonical name (aliases resolved). Components, each in
    [0, 1] or undefined (None):

    * ``recall``: the fraction of the distinct places the prompt names that the route visits
      (a place asked for and never visited lowers it).
    * ``precision``: the fraction of the objects the route visits that the prompt names
      (extra visits lower it); objects seen only at the starting point do not count unless
      named. Undefined when the prompt names no place.
    * ``order``: the longest common subsequence of the visited places in prompt order and the
      route, divided by their number; undefined below two places. The final-tile mention of
      "..., on the blue tile" is left out (it belongs to ``final``).
    * ``final``: the final place against the last point: an object near the last point with
      the relation asked (or no relation asked) gives 1, with another relation 0.75, else 0;
      a tile gives 1 when the last point is on it; with an end tile too, the mean of both.
      Undefined for ``<DESCRIPTOR>`` or when no final place is named.
    * ``moved``: 1 when the route leaves the start area (``EventProgram.idle`` is False), 0
      otherwise.

    Non-idle prompts score the weighted mean of the defined components (weights are the
    keyword arguments, renormalised over the defined ones). Prompts asking to stay near the
    start score ``(1 - moved) * recall`` (``recall`` of the named start place, 1 when none
    is named): staying put and at the right place are both required. The result is
    rounded to the nearest of the eleven scores; ``details`` records every component,
    the places asked, visited, missed and extra, and the unrounded score.

    Unparsed prompts give a missing judgement (``parsed=False``, ``score=nan``) with the
    parser's reason, unless ``lenient=True``: then the places the parser could name are
    scored and ``details["prompt_parsed"]`` is False.
    """

    def __init__(
        self,
        layout: SemanticLayout | None = None,
        *,
        recall_weight: float = 0.3,
        precision_weight: float = 0.1,
        order_weight: float = 0.2,
        final_weight: float = 0.3,
        moved_weight: float = 0.1,
        lenient: bool = False,
        idle_radius: float = 15.0,
    ) -> None:
        self.layout = layout_or_paper(layout)
        if not isinstance(self.layout, SemanticLayout):
            raise ConfigError(f"layout must be a langqd.envs.SemanticLayout, got {type(layout).__name__}")
        weights = _checked_weights(
            {
                "recall": recall_weight,
                "precision": precision_weight,
                "order": order_weight,
                "final": final_weight,
                "moved": moved_weight,
            }
        )
        if not isinstance(lenient, bool):
            raise ConfigError(f"lenient must be a bool, got {lenient!r}")
        radius = float(idle_radius)
        if not (math.isfinite(radius) and radius >= 0):
            raise ConfigError(f"idle_radius must be a finite number >= 0, got {idle_radius!r}")
        self.weights: Mapping[str, float] = weights
        self.lenient = lenient
        self.idle_radius = radius
        _lexicon(self.layout)  # build (and check) the lexicon now

    @property
    def name(self) -> str:
        """``"event"``, with the settings that differ from the defaults: ``"event(lenient,order=0.5)"``."""
        defaults = {"recall": 0.3, "precision": 0.1, "order": 0.2, "final": 0.3, "moved": 0.1}
        changed = [f"{k}={v:g}" for k, v in self.weights.items() if v != defaults[k]]
        if self.lenient:
            changed.insert(0, "lenient")
        if self.idle_radius != 15.0:
            changed.append(f"idle_radius={self.idle_radius:g}")
        return "event" + (f"({','.join(changed)})" if changed else "")

    def __repr__(self) -> str:
        return f"EventJudge(layout={self.layout.name!r}, name={self.name!r})"

    def parse(self, prompt: str) -> ParsedPrompt:
        """:func:`parse_prompt` with this judge's layout and leniency."""
        return parse_prompt(prompt, self.layout, lenient=self.lenient)

    def judge(self, prompt: str, annotation: Annotation, *, reference: Trajectory | None = None) -> Judgement:
        """Score ``prompt`` against ``annotation`` (``reference`` is not used)."""
        if not isinstance(annotation, Annotation):
            raise InputError(f"judge() takes an Annotation, got {type(annotation).__name__}")
        parsed = self.parse(prompt)
        if not parsed.parsed and (not self.lenient or (not parsed.places and not parsed.idle)):
            return Judgement.missing(
                self.name,
                f"prompt not understood: {parsed.unparsed_reason}",
                {"prompt_parsed": False, "unparsed_reason": parsed.unparsed_reason},
            )
        program = event_program(annotation, idle_radius=self.idle_radius)
        return self.score(parsed, program)

    def score(self, parsed: ParsedPrompt, program: EventProgram) -> Judgement:
        """Score an already parsed prompt against an event program (see the class docstring)."""
        route = route_places(program)
        visited = {_key(p) for p in route}
        asked = list(dict.fromkeys(_key(p) for p in parsed.places))
        present = [k for k in asked if k in visited]
        missed = [k for k in asked if k not in visited]
        recall = len(present) / len(asked) if asked else None
        start_step = program.start.timestep
        start_objects = {program.start.name} if program.start.is_object else set()
        start_objects |= {e.name for e in program.events if e.kind == "object" and e.timestep == start_step}
        asked_names = {name for kind, name in asked if kind == "object"}
        route_objects = list(dict.fromkeys(p.name for p in route if p.kind == "object"))
        counted = [n for n in route_objects if n not in start_objects or n in asked_names]
        extra = [n for n in counted if n not in asked_names]
        precision = None
        if asked:
            precision = (len(counted) - len(extra)) / len(counted) if counted else 1.0
        sequence = [_key(p) for p in parsed.places]
        if parsed.end_tile is not None and sequence and sequence[-1] == ("tile", parsed.end_tile):
            sequence = sequence[:-1]
        sequence = [k for k in sequence if k in visited]
        route_keys = [_key(p) for p in route]
        order = _lcs(sequence, route_keys) / len(sequence) if len(sequence) >= 2 else None
        final = self._final(parsed, program)
        moved = 0.0 if program.idle else 1.0
        components = {"recall": recall, "precision": precision, "order": order, "final": final, "moved": moved}
        if parsed.idle:
            raw = (1.0 - moved) * (recall if recall is not None else 1.0)
        else:
            total = sum(self.weights[k] for k, v in components.items() if v is not None)
            if total > 0:
                raw = sum(self.weights[k] * v for k, v in components.items() if v is not None) / total
            else:
                raw = moved
        score = quantise_score(raw)
        details: dict[str, Any] = {
            **components,
            "raw_score": raw,
            "prompt_parsed": parsed.parsed,
            "unparsed_reason": parsed.unparsed_reason,
            "idle_prompt": parsed.idle,
            "idle_path": program.idle,
            "descriptor": parsed.descriptor,
            "asked": [name for _, name in asked],
            "final_place": None if parsed.final is None else parsed.final.text(),
            "visited": [p.name for p in route],
            "missed": [name for _, name in missed],
            "extra": extra,
            "route": program.summary(),
        }
        return Judgement(score, self._reasoning(parsed, components, details, score), self.name, True, details)

    @staticmethod
    def _final(parsed: ParsedPrompt, program: EventProgram) -> float | None:
        final = parsed.final
        if final is None:
            return None
        if final.kind == "tile":
            match = 1.0 if program.end_tile == final.name else 0.0
        else:
            near = dict((name, relation) for relation, name in map(parse_semantic, program.end_objects))
            if program.end.is_object:
                near.setdefault(program.end.name, program.end.relation or "on")
            if final.name not in near:
                match = 0.0
            elif final.relation is None or final.relation == near[final.name]:
                match = 1.0
            else:
                match = 0.75
        if parsed.end_tile is not None:
            match = 0.5 * (match + (1.0 if program.end_tile == parsed.end_tile else 0.0))
        return match

    @staticmethod
    def _reasoning(
        parsed: ParsedPrompt, components: Mapping[str, float | None], details: Mapping[str, Any], score: float
    ) -> str:
        if parsed.idle:
            asked = "to stay near the start" + (f" ({parsed.start.text()})" if parsed.start is not None else "")
        else:
            asked = " -> ".join(p.text() for p in parsed.places) or "a move"
            if parsed.descriptor:
                asked += " -> <DESCRIPTOR>"
        parts = [f"asked {asked}", f"route: {details['route']}"]
        if details["missed"]:
            parts.append("missed " + ", ".join(details["missed"]))
        if details["extra"]:
            parts.append("extra " + ", ".join(details["extra"]))
        shown = ", ".join(f"{k} {v:.2f}" for k, v in components.items() if v is not None)
        parts.append(f"{shown} -> score {score:.1f}")
        if not parsed.parsed:
            parts.append(f"(lenient reading: {parsed.unparsed_reason})")
        return "; ".join(parts)
