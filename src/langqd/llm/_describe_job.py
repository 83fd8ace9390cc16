"""The describer job machinery shared with batch export/import: the log, the plans, the requests, the records."""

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

from langqd._core._jsonl import JsonlLog, read_jsonl
from langqd._core._rng import as_generator, derive_seed
from langqd.annotate import Annotation, EventProgram, event_program
from langqd.envs import SemanticLayout
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm._describe_records import DescribeConfig, DescribeFailure, DescribeResult, DescribeStats, Description
from langqd.llm._records import ChatMessage, Completion, CompletionRequest
from langqd.llm._redact import sanitise_text
from langqd.llm._vocabulary import Style
from langqd.llm.errors import LLMError
from langqd.llm.prompts import PROMPT_VERSION, build_request
from langqd.llm.validation import ValidationIssue, Validator
from langqd.llm.validation import _result_from_issues as result_from_issues
from langqd.llm.validation import _summarise as summarise

__all__ = ["DESCRIPTIONS_FORMAT", "DESCRIPTIONS_VERSION", "reask_request"]

#: ``format`` of the header line of a describer results log.
DESCRIPTIONS_FORMAT = "langqd-descriptions"
DESCRIPTIONS_VERSION = 1
_SEED_BOUND = 2**31 - 1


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
