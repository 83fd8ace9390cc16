"""The records of a describer job: its settings, each description or failure, its statistics and result."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from langqd._core._jsonl import Durability
from langqd.errors import FormatError, InputError
from langqd.llm._vocabulary import STYLES, Style
from langqd.llm.validation import HallucinationReport, ValidationIssue

__all__ = ["MAX_TOKENS_CAP", "DescribeConfig", "DescribeFailure", "DescribeResult", "DescribeStats", "Description"]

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
