"""Describer jobs: every annotation of a repertoire -> one description, resumable from an append-only log.

:func:`describe` draws a style per trajectory from a seeded generator, builds the request
with :func:`~langqd.llm.build_request`, sends the requests concurrently through
:func:`~langqd.llm.complete_many`, validates each answer (:class:`~langqd.llm.Validator`)
and appends one line per outcome to a JSON Lines **results log**, the job's source of
truth. A job killed at any point (even ``kill -9``) and started again with the same
arguments skips every trajectory already in the log, sends nothing twice that was
logged, and ends with the same descriptions as an uninterrupted run. Failures are logged
as failures; ``retry_failed=True`` tries them again (the ``describe`` stage does on every
``--resume``).

What is asked again within one call: a request failing with a transient error (429, 5xx,
timeouts, dropped connections, a cut HTTP 200 body) gets ``DescribeConfig.max_attempts``
attempts in all, the backend's own retries included; a completion cut at the token limit
(:class:`~langqd.llm.LLMTruncated`) is asked again once with twice the ``max_tokens``
(at most :data:`MAX_TOKENS_CAP`). Anything else (bad requests, auth, quota, a refusal) is
logged as a failure at once.

Log lines (``"type"``): one ``"header"`` (format, version, the job's base seed, styles,
weights, layout), then ``"description"`` and ``"failure"`` records, each with the
trajectory index and the round (0 for the first ask, ``k`` for the ``k``-th re-ask of an
invalid description).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from langqd._core._progress import ProgressBar
from langqd._core._rng import as_generator, derive_seed
from langqd.annotate import Annotation, EventProgram, event_program
from langqd.envs import SemanticLayout, layout_or_paper
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm._cache import CachedBackend, Durability, JsonlLog, ResponseCache, read_jsonl
from langqd.llm._concurrency import complete_many
from langqd.llm._errors import LLMError, LLMTruncated
from langqd.llm._prompts import PROMPT_VERSION, STYLES, Style, build_request
from langqd.llm._protocols import LLMBackend
from langqd.llm._records import ChatMessage, Completion, CompletionRequest
from langqd.llm._redact import sanitise_text
from langqd.llm._validator import HallucinationReport, ValidationIssue, Validator, result_from_issues, summarise

__all__ = [
    "DESCRIPTIONS_FORMAT",
    "MAX_TOKENS_CAP",
    "DescribeConfig",
    "DescribeFailure",
    "DescribeResult",
    "DescribeStats",
    "Description",
    "describe",
    "read_descriptions",
]

#: ``format`` of the header line of a describer results log.
DESCRIPTIONS_FORMAT = "langqd-descriptions"
DESCRIPTIONS_VERSION = 1
_SEED_BOUND = 2**31 - 1
_CHUNK = 4096

#: The largest ``max_tokens`` a truncated request is asked again with (twice its own, at most this).
MAX_TOKENS_CAP = 4096


class DescribeConfig(BaseModel):
    """Settings of a describer job.

    * ``styles`` / ``style_weights``: the styles drawn per trajectory and their weights
      (``None``: uniform).
    * ``temperature``, ``max_tokens``: sampling settings of every request.
    * ``max_attempts``: attempts per request **in all** (default 3, as openai-python's two
      retries), the backend's own retries included: the describer counts the attempts each
      :class:`~langqd.llm.LLMError` reports and sends a request again after a transient
      error only when another call as long as the last one still fits in ``max_attempts``
      and the backend did not give up on its elapsed-time cap (``RetryPolicy.max_elapsed_s``).
      So a backend without retries of its own is sent a request up to ``max_attempts``
      times; an HTTP backend whose :class:`~langqd.llm.RetryPolicy` allows as many or more
      attempts (the ``describe`` stage builds it with exactly ``max_attempts``) spends them
      itself, with its back-off, and is not called again: the total is never more than
      ``max(max_attempts, RetryPolicy.max_attempts)``. A truncated completion is asked again
      once with twice the ``max_tokens`` (at most :data:`MAX_TOKENS_CAP`), with a budget of
      its own.
    * ``concurrency``: requests in flight at once.
    * ``drop_invalid``: leave descriptions the validator rejects out of the result (they
      stay in the log, marked invalid).
    * ``reask_invalid``: how many times an invalid description is sent back to the model
      with the list of its problems before it is kept as invalid.
    * ``idle_radius``: the :func:`~langqd.annotate.event_program` radius under which a
      trajectory counts as idle.
    * ``durability``: how the lines of the results log (and of a cache opened from a path)
      are fsynced. Every line is written whole, unbuffered, before the next result is
      handled, so a killed process (``kill -9``) never loses a logged answer in any mode.
      ``"batch"`` (default) fsyncs from a background thread right after each write,
      coalescing writes that arrive meanwhile: after a power cut the last milliseconds of
      answers may be missing (never a corrupt line), and a resumed job asks them again.
      ``"line"`` fsyncs every line before going on (slower: one disk flush per answer on
      the thread that handles results); ``"none"`` never fsyncs.
    * ``max_answer_chars``: the longest description kept (default 20 000 characters); a
      longer answer is cut to it and its record flagged ``"truncated"`` (never stored whole).
      Lone surrogates in an answer are replaced by U+FFFD and the record flagged
      ``"sanitised"``, so one answer never stops a job (see :attr:`Description.flags`).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    styles: tuple[Style, ...] = Field(STYLES, description="styles drawn per trajectory")
    style_weights: tuple[float, ...] | None = Field(None, description="weight of each style (None: uniform)")
    temperature: float = Field(0.2, ge=0, description="sampling temperature")
    max_tokens: int = Field(160, ge=1, description="token limit of each answer")
    max_attempts: int = Field(3, ge=1, description="attempts per request in all (the first and the retries)")
    concurrency: int = Field(16, ge=1, description="requests in flight")
    drop_invalid: bool = Field(False, description="leave descriptions the validator rejects out of the result")
    reask_invalid: int = Field(0, ge=0, description="times an invalid description is sent back to the model")
    idle_radius: float = Field(15.0, ge=0, description="radius under which a path is idle")
    durability: Durability = Field("batch", description="fsync mode of the results log")
    max_answer_chars: int = Field(20_000, ge=1, description="longest description kept (longer: cut and flagged)")

    @field_validator("styles")
    @classmethod
    def _unique_styles(cls, styles: tuple[Style, ...]) -> tuple[Style, ...]:
        if not styles:
            raise ValueError(f"styles must name at least one of {list(STYLES)}")
        if len(set(styles)) != len(styles):
            raise ValueError(f"styles must not repeat, got {list(styles)}")
        return styles

    @model_validator(mode="after")
    def _check_weights(self) -> DescribeConfig:
        weights = self.style_weights
        if weights is not None:
            if len(weights) != len(self.styles):
                raise ValueError(f"style_weights needs one weight per style ({len(self.styles)}), got {len(weights)}")
            if any(w < 0 for w in weights) or sum(weights) <= 0:
                raise ValueError(f"style_weights must be >= 0 with a positive sum, got {list(weights)}")
        return self

    def probabilities(self) -> tuple[float, ...]:
        """The normalised style probabilities."""
        weights = self.style_weights or (1.0,) * len(self.styles)
        total = float(sum(weights))
        return tuple(float(w) / total for w in weights)


@dataclass(frozen=True, slots=True)
class Description:
    """One trajectory's description and where it came from.

    ``backend`` / ``model`` name what wrote it, ``prompt_hash`` is the hash of the request
    that produced it, ``seed`` that request's seed, ``attempts`` the completions it took
    (backend retries and re-asks included), ``latency_s`` the wall time of the last one,
    ``usage`` its token counts when known. ``valid`` / ``issues`` are the validator's
    verdict (see :class:`~langqd.llm.Validator`). ``flags`` says what was changed in the
    answer before it was stored: ``"truncated"`` (cut at ``max_answer_chars``),
    ``"sanitised"`` (lone surrogates replaced by U+FFFD), ``"redacted"`` (the API key masked
    by the backend); empty (and absent from the JSON) for an answer stored as received.
    """

    trajectory_index: int
    style: Style
    text: str
    backend: str
    model: str
    prompt_hash: str
    seed: int
    attempts: int = 1
    latency_s: float = 0.0
    usage: Mapping[str, int] | None = None
    valid: bool = True
    issues: tuple[ValidationIssue, ...] = ()
    flags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise InputError(f"style must be one of {list(STYLES)}, got {self.style!r}")
        object.__setattr__(self, "issues", tuple(ValidationIssue.parse(issue) for issue in self.issues))
        object.__setattr__(self, "flags", tuple(str(flag) for flag in self.flags))
        if self.usage is not None:
            object.__setattr__(self, "usage", dict(self.usage))

    def __hash__(self) -> int:
        usage = None if self.usage is None else tuple(sorted(self.usage.items()))
        return hash((self.trajectory_index, self.style, self.text, self.prompt_hash, self.seed, usage, self.issues))

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every field."""
        return {
            "trajectory_index": self.trajectory_index,
            "style": self.style,
            "text": self.text,
            "backend": self.backend,
            "model": self.model,
            "prompt_hash": self.prompt_hash,
            "seed": self.seed,
            "attempts": self.attempts,
            "latency_s": self.latency_s,
            "usage": None if self.usage is None else dict(self.usage),
            "valid": self.valid,
            "issues": list(self.issues),
            **({"flags": list(self.flags)} if self.flags else {}),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Description:
        """The inverse of :meth:`to_json`; a malformed record raises :class:`~langqd.errors.FormatError`."""
        try:
            return cls(
                trajectory_index=int(data["trajectory_index"]),
                style=data["style"],
                text=str(data["text"]),
                backend=str(data["backend"]),
                model=str(data["model"]),
                prompt_hash=str(data["prompt_hash"]),
                seed=int(data["seed"]),
                attempts=int(data.get("attempts", 1)),
                latency_s=float(data.get("latency_s", 0.0)),
                usage=data.get("usage"),
                valid=bool(data.get("valid", True)),
                issues=tuple(data.get("issues", ())),
                flags=tuple(data.get("flags", ())),
            )
        except (KeyError, TypeError, ValueError, InputError) as exc:
            raise FormatError(f"not a description record ({exc!r})") from None


@dataclass(frozen=True, slots=True)
class DescribeFailure:
    """A trajectory whose request failed: the error's class name and message, after ``attempts`` attempts."""

    trajectory_index: int
    style: Style
    error: str
    message: str
    attempts: int
    prompt_hash: str
    seed: int

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every field."""
        return {
            "trajectory_index": self.trajectory_index,
            "style": self.style,
            "error": self.error,
            "message": self.message,
            "attempts": self.attempts,
            "prompt_hash": self.prompt_hash,
            "seed": self.seed,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DescribeFailure:
        """The inverse of :meth:`to_json`."""
        try:
            return cls(
                int(data["trajectory_index"]),
                data["style"],
                str(data["error"]),
                str(data["message"]),
                int(data["attempts"]),
                str(data["prompt_hash"]),
                int(data["seed"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"not a failure record ({exc!r})") from None


@dataclass(frozen=True, slots=True)
class DescribeStats:
    """What one :func:`describe` call did.

    ``n_from_log`` trajectories were already settled in the log; ``n_requests`` requests
    were handed to the backend in this call (``n_cache_hits`` of them answered by the
    cache); ``n_reasked`` re-asks of invalid descriptions; ``n_widened`` truncated
    requests asked again with a larger ``max_tokens``; ``report`` counts validator issues
    and hallucinations over every description of the job (valid or not).
    """

    n_annotations: int
    n_described: int
    n_valid: int
    n_dropped: int
    n_failed: int
    n_from_log: int
    n_requests: int
    n_cache_hits: int
    n_reasked: int
    wall_s: float
    report: HallucinationReport
    n_widened: int = 0


@dataclass(frozen=True, slots=True)
class DescribeResult:
    """The outcome of a describer job: descriptions in trajectory-index order, failures, stats."""

    descriptions: tuple[Description, ...]
    failures: tuple[DescribeFailure, ...]
    stats: DescribeStats
    log_path: Path

    def texts(self) -> dict[int, str]:
        """``{trajectory_index: text}`` of the descriptions."""
        return {d.trajectory_index: d.text for d in self.descriptions}


# -- the job machinery (shared with batch export/import) ----------------------------------------------


@dataclass(frozen=True, slots=True)
class _Plan:
    """One trajectory's fixed parameters: its style and request seed (drawn from the base seed)."""

    index: int
    style: Style
    seed: int
    events: EventProgram
    annotation: Annotation


@dataclass(frozen=True, slots=True)
class _Todo:
    """A request still to send: a trajectory, its round and (for re-asks) the answer to correct.

    ``max_tokens`` overrides the configured token limit (a truncated request asked again).
    """

    plan: _Plan
    round: int
    previous: str = ""
    issues: tuple[ValidationIssue, ...] = ()
    attempts_before: int = 0
    max_tokens: int | None = None


@dataclass(frozen=True, slots=True)
class _Task:
    """A :class:`_Todo` with its request built."""

    todo: _Todo
    request: CompletionRequest

    @property
    def plan(self) -> _Plan:
        return self.todo.plan

    @property
    def round(self) -> int:
        return self.todo.round

    @property
    def attempts_before(self) -> int:
        return self.todo.attempts_before


@dataclass
class _State:
    """What the log says about one trajectory."""

    description: Description | None = None
    round: int = 0
    failure: DescribeFailure | None = None
    failure_round: int = 0
    last_text: str = ""
    last_issues: tuple[ValidationIssue, ...] = ()
    attempts: int = 0


@dataclass
class _Job:
    log: JsonlLog
    base_seed: int
    config: DescribeConfig
    layout: SemanticLayout
    states: dict[int, _State] = field(default_factory=dict)
    validator: Validator | None = None
    mutex: threading.Lock = field(default_factory=threading.Lock)

    def close(self) -> None:
        self.log.close()


def _base_seed(seed: int | np.random.Generator | None) -> int:
    if seed is None or isinstance(seed, np.random.Generator):
        return derive_seed(as_generator(seed))
    as_generator(seed)  # validation
    return int(seed)


def _header(base_seed: int, config: DescribeConfig, layout: SemanticLayout) -> dict[str, Any]:
    return {
        "type": "header",
        "format": DESCRIPTIONS_FORMAT,
        "version": DESCRIPTIONS_VERSION,
        "base_seed": base_seed,
        "styles": list(config.styles),
        "style_weights": list(config.probabilities()),
        "layout": layout.name,
        "prompt_version": PROMPT_VERSION,
    }


def _settle(states: dict[int, _State], outcome: Description | DescribeFailure, round: int) -> None:
    state = states.setdefault(outcome.trajectory_index, _State())
    if isinstance(outcome, Description):
        state.description = outcome
        state.round = round
        state.failure = None
        state.last_text, state.last_issues, state.attempts = outcome.text, outcome.issues, outcome.attempts
    else:
        state.failure = outcome
        state.failure_round = round


def _apply(states: dict[int, _State], record: Mapping[str, Any]) -> None:
    kind = record.get("type")
    if kind == "description":
        _settle(states, Description.from_json(record), int(record.get("round", 0)))
    elif kind == "failure":
        _settle(states, DescribeFailure.from_json(record), int(record.get("round", 0)))
    # other record types (future extensions) are ignored


def _open_job(
    log_path: str | os.PathLike[str],
    config: DescribeConfig,
    seed: int | np.random.Generator | None,
    layout: SemanticLayout,
) -> _Job:
    path = Path(log_path)
    log = JsonlLog(path, fsync=config.durability)
    try:
        records = read_jsonl(path, what="describer log")
        if not records:
            base = _base_seed(seed)
            log.append(_header(base, config, layout))
            return _Job(log, base, config, layout)
        head = records[0]
        if head.get("type") != "header" or head.get("format") != DESCRIPTIONS_FORMAT:
            raise FormatError(f"{path} is not a langqd describer log (first line {head!r}); use another log_path")
        if head.get("version") != DESCRIPTIONS_VERSION:
            raise FormatError(
                f"{path} is a describer log of version {head.get('version')!r}; this langqd writes "
                f"version {DESCRIPTIONS_VERSION}: use another log_path"
            )
        base = int(head["base_seed"])
        if seed is not None and _base_seed(seed) != base:
            raise ConfigError(
                f"{path} belongs to a job with another seed; pass the same seed (or seed=None to resume it), "
                "or use another log_path"
            )
        expected = _header(base, config, layout)
        for key in ("styles", "layout"):
            if head.get(key) != expected[key]:
                raise ConfigError(
                    f"{path} belongs to a job with {key}={head.get(key)!r}, not {expected[key]!r}; "
                    "resume it with the same settings or use another log_path"
                )
        weights = head.get("style_weights", [])
        if len(weights) != len(expected["style_weights"]) or any(
            not math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
            for a, b in zip(weights, expected["style_weights"], strict=False)
        ):
            raise ConfigError(
                f"{path} belongs to a job with style_weights={weights!r}; resume it with the same weights "
                "or use another log_path"
            )
        job = _Job(log, base, config, layout)
        for record in records[1:]:
            _apply(job.states, record)
        return job
    except BaseException:
        log.close()
        raise


def _plans(job: _Job, annotations: Iterable[Annotation]) -> list[_Plan]:
    styles = job.config.styles
    probs = np.asarray(job.config.probabilities())
    cumulative = np.cumsum(probs)
    plans: list[_Plan] = []
    seen: set[int] = set()
    for annotation in annotations:
        if not isinstance(annotation, Annotation):
            raise InputError(f"annotations must be langqd.annotate.Annotation records, got {type(annotation).__name__}")
        index = annotation.trajectory_index
        if index in seen:
            raise InputError(f"two annotations have trajectory_index {index}; indices must be unique in a job")
        seen.add(index)
        if annotation.layout_name != job.layout.name:
            raise ConfigError(
                f"annotation {index} was made in layout {annotation.layout_name!r} but the job describes with "
                f"layout {job.layout.name!r}; pass layout= the annotations' maze"
            )
        rng = np.random.default_rng([job.base_seed, index])
        draw = rng.random()
        style = styles[min(int(np.searchsorted(cumulative, draw, side="right")), len(styles) - 1)]
        request_seed = int(rng.integers(0, _SEED_BOUND))
        events = event_program(annotation, idle_radius=job.config.idle_radius)
        plans.append(_Plan(index, style, request_seed, events, annotation))
    plans.sort(key=lambda p: p.index)
    return plans


def _base_request(job: _Job, plan: _Plan) -> CompletionRequest:
    return build_request(
        plan.annotation,
        plan.events,
        plan.style,
        layout=job.layout,
        seed=plan.seed,
        temperature=job.config.temperature,
        max_tokens=job.config.max_tokens,
    )


_ISSUE_TEXT = {
    "empty": "it is empty",
    "digits": "it contains digits",
    "number_word": "it spells out numbers",
    "coordinates": "it talks about coordinates",
    "data_reference": "it mentions the data (a dictionary, keys, a list or similar) instead of the maze",
    "timestep": "it mentions timesteps",
}


def _feedback(issues: Sequence[ValidationIssue]) -> str:
    parts = []
    for issue in issues:
        if issue.kind == "hallucinated_object":
            parts.append(f"it names the {issue.detail}, which the robot never comes near")
        elif issue.kind == "hallucinated_color":
            parts.append(f"it names the {issue.detail} tile, which the robot never crosses")
        else:
            parts.append(_ISSUE_TEXT.get(issue.kind, issue.kind))
    return (
        "That description breaks the rules: " + "; ".join(parts) + ". Write it again following every rule, "
        "and answer with the description only."
    )


def reask_request(
    base: CompletionRequest, round: int, previous: str, issues: Sequence[ValidationIssue]
) -> CompletionRequest:
    """The ``round``-th re-ask: ``base`` plus the invalid answer and a message listing its problems."""
    messages = (*base.messages, ChatMessage("assistant", previous), ChatMessage("user", _feedback(issues)))
    context = dict(base.context or {})
    context["reask"] = round
    return replace(base, messages=messages, context=context)


def _task(job: _Job, todo: _Todo) -> _Task:
    request = _base_request(job, todo.plan)
    if todo.round > 0:
        request = reask_request(request, todo.round, todo.previous, todo.issues)
    if todo.max_tokens is not None:
        request = replace(request, max_tokens=todo.max_tokens)
    return _Task(todo, request)


def _todo(plan: _Plan, round: int, state: _State | None) -> _Todo:
    if round == 0 or state is None:
        return _Todo(plan, round)
    return _Todo(plan, round, state.last_text, state.last_issues, state.attempts)


def _pending(job: _Job, plans: Sequence[_Plan], *, retry_failed: bool) -> list[_Todo]:
    """What a job still has to send (empty when everything is settled in the log)."""
    tasks = []
    for plan in plans:
        state = job.states.get(plan.index)
        if state is None:
            tasks.append(_todo(plan, 0, None))
        elif state.failure is not None:
            if retry_failed:
                tasks.append(_todo(plan, state.failure_round, state))
        elif state.description is not None:
            desc = state.description
            if desc.style != plan.style or desc.seed != plan.seed:
                raise FormatError(
                    f"{job.log.path}: trajectory {plan.index} was described with style {desc.style!r} and seed "
                    f"{desc.seed}, but this job draws {plan.style!r} and {plan.seed}; the log belongs to another "
                    "job (other annotations?): use another log_path"
                )
            if not desc.valid and state.round < job.config.reask_invalid:
                tasks.append(_todo(plan, state.round + 1, state))
    return tasks


_QUOTES = {'"': '"', "'": "'", "\u201c": "\u201d"}


def _clean(text: str) -> str:
    """The answer without surrounding whitespace or one pair of surrounding quotes."""
    text = text.strip()
    if len(text) >= 2 and _QUOTES.get(text[0]) == text[-1]:
        text = text[1:-1].strip()
    return text


def _stored_text(text: str, limit: int, flags: Sequence[str]) -> tuple[str, tuple[str, ...]]:
    """``text`` fit to store: lone surrogates replaced, cut at ``limit`` characters; the flags, merged."""
    out = list(dict.fromkeys(flags))
    text, sanitised = sanitise_text(text)
    if sanitised and "sanitised" not in out:
        out.append("sanitised")
    if len(text) > limit:
        text = text[:limit]
        if "truncated" not in out:
            out.append("truncated")
    return text, tuple(out)


def _record_completion(job: _Job, task: _Task, backend_name: str, completion: Completion) -> Description:
    assert job.validator is not None
    text, flags = _stored_text(_clean(completion.text), job.config.max_answer_chars, completion.flags)
    verdict = job.validator.validate(text, task.plan.annotation)
    desc = Description(
        trajectory_index=task.plan.index,
        style=task.plan.style,
        text=text,
        backend=backend_name,
        model=completion.model,
        prompt_hash=task.request.hash(),
        seed=task.plan.seed,
        attempts=task.attempts_before + completion.attempts,
        latency_s=completion.latency_s,
        usage=completion.usage,
        valid=verdict.valid,
        issues=verdict.issues,
        flags=flags,
    )
    with job.mutex:
        job.log.append({"type": "description", "round": task.round, **desc.to_json()})
        _settle(job.states, desc, task.round)
    return desc


def _record_failure(job: _Job, task: _Task, error: LLMError, attempts: int, note: str = "") -> DescribeFailure:
    failure = DescribeFailure(
        trajectory_index=task.plan.index,
        style=task.plan.style,
        error=type(error).__name__,
        message=_stored_text(error.message + note, job.config.max_answer_chars, ())[0],
        attempts=attempts,
        prompt_hash=task.request.hash(),
        seed=task.plan.seed,
    )
    with job.mutex:
        job.log.append({"type": "failure", "round": task.round, **failure.to_json()})
        _settle(job.states, failure, task.round)
    return failure


def _result(job: _Job, plans: Sequence[_Plan], stats: dict[str, Any], started: float) -> DescribeResult:
    descriptions: list[Description] = []
    failures: list[DescribeFailure] = []
    dropped = 0
    verdicts = []
    for plan in plans:
        state = job.states.get(plan.index)
        if state is None:
            continue
        if state.failure is not None:
            failures.append(state.failure)
            continue
        desc = state.description
        if desc is None:
            continue
        verdicts.append(result_from_issues(desc.issues))
        if job.config.drop_invalid and not desc.valid:
            dropped += 1
            continue
        descriptions.append(desc)
    summary = DescribeStats(
        n_annotations=len(plans),
        n_described=len(descriptions),
        n_valid=sum(d.valid for d in descriptions),
        n_dropped=dropped,
        n_failed=len(failures),
        n_from_log=int(stats.get("from_log", 0)),
        n_requests=int(stats.get("requests", 0)),
        n_cache_hits=int(stats.get("cache_hits", 0)),
        n_reasked=int(stats.get("reasked", 0)),
        wall_s=time.perf_counter() - started,
        report=summarise(verdicts),
        n_widened=int(stats.get("widened", 0)),
    )
    return DescribeResult(tuple(descriptions), tuple(failures), summary, job.log.path)


def _settled(job: _Job, plans: Sequence[_Plan]) -> int:
    return sum(1 for p in plans if p.index in job.states)


def _response_cache(
    cache: ResponseCache | str | os.PathLike[str] | None, config: DescribeConfig
) -> ResponseCache | None:
    """The response cache of ``cache`` (opened when it is a path); :class:`ConfigError` for anything else."""
    response_cache = ResponseCache(cache, fsync=config.durability) if isinstance(cache, (str, os.PathLike)) else cache
    if response_cache is not None and not isinstance(response_cache, ResponseCache):
        raise ConfigError(f"cache must be a ResponseCache, a path or None, got {type(cache).__name__}")
    return response_cache


def _on_failure(
    job: _Job,
    task: _Task,
    result: LLMError,
    config: DescribeConfig,
    used: dict[tuple[int, int, int], int],
    stats: dict[str, Any],
    later: list[_Todo],
) -> None:
    """A failed request: send it again while the attempt budget lasts (wider when truncated), else log a failure."""
    limit = task.request.max_tokens
    key = (task.plan.index, task.round, limit)
    spent = max(1, result.attempts)
    used[key] = used.get(key, 0) + spent
    attempts = task.attempts_before + result.attempts
    wider = min(2 * limit, MAX_TOKENS_CAP)
    # send again only if another call as long as this one fits in the budget
    fits = used[key] + spent <= config.max_attempts
    if result.retryable and not result.out_of_time and fits:
        later.append(replace(task.todo, attempts_before=attempts))
    elif isinstance(result, LLMTruncated) and task.todo.max_tokens is None and wider > limit:
        stats["widened"] += 1
        later.append(replace(task.todo, attempts_before=attempts, max_tokens=wider))
    else:
        note = ""
        if task.todo.max_tokens is not None:
            note = f" (asked again with max_tokens={limit} after {config.max_tokens})"
        _record_failure(job, task, result, attempts, note)


def _send_round(
    job: _Job,
    todos: Sequence[_Todo],
    runner: LLMBackend,
    name: str,
    config: DescribeConfig,
    used: dict[tuple[int, int, int], int],
    stats: dict[str, Any],
    progress: bool,
) -> list[_Todo]:
    """Send one round of requests, chunk by chunk, and record the answers; return what to send again."""
    later: list[_Todo] = []
    stats["requests"] += len(todos)
    with ProgressBar(total=len(todos), desc="describing", enabled=progress) as bar:
        for start in range(0, len(todos), _CHUNK):  # bounded memory: requests are built per chunk
            chunk = [_task(job, todo) for todo in todos[start : start + _CHUNK]]

            def on_result(k: int, result: Completion | LLMError, chunk: list[_Task] = chunk) -> None:
                task = chunk[k]
                bar.update()
                if isinstance(result, LLMError):
                    _on_failure(job, task, result, config, used, stats, later)
                    return
                desc = _record_completion(job, task, name, result)
                if not desc.valid and task.round < config.reask_invalid:
                    stats["reasked"] += 1
                    later.append(_todo(task.plan, task.round + 1, job.states[task.plan.index]))

            complete_many(
                runner,
                [t.request for t in chunk],
                concurrency=config.concurrency,
                progress=False,
                on_result=on_result,
            )
    return later


def describe(
    annotations: Iterable[Annotation],
    backend: LLMBackend,
    *,
    log_path: str | os.PathLike[str],
    config: DescribeConfig | None = None,
    seed: int | np.random.Generator | None = None,
    layout: SemanticLayout | None = None,
    cache: ResponseCache | str | os.PathLike[str] | None = None,
    retry_failed: bool = False,
    progress: bool = True,
) -> DescribeResult:
    """Describe every annotation with ``backend``; resumable, with the results log at ``log_path``.

    Each trajectory gets a style drawn from ``config.styles`` / ``style_weights`` and a
    request seed, both from a generator seeded by ``(seed, trajectory_index)``, so they do
    not depend on the order, the batch or the resumption. ``seed=None`` resumes an
    existing log with its own seed (a new log then gets a fresh one). Answers are
    validated against their annotation with the names of ``layout`` (default: the paper
    maze); invalid ones are re-asked ``config.reask_invalid`` times, then kept marked
    invalid (or left out of the result with ``config.drop_invalid``). A request failing
    with a transient :class:`~langqd.llm.LLMError` gets ``config.max_attempts`` attempts in
    all; a truncated one is asked again once with twice the ``max_tokens`` (at most
    :data:`MAX_TOKENS_CAP`). What still fails is logged as a failure (``result.failures``);
    a later call with ``retry_failed=True`` asks again for them, each with a fresh budget.

    ``cache`` (a :class:`ResponseCache` or a path) answers requests sent before, by this
    or another job, without calling the backend. Returns the descriptions in
    trajectory-index order, the failures and the :class:`DescribeStats`.
    """
    started = time.perf_counter()
    config = config if config is not None else DescribeConfig()
    if not isinstance(config, DescribeConfig):
        raise ConfigError(f"config must be a DescribeConfig, got {type(config).__name__}")
    layout = layout_or_paper(layout)
    owned_cache = isinstance(cache, (str, os.PathLike))
    response_cache = _response_cache(cache, config)
    runner: LLMBackend = CachedBackend(backend, response_cache) if response_cache is not None else backend
    hits_before = response_cache.hits if response_cache is not None else 0
    job = _open_job(log_path, config, seed, layout)
    try:
        job.validator = Validator(layout)
        plans = _plans(job, annotations)
        stats: dict[str, Any] = {"from_log": _settled(job, plans), "requests": 0, "reasked": 0, "widened": 0}
        todos = _pending(job, plans, retry_failed=retry_failed)
        name = backend.name
        used: dict[tuple[int, int, int], int] = {}  # attempts made per request (trajectory, round, max_tokens)
        while todos:
            later = _send_round(job, todos, runner, name, config, used, stats, progress)
            todos = sorted(later, key=lambda t: (t.plan.index, t.round))
        if response_cache is not None:
            stats["cache_hits"] = response_cache.hits - hits_before
        return _result(job, plans, stats, started)
    finally:
        job.close()
        if owned_cache and response_cache is not None:
            response_cache.close()


def read_descriptions(log_path: str | os.PathLike[str], *, drop_invalid: bool = False) -> list[Description]:
    """The final description of every trajectory in a results log, in trajectory-index order.

    Failed trajectories are absent; ``drop_invalid`` also leaves out descriptions the
    validator rejected. The log is only read (a running job may keep writing it).
    """
    records = read_jsonl(log_path, what="describer log")
    if not records or records[0].get("format") != DESCRIPTIONS_FORMAT:
        raise FormatError(f"{log_path} is not a langqd describer log")
    states: dict[int, _State] = {}
    for record in records[1:]:
        _apply(states, record)
    out = [s.description for _, s in sorted(states.items()) if s.description is not None and s.failure is None]
    return [d for d in out if d is not None and (d.valid or not drop_invalid)]
