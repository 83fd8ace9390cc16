"""Conformance check for planners (the ``Planner`` extension point): :func:`check_planner`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from langqd.envs import SemanticLayout, layout_or_paper
from langqd.errors import ConfigError, InputError
from langqd.plan._protocols import GroundingError
from langqd.plan._records import Plan

__all__ = ["check_planner"]

#: A prompt that names nothing of any maze: a planner must refuse it with GroundingError.
NONSENSE = "xyzzy plugh"


def _fail(message: str) -> ConfigError:
    return ConfigError(f"Planner check failed: {message}")


def _call(plan: Callable[..., Any], prompt: str, layout: SemanticLayout) -> Plan:
    """``plan(prompt, layout)``, which must return a Plan whose names all exist in ``layout``."""
    try:
        result = plan(prompt, layout)
    except GroundingError as error:
        raise _fail(f"plan({prompt!r}) raised GroundingError, yet it names the layout's places: {error}") from error
    except Exception as error:
        raise _fail(f"plan({prompt!r}) raised {type(error).__name__}: {error}") from error
    if not isinstance(result, Plan):
        raise _fail(f"plan({prompt!r}) must return a langqd.plan.Plan, got {type(result).__name__}")
    try:
        result.check(layout)
    except InputError as error:
        raise _fail(f"plan({prompt!r}) returned a plan with a name layout {layout.name!r} lacks: {error}") from None
    return result


def _ends_at(plan: Plan, name: str) -> bool:
    return plan.end is not None and plan.end.kind == "object" and plan.end.name == name


def _ends_on(plan: Plan, colour: str) -> bool:
    on_tile = plan.end is not None and plan.end.kind == "tile" and plan.end.name == colour
    return on_tile or plan.end_tile == colour


def check_planner(planner: object, layout: SemanticLayout | None = None) -> None:
    """Raise a :class:`~langqd.errors.ConfigError` naming the failure unless ``planner`` keeps the Planner contract.

    In ``layout`` (default: the paper's maze) it must have a str ``name`` and a callable ``plan``;
    ground "go to the <object>" (the first two objects), "pass the <a>, then go to the <b>" and
    "stop on the <colour> tile" into checked plans ending there (the route passing ``a``); refuse
    "xyzzy plugh" with :class:`~langqd.plan.GroundingError`; and plan the same prompt twice alike.
    """
    layout = layout_or_paper(layout)
    name = getattr(planner, "name", None)
    if not isinstance(name, str) or not name:
        raise _fail(f"name must be a non-empty str, got {name!r}")
    plan = getattr(planner, "plan", None)
    if not callable(plan):
        raise _fail(f"{name}: plan(prompt, layout) must be a method, got {type(plan).__name__}")
    objects = [o.name for o in layout.objects]
    colours = list(layout.tiles.palette)
    if len(objects) < 2 or not colours:
        raise ConfigError(f"check_planner needs a layout with two objects and a tile colour; {layout.name!r} has not")
    a, b, colour = objects[0], objects[1], colours[0]

    for target in (a, b):
        result = _call(plan, f"go to the {target}", layout)
        if not _ends_at(result, target):
            raise _fail(f"{name}: 'go to the {target}' should end at the {target}, got: {result.describe()}")
    route = f"pass the {a}, then go to the {b}"
    result = _call(plan, route, layout)
    if not _ends_at(result, b) or not any(a in w.objects() for w in result.waypoints):
        raise _fail(f"{name}: {route!r} should pass the {a} and end at the {b}, got: {result.describe()}")
    tile = f"stop on the {colour} tile"
    on_tile = _call(plan, tile, layout)
    if not _ends_on(on_tile, colour):
        raise _fail(f"{name}: {tile!r} should end on the {colour} tile, got: {on_tile.describe()}")

    try:
        nonsense = plan(NONSENSE, layout)
    except GroundingError:
        pass
    except Exception as error:
        raise _fail(f"{name}: plan({NONSENSE!r}) must raise GroundingError, raised {type(error).__name__}") from error
    else:
        raise _fail(f"{name}: plan({NONSENSE!r}) must raise GroundingError, returned {nonsense!r}")

    again = _call(plan, route, layout)
    if again.to_json() != result.to_json():
        raise _fail(f"{name}: planning {route!r} twice gave two plans: {result.describe()} / {again.describe()}")
