"""The records of grounding: a :class:`Landmark` is one place a prompt names, a :class:`Plan` the whole request.

Both are frozen and JSON round-trippable (:meth:`Plan.to_json` / :meth:`Plan.from_json`), so
plans can be cached, logged and compared between planners. Names are the layout's own
canonical object names and tile colours; a plan is checked against a layout with
:meth:`Plan.check` (every name must exist there).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from langqd.envs import SemanticLayout
from langqd.errors import InputError

__all__ = ["CORNERS", "LANDMARK_KINDS", "RELATIONS", "Landmark", "Plan"]

LandmarkKind = Literal["object", "tile", "corner", "between", "centre", "start"]
#: What a landmark can be: an object, a tile colour, a corner or the centre of the maze, the
#: point between two objects, or the robot's starting point.
LANDMARK_KINDS: tuple[str, ...] = ("object", "tile", "corner", "between", "centre", "start")
#: The relations a landmark of kind ``"object"`` may carry ("near" is the default: within reach).
RELATIONS: tuple[str, ...] = (
    "near",
    "north of",
    "south of",
    "east of",
    "west of",
    "north east of",
    "north west of",
    "south east of",
    "south west of",
)
#: Corner names, annotation frame (north = up = "top").
CORNERS: tuple[str, ...] = ("north east", "north west", "south east", "south west")


@dataclass(frozen=True, slots=True)
class Landmark:
    """One place of a plan.

    * ``kind="object"``: ``name`` is a canonical object name of the layout, ``relation`` one of
      :data:`RELATIONS` ("north of" the object, ... ; "near" it).
    * ``kind="tile"``: ``name`` is a tile colour of the layout.
    * ``kind="corner"``: ``name`` is one of :data:`CORNERS` (of the maze's free interior).
    * ``kind="between"``: ``name`` and ``other`` are two object names; the point halfway.
    * ``kind="centre"``: the middle of the maze; ``kind="start"``: the starting point.
    """

    kind: LandmarkKind
    name: str = ""
    relation: str | None = None
    other: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in LANDMARK_KINDS:
            raise InputError(f"Landmark.kind must be one of {', '.join(LANDMARK_KINDS)}; got {self.kind!r}")
        if self.kind == "object":
            if not self.name:
                raise InputError("an object Landmark needs the object's name")
            relation = "near" if self.relation is None else self.relation
            if relation not in RELATIONS:
                raise InputError(f"Landmark.relation must be one of {', '.join(RELATIONS)}; got {self.relation!r}")
            object.__setattr__(self, "relation", relation)
        elif self.relation is not None:
            raise InputError(f"a {self.kind} Landmark takes no relation (got {self.relation!r})")
        if self.kind == "tile" and not self.name:
            raise InputError("a tile Landmark needs the tile's colour")
        if self.kind == "corner" and self.name not in CORNERS:
            raise InputError(f"a corner Landmark is one of {', '.join(CORNERS)}; got {self.name!r}")
        if self.kind == "between":
            if not self.name or not self.other or self.name == self.other:
                raise InputError("a between Landmark needs two different object names (name and other)")
        elif self.other is not None:
            raise InputError(f"only a between Landmark takes other= (got {self.other!r} for a {self.kind})")
        if self.kind in ("centre", "start") and self.name:
            raise InputError(f"a {self.kind} Landmark takes no name (got {self.name!r})")

    def text(self) -> str:
        """A short English name: ``"north of the fridge"``, ``"the red tile"``, ``"between the bed and the cactus"``."""
        if self.kind == "object":
            return f"the {self.name}" if self.relation == "near" else f"{self.relation} the {self.name}"
        if self.kind == "tile":
            return f"the {self.name} tile"
        if self.kind == "corner":
            return f"the {self.name} corner"
        if self.kind == "between":
            return f"between the {self.name} and the {self.other}"
        return "the centre" if self.kind == "centre" else "the start"

    def objects(self) -> tuple[str, ...]:
        """The object names this landmark refers to (none for tiles, corners, the centre, the start)."""
        if self.kind == "object":
            return (self.name,)
        if self.kind == "between":
            return (self.name, str(self.other))
        return ()

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary (only the fields that apply)."""
        out: dict[str, Any] = {"kind": self.kind}
        if self.name:
            out["name"] = self.name
        if self.relation is not None:
            out["relation"] = self.relation
        if self.other is not None:
            out["other"] = self.other
        return out

    @classmethod
    def from_json(cls, data: Any) -> Landmark:
        """The landmark of :meth:`to_json`'s dictionary; :class:`~langqd.errors.InputError` for anything else."""
        if not isinstance(data, Mapping):
            raise InputError(f"a landmark is a JSON object, got {type(data).__name__}")
        unknown = set(data) - {"kind", "name", "relation", "other"}
        if unknown:
            raise InputError(f"a landmark has the keys kind, name, relation, other; got also {sorted(unknown)}")
        values = {k: data.get(k) for k in ("kind", "name", "relation", "other")}
        for key, value in values.items():
            if value is not None and not isinstance(value, str):
                raise InputError(f"landmark {key} must be a string, got {value!r}")
        return cls(values["kind"], values["name"] or "", values["relation"], values["other"])  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class Plan:
    """What a prompt asks the robot to do, grounded in one layout.

    * ``waypoints``: the places to pass, in order (may be empty);
    * ``end``: where to end (``None`` only when ``stay``);
    * ``end_tile``: the tile colour the end should lie on, when the prompt says so
      ("go to the sofa, then stop on the blue tile");
    * ``stay``: the prompt asks the robot to stay near its starting point;
    * ``prompt``: the text it was read from; ``planner``: which planner read it.
    """

    prompt: str
    waypoints: tuple[Landmark, ...]
    end: Landmark | None
    end_tile: str | None = None
    stay: bool = False
    planner: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "waypoints", tuple(self.waypoints))
        if not all(isinstance(w, Landmark) for w in self.waypoints):
            raise InputError("Plan.waypoints must hold Landmark records")
        if self.stay:
            if self.end is not None and self.end.kind != "start":
                raise InputError("a plan that stays near the start has end=None (or the start)")
        elif self.end is None:
            raise InputError("a plan needs an end place unless it stays near the start (stay=True)")
        if self.end is not None and not isinstance(self.end, Landmark):
            raise InputError("Plan.end must be a Landmark")

    @property
    def places(self) -> tuple[Landmark, ...]:
        """Every place in visiting order: the waypoints, then the end."""
        return self.waypoints + (() if self.end is None else (self.end,))

    def check(self, layout: SemanticLayout) -> None:
        """Raise :class:`~langqd.errors.InputError` if a name of the plan does not exist in ``layout``."""
        objects = {o.name for o in layout.objects}
        colours = set(layout.tiles.palette)
        for place in self.places:
            for name in place.objects():
                if name not in objects:
                    raise InputError(
                        f"the plan names the object {name!r}, which layout {layout.name!r} does not have; "
                        f"its objects: {', '.join(sorted(objects)) or 'none'}"
                    )
            if place.kind == "tile" and place.name not in colours:
                raise InputError(
                    f"the plan names a {place.name!r} tile; layout {layout.name!r} has {', '.join(sorted(colours))}"
                )
        if self.end_tile is not None and self.end_tile not in colours:
            raise InputError(
                f"the plan ends on a {self.end_tile!r} tile; layout {layout.name!r} has {', '.join(sorted(colours))}"
            )

    def describe(self) -> str:
        """One line: ``"pass the statue, then end at the sofa (on the blue tile)"``."""
        if self.stay:
            return "stay near the start"
        legs = [f"pass {w.text()}" for w in self.waypoints]
        end = f"end at {self.end.text()}" if self.end is not None else ""
        if self.end_tile is not None:
            end += f" (on the {self.end_tile} tile)"
        return ", then ".join([*legs, end])

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary."""
        return {
            "prompt": self.prompt,
            "waypoints": [w.to_json() for w in self.waypoints],
            "end": None if self.end is None else self.end.to_json(),
            "end_tile": self.end_tile,
            "stay": self.stay,
            "planner": self.planner,
        }

    @classmethod
    def from_json(cls, data: Any) -> Plan:
        """The plan of :meth:`to_json`'s dictionary; :class:`~langqd.errors.InputError` for anything else."""
        if not isinstance(data, Mapping):
            raise InputError(f"a plan is a JSON object, got {type(data).__name__}")
        waypoints = data.get("waypoints", [])
        if not isinstance(waypoints, list):
            raise InputError("plan waypoints must be a list of landmarks")
        end = data.get("end")
        end_tile = data.get("end_tile")
        if end_tile is not None and not isinstance(end_tile, str):
            raise InputError(f"plan end_tile must be a colour name or null, got {end_tile!r}")
        stay = data.get("stay", False)
        if not isinstance(stay, bool):
            raise InputError(f"plan stay must be true or false, got {stay!r}")
        return cls(
            prompt=str(data.get("prompt", "")),
            waypoints=tuple(Landmark.from_json(w) for w in waypoints),
            end=None if end is None else Landmark.from_json(end),
            end_tile=end_tile,
            stay=stay,
            planner=str(data.get("planner", "")),
        )
