"""The offline describer: a seeded grammar that words annotations without a network or a key.

* :class:`TemplateBackend`: an :class:`~langqd.llm.LLMBackend` that answers describer requests
  from the grammar (deterministic for a seed).
* :func:`grammar` -> :class:`Grammar`: the phrases (:data:`PHRASES`, each a :class:`Phrase`
  with its :data:`SLOTS`) and the held-out wording split (:data:`WORDINGS`);
  :func:`realise` -> :class:`Realisation`: one description and the phrases it used;
  :data:`DESCRIPTOR`: the placeholder for the behaviour descriptor in a prompt.

:class:`TemplateBackend` needs no network and no key. It reads the structured
``request.context`` that :func:`~langqd.llm.build_request` writes (the style, the
trajectory's :class:`~langqd.annotate.EventProgram` and the object aliases) and realises
the route with the phrase lists of :data:`PHRASES`: openers, verbs, connectives, relation
and tile phrasings and politeness, a few per slot. A fixed part of every slot is **held
out** (``Phrase.held_out``): ``wording="train"`` never uses it and ``wording="test"`` uses
nothing else, so a model trained on train-wording descriptions can be tested on unseen
phrasing. :func:`grammar` exposes each split so that judges can parse the sentences back.

Outputs never contain digits, coordinates or timesteps, and mention places in route order.

:class:`TemplateBackend` is also in :mod:`langqd.llm`.
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from langqd._core._rng import as_generator, derive_seed
from langqd.annotate import Event, EventProgram
from langqd.errors import ConfigError, FormatError
from langqd.llm._grammar import DESCRIPTOR, PHRASES, SLOTS, WORDINGS, Grammar, Phrase, Wording, check_wording, grammar
from langqd.llm._programs import PROGRAMS
from langqd.llm._records import Completion, CompletionRequest
from langqd.llm._vocabulary import STYLES, Style, unambiguous_aliases
from langqd.llm.errors import LLMBadRequest

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    # The backend
    "TemplateBackend",
    # The grammar
    "grammar",
    "Grammar",
    "PHRASES",
    "Phrase",
    "SLOTS",
    "WORDINGS",
    "DESCRIPTOR",
    # One description
    "realise",
    "Realisation",
]


@dataclass(frozen=True, slots=True)
class Realisation:
    """One sentence of the grammar and how it was made.

    ``phrases`` are the phrasings used (in the order they were chosen); ``places`` the
    objects (canonical names) and tile colours mentioned, in text order, with
    :data:`DESCRIPTOR` where the request placeholder stands; ``descriptor`` tells whether
    the placeholder was used.
    """

    text: str
    style: Style
    phrases: tuple[Phrase, ...]
    places: tuple[str, ...]
    descriptor: bool


# -- realisation ----------------------------------------------------------------------------
_WAYPOINT_CAP = 4
_P_ALIAS = 0.3
_P_TILE_WAYPOINT = 0.35
_P_DESCRIPTOR = 0.25
_P_END_TILE = 0.2


class _Say:
    """Builds one sentence left to right, recording the phrasings and places in text order."""

    def __init__(self, grammar: Grammar, rnd: random.Random, aliases: Mapping[str, tuple[str, ...]]) -> None:
        self.grammar = grammar
        self.rnd = rnd
        self.aliases = aliases
        self.used: list[Phrase] = []
        self.places: list[str] = []

    def pick(self, slot: str, *, avoid: str | None = None) -> Phrase:
        options = self.grammar.slot(slot)
        if avoid is not None:
            options = tuple(p for p in options if avoid not in p.text) or options
        phrase = options[self.rnd.randrange(len(options))]
        self.used.append(phrase)
        return phrase

    def obj(self, name: str) -> str:
        self.places.append(name)
        alts = self.aliases.get(name, ())
        if alts and self.rnd.random() < _P_ALIAS:
            return "the " + alts[self.rnd.randrange(len(alts))]
        return "the " + name

    def tile(self, color: str) -> str:
        template = self.pick("tile").text
        self.places.append(color)
        return template.format(color=color)

    def adverb(self, event: Event) -> str:
        """Where: "just north of the fridge", "next to the fridge", "on the pink tile"."""
        if event.relation is None:
            return self.pick("on_tile").text.format(tile=self.tile(event.name))
        if event.relation == "on":
            return self.pick("at_object").text.format(obj=self.obj(event.name))
        direction = event.relation.removesuffix(" of")
        template = self.pick("relation").text
        return template.format(dir=direction, obj=self.obj(event.name))

    def noun(self, event: Event) -> str:
        """A place as a noun phrase: "the spot north of the fridge", "the fridge", "the pink tile"."""
        if event.relation is None:
            return self.tile(event.name)
        if event.relation == "on":
            return self.pick("place_object").text.format(obj=self.obj(event.name))
        direction = event.relation.removesuffix(" of")
        template = self.pick("place_relation").text
        return template.format(dir=direction, obj=self.obj(event.name))

    def via(self, event: Event, *, form: Literal["imperative", "third", "gerund"], avoid: str | None = None) -> str:
        """A waypoint clause ("passes the fridge", "crossing the pink tile"), never a phrasing holding ``avoid``."""
        kind = "tile" if event.relation is None else ("object" if event.relation == "on" else "relation")
        slot = f"gerund_{kind}" if form == "gerund" else f"via_{kind}"
        phrase = self.pick(slot, avoid=avoid)
        template = phrase.third if form == "third" and phrase.third is not None else phrase.text
        if kind == "tile":
            place = self.tile(event.name)
        elif kind == "object":
            place = self.obj(event.name)
        else:
            place = self.adverb(event)
        return template.format(x=place)

    def join(self, clauses: Sequence[str]) -> str:
        if len(clauses) == 1:
            return clauses[0]
        text = clauses[0]
        for clause in clauses[1:-1]:
            text += self.pick("then").text + clause
        return text + self.pick("finally").text + clauses[-1]


def _waypoints(program: EventProgram, rnd: random.Random) -> list[Event]:
    middle = list(program.events[1:-1])
    objects = [i for i, e in enumerate(middle) if e.kind == "object"]
    if len(objects) > _WAYPOINT_CAP:
        objects = sorted(rnd.sample(objects, _WAYPOINT_CAP))
    keep = set(objects)
    keep.update(i for i, e in enumerate(middle) if e.kind == "tile" and rnd.random() < _P_TILE_WAYPOINT)
    chosen = [middle[i] for i in sorted(keep)]
    end = program.end
    if chosen and end.relation is None and chosen[-1].relation is None and chosen[-1].name == end.name:
        chosen.pop()  # "cross the gray tile and stop on the gray tile"
    return chosen


def _gerund_of(verb: str) -> str:
    """The gerund of a phrasal verb's first word: "go" -> "going", "drive" -> "driving", "roll" -> "rolling"."""
    word = verb.split(" ", 1)[0]
    return (word[:-1] if word.endswith("e") and not word.endswith("ee") else word) + "ing"


def _capitalise(text: str) -> str:
    return text[:1].upper() + text[1:]


def _end_tile(say: _Say, program: EventProgram, rnd: random.Random) -> str:
    if program.end.relation is not None and rnd.random() < _P_END_TILE:
        return ", " + say.pick("on_tile").text.format(tile=say.tile(program.end_tile))
    return ""


def _request(say: _Say, program: EventProgram, rnd: random.Random) -> tuple[str, bool]:
    opener = say.pick("request_open").text
    question = opener.split(" ", 1)[0] in {"can", "could", "would", "is"}
    if program.idle:
        body = say.pick("idle").third or ""
        if rnd.random() < 0.5:
            body += ", " + say.adverb(program.start)
        descriptor = False
    else:
        move = say.pick("move")
        body = move.third or ""
        if rnd.random() < 0.85:
            body += " from " + say.noun(program.start)
        stops = _waypoints(program, rnd)
        if stops:  # never the verb again as a gerund: "goes, going over the tile" -> "goes, crossing the tile"
            again = _gerund_of(move.text)
            body += ", " + say.join([say.via(e, form="gerund", avoid=again) for e in stops]) + ","
        descriptor = rnd.random() < _P_DESCRIPTOR
        if descriptor:
            say.places.append(DESCRIPTOR)
            body += " to " + DESCRIPTOR
        else:
            body += " to " + say.noun(program.end) + _end_tile(say, program, rnd)
    close = say.pick("request_close", avoid="please" if "please" in opener else None).text
    return _capitalise(f"{opener} {body}{close.format(q='?' if question else '.')}"), descriptor


def _clauses(say: _Say, program: EventProgram, rnd: random.Random, person: Literal["imperative", "third"]) -> str:
    clauses = []
    if rnd.random() < (0.35 if person == "imperative" else 0.75):
        phrase = say.pick("start")
        template = phrase.third if person == "third" and phrase.third else phrase.text
        clauses.append(template.format(x=say.adverb(program.start)))
    clauses += [say.via(e, form=person) for e in _waypoints(program, rnd)]
    if not clauses or rnd.random() < 0.4:
        phrase = say.pick("move")
        verb = phrase.third if person == "third" and phrase.third else phrase.text
        end = f"{verb} to {say.noun(program.end)}"
    else:
        phrase = say.pick("end")
        template = phrase.third if person == "third" and phrase.third else phrase.text
        end = template.format(x=say.adverb(program.end))
    clauses.append(end + _end_tile(say, program, rnd))
    return say.join(clauses)


def _idle(say: _Say, program: EventProgram, rnd: random.Random, person: Literal["imperative", "third"]) -> str:
    phrase = say.pick("idle")
    text = phrase.third if person == "third" and phrase.third else phrase.text
    if rnd.random() < 0.5:
        text += ", " + say.adverb(program.start)
    return text


def _realise(
    program: EventProgram, style: Style, grammar: Grammar, rnd: random.Random, aliases: Mapping[str, tuple[str, ...]]
) -> Realisation:
    say = _Say(grammar, rnd, aliases)
    descriptor = False
    if style == "request":
        text, descriptor = _request(say, program, rnd)
    elif style == "instruction":
        opener = say.pick("instruction_open").text
        body = _idle(say, program, rnd, "imperative") if program.idle else _clauses(say, program, rnd, "imperative")
        text = _capitalise(opener + body) + "."
    else:
        subject = say.pick("subject").text
        body = _idle(say, program, rnd, "third") if program.idle else _clauses(say, program, rnd, "third")
        text = _capitalise(f"{subject} {body}") + "."
    return Realisation(text, style, tuple(say.used), tuple(say.places), descriptor)


def realise(
    program: EventProgram,
    style: Style,
    *,
    wording: Wording = "train",
    seed: int | np.random.Generator | None = None,
    aliases: Mapping[str, Sequence[str]] | None = None,
) -> Realisation:
    """Realise ``program`` as one ``style`` sentence of the ``wording`` split.

    ``aliases`` maps object names to alternative names (``SemanticObject.aliases``); an
    alias that is part of another object's name (``"cabinet"`` vs ``"file cabinet"``) is
    never used. The same seed gives the same sentence.
    """
    if style not in STYLES:
        raise ConfigError(f"style must be one of {list(STYLES)}, got {style!r}")
    rnd = random.Random(derive_seed(as_generator(seed)))
    return _realise(program, style, grammar(wording), rnd, unambiguous_aliases(aliases or {}))


def _alias_table(aliases: Any) -> dict[str, tuple[str, ...]]:
    if aliases is None:
        return {}
    if not isinstance(aliases, Mapping) or not all(
        isinstance(k, str) and isinstance(v, (list, tuple)) and all(isinstance(a, str) for a in v)
        for k, v in aliases.items()
    ):
        raise FormatError("request.context['aliases'] must map object names to lists of alias strings")
    return unambiguous_aliases(aliases)


class TemplateBackend:
    """An :class:`~langqd.llm.LLMBackend` that describes trajectories with a seeded grammar, offline.

    It answers requests built by :func:`~langqd.llm.build_request` (it reads
    ``request.context``: ``"style"``, ``"events"`` and ``"aliases"``); the text depends only
    on ``seed`` and the request's hash, so equal requests get equal answers and a job is
    reproducible. ``wording`` picks the phrase split (see :func:`grammar`). Other requests
    raise :class:`~langqd.llm.LLMBadRequest`.
    """

    def __init__(self, seed: int | np.random.Generator | None = 0, wording: Wording = "train") -> None:
        self._wording = check_wording(wording)
        generator = as_generator(seed)  # validates the seed
        self._seed = (
            int(seed) if seed is not None and not isinstance(seed, np.random.Generator) else derive_seed(generator)
        )
        self._grammar = grammar(self._wording)

    @property
    def name(self) -> str:
        """``"template:<wording>:<seed>"``."""
        return f"template:{self._wording}:{self._seed}"

    @property
    def seed(self) -> int:
        """The integer seed the sentences derive from."""
        return self._seed

    @property
    def wording(self) -> Wording:
        """The phrase split in use."""
        return self._wording

    @property
    def grammar(self) -> Grammar:
        """The grammar of :attr:`wording`."""
        return self._grammar

    def __repr__(self) -> str:
        return f"TemplateBackend(seed={self._seed}, wording={self._wording!r})"

    def realise(self, request: CompletionRequest) -> Realisation:
        """The :class:`Realisation` behind :meth:`complete` (the sentence with its phrasings and places)."""
        if not isinstance(request, CompletionRequest):
            raise LLMBadRequest(f"TemplateBackend needs a langqd.llm.CompletionRequest, got {type(request).__name__}")
        context = request.context
        if not isinstance(context, Mapping) or context.get("task", "describe") != "describe":
            raise LLMBadRequest(
                "TemplateBackend answers describe requests only: build them with langqd.llm.build_request "
                "(request.context must hold 'style' and 'events')"
            )
        style = context.get("style")
        if style not in STYLES:
            raise LLMBadRequest(f"request.context['style'] must be one of {list(STYLES)}, got {style!r}")
        try:
            program = PROGRAMS.parse(context["events"])
            aliases = _alias_table(context.get("aliases"))
        except KeyError:
            raise LLMBadRequest("request.context has no 'events'; build the request with build_request") from None
        except FormatError as exc:
            raise LLMBadRequest(f"request.context is malformed: {exc}") from None
        digest = hashlib.sha256(f"{self._seed}:{request.hash()}".encode()).digest()
        rnd = random.Random(int.from_bytes(digest[:16], "big"))
        return _realise(program, style, self._grammar, rnd, aliases)

    def complete(self, request: CompletionRequest) -> Completion:
        """The grammar's sentence for ``request`` (no network; never retried, never slow)."""
        text = self.realise(request).text
        return Completion(text=text, model=f"langqd-template-{self._wording}", finish_reason="stop")

    async def acomplete(self, request: CompletionRequest) -> Completion:
        """:meth:`complete` as a coroutine (it never waits), so jobs skip the thread pool."""
        return self.complete(request)
