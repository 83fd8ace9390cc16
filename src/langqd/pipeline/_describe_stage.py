"""Stage ``describe``: one natural-language description per annotated trajectory (SPEC section 5)."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field

from langqd.errors import IncompleteStageError
from langqd.llm import DescribeConfig, RetryPolicy, describe
from langqd.llm._grammar import Wording
from langqd.llm.describer import DescribeResult
from langqd.pipeline._annotate_stage import read_annotations
from langqd.pipeline._backend import close_backend, make_backend, probe_backend
from langqd.pipeline._manifest import require_stage
from langqd.pipeline._stage_config import BackendSettings, BackendStage, StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._world import run_world

__all__ = ["DescribeStageConfig", "run_describe"]


class DescribeStageConfig(BackendStage, StageConfig, DescribeConfig):
    """Settings of the ``describe`` stage: the job (flat keys of ``[describe]``) and the backend.

    ``backend`` (:class:`BackendSettings`, the sub-table ``[describe.backend]``) names the LLM:
    ``backend.kind`` is a built-in name or a plugin (``"package.module:Factory"``, or an
    entry point of the group ``langqd.backends``) built with ``backend.backend_options``; see
    ``docs/extending/llm_backend.md`` for the requests a describer sends. The backend's keys
    written flat in ``[describe]`` (before 0.1) are still read, with a :class:`DeprecationWarning`.

    The job fields are those of :class:`~langqd.llm.DescribeConfig`, declared there once and
    inherited: ``styles`` and ``style_weights`` (one style drawn per trajectory; None: uniform),
    ``temperature`` (0.2), ``max_tokens``, ``max_attempts``, ``concurrency``, ``drop_invalid``,
    ``reask_invalid``, ``idle_radius`` and ``durability``. ``wording`` picks the offline
    grammar's phrasing split (``"train"``, ``"test"`` or ``"all"``). The presets are the
    defaults (the offline backend).

    Retries: ``max_attempts`` (3, as openai-python) is the number of attempts per request in
    all. A server backend makes them itself, waiting ``retry_delay_s`` before the first retry
    and twice as long before each next one (at most 30 s, at least the server's
    ``Retry-After``), and never starts a wait that would end more than
    ``retry_max_elapsed_s`` after the request's first attempt.
    """

    stage: ClassVar[str] = "describe"

    backend: BackendSettings = Field(
        default_factory=BackendSettings, description="the LLM backend: the table [describe.backend]"
    )
    retry_delay_s: float = Field(
        0.5, ge=0, allow_inf_nan=False, description="wait before the first retry (doubles each retry, <= 30 s)"
    )
    retry_max_elapsed_s: float = Field(
        120.0, gt=0, allow_inf_nan=False, description="no retry wait ends later than this after the first attempt"
    )
    wording: Wording = Field("train", description="offline grammar phrasing split")

    def job(self) -> DescribeConfig:
        """The :class:`~langqd.llm.DescribeConfig` of the job (its fields, without the stage's own)."""
        return DescribeConfig(**{name: getattr(self, name) for name in DescribeConfig.model_fields})

    def retry_policy(self, seed: int = 0) -> RetryPolicy:
        """The :class:`~langqd.llm.RetryPolicy` of a server backend: the whole ``max_attempts`` budget.

        The backend then spends every attempt itself (with back-off), and the describer, which
        counts attempts across both layers, never sends a request more than ``max_attempts``
        times in all. ``seed`` makes the jittered waits repeatable.
        """
        return RetryPolicy(
            max_attempts=self.max_attempts,
            max_elapsed_s=self.retry_max_elapsed_s,
            base_delay_s=self.retry_delay_s,
            max_delay_s=max(30.0, self.retry_delay_s),
            seed=seed,
        )


def run_describe(
    config: DescribeStageConfig,
    annotations: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Describe every annotation of the ``annotate`` stage directory into ``out``; return ``out``.

    Writes ``descriptions.jsonl`` (the describer's append-only results log, see
    :func:`langqd.llm.describe`) and ``manifest.json``. A server backend is probed first:
    an unreachable server or a missing key fails with a :class:`ConfigError` before anything is
    written. With ``resume`` an interrupted job sends only the requests not yet in the log,
    and every trajectory without a description (failures of an earlier run included) is asked
    again with a fresh attempt budget; a complete stage is left as it is (nothing is sent).

    When the job ends with trajectories undescribed (their requests failed after every
    retry), the manifest gets status ``"incomplete"`` (its summary has ``undescribed`` and
    ``errors``: error class name -> count) and :class:`~langqd.errors.IncompleteStageError`
    is raised: the ``langqd describe`` command prints it and exits with status 1, and the
    ``train`` stage refuses the directory unless ``allow_incomplete = true``.
    """
    source = Path(annotations)
    require_stage(source, "annotate", what="the annotations input")
    stage = StageRun.prepare(
        "describe",
        config,
        out=out,
        seed=seed,
        resume=resume,
        inputs={"annotations": StageInput(source, ("annotations.jsonl",))},
    )
    if stage.done:
        return stage.out
    backend = make_backend(
        config.backend, seed=seed, wording=config.wording, table="describe", retry=config.retry_policy(seed)
    )
    if config.backend.probe:
        probe_backend(config.backend, table="describe", backend=backend)
    items = read_annotations(source)
    layout = run_world(source).layout  # the layout the repertoire recorded: its objects and tiles
    stage.start()
    try:
        result = describe(
            items,
            backend,
            log_path=stage.out / "descriptions.jsonl",
            config=config.job(),
            seed=seed,
            layout=layout,
            progress=progress,
            retry_failed=True,  # a resumed stage asks again for every trajectory without a description
        )
    finally:
        close_backend(backend)
    summary = _describe_summary(result, backend.name, layout.name)
    _finish(stage, result, summary)
    return stage.out


#: The longest example text (characters) the describe manifest keeps; longer ones end in "...".
MANIFEST_EXAMPLE_CHARS = 500


def _example(text: str) -> str:
    """A description as the manifest shows it: at most :data:`MANIFEST_EXAMPLE_CHARS` characters."""
    return text if len(text) <= MANIFEST_EXAMPLE_CHARS else text[: MANIFEST_EXAMPLE_CHARS - 3] + "..."


def _describe_summary(result: DescribeResult, backend: str, layout: str) -> dict[str, Any]:
    """The describe stage's manifest summary: counts, styles, rates, examples, undescribed and errors."""
    styles: dict[str, int] = {}
    for d in result.descriptions:
        styles[d.style] = styles.get(d.style, 0) + 1
    report = result.stats.report
    summary: dict[str, Any] = {
        "backend": backend,
        "layout": layout,
        "descriptions": len(result.descriptions),
        "valid": result.stats.n_valid,
        "failed": result.stats.n_failed,
        "requests": result.stats.n_requests,
        "styles": dict(sorted(styles.items())),
        "hallucination_rate": report.hallucination_rate,
        "invalid_rate": report.invalid_rate,
        "examples": [
            {"trajectory_index": d.trajectory_index, "style": d.style, "text": _example(d.text)}
            for d in result.descriptions[:: max(1, len(result.descriptions) // 6)][:6]
        ],
    }
    stats = result.stats
    undescribed = stats.n_annotations - stats.n_described - stats.n_dropped
    errors = dict(sorted(Counter(f.error for f in result.failures).items()))
    summary["undescribed"] = undescribed
    summary["errors"] = errors
    return summary


def _finish(stage: StageRun, result: DescribeResult, summary: dict[str, Any]) -> None:
    """Write the complete manifest, or the incomplete one and raise :class:`IncompleteStageError`."""
    stats = result.stats
    undescribed, errors = summary["undescribed"], summary["errors"]
    outputs = {"descriptions": "descriptions.jsonl"}
    if undescribed == 0:
        stage.complete(outputs, summary)
        return
    kinds = ", ".join(f"{name}: {count}" for name, count in errors.items()) or "no error logged"
    reason = f"{undescribed} of {stats.n_annotations} trajectories have no description ({kinds})"
    stage.incomplete(outputs, summary, reason)
    raise IncompleteStageError(
        f'describe: {reason}; each failure is a "failure" line of {stage.out / "descriptions.jsonl"}; '
        "run the same command with --resume to ask again for them (or set [train] allow_incomplete = true "
        "to train on the described ones)",
        stage="describe",
        directory=stage.out,
        missing=undescribed,
        total=stats.n_annotations,
        errors=errors,
    )
