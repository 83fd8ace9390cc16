"""Our describer prompts, one per style (SPEC section 5).

* :data:`STYLES`: the three description styles; :func:`system_prompt` and
  :func:`build_request`: the system prompt of a style and the request for one annotation.
* :data:`PROMPT_VERSION`: bumped whenever the wording changes (part of every request, hence of
  cache keys).
* :func:`unambiguous_aliases`: the names of the maze's objects a description may use.
* :func:`describe_request`: a describer's request for one small annotation (the default
  request of :func:`~langqd.llm.check_backend`; what a backend's tests can send).

:data:`STYLES`, :func:`build_request` and :func:`system_prompt` are also in :mod:`langqd.llm`.
"""

from langqd.llm._prompts import (
    PROMPT_VERSION,
    STYLES,
    build_request,
    describe_request,
    system_prompt,
    unambiguous_aliases,
)

__all__ = [  # noqa: RUF022 - grouped by topic (the groups are the docs), not sorted
    "STYLES",
    "build_request",
    "system_prompt",
    "PROMPT_VERSION",
    "unambiguous_aliases",
    "describe_request",
]
