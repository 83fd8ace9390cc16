"""Checking a description against its annotation: digits, data references and hallucinated places.

* :class:`Validator` -> :class:`ValidationResult`: the :class:`ValidationIssue` records of one
  text (each a ``kind`` and a ``detail``) and the places it names (:class:`Mention`).
* :class:`HallucinationReport`: the hallucination rates of a set of descriptions;
  :data:`OTHER_OBJECTS`: object names that are not in the maze (a text naming one hallucinates).

The checks are the noise SPEC section 5 warns about. :class:`Validator` flags, in one description:

* ``"digits"``: any digit; ``"number_word"``: spelled-out numbers that only a timestep or a
  coordinate would need ("forty", "hundred", ...);
* ``"coordinates"``: coordinate talk ("x =", "(12, 40)", "coordinates");
* ``"data_reference"``: references to the data instead of the maze ("the dictionary",
  "the keys", "JSON", "data structure", "semantics", "annotation", ...);
* ``"timestep"``: timesteps ("at timestep ...", "time step");
* ``"hallucinated_object:<name>"`` / ``"hallucinated_color:<colour>"``: an object (by name
  or alias) or a tile colour of the layout that the annotation does not contain, or an
  everyday object that is not in this layout at all ("sofa" in a maze without one: see
  :data:`OTHER_OBJECTS`);
* ``"empty"``: no text.

:meth:`Validator.report` aggregates many descriptions into a :class:`HallucinationReport`.
Mentions are found by longest match, so "file cabinet" is never read as "cabinet"; an
alias that is part of another object's name (the wood cabinet's "cabinet") counts as
either object.

:class:`Validator` is also in :mod:`langqd.llm`.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from langqd.annotate import Annotation, parse_semantic
from langqd.envs import SemanticLayout
from langqd.envs._generator import HOUSEHOLD_OBJECTS
from langqd.errors import FormatError, InputError

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    "Validator",
    "ValidationResult",
    "ValidationIssue",
    "Mention",
    "HallucinationReport",
    "OTHER_OBJECTS",
]

_NUMBER_WORDS = (
    *("eleven", "twelve", "thirteen", "fourteen", "fifteen", "sixteen", "seventeen", "eighteen", "nineteen"),
    *("twenty", "thirty", "forty", "fifty", "sixty", "seventy", "eighty", "ninety"),
    *("hundred", "hundreds", "thousand", "thousands"),
)
_CHECKS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("digits", re.compile(r"\d")),
    ("number_word", re.compile(r"\b(?:" + "|".join(_NUMBER_WORDS) + r")\b")),
    (
        "coordinates",
        re.compile(
            r"\b(?:co-?ordinates?|pos)\b|\b[xy](?:\s*[=:]|[- ](?:axis|value|coordinate)s?\b)|\bx\s*(?:and|,)\s*y\b"
            r"|[(\[]\s*-?[\d.]+\s*,"
        ),
    ),
    (
        "data_reference",
        re.compile(
            r"\bdictionar(?:y|ies)\b|\bdata ?(?:structure|point|set)s?\b|\bjson\b|\bkeys?\b|\bsemantics\b"
            r"|\bannotations?\b|\bthe (?:given |provided )?(?:data|list|entries|entry|input|array|record)s?\b"
            r"|\bcolors? (?:field|value|entry)\b|\bfields?\b"
        ),
    ),
    ("timestep", re.compile(r"\btime[- ]?steps?\b|\b(?:at|by|until|after|before|from) step\b|\bstep number\b")),
)

# Every match of a check above contains a digit or bracket, or one of these words: texts with
# neither (nearly every good description) skip the regular expressions.
_TRIGGER_CHARS = re.compile(r"[\d(\[]")
_TRIGGER_WORDS = frozenset(
    (*_NUMBER_WORDS, "co", "coordinate", "coordinates", "ordinate", "ordinates", "pos", "x", "y")
    + ("dictionary", "dictionaries", "data", "datastructure", "datastructures", "datapoint", "datapoints")
    + ("dataset", "datasets", "json", "key", "keys", "semantics", "annotation", "annotations", "list", "lists")
    + ("entries", "entry", "input", "inputs", "array", "arrays", "record", "records", "field", "fields", "value")
    + ("timestep", "timesteps", "time", "step")
)
_LETTERS = re.compile(r"[a-z]+")

# Names and aliases of household objects that have a common other meaning: never read as an object.
_AMBIGUOUS_WORDS = frozenset({"light", "plant", "seat", "sink"})

#: Everyday objects (name, aliases) a description may name although the layout lacks them: a
#: mention of one that is not this layout's object (by name or alias) is a hallucination. The
#: household objects of the paper's maze and of :func:`langqd.envs.generate_maze`; words with a
#: common other meaning (:data:`_AMBIGUOUS_WORDS`) are left out.
OTHER_OBJECTS: tuple[tuple[str, tuple[str, ...]], ...] = tuple(
    (name, tuple(alias for alias in aliases if alias not in _AMBIGUOUS_WORDS))
    for name, aliases in HOUSEHOLD_OBJECTS
    if name not in _AMBIGUOUS_WORDS
)


def _check_issues(lowered: str) -> list[str]:
    if _TRIGGER_CHARS.search(lowered) is None and _TRIGGER_WORDS.isdisjoint(_LETTERS.findall(lowered)):
        return []
    return [name for name, pattern in _CHECKS if pattern.search(lowered)]


@dataclass(frozen=True, slots=True)
class Mention:
    """A place named in a text: ``kind`` ``"object"`` or ``"color"``, at ``start:end`` of the text.

    ``name`` is the canonical object name (or colour) the words most directly denote;
    ``candidates`` every object they may denote (several for an ambiguous alias such as
    "cabinet"); ``surface`` the words as written.
    """

    kind: Literal["object", "color"]
    name: str
    candidates: tuple[str, ...]
    surface: str
    start: int
    end: int

    def matches(self, other: Mention) -> bool:
        """Whether both mentions may denote the same place."""
        return self.kind == other.kind and bool(set(self.candidates) & set(other.candidates))


class ValidationIssue(str):
    """One problem the validator found: a ``kind`` and, for some kinds, a ``detail``.

    ``ValidationIssue("hallucinated_object", "sofa")`` is the object the text names but the
    annotation lacks; ``ValidationIssue("digits")`` a rule the text breaks (``detail`` "").
    It *is* the string it was stored as before it was a record (``"hallucinated_object:sofa"``,
    ``"digits"``): a ``str`` subclass, so descriptions.jsonl, logs, reports and code that
    compares or prints issues see the same text, while code that needs the parts reads
    ``kind`` and ``detail`` instead of splitting the string. :meth:`parse` reads a stored one back.
    """

    __slots__ = ()

    def __new__(cls, kind: str, detail: str = "") -> ValidationIssue:
        """The issue of ``kind`` (no ``:`` in it) with ``detail`` ("" for none)."""
        if not isinstance(kind, str) or not kind or ":" in kind or not isinstance(detail, str):
            raise InputError(f"an issue kind is a non-empty str without ':' and its detail a str, got {kind!r}")
        return super().__new__(cls, f"{kind}:{detail}" if detail else kind)

    @classmethod
    def parse(cls, text: str) -> ValidationIssue:
        """The issue stored as ``text`` (``"kind"`` or ``"kind:detail"``), exactly as written."""
        return str.__new__(cls, text)

    def __getnewargs__(self) -> tuple[str, str]:  # type: ignore[override]
        return (self.kind, self.detail)

    @property
    def kind(self) -> str:
        """What is wrong: ``"empty"``, a rule such as ``"digits"``, ``"hallucinated_object"``, ..."""
        return self.partition(":")[0]

    @property
    def detail(self) -> str:
        """The object or colour a ``hallucinated_*`` issue names; "" for the other kinds."""
        return self.partition(":")[2]


@dataclass(frozen=True, slots=True)
class ValidationResult:
    """The verdict on one description: ``valid`` when ``issues`` is empty.

    ``objects`` / ``colors`` are the places mentioned (canonical, text order, repeats
    kept), ``hallucinated_objects`` / ``hallucinated_colors`` those the annotation lacks.
    ``issues`` are :class:`ValidationIssue` records (strings such as ``"hallucinated_object:sofa"``).
    """

    valid: bool
    issues: tuple[ValidationIssue, ...]
    objects: tuple[str, ...]
    colors: tuple[str, ...]
    hallucinated_objects: tuple[str, ...]
    hallucinated_colors: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class HallucinationReport:
    """Counts over many descriptions (rates are fractions of ``n``; 0.0 when ``n == 0``).

    ``hallucination_rate`` is the fraction of descriptions naming at least one object or
    colour absent from their annotation; ``issue_counts`` counts descriptions per issue
    kind (the part before ``:``), sorted by kind.
    """

    n: int
    n_valid: int
    n_object_hallucinations: int
    n_color_hallucinations: int
    n_hallucinations: int
    issue_counts: tuple[tuple[str, int], ...]

    @property
    def invalid_rate(self) -> float:
        """Fraction of descriptions with at least one issue."""
        return (self.n - self.n_valid) / self.n if self.n else 0.0

    @property
    def hallucination_rate(self) -> float:
        """Fraction of descriptions naming an object or colour that their annotation lacks."""
        return self.n_hallucinations / self.n if self.n else 0.0

    @property
    def object_hallucination_rate(self) -> float:
        """Fraction of descriptions naming an object that their annotation lacks."""
        return self.n_object_hallucinations / self.n if self.n else 0.0

    @property
    def color_hallucination_rate(self) -> float:
        """Fraction of descriptions naming a tile colour that their annotation lacks."""
        return self.n_color_hallucinations / self.n if self.n else 0.0

    def to_json(self) -> dict[str, Any]:
        """Counts and rates as a JSON-ready dictionary."""
        return {
            "n": self.n,
            "n_valid": self.n_valid,
            "invalid_rate": self.invalid_rate,
            "hallucination_rate": self.hallucination_rate,
            "object_hallucination_rate": self.object_hallucination_rate,
            "color_hallucination_rate": self.color_hallucination_rate,
            "issue_counts": dict(self.issue_counts),
        }

    def __str__(self) -> str:
        lines = [
            f"descriptions: {self.n}, valid: {self.n_valid} ({1.0 - self.invalid_rate:.1%})",
            f"hallucinations: {self.hallucination_rate:.1%} (objects {self.object_hallucination_rate:.1%}, "
            f"colours {self.color_hallucination_rate:.1%})",
        ]
        lines += [f"  {kind}: {count}" for kind, count in self.issue_counts]
        return "\n".join(lines)


class Validator:
    """Validates descriptions against annotations, with the names, aliases and tile colours of ``layout``.

    ``color_synonyms`` maps extra spellings to palette colours (default: "grey" -> "gray").
    ``other_objects`` are (name, aliases) of objects that may be named although the layout
    lacks them (default: :data:`OTHER_OBJECTS`); a mention of one that is not also a name or
    alias of the layout's objects is a hallucination (``"hallucinated_object:sofa"`` for
    "the couch" in a maze without a sofa). Pass ``()`` to flag only the layout's own names.
    """

    def __init__(
        self,
        layout: SemanticLayout,
        *,
        color_synonyms: Mapping[str, str] | None = None,
        other_objects: Iterable[tuple[str, Sequence[str]]] | None = None,
    ) -> None:
        self.layout = layout
        synonyms = {"grey": "gray"} if color_synonyms is None else dict(color_synonyms)
        palette = layout.tiles.palette
        self._colors: dict[str, str] = {c.lower(): c for c in palette}
        self._colors.update({k.lower(): v for k, v in synonyms.items() if v in palette})
        # surface form -> (canonical owner, every object it may denote)
        owners: dict[str, str] = {}
        for obj in layout.objects:
            for surface in (obj.name, *obj.aliases):
                owners.setdefault(surface.lower(), obj.name)
        self._objects: dict[str, tuple[str, tuple[str, ...]]] = {}
        for surface, owner in owners.items():
            pattern = re.compile(rf"\b{re.escape(surface)}\b")
            others = tuple(o for s, o in owners.items() if o != owner and s != surface and pattern.search(s))
            self._objects[surface] = (owner, (owner, *dict.fromkeys(others)))
        self._names = {obj.name for obj in layout.objects}
        self._semantics: dict[str, str] = {}  # "north of fridge" -> "fridge", memoised
        surfaces = sorted(self._objects, key=len, reverse=True)
        self._object_re = re.compile(r"\b(" + "|".join(map(re.escape, surfaces)) + r")(?:e?s)?\b") if surfaces else None
        colors = sorted(self._colors, key=len, reverse=True)
        self._color_re = re.compile(r"\b(" + "|".join(map(re.escape, colors)) + r")\b") if colors else None
        # everyday objects this layout lacks: surface -> name (never one of the layout's surfaces or colours)
        self._others: dict[str, str] = {}
        for other, other_aliases in OTHER_OBJECTS if other_objects is None else other_objects:
            for surface in (other, *other_aliases):
                low = surface.lower()
                if low.strip() and low not in owners and low not in self._colors:
                    self._others.setdefault(low, other)
        lacking = sorted(self._others, key=len, reverse=True)
        self._other_re = re.compile(r"\b(" + "|".join(map(re.escape, lacking)) + r")(?:e?s)?\b") if lacking else None

    def __repr__(self) -> str:
        colors = len(set(self._colors.values()))
        return f"Validator(layout={self.layout.name!r}, objects={len(self._names)}, colors={colors})"

    # -- mentions -------------------------------------------------------------------------
    def mentions(self, text: str) -> tuple[Mention, ...]:
        """The objects and tile colours named in ``text``, in text order.

        Names match whole words, case-insensitively, longest first ("file cabinet" before
        "cabinet"); an object name may take a plural ``s`` / ``es``; a colour inside an
        object's name is not a colour mention. Everyday objects the layout lacks (see
        ``other_objects``) are object mentions too, unless inside one of the layout's names
        ("bed" in a "flower bed"); their ``candidates`` name no object of the layout.
        """
        lowered = text.lower()
        found: list[Mention] = []
        taken: list[tuple[int, int]] = []
        if self._object_re is not None:
            for m in self._object_re.finditer(lowered):
                owner, candidates = self._objects[m.group(1)]
                found.append(Mention("object", owner, candidates, text[m.start() : m.end()], m.start(), m.end()))
                taken.append((m.start(), m.end()))
        if self._other_re is not None:
            own = list(taken)
            for m in self._other_re.finditer(lowered):
                if any(a < m.end() and m.start() < b for a, b in own):
                    continue
                name = self._others[m.group(1)]
                found.append(Mention("object", name, (name,), text[m.start() : m.end()], m.start(), m.end()))
                taken.append((m.start(), m.end()))
        if self._color_re is not None:
            for m in self._color_re.finditer(lowered):
                if any(a <= m.start() < b for a, b in taken):
                    continue
                color = self._colors[m.group(1)]
                found.append(Mention("color", color, (color,), text[m.start() : m.end()], m.start(), m.end()))
        return tuple(sorted(found, key=lambda mention: mention.start))

    def contents(self, annotation: Annotation) -> tuple[frozenset[str], frozenset[str]]:
        """The object names and tile colours that ``annotation`` contains."""
        objects: set[str] = set()
        colors: set[str] = set()
        names = self._semantics
        for point in annotation.points:
            colors.add(point.color)
            for entry in point.semantics:
                name = names.get(entry)
                if name is None:
                    try:
                        name = parse_semantic(entry)[1]
                    except FormatError:
                        continue
                    if len(names) < 10_000:
                        names[entry] = name
                objects.add(name)
        return frozenset(objects), frozenset(colors)

    # -- validation -----------------------------------------------------------------------
    def validate(self, text: str, annotation: Annotation) -> ValidationResult:
        """Check one description against the annotation it describes."""
        issues: list[ValidationIssue] = []
        lowered = text.lower()
        if not text.strip():
            issues.append(ValidationIssue("empty"))
        issues += [ValidationIssue(name) for name in _check_issues(lowered)]
        present_objects, present_colors = self.contents(annotation)
        objects: list[str] = []
        colors: list[str] = []
        bad_objects: dict[str, None] = {}
        bad_colors: dict[str, None] = {}
        for mention in self.mentions(text):
            if mention.kind == "object":
                objects.append(mention.name)
                if not present_objects.intersection(mention.candidates):
                    bad_objects.setdefault(mention.name, None)
            else:
                colors.append(mention.name)
                if mention.name not in present_colors:
                    bad_colors.setdefault(mention.name, None)
        issues += [ValidationIssue("hallucinated_object", name) for name in bad_objects]
        issues += [ValidationIssue("hallucinated_color", color) for color in bad_colors]
        return ValidationResult(
            valid=not issues,
            issues=tuple(issues),
            objects=tuple(objects),
            colors=tuple(colors),
            hallucinated_objects=tuple(bad_objects),
            hallucinated_colors=tuple(bad_colors),
        )

    def report(self, items: Iterable[tuple[str, Annotation]]) -> HallucinationReport:
        """Validate ``(text, annotation)`` pairs and count issues and hallucinations."""
        return _summarise(self.validate(text, annotation) for text, annotation in items)


def _summarise(results: Iterable[ValidationResult]) -> HallucinationReport:
    """Aggregate validation results (or their ``issues``) into a :class:`HallucinationReport`."""
    n = n_valid = n_obj = n_col = n_any = 0
    counts: Counter[str] = Counter()
    for result in results:
        n += 1
        n_valid += result.valid
        has_obj = bool(result.hallucinated_objects)
        has_col = bool(result.hallucinated_colors)
        n_obj += has_obj
        n_col += has_col
        n_any += has_obj or has_col
        counts.update({issue.kind for issue in result.issues})
    return HallucinationReport(n, n_valid, n_obj, n_col, n_any, tuple(sorted(counts.items())))


def _result_from_issues(issues: Iterable[str]) -> ValidationResult:
    """A :class:`ValidationResult` rebuilt from stored issue strings (for reports over logged descriptions)."""
    typed = tuple(ValidationIssue.parse(i) for i in issues)
    objects = tuple(i.detail for i in typed if i.kind == "hallucinated_object")
    colors = tuple(i.detail for i in typed if i.kind == "hallucinated_color")
    return ValidationResult(not typed, typed, (), (), objects, colors)
