"""The extension point for planners: the ``Planner`` Protocol and its conformance check.

A planner reads a prompt in one layout and returns a :class:`~langqd.plan.Plan`, or raises
:class:`~langqd.plan.GroundingError` (a :class:`~langqd.errors.InputError`) naming the places
that exist when the prompt names none of them. :class:`~langqd.plan.RulePlanner` (offline,
deterministic) and :class:`~langqd.plan.LLMPlanner` (any :class:`~langqd.llm.LLMBackend`) are
the two built in; ``docs/extending/planner.md`` writes a third in twenty lines and
:func:`check_planner` tests it.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from langqd.envs import SemanticLayout
from langqd.errors import InputError
from langqd.plan._records import Plan

__all__ = ["GroundingError", "Planner"]


class GroundingError(InputError):
    """A prompt names nothing of the maze (or only what cannot be told apart); the message lists what exists.

    ``places`` holds the names a prompt could use in that layout (objects, then tile colours),
    so interfaces can offer them. The ``langqd`` command exits with status 2.
    """

    def __init__(self, message: str, places: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.places = tuple(places)


@runtime_checkable
class Planner(Protocol):
    """What every planner provides: a ``name`` and ``plan(prompt, layout)``.

    * ``name``: short and stable (``"rules"``, ``"llm:<backend name>"``); caches key on it.
    * ``plan(prompt, layout)``: the :class:`Plan` of ``prompt`` in ``layout``, every name in it
      one of the layout's (``Plan.check(layout)`` passes), or :class:`GroundingError`.
      Deterministic for a given prompt and layout is strongly advised (plans are cached).
    """

    @property
    def name(self) -> str:
        """A short stable identifier of the planner (no secrets)."""
        ...

    def plan(self, prompt: str, layout: SemanticLayout) -> Plan:
        """The plan of ``prompt`` in ``layout``, or :class:`GroundingError`."""
        ...
