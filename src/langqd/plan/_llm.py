"""A planner that asks a language model: :class:`LLMPlanner` over any :class:`~langqd.llm.LLMBackend`.

The system message lists the layout's objects (canonical names and aliases), its tile colours
and the landmark vocabulary; the model answers with one JSON object of the shape of
:meth:`~langqd.plan.Plan.to_json` (without ``prompt`` and ``planner``), or ``{"error": ...}``
when the prompt names nothing of the maze. An answer that is not such an object, or names a
place the layout lacks, is asked again with the problem as feedback; what still fails raises
:class:`~langqd.plan.GroundingError`. Plans can be cached in a crash-safe JSON Lines file keyed
by the planner, the prompt and the layout, so a prompt is sent once.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from langqd._core._jsonl import JsonlLog, read_jsonl
from langqd._core._validate import check_int, is_number
from langqd.envs import MazeLayout, SemanticLayout, layout_to_json
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm import ChatMessage, CompletionRequest, LLMBackend
from langqd.plan._protocols import GroundingError
from langqd.plan._records import CORNERS, LANDMARK_KINDS, RELATIONS, Plan

__all__ = ["PLAN_CACHE_FORMAT", "PLAN_PROMPT_VERSION", "LLMPlanner"]

#: The version of the planner's prompt; part of the cache key, so a new prompt never reuses old plans.
PLAN_PROMPT_VERSION = 1
#: The header of a plan cache file.
PLAN_CACHE_FORMAT = "langqd-plan-cache"
_CACHE_VERSION = 1


def _places(layout: SemanticLayout) -> tuple[str, ...]:
    """The names a prompt can use in ``layout``: its objects, then its tile colours."""
    return tuple(o.name for o in layout.objects) + tuple(layout.tiles.palette)


def _listing(layout: SemanticLayout) -> str:
    objects = ", ".join(o.name for o in layout.objects) or "none"
    return f"its objects: {objects}; its tile colours: {', '.join(layout.tiles.palette) or 'none'}"


def _system(layout: SemanticLayout) -> str:
    """The system message: the layout's names, the landmark vocabulary and the answer's shape."""
    objects = "\n".join(
        f"- {o.name}" + (f" (also called: {', '.join(o.aliases)})" if o.aliases else "") for o in layout.objects
    )
    quoted = ", ".join(f'"{r}"' for r in RELATIONS)
    return f"""You turn a robot navigation instruction into a plan in one maze, "{layout.name}".

The maze has these objects (canonical name, then other names people use for it):
{objects}
Floor tile colours: {", ".join(layout.tiles.palette)}.

A place is a JSON object {{"kind": ..., "name": ..., "relation": ..., "other": ...}}; kind is one of \
{", ".join(f'"{k}"' for k in LANDMARK_KINDS)}:
- "object": name is a canonical object name; relation is one of {quoted} ("near" when none is said).
- "tile": name is a tile colour.
- "corner": name is one of {", ".join(f'"{c}"' for c in CORNERS)}.
- "between": name and other are two different canonical object names (the point halfway).
- "centre": the middle of the maze; "start": where the robot starts (both without a name).
Leave out (or set to null) the fields that do not apply.

Answer with ONLY one JSON object, no prose and no code fence:
{{"waypoints": [the places to pass, in order], "end": the place to end at (null only when staying), \
"end_tile": the colour of the tile to end on or null, "stay": true only when the robot should stay near its start}}
Use canonical names only: map every other name to its canonical one. If the instruction names nothing of this \
maze, answer {{"error": "<what it names that the maze lacks>"}} instead."""


def _schema(layout: SemanticLayout) -> dict[str, Any]:
    """The answer's JSON schema (structured output), with the layout's names as enums."""
    objects = [o.name for o in layout.objects]
    colours = list(layout.tiles.palette)
    names = list(dict.fromkeys([*objects, *colours, *CORNERS]))
    landmark = {
        "type": "object",
        "properties": {
            "kind": {"type": "string", "enum": list(LANDMARK_KINDS)},
            "name": {"type": ["string", "null"], "enum": [*names, None]},
            "relation": {"type": ["string", "null"], "enum": [*RELATIONS, None]},
            "other": {"type": ["string", "null"], "enum": [*objects, None]},
        },
        "required": ["kind", "name", "relation", "other"],
        "additionalProperties": False,
    }
    return {
        "type": "object",
        "properties": {
            "waypoints": {"type": "array", "items": landmark},
            "end": {"anyOf": [landmark, {"type": "null"}]},
            "end_tile": {"type": ["string", "null"], "enum": [*colours, None]},
            "stay": {"type": "boolean"},
            "error": {"type": ["string", "null"]},
        },
        "required": ["waypoints", "end", "end_tile", "stay", "error"],
        "additionalProperties": False,
    }


def _first_json_object(text: str) -> dict[str, Any]:
    """The first JSON object in ``text`` (a ```json fence and prose around it are fine); :class:`InputError` if none."""
    decoder = json.JSONDecoder()
    start = text.find("{")
    while start >= 0:
        try:
            value, _ = decoder.raw_decode(text, start)
        except json.JSONDecodeError:
            value = None
        if isinstance(value, dict):
            return value
        start = text.find("{", start + 1)
    raise InputError(f"the answer holds no JSON object: {text[:200]!r}")


def _layout_key(layout: SemanticLayout) -> Any:
    """What of ``layout`` the cache key covers: the whole layout file of a MazeLayout, else its names."""
    if isinstance(layout, MazeLayout):
        return layout_to_json(layout)
    return {
        "name": layout.name,
        "objects": [[o.name, list(o.aliases)] for o in layout.objects],
        "colours": list(layout.tiles.palette),
    }


class LLMPlanner:
    """A :class:`~langqd.plan.Planner` that asks ``backend`` for the plan as JSON, checked against the layout.

    An invalid answer (not JSON, the wrong shape, a name the layout lacks) is asked again up to
    ``retries`` times with the problem as feedback, then :class:`~langqd.plan.GroundingError`;
    an ``{"error": ...}`` answer raises it at once. Backend failures
    (:class:`~langqd.llm.LLMError`) propagate. ``cache``, a path, keeps plans in a JSON Lines
    file (plans only, never keys or headers), so a prompt asked before is not sent again.
    """

    def __init__(
        self,
        backend: LLMBackend,
        *,
        cache: str | os.PathLike[str] | None = None,
        retries: int = 2,
        temperature: float = 0.0,
        max_tokens: int = 400,
    ) -> None:
        if not isinstance(getattr(backend, "name", None), str) or not callable(getattr(backend, "complete", None)):
            raise ConfigError(f"LLMPlanner needs an LLMBackend (a name and complete()), got {type(backend).__name__}")
        check_int(retries, "LLMPlanner retries", minimum=0, error=ConfigError)
        check_int(max_tokens, "LLMPlanner max_tokens", minimum=1, error=ConfigError)
        if not is_number(temperature) or not math.isfinite(temperature) or temperature < 0:
            raise ConfigError(f"LLMPlanner temperature must be a finite number >= 0, got {temperature!r}")
        if cache is not None and not isinstance(cache, (str, os.PathLike)):
            raise ConfigError(f"LLMPlanner cache must be a path or None, got {type(cache).__name__}")
        self.backend = backend
        self.retries = retries
        self.temperature = float(temperature)
        self.max_tokens = max_tokens
        self.cache_path = None if cache is None else Path(cache)
        self._mutex = threading.Lock()
        self._cached: dict[str, dict[str, Any]] = {} if self.cache_path is None else self._load(self.cache_path)

    @property
    def name(self) -> str:
        """``"llm:<backend name>"``: the cache key's planner part (no secrets)."""
        return f"llm:{self.backend.name}"

    def __repr__(self) -> str:
        return f"LLMPlanner({self.backend!r}, cache={None if self.cache_path is None else str(self.cache_path)!r})"

    # -- requests ---------------------------------------------------------------------------
    def request(self, prompt: str, layout: SemanticLayout) -> CompletionRequest:
        """The first request :meth:`plan` sends for ``prompt`` in ``layout`` (for batch jobs and debugging)."""
        return CompletionRequest(
            (ChatMessage("system", _system(layout)), ChatMessage("user", prompt)),
            temperature=self.temperature,
            max_tokens=self.max_tokens,
            seed=0,
            response_schema=_schema(layout),
            context={"task": "plan", "prompt_version": PLAN_PROMPT_VERSION, "prompt": prompt, "layout": layout.name},
        )

    @staticmethod
    def _reask(base: CompletionRequest, round: int, answer: str, problem: str) -> CompletionRequest:
        """``base`` plus the invalid answer and a message naming its problem (as the describer re-asks)."""
        feedback = (
            f"That answer cannot be used: {problem}. Answer again with ONLY the JSON object, "
            "using only the canonical object names, tile colours and corners listed."
        )
        messages = (*base.messages, ChatMessage("assistant", answer), ChatMessage("user", feedback))
        return replace(base, messages=messages, context={**dict(base.context or {}), "reask": round})

    def _read(self, text: str, prompt: str, layout: SemanticLayout) -> Plan:
        """The checked plan of one answer; :class:`GroundingError` for a refusal, :class:`InputError` if invalid."""
        data = _first_json_object(text)
        error = data.get("error")
        if error is not None:
            if not isinstance(error, str):
                raise InputError(f'"error" must be a string or null, got {error!r}')
            raise GroundingError(
                f"{prompt!r} names nothing of layout {layout.name!r} ({self.name}: {error}); {_listing(layout)}",
                places=_places(layout),
            )
        fields = {k: v for k, v in data.items() if k not in ("prompt", "planner", "error")}
        plan = Plan.from_json({**fields, "prompt": prompt, "planner": self.name})
        plan.check(layout)
        return plan

    # -- planning ---------------------------------------------------------------------------
    def plan(self, prompt: str, layout: SemanticLayout) -> Plan:
        """The plan of ``prompt`` in ``layout`` (from the cache if asked before), or :class:`GroundingError`."""
        if not isinstance(prompt, str) or not prompt.strip():
            raise InputError(f"a prompt must be a non-empty str, got {prompt!r}")
        key = self.cache_key(prompt, layout)
        found = self._lookup(key, layout)
        if found is not None:
            return found
        request = self.request(prompt, layout)
        problem = ""
        for round in range(1, self.retries + 2):
            answer = self.backend.complete(request).text
            try:
                plan = self._read(answer, prompt, layout)
            except GroundingError:
                raise
            except InputError as invalid:
                problem = str(invalid)
                request = self._reask(request, round, answer, problem)
                continue
            self._store(key, plan)
            return plan
        raise GroundingError(
            f"{self.name} could not ground {prompt!r} in layout {layout.name!r}: {self.retries + 1} answers were "
            f"invalid, the last because {problem}; {_listing(layout)}",
            places=_places(layout),
        )

    # -- the cache --------------------------------------------------------------------------
    def cache_key(self, prompt: str, layout: SemanticLayout) -> str:
        """The sha256 of (prompt version, planner name, prompt, layout): a plan's key in the cache."""
        material = [PLAN_CACHE_FORMAT, PLAN_PROMPT_VERSION, self.name, prompt, _layout_key(layout)]
        text = json.dumps(material, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    @staticmethod
    def _load(path: Path) -> dict[str, dict[str, Any]]:
        entries: dict[str, dict[str, Any]] = {}
        for number, record in enumerate(read_jsonl(path, what="plan cache")):
            if number == 0 and "format" in record:
                if record.get("format") != PLAN_CACHE_FORMAT or record.get("version") != _CACHE_VERSION:
                    raise FormatError(f"{path} is not a langqd plan cache (version {_CACHE_VERSION}); use another path")
                continue
            key, plan = record.get("key"), record.get("plan")
            if not isinstance(key, str) or not isinstance(plan, Mapping):
                raise FormatError(f"{path}: record {number + 1} is not a plan cache entry (key and plan)")
            entries[key] = dict(plan)
        return entries

    def _lookup(self, key: str, layout: SemanticLayout) -> Plan | None:
        with self._mutex:
            data = self._cached.get(key)
        if data is None:
            return None
        try:
            plan = Plan.from_json(data)
            plan.check(layout)
        except InputError:
            return None  # a stale or foreign entry: ask again (the new answer is appended and wins)
        return plan

    def _store(self, key: str, plan: Plan) -> None:
        if self.cache_path is None:
            return
        data = plan.to_json()
        record = {"key": key, "plan": data}
        with self._mutex:
            with JsonlLog(self.cache_path) as log:  # locked, one whole line per append, a torn tail repaired
                if self.cache_path.stat().st_size == 0:
                    log.append({"format": PLAN_CACHE_FORMAT, "version": _CACHE_VERSION})
                log.append(record)
            self._cached[key] = data
