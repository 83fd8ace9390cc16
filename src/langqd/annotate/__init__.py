"""Annotation of trajectories (stage 3, the function eta of SPEC section 4).

An annotator samples each trajectory at regular timesteps and records, for every sampled
point, its position in the annotation frame (the layout's ``annotation_size`` square, 200 x
200 for the paper's maze; origin bottom-left, y north), the objects within a radius with
their compass relation, and the floor tile under it. The
records feed the describers (``langqd.llm``) and the judges (``langqd.evaluate``).

* :class:`Annotator`, :class:`AnnotatorConfig`, :func:`sample_timesteps`: trajectories,
  rollouts or repertoires -> :class:`Annotation` records (vectorized).
* :class:`AnnotatedPoint`, :class:`Annotation`: the records, with JSON in the SPEC shape.
* :func:`relation`, :func:`relation_codes`, :data:`RELATIONS`, :func:`parse_semantic`:
  compass relations with an alignment tolerance.
* :func:`event_program`, :class:`EventProgram`, :class:`Event`: the ordered places a
  trajectory visits, read from its annotation (what describers and judges talk about).
* :func:`route_counts`, :class:`RouteCounts`, :func:`route_of`: distinct routes per end place,
  the information a description's waypoints carry.
"""

from langqd.annotate._annotator import Annotator, AnnotatorConfig, HasTrajectories, sample_timesteps
from langqd.annotate._directions import RELATIONS, parse_semantic, relation, relation_codes
from langqd.annotate._events import Event, EventProgram, event_program
from langqd.annotate._records import ANNOTATION_FORMAT, ANNOTATION_VERSION, AnnotatedPoint, Annotation
from langqd.annotate._routes import RouteCounts, route_counts, route_of
from langqd.annotate._synthetic import synthetic_annotations

__all__ = [
    "ANNOTATION_FORMAT",
    "ANNOTATION_VERSION",
    "RELATIONS",
    "AnnotatedPoint",
    "Annotation",
    "Annotator",
    "AnnotatorConfig",
    "Event",
    "EventProgram",
    "HasTrajectories",
    "RouteCounts",
    "event_program",
    "parse_semantic",
    "relation",
    "relation_codes",
    "route_counts",
    "route_of",
    "sample_timesteps",
    "synthetic_annotations",
]
