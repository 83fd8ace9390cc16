"""Grounding: a prompt in a person's words -> a plan in the maze -> a route a policy can follow.

* :class:`Plan`, :class:`Landmark`: what a prompt asks for (the places to pass, in order, the
  end, its tile, or "stay"), in the layout's own names; JSON round-trippable.
* :class:`Planner` (a Protocol), :class:`RulePlanner` (offline, deterministic, the default),
  :class:`LLMPlanner` (any :class:`~langqd.llm.LLMBackend`, JSON validated against the layout,
  retried, cached), :func:`check_planner`; :class:`GroundingError` when a prompt names nothing
  of the maze (its message lists the places that exist).
* :func:`route`, :class:`Route`, :class:`FreeSpace`, :func:`free_space`, :func:`shortest_route`:
  each place as a reachable point, A* between them, subgoals for a closed-loop policy.
"""

from langqd.plan._checks import check_planner
from langqd.plan._llm import LLMPlanner
from langqd.plan._protocols import GroundingError, Planner
from langqd.plan._records import CORNERS, LANDMARK_KINDS, RELATIONS, Landmark, Plan
from langqd.plan._route import FreeSpace, Route, free_space, route, shortest_route
from langqd.plan._rules import THESAURUS, RulePlanner

__all__ = [
    "CORNERS",
    "LANDMARK_KINDS",
    "RELATIONS",
    "THESAURUS",
    "FreeSpace",
    "GroundingError",
    "LLMPlanner",
    "Landmark",
    "Plan",
    "Planner",
    "Route",
    "RulePlanner",
    "check_planner",
    "free_space",
    "route",
    "shortest_route",
]
