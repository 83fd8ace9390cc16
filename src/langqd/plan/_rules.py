"""The offline planner: a prompt in a person's own words -> a :class:`~langqd.plan.Plan`, by rules.

:class:`RulePlanner` reads the names of the layout it is given (objects with their aliases,
tile colours) and a small English thesaurus of household words, so "the couch" finds a
``sofa``, "the plant" a ``cactus`` and "the green square" the green tile in any layout that
has them, and nothing in a layout that has not. It understands:

* places: objects, tiles ("the red tile/floor/square/area", "the red one"), corners ("the top
  right corner", "the far corner": the one farthest from the start), the centre, the start;
* relations: "north of" / "above" / "left of" (west) / ... / "north east of", "near" / "next
  to" / "by", "between A and B";
* roles: places after "pass", "via", "past", "through", "visit", ... are waypoints; the last
  other place is the end ("go to the fridge, then the sofa": the fridge is passed); a tile right
  after an end object that lies on it is the end's tile ("go to the sofa, then stop on the blue
  tile"); "stay near the start" and its paraphrases stay.

A prompt that names no place, names an ambiguous one ("the cabinet" when there are two) or asks
to avoid a place raises :class:`~langqd.plan.GroundingError` naming the places that exist.
"""

from __future__ import annotations

import difflib
import functools
import itertools
import re
import unicodedata
from dataclasses import dataclass

from langqd._core._memo import cache_key
from langqd.envs import SemanticLayout
from langqd.plan._protocols import GroundingError
from langqd.plan._records import Landmark, Plan

__all__ = ["THESAURUS", "RulePlanner"]

#: Words people use for household objects: an object whose name (or alias) holds a key word is
#: also found by the listed words. Only names that exist in the layout are ever produced.
THESAURUS: dict[str, tuple[str, ...]] = {
    "sofa": ("couch", "settee", "divan", "loveseat"),
    "couch": ("sofa", "settee"),
    "cactus": ("plant", "succulent", "houseplant", "potted plant"),
    "plant": ("cactus", "houseplant", "potted plant"),
    "fridge": ("refrigerator", "icebox", "freezer"),
    "refrigerator": ("fridge",),
    "stove": ("oven", "cooker", "hob", "range"),
    "oven": ("stove", "cooker"),
    "bathtub": ("bath", "tub", "bathing tub"),
    "bath": ("bathtub", "tub"),
    "statue": ("sculpture", "figure", "bust"),
    "table": ("desk", "dining table"),
    "desk": ("table",),
    "chair": ("seat", "stool", "armchair"),
    "bed": ("bunk", "mattress"),
    "fan": ("ventilator",),
    "cabinet": ("cupboard", "closet", "dresser"),
    "wood": ("wooden",),
    "file": ("filing",),
    "tv": ("television", "telly"),
    "television": ("tv",),
    "lamp": ("light",),
    "shelf": ("bookshelf", "bookcase"),
    "sink": ("basin",),
    "toilet": ("loo", "wc"),
}
_COLOUR_SYNONYMS = {"grey": "gray", "gray": "grey", "violet": "purple", "crimson": "red", "scarlet": "red"}
_TILE_NOUNS = r"(?:tiles?|floor|squares?|area|zone|patch|carpet|rug|section|region|part|room|cell|spot|one|colou?r)"
_PASS_WORDS = re.compile(
    r"\b(?:pass|passes|passing|passed|past|via|through|visit|visits|visiting|by way of|stopping by|stop by|"
    r"swing by|drop by|go by|goes by|going by|along|around|skirt|skirting|first)\b"
)
_END_WORDS = re.compile(
    r"\b(?:end|ends|ending|finish|finishes|finishing|stop|stops|stopping|stay|wait|rest|park|arrive|reach|"
    r"finally|final|destination|last|come to a halt|halt|settle|on (?:your|the|its|my) way (?:to|towards?))\b"
)
_NEGATION = re.compile(r"\b(?:avoid|avoiding|don't|do not|never|without|not|stay away from|keep away from)\b")
_STAY = re.compile(
    r"\b(?:stay|remain|wait|keep|linger|hold)\b[^.;!?]*\b(?:start|starting|beginning|where you are|put|home)\b"
    r"|\b(?:don't|do not|never)\s+(?:move|wander|go far|travel)\b|\bstay put\b|\bbarely move\b|\bdon't go anywhere\b"
)
_RELATION_WORDS: tuple[tuple[str, str], ...] = (
    (r"(?:to the )?(?:north[\s-]?east|upper right|top right) of", "north east of"),
    (r"(?:to the )?(?:north[\s-]?west|upper left|top left) of", "north west of"),
    (r"(?:to the )?(?:south[\s-]?east|lower right|bottom right) of", "south east of"),
    (r"(?:to the )?(?:south[\s-]?west|lower left|bottom left) of", "south west of"),
    (r"(?:to the )?north of|above|over", "north of"),
    (r"(?:to the )?south of|below|beneath|under|underneath", "south of"),
    (r"(?:to the )?east of|(?:to the )?right of|on the right of", "east of"),
    (r"(?:to the )?west of|(?:to the )?left of|on the left of", "west of"),
)
_CORNER_WORDS: tuple[tuple[str, str], ...] = (
    (r"(?:top|upper|north(?:ern)?)[\s-]?(?:right|east(?:ern)?)|north[\s-]?east(?:ern)?", "north east"),
    (r"(?:top|upper|north(?:ern)?)[\s-]?(?:left|west(?:ern)?)|north[\s-]?west(?:ern)?", "north west"),
    (r"(?:bottom|lower|south(?:ern)?)[\s-]?(?:right|east(?:ern)?)|south[\s-]?east(?:ern)?", "south east"),
    (r"(?:bottom|lower|south(?:ern)?)[\s-]?(?:left|west(?:ern)?)|south[\s-]?west(?:ern)?", "south west"),
)


def _normalise(text: str) -> str:
    """Lower case, no accents, straight quotes, single spaces."""
    text = unicodedata.normalize("NFKD", text)
    text = "".join(ch for ch in text if not unicodedata.combining(ch))
    text = text.lower().replace("\u2019", "'").replace("\u2018", "'")
    return re.sub(r"\s+", " ", text).strip()


def _plurals(surface: str) -> tuple[str, ...]:
    return (surface, surface + "s") if not surface.endswith("s") else (surface,)


@dataclass(frozen=True, slots=True)
class _Mention:
    start: int
    end: int
    place: Landmark


class _Lexicon:
    """The surfaces of one layout's places and the patterns that find them."""

    def __init__(self, layout: SemanticLayout) -> None:
        # three levels, the first that names a surface decides: the canonical names; the layout's
        # aliases and the last word of multi-word names ("cabinet"); the thesaurus variants
        levels: list[dict[str, set[str]]] = [{}, {}, {}]
        for obj in layout.objects:
            canonical = _normalise(obj.name)
            levels[0].setdefault(canonical, set()).add(obj.name)
            own = [_normalise(a) for a in obj.aliases]
            if len(canonical.split()) > 1:
                own.append(canonical.split()[-1])
            for surface in own:
                for form in _plurals(surface):
                    levels[1].setdefault(form, set()).add(obj.name)
            for surface in self._variants([obj.name, *obj.aliases]):
                levels[2].setdefault(surface, set()).add(obj.name)
        self.surfaces: dict[str, str] = {}
        self.ambiguous: dict[str, tuple[str, ...]] = {}
        for level in levels:
            for surface, owners in level.items():
                if surface in self.surfaces or surface in self.ambiguous:
                    continue
                if len(owners) == 1:
                    self.surfaces[surface] = next(iter(owners))
                else:
                    self.ambiguous[surface] = tuple(sorted(owners))
        self.objects = tuple(o.name for o in layout.objects)
        self.positions = {o.name: (float(o.position[0]), float(o.position[1])) for o in layout.objects}  # world
        self.reach = 20.0 * float(layout.world_size) / float(layout.annotation_size)  # 20 annotation units
        palette = tuple(layout.tiles.palette)
        self.palette = palette
        self.colours = {c.lower(): c for c in palette}
        self.colours.update({k: v for k, v in _COLOUR_SYNONYMS.items() if v in palette and k not in self.colours})
        self.tiles = layout.tiles
        surfaces = [*self.surfaces, *self.ambiguous]
        self.object_alt = "|".join(re.escape(s) for s in sorted(surfaces, key=len, reverse=True))
        self.object_re = re.compile(rf"\b({self.object_alt})\b") if surfaces else None
        self.between_re = (
            re.compile(rf"\bbetween (?:the )?({self.object_alt}) and (?:the )?({self.object_alt})\b")
            if surfaces
            else None
        )
        colour_alt = "|".join(re.escape(c) for c in sorted(self.colours, key=len, reverse=True))
        self.tile_re = (
            re.compile(rf"\b({colour_alt})(?:[\s-]+(?:colou?red\s+)?{_TILE_NOUNS})?\b") if colour_alt else None
        )
        # the spelling fix only ever produces a word of the layout's own names and aliases (not
        # the thesaurus: "orange" is not a misspelt "range"), and never touches a colour
        own = [_normalise(n) for o in layout.objects for n in (o.name, *o.aliases)]
        self.words = frozenset(w for s in own for w in s.split() if len(w) >= 4)
        self.protected = frozenset(self.colours)

    @staticmethod
    def _variants(names: list[str]) -> set[str]:
        """Every surface of an object: its names with each word or its thesaurus synonyms, with plurals."""
        out: set[str] = set()
        for name in names:
            words = _normalise(name).split()
            options = [(w, *THESAURUS.get(w, ())) for w in words]
            forms = {" ".join(choice) for choice in itertools.product(*options)}
            forms.update(THESAURUS.get(words[-1], ()))  # "the cupboard" for a "wood cabinet"
            for form in forms:
                out.update(_plurals(form))
        return out


_cached_lexicon = functools.lru_cache(maxsize=16)(_Lexicon)
_TOWARDS = re.compile(r"\b(?:to|in|at|reach|towards?)\s+the\s*$")
_START_RE = re.compile(
    r"\b(?:back )?(?:to )?(?:the )?(?:start(?:ing)? (?:point|position|spot|place)|beginning|"
    r"where (?:you|it) (?:started|began))\b|(?<!from )\bthe start\b"
)


def _lexicon(layout: SemanticLayout) -> _Lexicon:
    key = cache_key(layout)
    return _Lexicon(layout) if key is None else _cached_lexicon(key)


def _places_list(lex: _Lexicon) -> tuple[str, ...]:
    return (*lex.objects, *(f"{c} tile" for c in lex.palette), "a corner", "the centre", "the start")


class RulePlanner:
    """The default planner: offline, deterministic, no network (see the module's docstring for what it reads).

    Args:
        fuzzy: accept a misspelt object word within a small edit distance ("sofà", "frige").
    """

    def __init__(self, *, fuzzy: bool = True) -> None:
        self.fuzzy = bool(fuzzy)

    @property
    def name(self) -> str:
        """``"rules"``."""
        return "rules"

    def __repr__(self) -> str:
        return f"RulePlanner(fuzzy={self.fuzzy})"

    def plan(self, prompt: str, layout: SemanticLayout) -> Plan:
        """The :class:`~langqd.plan.Plan` of ``prompt`` in ``layout``, or :class:`~langqd.plan.GroundingError`."""
        if not isinstance(prompt, str):
            raise GroundingError(f"a prompt must be a str, got {type(prompt).__name__}")
        lex = _lexicon(layout)
        text = _normalise(prompt)
        if self.fuzzy:
            text = self._spelling(text, lex)
        mentions = self._mentions(text, lex, layout)
        places = "; ".join(_places_list(lex))
        if not mentions:
            if _STAY.search(text):
                return Plan(prompt, (), None, stay=True, planner=self.name)
            raise GroundingError(
                f"the prompt {prompt!r} names no place of the maze {getattr(layout, 'name', '')!r}; it has: {places}",
                _places_list(lex),
            )
        for m in mentions:
            before = text[max(0, m.start - 24) : m.start]
            if _NEGATION.search(before):
                raise GroundingError(
                    f"the prompt {prompt!r} asks to avoid {m.place.text()}: plans can only name places to go to "
                    "(say which places to pass instead)",
                    _places_list(lex),
                )
        if _STAY.search(text) and all(m.place.kind == "start" for m in mentions):
            return Plan(prompt, (), None, stay=True, planner=self.name)
        return self._roles(prompt, text, mentions, lex)

    # -- reading ---------------------------------------------------------------------------
    def _spelling(self, text: str, lex: _Lexicon) -> str:
        """Replace words that are close misspellings of an object word by that word."""
        known = lex.words
        if not known:
            return text

        def fix(match: re.Match[str]) -> str:
            word = match.group(0)
            if len(word) < 5 or word in known or word in _COMMON or word in lex.protected:
                return word
            close = difflib.get_close_matches(word, known, n=1, cutoff=0.8)
            return close[0] if close else word

        return re.sub(r"[a-z]+", fix, text)

    def _mentions(self, text: str, lex: _Lexicon, layout: SemanticLayout) -> list[_Mention]:
        found: list[_Mention] = []
        taken = [False] * (len(text) + 1)

        def claim(start: int, end: int) -> bool:
            if any(taken[start:end]):
                return False
            for i in range(start, end):
                taken[i] = True
            return True

        # "between A and B"
        if lex.between_re is not None:
            for m in lex.between_re.finditer(text):
                a, b = (self._object(m.group(i), lex, text) for i in (1, 2))
                if a != b and claim(m.start(), m.end()):
                    found.append(_Mention(m.start(), m.end(), Landmark("between", a, other=b)))
        # objects, with the relation words just before them
        if lex.object_re is not None:
            for m in lex.object_re.finditer(text):
                if any(taken[m.start() : m.end()]):
                    continue
                name = self._object(m.group(1), lex, text)
                relation, start = self._relation(text, m.start())
                if claim(start, m.end()):
                    found.append(_Mention(start, m.end(), Landmark("object", name, relation)))
        # corners, the centre, the start
        for pattern_text, corner in _CORNER_WORDS:
            for m in re.finditer(rf"\b(?:the )?(?:{pattern_text})(?: corner| part| side| end)?\b", text):
                named = "corner" in m.group(0) or _TOWARDS.search(text[: m.start()] + " ") is not None
                if named and claim(m.start(), m.end()):
                    found.append(_Mention(m.start(), m.end(), Landmark("corner", corner)))
        for m in re.finditer(r"\b(?:far|farthest|furthest|opposite|other) (?:corner|end)\b", text):
            if claim(m.start(), m.end()):
                found.append(_Mention(m.start(), m.end(), Landmark("corner", _far_corner(layout))))
        for m in re.finditer(r"\b(?:the )?(?:centre|center|middle)(?: of the (?:maze|map|room|house))?\b", text):
            if claim(m.start(), m.end()):
                found.append(_Mention(m.start(), m.end(), Landmark("centre")))
        for m in _START_RE.finditer(text):
            if claim(m.start(), m.end()):
                found.append(_Mention(m.start(), m.end(), Landmark("start")))
        # tiles
        if lex.tile_re is not None:
            for m in lex.tile_re.finditer(text):
                if claim(m.start(), m.end()):
                    found.append(_Mention(m.start(), m.end(), Landmark("tile", lex.colours[m.group(1)])))
        found.sort(key=lambda m: m.start)
        deduped: list[_Mention] = []
        for mention in found:
            if deduped and deduped[-1].place == mention.place:
                continue
            deduped.append(mention)
        return deduped

    @staticmethod
    def _object(surface: str, lex: _Lexicon, text: str) -> str:
        if surface in lex.surfaces:
            return lex.surfaces[surface]
        options = lex.ambiguous[surface]
        raise GroundingError(
            f"{surface!r} in {text!r} may mean the {' or the '.join(options)}: say which",
            _places_list(lex),
        )

    @staticmethod
    def _relation(text: str, start: int) -> tuple[str, int]:
        """The relation named just before an object mention at ``start`` and where it begins."""
        head = text[:start]
        for pattern_text, relation in _RELATION_WORDS:
            m = re.search(rf"\b(?:{pattern_text}) (?:the )?$", head)
            if m:
                return relation, m.start()
        return "near", start

    # -- roles -----------------------------------------------------------------------------
    def _roles(self, prompt: str, text: str, mentions: list[_Mention], lex: _Lexicon) -> Plan:
        passed = [self._is_pass(text, mentions, i) for i in range(len(mentions))]
        end_index = next((i for i in range(len(mentions) - 1, -1, -1) if not passed[i]), len(mentions) - 1)
        end = mentions[end_index].place
        others = [m.place for i, m in enumerate(mentions) if i != end_index]
        end_tile: str | None = None
        # "go to the sofa, then stop on the blue tile": a tile after the end object that it lies on
        if end.kind == "tile" and end_index > 0 and mentions[end_index - 1].place.kind == "object":
            previous = mentions[end_index - 1].place
            if _near_tile(lex, previous.name, end.name):
                end_tile, end = end.name, previous
                others = [m.place for i, m in enumerate(mentions) if i not in (end_index, end_index - 1)]
        waypoints = tuple(p for p in others if p != end)
        return Plan(prompt, waypoints, end, end_tile, stay=False, planner=self.name)

    @staticmethod
    def _is_pass(text: str, mentions: list[_Mention], i: int) -> bool:
        """Whether mention ``i`` is introduced as a place to pass (not to end at)."""
        lo = mentions[i - 1].end if i > 0 else 0
        clause = re.split(r"[,;.!?]| then | and then | after that ", text[lo : mentions[i].start])[-1]
        if _END_WORDS.search(clause):
            return False
        return _PASS_WORDS.search(clause) is not None


#: Ordinary words that the spelling fix must never turn into an object word ("close" is no "closet").
_COMMON_WORDS = (
    "above admire after along around back before below center centre close closer closest corner could "
    "drive east fetch finally find first floor from goes going head into left look make middle move "
    "navigate near next north onto open opens over pass past please policy reach right robot sit "
    "something south square start stay stop take that their then there this through tile turn under "
    "visit want water west where which while with wooden would "
)
_COMMON = frozenset(_COMMON_WORDS.split())


def _near_tile(lex: _Lexicon, obj: str, colour: str) -> bool:
    """Whether ``obj`` lies on, or within reach of, a tile of ``colour`` (world frame, row 0 at the top)."""
    x, y = lex.positions[obj]
    tiles = lex.tiles
    rows, cols = len(tiles.colors), len(tiles.colors[0])
    x0, y0, x1, y1 = tiles.bounds
    w, h = (x1 - x0) / cols, (y1 - y0) / rows
    reach = lex.reach
    for r, row in enumerate(tiles.colors):
        for c, name in enumerate(row):
            if name != colour:
                continue
            tx0, tx1 = x0 + c * w, x0 + (c + 1) * w
            ty0 = y0 + r * h
            ty1 = ty0 + h
            dx = max(tx0 - x, 0.0, x - tx1)
            dy = max(ty0 - y, 0.0, y - ty1)
            if dx * dx + dy * dy <= reach * reach:
                return True
    return False


def _far_corner(layout: SemanticLayout) -> str:
    """The corner of the maze farthest from the start (annotation frame)."""
    start = getattr(layout, "start", None)
    size = float(getattr(layout, "annotation_size", 200.0))
    if start is None:
        return "north east"
    world = float(getattr(layout, "world_size", 600.0))
    sx, sy = start.x * size / world, size - start.y * size / world
    corners = {
        "north east": (size, size),
        "north west": (0.0, size),
        "south east": (size, 0.0),
        "south west": (0.0, 0.0),
    }
    return max(corners, key=lambda k: (corners[k][0] - sx) ** 2 + (corners[k][1] - sy) ** 2)
