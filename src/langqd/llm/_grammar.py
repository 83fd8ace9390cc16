"""The offline describer's grammar: its phrasings by slot and the held-out wording split."""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

from langqd.errors import ConfigError

__all__ = ["DESCRIPTOR", "PHRASES", "SLOTS", "WORDINGS", "Grammar", "Phrase", "Wording", "check_wording", "grammar"]

#: Which phrasings a grammar uses: the training split, the held-out split, or both.
Wording = Literal["train", "test", "all"]
#: The wordings, in order.
WORDINGS: tuple[Wording, ...] = get_args(Wording)
#: The placeholder a request may use instead of its final place (SPEC section 5).
DESCRIPTOR = "<DESCRIPTOR>"


@dataclass(frozen=True, slots=True)
class Phrase:
    """One phrasing of one grammar slot.

    ``text`` is the template (the imperative form for verb slots); ``third`` the
    third-person form of verb slots (``None`` otherwise). Templates hold ``{x}`` (a place
    phrase), ``{obj}`` (an object), ``{dir}`` (a compass direction such as ``"south west"``),
    ``{tile}`` (a tile phrase), ``{color}`` (a tile colour) or ``{q}`` (``?`` or ``.``).
    ``held_out`` phrasings belong to the test split only.
    """

    slot: str
    text: str
    third: str | None = None
    held_out: bool = False

    @property
    def key(self) -> str:
        """``"slot:text"``: a unique identifier of the phrasing."""
        return f"{self.slot}:{self.text}"


def _slot(slot: str, train: Sequence[str | tuple[str, str]], test: Sequence[str | tuple[str, str]]) -> list[Phrase]:
    out = []
    for held_out, items in ((False, train), (True, test)):
        for item in items:
            text, third = (item, None) if isinstance(item, str) else item
            out.append(Phrase(slot, text, third, held_out))
    return out


#: Every phrasing of the grammar, train and held-out; see :func:`grammar` for one split.
PHRASES: tuple[Phrase, ...] = tuple(
    _slot(
        "request_open",
        [
            "can you make a policy that",
            "could you create a policy that",
            "please write a policy that",
            "i need a policy that",
            "can you build a controller that",
        ],
        ["would you be able to design a policy that", "i'd like a policy that", "is it possible to get a policy that"],
    )
    + _slot("request_close", ["{q}", ", please{q}", "{q} Thanks."], [", if possible{q}", "{q} Thank you."])
    + _slot("instruction_open", ["", "please "], ["kindly ", "if you can, "])
    + _slot("subject", ["the robot", "the agent"], ["the bot", "our robot"])
    + _slot(
        "move",
        [("go", "goes"), ("move", "moves"), ("travel", "travels"), ("head", "heads")],
        [("make your way", "makes its way"), ("drive", "drives"), ("roll", "rolls")],
    )
    + _slot("start", [("start {x}", "starts {x}"), ("begin {x}", "begins {x}")], [("set off {x}", "sets off {x}")])
    + _slot(
        "via_object",
        [("pass {x}", "passes {x}"), ("go past {x}", "goes past {x}"), ("visit {x}", "visits {x}")],
        [("swing by {x}", "swings by {x}"), ("call at {x}", "calls at {x}")],
    )
    + _slot(
        "via_relation",
        [("pass {x}", "passes {x}"), ("go {x}", "goes {x}")],
        [("cut across {x}", "cuts across {x}"), ("slip by {x}", "slips by {x}")],
    )
    + _slot(
        "via_tile",
        [("cross {x}", "crosses {x}"), ("go over {x}", "goes over {x}")],
        [("drive across {x}", "drives across {x}"), ("roll over {x}", "rolls over {x}")],
    )
    + _slot("gerund_object", ["passing {x}", "going past {x}"], ["swinging by {x}", "calling at {x}"])
    + _slot("gerund_relation", ["passing {x}", "going {x}"], ["cutting across {x}", "slipping by {x}"])
    + _slot("gerund_tile", ["crossing {x}", "going over {x}"], ["driving across {x}", "rolling over {x}"])
    + _slot(
        "end",
        [("stop {x}", "stops {x}"), ("end up {x}", "ends up {x}"), ("finish {x}", "finishes {x}")],
        [("come to rest {x}", "comes to rest {x}"), ("wind up {x}", "winds up {x}")],
    )
    + _slot("then", [", then ", " and then ", ", after that ", ", next "], [", afterwards ", ", subsequently "])
    + _slot("finally", [" and ", ", and finally "], [" and at last ", ", and in the end "])
    + _slot(
        "relation", ["{dir} of {obj}", "just {dir} of {obj}"], ["on the {dir} side of {obj}", "to the {dir} of {obj}"]
    )
    + _slot("at_object", ["at {obj}", "next to {obj}", "by {obj}"], ["beside {obj}", "close beside {obj}"])
    + _slot(
        "place_relation",
        ["the spot {dir} of {obj}", "the area {dir} of {obj}"],
        ["the region on the {dir} side of {obj}", "somewhere to the {dir} of {obj}"],
    )
    + _slot("place_object", ["{obj}", "the place where {obj} is"], ["the location of {obj}", "the spot beside {obj}"])
    + _slot("tile", ["the {color} tile", "the {color} floor"], ["the {color} patch", "the {color} square"])
    + _slot("on_tile", ["on {tile}"], ["upon {tile}"])
    + _slot(
        "idle",
        [
            ("stay near the starting point", "stays near the starting point"),
            ("remain close to where you start", "remains close to where it starts"),
            ("stay where you are", "barely moves from its starting point"),
        ],
        [
            ("don't wander far from the start", "doesn't wander far from the start"),
            ("hold your position near the start", "holds its position near the start"),
            ("keep close to your starting spot", "keeps close to its starting spot"),
        ],
    )
)

#: The slot names, in grammar order.
SLOTS: tuple[str, ...] = tuple(dict.fromkeys(p.slot for p in PHRASES))


@dataclass(frozen=True, slots=True, eq=False)
class Grammar:
    """The phrasings of one wording split, by slot (``grammar("train")``, ...).

    Judges can parse template sentences with it: every sentence is a concatenation of
    the phrasings of one split, object names or aliases, tile colours and directions.
    """

    wording: Wording
    phrases: tuple[Phrase, ...]
    _by_slot: Mapping[str, tuple[Phrase, ...]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        by_slot: dict[str, list[Phrase]] = {}
        for phrase in self.phrases:
            by_slot.setdefault(phrase.slot, []).append(phrase)
        missing = [s for s in SLOTS if s not in by_slot]
        if missing:
            raise ConfigError(f"a Grammar needs at least one phrasing for every slot; missing {missing}")
        object.__setattr__(self, "_by_slot", {k: tuple(v) for k, v in by_slot.items()})

    @property
    def slots(self) -> tuple[str, ...]:
        """The slot names."""
        return tuple(self._by_slot)

    def slot(self, name: str) -> tuple[Phrase, ...]:
        """The phrasings of slot ``name`` in this split."""
        try:
            return self._by_slot[name]
        except KeyError:
            raise ConfigError(f"unknown grammar slot {name!r}; slots are {list(self._by_slot)}") from None

    def texts(self, name: str, *, person: Literal["imperative", "third"] = "imperative") -> tuple[str, ...]:
        """The templates of slot ``name`` (``person="third"``: the third-person forms of verb slots)."""
        phrases = self.slot(name)
        if person == "third":
            return tuple(p.third if p.third is not None else p.text for p in phrases)
        return tuple(p.text for p in phrases)

    def __contains__(self, phrase: object) -> bool:
        return isinstance(phrase, Phrase) and phrase in self._by_slot.get(phrase.slot, ())

    def __repr__(self) -> str:
        return f"Grammar(wording={self.wording!r}, slots={len(self._by_slot)}, phrases={len(self.phrases)})"


def check_wording(wording: str) -> Wording:
    """``wording``, checked: a :class:`~langqd.errors.ConfigError` unless it is one of :data:`WORDINGS`."""
    if wording not in WORDINGS:
        raise ConfigError(f"wording must be one of {list(WORDINGS)}, got {wording!r}")
    return wording


@functools.cache
def grammar(wording: Wording = "train") -> Grammar:
    """The grammar of one split: ``"train"`` (no held-out phrasing), ``"test"`` (only held-out) or ``"all"``."""
    wording = check_wording(wording)
    if wording == "all":
        return Grammar(wording, PHRASES)
    return Grammar(wording, tuple(p for p in PHRASES if p.held_out == (wording == "test")))
