"""An optional pass where a real LLM rewrites grammar sentences in freer language, checked before use.

:func:`paraphrase` sends each description to ``backend`` with a prompt asking for a
freer rewording that keeps every place in order. A candidate is **accepted** only if the
:class:`~langqd.llm.Validator` passes it against the trajectory's annotation and the
objects and tiles it mentions appear in the same order as in the original (same
sequence, consecutive repeats collapsed, the ``<DESCRIPTOR>`` placeholder kept); otherwise
the original is kept. Every decision is appended to a JSON Lines log (resumable like the
describer's) as a :class:`ParaphraseRecord`.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from langqd._core._jsonl import Durability, JsonlLog, read_jsonl
from langqd.annotate import Annotation
from langqd.envs import SemanticLayout, layout_or_paper
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm._concurrency import complete_many
from langqd.llm._describe_job import _base_seed, _clean
from langqd.llm._describe_records import Description
from langqd.llm._grammar import DESCRIPTOR
from langqd.llm._protocols import LLMBackend
from langqd.llm._records import ChatMessage, Completion, CompletionRequest
from langqd.llm.errors import LLMError
from langqd.llm.validation import Mention, Validator

__all__ = [
    "PARAPHRASE_SYSTEM",
    "ParaphraseRecord",
    "ParaphraseResult",
    "paraphrase",
    "paraphrase_request",
    "same_order",
]

PARAPHRASES_FORMAT = "langqd-paraphrases"
PARAPHRASES_VERSION = 1

_STYLE_WORDS = {
    "request": "a request from a user asking for a robot policy (keep it a request)",
    "instruction": "an instruction to the robot in the imperative (keep it an instruction)",
    "narrative": "a third-person narrative of what the robot does (keep it a narrative)",
}

#: The system message of paraphrase requests (``{style}`` is filled per description).
PARAPHRASE_SYSTEM = """\
You rewrite short descriptions of a robot's path through a maze so that they sound like a person wrote them.
The text is {style}. Use your own words and sentence structure, but:
- keep every object and floor colour it names, in the same order, and add no other object or colour;
- keep directions such as "north of" or "next to" attached to the same places;
- keep the placeholder <DESCRIPTOR> exactly as written if it appears;
- never write numbers, digits, coordinates or timesteps;
- answer with the rewritten text only, in one or two sentences."""


@dataclass(frozen=True, slots=True)
class ParaphraseRecord:
    """The decision about one description.

    ``candidate`` is the model's rewording (``None`` when the request failed), ``accepted``
    whether it replaced the original, and ``reasons`` why not (validator issues,
    ``"order_changed"``, ``"descriptor_lost"``, ``"unchanged"`` or ``"error:<class>"``).
    """

    trajectory_index: int
    original: str
    candidate: str | None
    accepted: bool
    reasons: tuple[str, ...]
    backend: str
    model: str
    prompt_hash: str

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dictionary of every field."""
        return {
            "trajectory_index": self.trajectory_index,
            "original": self.original,
            "candidate": self.candidate,
            "accepted": self.accepted,
            "reasons": list(self.reasons),
            "backend": self.backend,
            "model": self.model,
            "prompt_hash": self.prompt_hash,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ParaphraseRecord:
        """The inverse of :meth:`to_json`."""
        try:
            candidate = data["candidate"]
            return cls(
                int(data["trajectory_index"]),
                str(data["original"]),
                None if candidate is None else str(candidate),
                bool(data["accepted"]),
                tuple(str(r) for r in data["reasons"]),
                str(data["backend"]),
                str(data["model"]),
                str(data["prompt_hash"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"not a paraphrase record ({exc!r})") from None


@dataclass(frozen=True, slots=True)
class ParaphraseResult:
    """Descriptions after the pass (in the input order; accepted rewordings replace their text) and the records."""

    descriptions: tuple[Description, ...]
    records: tuple[ParaphraseRecord, ...]
    wall_s: float

    @property
    def acceptance_rate(self) -> float:
        """Fraction of records whose candidate was accepted (0.0 without records)."""
        return sum(r.accepted for r in self.records) / len(self.records) if self.records else 0.0


def _places(mentions: Sequence[Mention]) -> list[Mention]:
    out: list[Mention] = []
    for mention in mentions:
        if out and out[-1].matches(mention):
            continue
        out.append(mention)
    return out


def same_order(original: str, candidate: str, validator: Validator) -> bool:
    """Whether ``candidate`` names the same places as ``original`` in the same order (repeats collapsed)."""
    a = _places(validator.mentions(original))
    b = _places(validator.mentions(candidate))
    return len(a) == len(b) and all(x.matches(y) for x, y in zip(a, b, strict=True))


def paraphrase_request(
    description: Description, *, seed: int | None = None, temperature: float = 0.7, max_tokens: int = 160
) -> CompletionRequest:
    """The request asking for a freer rewording of ``description`` (``context`` names the task for offline backends)."""
    system = PARAPHRASE_SYSTEM.format(style=_STYLE_WORDS[description.style])
    return CompletionRequest(
        (ChatMessage("system", system), ChatMessage("user", description.text)),
        temperature=temperature,
        max_tokens=max_tokens,
        seed=seed,
        context={"task": "paraphrase", "style": description.style, "text": description.text},
    )


def _judge(
    original: Description, candidate: str, annotation: Annotation, validator: Validator
) -> tuple[bool, tuple[str, ...]]:
    reasons: list[str] = list(validator.validate(candidate, annotation).issues)
    if candidate.strip() == original.text.strip():
        reasons.append("unchanged")
    if (DESCRIPTOR in original.text) != (DESCRIPTOR in candidate):
        reasons.append("descriptor_lost" if DESCRIPTOR in original.text else "descriptor_added")
    if not same_order(original.text, candidate, validator):
        reasons.append("order_changed")
    return not reasons, tuple(reasons)


def _check_items(items: Sequence[Description], by_index: Mapping[int, Annotation]) -> None:
    """:class:`InputError` unless every item is a :class:`Description` with an annotation."""
    for d in items:
        if not isinstance(d, Description):
            raise InputError(f"descriptions must be langqd.llm.Description records, got {type(d).__name__}")
        if d.trajectory_index not in by_index:
            raise InputError(f"no annotation for trajectory {d.trajectory_index}; pass the annotations it describes")


def _read_decided(path: Path, log: JsonlLog) -> dict[tuple[int, str], ParaphraseRecord]:
    """The decisions already in the log at ``path`` (writing its header when it is new)."""
    records = read_jsonl(path, what="paraphrase log")
    if not records:
        log.append({"type": "header", "format": PARAPHRASES_FORMAT, "version": PARAPHRASES_VERSION})
    elif records[0].get("format") != PARAPHRASES_FORMAT:
        raise ConfigError(f"{path} is not a langqd paraphrase log; use another log_path")
    decided: dict[tuple[int, str], ParaphraseRecord] = {}
    for record in records[1:]:
        if record.get("type") == "paraphrase":
            rec = ParaphraseRecord.from_json(record)
            decided[(rec.trajectory_index, rec.original)] = rec
    return decided


def _decide(
    original: Description,
    request: CompletionRequest,
    result: Completion | LLMError,
    name: str,
    annotation: Annotation,
    validator: Validator,
) -> ParaphraseRecord:
    """The decision on one answer: a failed request, or a candidate accepted or refused by :func:`_judge`."""
    if isinstance(result, LLMError):
        return ParaphraseRecord(
            original.trajectory_index,
            original.text,
            None,
            False,
            (f"error:{type(result).__name__}",),
            name,
            "",
            request.hash(),
        )
    candidate = _clean(result.text)
    ok, reasons = _judge(original, candidate, annotation, validator)
    return ParaphraseRecord(
        original.trajectory_index,
        original.text,
        candidate,
        ok,
        reasons,
        name,
        result.model,
        request.hash(),
    )


def _apply(
    items: Sequence[Description], decided: Mapping[tuple[int, str], ParaphraseRecord]
) -> tuple[list[Description], list[ParaphraseRecord]]:
    """Each item with its accepted rewording (or as it was), and the decision used for it."""
    out: list[Description] = []
    used: list[ParaphraseRecord] = []
    for d in items:
        rec = decided[(d.trajectory_index, d.text)]
        used.append(rec)
        if rec.accepted and rec.candidate is not None:
            out.append(
                replace(
                    d,
                    text=rec.candidate,
                    backend=rec.backend,
                    model=rec.model,
                    prompt_hash=rec.prompt_hash,
                    valid=True,
                    issues=(),
                )
            )
        else:
            out.append(d)
    return out, used


def paraphrase(
    descriptions: Iterable[Description],
    annotations: Iterable[Annotation],
    backend: LLMBackend,
    *,
    log_path: str | os.PathLike[str],
    layout: SemanticLayout | None = None,
    seed: int | np.random.Generator | None = 0,
    temperature: float = 0.7,
    concurrency: int = 16,
    durability: Durability = "batch",
    progress: bool = True,
) -> ParaphraseResult:
    """Reword ``descriptions`` with ``backend``, keeping a rewording only when it passes the checks.

    ``annotations`` supply each trajectory's annotation (by ``trajectory_index``) for the
    validator, with the names of ``layout`` (default: the paper maze). Requests get the seed
    ``(seed, trajectory_index)``-derived, so a rerun asks the same. The log at ``log_path``
    records every decision (fsynced per ``durability``, see :class:`~langqd.llm.DescribeConfig`);
    a rerun skips descriptions it already decided (same original text) and retries those whose
    request failed. Returns the descriptions in input order.
    """
    started = time.perf_counter()
    layout = layout_or_paper(layout)
    validator = Validator(layout)
    by_index = {a.trajectory_index: a for a in annotations}
    items = list(descriptions)
    _check_items(items, by_index)
    base = _base_seed(seed)
    path = Path(log_path)
    log = JsonlLog(path, fsync=durability)
    try:
        decided = _read_decided(path, log)
        todo = [d for d in items if (d.trajectory_index, d.text) not in decided or _errored(decided, d)]
        requests = [
            paraphrase_request(
                d,
                seed=int(np.random.default_rng([base, d.trajectory_index]).integers(0, 2**31 - 1)),
                temperature=temperature,
            )
            for d in todo
        ]
        mutex = threading.Lock()
        name = backend.name

        def on_result(k: int, result: Completion | LLMError) -> None:
            original = todo[k]
            rec = _decide(original, requests[k], result, name, by_index[original.trajectory_index], validator)
            with mutex:
                log.append({"type": "paraphrase", **rec.to_json()})
                decided[(rec.trajectory_index, rec.original)] = rec

        complete_many(
            backend, requests, concurrency=concurrency, progress=progress, on_result=on_result, desc="paraphrasing"
        )
    finally:
        log.close()
    out, used = _apply(items, decided)
    return ParaphraseResult(tuple(out), tuple(used), time.perf_counter() - started)


def _errored(decided: Mapping[tuple[int, str], ParaphraseRecord], d: Description) -> bool:
    rec = decided[(d.trajectory_index, d.text)]
    return rec.candidate is None
