"""The prompt parser of the event judge: a prompt in the describer's grammar read into the places it asks for.

:func:`parse_prompt` reads a prompt written in the describer's grammar
(:func:`langqd.llm.grammar`: the three styles, every phrasing of both wording splits, object
names and their aliases, compass relations, tiles, "stay near the start" and the
``<DESCRIPTOR>`` placeholder) into a :class:`ParsedPrompt`: the places (:class:`Place`) in text
order, the start, the final place, whether the prompt asks to stay put. Text that is not made
of the grammar's words (free LLM text, typos, digits) is reported as unparsed with the reason,
instead of being guessed at; ``lenient=True`` falls back to the places it can name.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from langqd._core._memo import cache_key
from langqd.envs import SemanticLayout, layout_or_paper
from langqd.errors import InputError
from langqd.llm.offline import DESCRIPTOR, PHRASES
from langqd.llm.prompts import unambiguous_aliases

__all__ = ["ParsedPrompt", "Place", "parse_prompt"]

PlaceKind = Literal["object", "tile"]
_DIRECTIONS = ("north east", "north west", "south east", "south west", "north", "south", "east", "west")
_COLOR_SYNONYMS = {"grey": "gray"}
# slot -> relation rule: "dir" (the relation is "<dir> of"), "on", or None (no relation stated)
_PLACE_SLOTS: dict[str, Literal["dir", "on"]] = {
    "relation": "dir",
    "place_relation": "dir",
    "at_object": "on",
    "place_object": "on",
}
_START_WORDS = ("from", "start", "starts", "begin", "begins", "set off", "sets off")
_IDLE_RE = re.compile(
    r"\b(?:stay|stays|remain|remains|keep|keeps|hold|holds|wait|waits|linger|lingers)\b[^.;!?]*?"
    r"\b(?:start|starts|starting|begin|beginning)\b"
    r"|\b(?:don't|doesn't|do not|does not|never)\s+(?:wander|move|go|travel)\s+far\b"
    r"|\bstays? where (?:you are|it is)\b|\bbarely moves?\b|\bdon't move\b|\bstay put\b|\bstays put\b"
)
_NEGATION_RE = re.compile(r"\b(?:don't|doesn't|do not|does not|not|never|avoid|avoids|without|except)\b")
_ALLOWED_CHARS = re.compile(r"[^a-z' ,.?!\x00]")
_WORD_RE = re.compile(r"[a-z]+(?:'[a-z]+)?")


@dataclass(frozen=True, slots=True)
class Place:
    """A place a prompt names: an object (canonical name) or a tile colour.

    ``relation`` is one of :data:`~langqd.annotate.RELATIONS` when the prompt says where the
    robot is relative to the object ("just north of the fridge" -> ``"north of"``, "next to
    the fridge" -> ``"on"``), ``None`` when it does not ("pass the fridge") and always
    ``None`` for tiles.
    """

    kind: PlaceKind
    name: str
    relation: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("object", "tile"):
            raise InputError(f"Place.kind must be 'object' or 'tile', got {self.kind!r}")
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"Place.name must be a non-empty string, got {self.name!r}")
        if self.kind == "tile" and self.relation is not None:
            raise InputError("a tile Place takes relation=None")

    def text(self) -> str:
        """``"north of fridge"``, ``"fridge"`` or ``"red tile"``."""
        if self.kind == "tile":
            return f"{self.name} tile"
        return f"{self.relation} {self.name}" if self.relation not in (None, "on") else self.name

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {"kind": self.kind, "name": self.name, "relation": self.relation}


@dataclass(frozen=True, slots=True)
class ParsedPrompt:
    """What a prompt asks for, as read by :func:`parse_prompt`.

    * ``places``: every place named, in the order the route should visit them: the start
      first, then the others in text order (waypoints, final place, end tile).
    * ``final``: where the robot should end (``None`` when the prompt uses ``<DESCRIPTOR>``,
      asks to stay near the start, or names no end).
    * ``idle``: the prompt asks the robot to stay near its starting point.
    * ``parsed``: the whole text was understood. When False, ``unparsed_reason`` says why;
      the place fields are empty unless the prompt was parsed with ``lenient=True`` (then
      they hold the places that could be named, a best effort).
    * ``start``: the place the robot should start at, if stated.
    * ``descriptor``: the final place is the ``<DESCRIPTOR>`` placeholder.
    * ``end_tile``: the tile colour the final place should be on ("..., on the blue tile").
    """

    places: tuple[Place, ...]
    final: Place | None
    idle: bool
    parsed: bool
    unparsed_reason: str | None = None
    start: Place | None = None
    descriptor: bool = False
    end_tile: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "places", tuple(self.places))
        if self.parsed and self.unparsed_reason is not None:
            raise InputError("a parsed prompt has no unparsed_reason")
        if not self.parsed and not self.unparsed_reason:
            raise InputError("an unparsed prompt needs an unparsed_reason")

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {
            "places": [p.to_json() for p in self.places],
            "final": None if self.final is None else self.final.to_json(),
            "idle": self.idle,
            "parsed": self.parsed,
            "unparsed_reason": self.unparsed_reason,
            "start": None if self.start is None else self.start.to_json(),
            "descriptor": self.descriptor,
            "end_tile": self.end_tile,
        }


# -- the lexicon of one layout -------------------------------------------------------------
def _alternation(items: Sequence[str]) -> str:
    return "|".join(re.escape(s) for s in sorted(set(items), key=len, reverse=True))


@dataclass(frozen=True, slots=True)
class _Rule:
    group: str
    kind: Literal["object", "tile", "descriptor"]
    relation: Literal["dir", "on"] | None
    bare: bool  # a bare colour (free text only)


def _object_names(layout: SemanticLayout) -> tuple[dict[str, str], dict[str, tuple[str, ...]]]:
    """``{surface: object}`` of the names and unambiguous aliases, and ``{alias: owners}`` of the ambiguous ones."""
    aliases = unambiguous_aliases({o.name: o.aliases for o in layout.objects})
    surfaces: dict[str, str] = {}
    for obj in layout.objects:
        for surface in (obj.name, *aliases.get(obj.name, ())):
            surfaces.setdefault(surface.lower(), obj.name)
    # aliases that name several objects ("cabinet"): never read as a place
    ambiguous: dict[str, tuple[str, ...]] = {}
    for obj in layout.objects:
        for alias in obj.aliases:
            low = alias.lower()
            if low not in surfaces:
                owners = [o.name for o in layout.objects if low in (a.lower() for a in (o.name, *o.aliases))]
                owners += [o.name for o in layout.objects if re.search(rf"\b{re.escape(low)}\b", o.name.lower())]
                ambiguous[low] = tuple(dict.fromkeys(owners))
    return surfaces, ambiguous


def _templates() -> list[tuple[str, Literal["object", "tile"], Literal["dir", "on"] | None]]:
    """(text, kind, relation) of every place phrasing of the grammar, the longest (fixed words) first."""
    templates: list[tuple[str, Literal["object", "tile"], Literal["dir", "on"] | None]] = []
    tile_texts = [p.text for p in PHRASES if p.slot == "tile"]
    for phrase in PHRASES:
        rule = _PLACE_SLOTS.get(phrase.slot)
        if rule is not None:
            templates.append((phrase.text, "object", None if phrase.text == "{obj}" else rule))
        elif phrase.slot == "tile":
            templates.append((phrase.text, "tile", None))
        elif phrase.slot == "on_tile":
            templates += [(phrase.text.replace("{tile}", t), "tile", None) for t in tile_texts]
    templates = list(dict.fromkeys(templates))
    templates.sort(key=lambda t: len(re.sub(r"\{\w+\}", "", t[0])), reverse=True)
    return templates


def _vocabulary() -> frozenset[str]:
    """Every word the grammar writes outside its slots (and "from", "to", "the", "and")."""
    words: set[str] = {"from", "to", "the", "and"}
    for phrase in PHRASES:
        for form in (phrase.text, phrase.third or ""):
            words.update(_WORD_RE.findall(re.sub(r"\{\w+\}", " ", form.lower())))
    return frozenset(words)


class _Lexicon:
    """Regular expressions and vocabulary for one layout's names and the grammar's phrasings."""

    def __init__(self, layout: SemanticLayout) -> None:
        self.surfaces, self.ambiguous = _object_names(layout)
        palette = layout.tiles.palette
        self.colors: dict[str, str] = {c.lower(): c for c in palette}
        self.colors.update({k: v for k, v in _COLOR_SYNONYMS.items() if v in palette})
        # a maze without objects: the object alternatives never match (an empty alternation would match "")
        obj_re = r"(?:the\s+)?(?P<o{i}>" + (_alternation(list(self.surfaces)) or "(?!)") + r")\b"
        dir_re = r"(?P<d{i}>" + "|".join(d.replace(" ", r"[\s-]?") for d in _DIRECTIONS) + r")"
        color_re = r"(?P<c{i}>" + _alternation(list(self.colors)) + r")"
        templates = _templates()
        parts: list[str] = []
        self.rules: dict[str, _Rule] = {}
        for i, (text, kind, relation) in enumerate(templates):
            pattern = ""
            for piece in re.split(r"(\{\w+\})", text):
                if piece == "{obj}":
                    pattern += obj_re.format(i=i)
                elif piece == "{dir}":
                    pattern += dir_re.format(i=i)
                elif piece == "{color}":
                    pattern += color_re.format(i=i)
                else:
                    pattern += r"\s+".join(re.escape(w) for w in piece.split(" "))
            parts.append(f"(?P<t{i}>{pattern})")
            self.rules[f"t{i}"] = _Rule(f"{i}", kind, relation, bare=False)
        n = len(templates)
        parts.append(f"(?P<t{n}>" + re.escape(DESCRIPTOR.lower()) + ")")
        self.rules[f"t{n}"] = _Rule(f"{n}", "descriptor", None, bare=False)
        parts.append(f"(?P<t{n + 1}>(?:the\\s+)?" + color_re.format(i=n + 1) + r"\b)")
        self.rules[f"t{n + 1}"] = _Rule(f"{n + 1}", "tile", None, bare=True)
        self.place_re = re.compile(r"(?<![a-z])(?:" + "|".join(parts) + ")")
        self.vocabulary = _vocabulary()


_cached_lexicon = functools.lru_cache(maxsize=16)(_Lexicon)


def _lexicon(layout: SemanticLayout) -> _Lexicon:
    """The lexicon of ``layout``, memoised when the layout is hashable."""
    key = cache_key(layout)
    return _Lexicon(layout) if key is None else _cached_lexicon(key)


def _normalise(text: str) -> str:
    low = text.lower().replace("\u2019", "'").replace("\u2018", "'")
    return re.sub(r"\s+", " ", low).strip()


def _unparsed(reason: str) -> ParsedPrompt:
    return ParsedPrompt((), None, False, False, reason)


def _ends_with(piece: str, words: Sequence[str]) -> bool:
    tail = piece.strip(" ,")
    return any(tail == w or tail.endswith(" " + w) for w in words)


@dataclass
class _Scan:
    """The places a prompt names, in text order, and the text between them."""

    places: list[Place]
    pieces: list[str]  # residue before each place; pieces[-1] after the last
    problems: list[str]
    descriptor: bool = False
    descriptor_index: int | None = None


def _object_place(match: re.Match[str], rule: _Rule, lex: _Lexicon) -> Place:
    """The object place of one matched phrase (with its compass or "on" relation)."""
    name = lex.surfaces[match.group("o" + rule.group)]
    relation: str | None = None
    if rule.relation == "on":
        relation = "on"
    elif rule.relation == "dir":
        direction = re.sub(r"[\s-]+", " ", match.group("d" + rule.group))
        direction = {"northeast": "north east", "northwest": "north west"}.get(direction, direction)
        direction = {"southeast": "south east", "southwest": "south west"}.get(direction, direction)
        relation = f"{direction} of"
    return Place("object", name, relation)


def _scan(low: str, lex: _Lexicon) -> _Scan:
    """Find every place phrase of the normalised prompt ``low``, in text order."""
    scan = _Scan([], [], [])
    cursor = 0
    for match in lex.place_re.finditer(low):
        group = match.lastgroup
        if group is None:  # pragma: no cover - every alternative is a named group
            continue
        rule = lex.rules[group]
        residue = low[cursor : match.start()]
        cursor = match.end()
        if rule.kind == "descriptor":
            scan.descriptor = True
            scan.descriptor_index = len(scan.places)
            scan.pieces.append(residue)
            scan.places.append(Place("tile", "<descriptor>"))  # placeholder, removed below
            continue
        if rule.bare:
            scan.problems.append(f"a bare colour {match.group(0)!r} (say 'the {match.group('c' + rule.group)} tile')")
        scan.pieces.append(residue)
        if rule.kind == "tile":
            scan.places.append(Place("tile", lex.colors[match.group("c" + rule.group)]))
            continue
        scan.places.append(_object_place(match, rule, lex))
    scan.pieces.append(low[cursor:])
    return scan


def _residue_problems(residue: str, lex: _Lexicon) -> list[str]:
    """What the text outside the places holds that the grammar never writes."""
    problems: list[str] = []
    if _NEGATION_RE.search(_IDLE_RE.sub(" ", residue)):
        problems.append("a negation, which the grammar never uses (it cannot say where not to go)")
    odd = sorted(set(_ALLOWED_CHARS.findall(residue)))
    if odd:
        problems.append("characters the grammar never uses: " + " ".join(repr(c) for c in odd))
    words = _WORD_RE.findall(residue)
    ambiguous = [w for w in dict.fromkeys(words) if w in lex.ambiguous]
    for word in ambiguous:
        problems.append(f"the ambiguous name {word!r} (it may mean {' or '.join(lex.ambiguous[word])})")
    unknown = [w for w in dict.fromkeys(words) if w not in lex.vocabulary and w not in lex.ambiguous]
    if unknown:
        shown = ", ".join(unknown[:8]) + (", ..." if len(unknown) > 8 else "")
        problems.append(f"words outside the describer's grammar: {shown}")
    return problems


@dataclass
class _Roles:
    """The roles of the places: the route (start first), the start, the final place and end tile."""

    kept: tuple[Place, ...]
    start: Place | None
    final: Place | None
    end_tile: str | None


def _roles(scan: _Scan, idle: bool) -> _Roles:
    """Assign the start, the final place and the end tile; add contradictions to ``scan.problems``."""
    places, pieces = scan.places, scan.pieces
    real = [(i, p) for i, p in enumerate(places) if i != scan.descriptor_index]
    start: Place | None = None
    start_index: int | None = None
    for i, place in real:
        if _ends_with(pieces[i], _START_WORDS):
            start, start_index = place, i
            break
    final: Place | None = None
    end_tile: str | None = None
    rest = [(i, p) for i, p in real if i != start_index]
    if idle:
        if rest and start is None and pieces[rest[0][0]].rstrip().endswith(","):
            start, start_index = rest[0][1], rest[0][0]  # "stay near the starting point, just north of the fridge"
            rest = rest[1:]
        if rest:
            names = ", ".join(p.text() for _, p in rest)
            scan.problems.append(f"a contradiction: it asks to stay near the start and also names {names}")
    elif not scan.descriptor and rest:
        final_index, final = rest[-1]
        if (
            final.kind == "tile"
            and len(rest) >= 2
            and rest[-2][1].kind == "object"
            and rest[-2][0] == final_index - 1
            and pieces[final_index].strip() == ","
        ):
            end_tile = final.name
            final = rest[-2][1]
    # route order: the start first, then the other places in text order
    kept = tuple(p for i, p in real if i == start_index) + tuple(p for i, p in real if i != start_index)
    return _Roles(kept, start, final, end_tile)


def parse_prompt(text: str, layout: SemanticLayout | None = None, *, lenient: bool = False) -> ParsedPrompt:
    """Read the places a prompt asks for; see :class:`ParsedPrompt`.

    Understood: every phrasing of :data:`langqd.llm.PHRASES` (train and held-out), the
    layout's object names and unambiguous aliases (with or without "the"), the eight compass
    directions ("north east", "north-east", "northeast"), tile colours ("grey" for "gray"),
    the idle phrasings ("stay near the start", ...) and ``<DESCRIPTOR>``. Roles: a place
    after "from" or a start verb ("start", "begins", "sets off") is the start; the last
    other place is the final place; a tile right after it ("..., on the blue tile") is the
    end tile.

    The prompt is *unparsed* (``parsed=False`` with ``unparsed_reason``) when it is empty,
    holds words or characters the grammar never uses, a negation ("don't go to the sofa"),
    an ambiguous name ("the cabinet"), a bare colour without "tile"/"floor"/..., no place
    and no idle phrase, or asks to stay near the start while naming other places. Then the places are left empty unless
    ``lenient`` is True: a best effort that keeps every place named, in text order (it may
    misread free text, e.g. take "go past the sofa, avoiding the fridge" as asking for both).
    """
    if not isinstance(text, str):
        raise InputError(f"a prompt must be a str, got {type(text).__name__}")
    lex = _lexicon(layout_or_paper(layout))
    low = _normalise(text)
    if not low:
        return _unparsed("empty prompt")
    scan = _scan(low, lex)
    residue = " \x00 ".join(scan.pieces)
    idle = _IDLE_RE.search(residue) is not None
    scan.problems += _residue_problems(residue, lex)
    roles = _roles(scan, idle)
    kept, start, final, end_tile, descriptor = roles.kept, roles.start, roles.final, roles.end_tile, scan.descriptor
    if not kept and not idle and not descriptor:
        scan.problems.append("it names no place of the maze and does not ask to stay near the start")
    if scan.problems:
        reason = "; ".join(scan.problems)
        if not lenient:
            return _unparsed(reason)
        if idle and final is None and kept and start is None:
            start = kept[0]
        return ParsedPrompt(kept, final, idle, False, reason, start, descriptor, end_tile)
    return ParsedPrompt(kept, final, idle, True, None, start, descriptor, end_tile)
