"""Stage ``report``: one Markdown + JSON report (and PNG figures) over one or several evaluations."""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field

from langqd._core._io import atomic_write_json, atomic_write_text
from langqd.errors import ConfigError
from langqd.evaluate import agreement, build_report, write_report
from langqd.evaluate.human import read_scores
from langqd.evaluate.selection import AgreementReport
from langqd.pipeline._deploy_stage import deployment_meta, load_deployment
from langqd.pipeline._evaluate_stage import read_judgements
from langqd.pipeline._manifest import find_upstream, require_stage
from langqd.pipeline._report_figures import draw_figures, upstream_manifest
from langqd.pipeline._report_markdown import report_markdown
from langqd.pipeline._score_stage import scored_deployment
from langqd.pipeline._stage_config import StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._world import RunWorld, same_world

__all__ = ["PIPELINE_REPORT_FORMAT", "ReportStageConfig", "run_report"]

logger = logging.getLogger(__name__)

#: ``format`` field of the report stage's ``report.json``.
PIPELINE_REPORT_FORMAT = "langqd.pipeline-report"
_VERSION = 1
NO_MATPLOTLIB = "figures skipped: matplotlib is not installed (pip install 'langqd[plot]')"


class ReportStageConfig(StageConfig):
    """Settings of the ``report`` stage.

    * ``title``: the report's heading;
    * ``figures``: draw PNG figures (needs matplotlib, the ``plot`` extra; skipped with a note
      in the report when it is missing);
    * ``gallery``: trajectories drawn in each policy's gallery figure (0: none);
    * ``worst``: worst cases listed in each policy's report;
    * ``agreement_boot``: bootstrap resamples of the judge-versus-human agreement intervals
      (with human scores; 0: no intervals).
    """

    stage: ClassVar[str] = "report"

    title: str = Field("langqd report", min_length=1, description="the report's heading")
    figures: bool = Field(True, description="draw PNG figures (needs matplotlib)")
    gallery: int = Field(6, ge=0, description="trajectories in each gallery figure (0: none)")
    worst: int = Field(5, ge=0, description="worst cases listed per policy")
    agreement_boot: int = Field(1000, ge=0, description="bootstrap resamples of the human agreement intervals")


def _has_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def _labels(dirs: Sequence[Path]) -> list[str]:
    labels: list[str] = []
    for d in dirs:
        base = str(deployment_meta(find_upstream(d, "deploy")).get("policy", "policy"))
        if base == "transformer":  # the policy of the train stage: name it by its model
            train = upstream_manifest(d, "train")
            base = str(train.summary.get("model", "transformer")) if train is not None else base
        label, k = base, 2
        while label in labels:
            label, k = f"{base}-{k}", k + 1
        labels.append(label)
    return labels


class _HumanAgreement:
    """Every judge of the scored evaluation against the human scores (mean rating / 10 per case)."""

    def __init__(self, label: str, n_items: int, n_raters: int, reports: dict[str, AgreementReport]) -> None:
        self.label = label
        self.n_items = n_items
        self.n_raters = n_raters
        self.reports = reports

    def to_json(self, scores_file: str) -> dict[str, Any]:
        """The ``agreement.json`` content: who was compared, and each judge's metrics with intervals."""
        return {
            "policy": self.label,
            "human_scores": scores_file,
            "scored_cases": self.n_items,
            "raters": self.n_raters,
            "judges": {name: report.to_json() for name, report in self.reports.items()},
        }


class _HumanInput:
    """The human scores matched to the evaluation of the deployment they rate (checked, nothing written)."""

    def __init__(self, directory: Path, label: str, n_raters: int, scores: list[float | None]) -> None:
        self.directory = directory
        self.label = label
        self.n_raters = n_raters
        self.scores = scores


def _human_input(scores_file: Path, evaluations: Sequence[Path], labels: Sequence[str]) -> _HumanInput:
    """Match the human scores to the evaluation of the scored deployment; ConfigError (before any output) if none.

    Refused: scores of a deployment that none of ``evaluations`` comes from, or scores of none
    of that deployment's cases. Returns each case's human score (mean rating / 10, None if unscored).
    """
    scored = scored_deployment(scores_file).resolve()
    matches = [
        (directory, label, find_upstream(directory, "deploy"))
        for directory, label in zip(evaluations, labels, strict=True)
    ]
    matches = [m for m in matches if m[2].resolve() == scored]
    if not matches:
        raise ConfigError(
            f"the human scores in {scores_file} rate the deployment {scored}, which none of the evaluations "
            "given comes from; pass --evaluation of that deployment too"
        )
    directory, label, deploy_dir = matches[0]
    human = read_scores(scores_file)
    means = human.mean_normalised()
    case_ids = [c.case_id for c in load_deployment(deploy_dir).cases]
    human_scores = [means.get(case_id) for case_id in case_ids]
    if not any(v is not None for v in human_scores):
        raise ConfigError(f"{scores_file} holds no score of the cases of {deploy_dir}; score some first")
    return _HumanInput(directory, label, len(human.raters), human_scores)


def _human_agreement(config: ReportStageConfig, human: _HumanInput, seed: int) -> _HumanAgreement:
    """Compare every judge of the evaluation of the scored deployment with the (already matched) human scores."""
    reports = {
        judge: agreement(judgements, human.scores, n_boot=config.agreement_boot, seed=seed)
        for judge, judgements in read_judgements(human.directory).items()
    }
    n_items = sum(v is not None for v in human.scores)
    return _HumanAgreement(human.label, n_items, human.n_raters, reports)


def run_report(
    config: ReportStageConfig,
    evaluations: Sequence[str | os.PathLike[str]],
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
    human_scores: str | os.PathLike[str] | None = None,
) -> Path:
    """Write the report of one or several ``evaluate`` stage directories into ``out``; return ``out``.

    For every evaluation (labelled by its deployed policy: ``transformer``, ``retrieval``,
    ...) the sub-directory ``<label>/`` gets :func:`~langqd.evaluate.write_report`'s
    ``report.json``, ``report.md`` and histograms. The top level gets ``report.md`` and
    ``report.json`` (format :data:`PIPELINE_REPORT_FORMAT`: the pipeline's stages, one row per
    policy) and ``figures/`` (repertoire BDs, archive fill, sample trajectories, training
    curve, a gallery per policy). Without matplotlib the figures are skipped and the report
    says so. ``seed`` picks the sample trajectories (and seeds the agreement bootstrap).

    ``human_scores`` is the ``scores.jsonl`` of a ``langqd score`` directory (see
    :func:`~langqd.pipeline.open_scoring`; recorded in the manifest's inputs as
    ``human_scores``): every judge of the evaluation of the scored deployment is compared with
    the human scores (the mean rating / 10 of each case), giving ``agreement.json``, a table of
    MSE, MAE, Kendall tau-b, Pearson r and Spearman rho with bootstrap intervals in the report,
    and ``figures/agreement.png``. Scores of another deployment (or of none of its cases) raise
    :class:`ConfigError` before anything is written, so ``out`` is left as it was.
    Text from the data (descriptions, prompts, labels, judge names) is escaped in ``report.md``.
    """
    dirs, world = _checked_evaluations(evaluations)
    scores_file = None if human_scores is None else Path(human_scores)
    inputs = _report_inputs(dirs, scores_file)
    stage = StageRun.prepare("report", config, out=out, seed=seed, resume=resume, inputs=inputs)
    if stage.done:
        return stage.out
    labels = _labels(dirs)
    # every check before the first output: a refusal leaves --out as it was (not "running")
    matched = None if scores_file is None else _human_input(scores_file, dirs, labels)
    stage.start()
    folder = stage.out
    draw, notes = _drawing(config)
    policies = [_policy_report(directory, label, folder, draw) for directory, label in zip(dirs, labels, strict=True)]
    human = None if matched is None else _human_agreement(config, matched, seed)
    scores_rel = "" if scores_file is None else os.path.relpath(scores_file.resolve(), folder.resolve())
    if human is not None:
        atomic_write_json(folder / "agreement.json", human.to_json(scores_rel))
    figures = draw_figures(config, folder, dirs, labels, seed, human) if draw else []
    data = {
        "format": PIPELINE_REPORT_FORMAT,
        "version": _VERSION,
        "title": config.title,
        "layout": {"name": world.layout.name, "objects": [o.name for o in world.layout.objects]},
        "pipeline": _pipeline_summaries(dirs[0]),
        "policies": policies,
        "figures": [f"figures/{f}" for f in figures],
        "notes": notes,
        "human_agreement": None if human is None else human.to_json(scores_rel),
    }
    atomic_write_json(folder / "report.json", data)
    atomic_write_text(folder / "report.md", report_markdown(config, data))
    stage.complete(*_report_manifest(policies, figures, notes, human))
    return folder


def _drawing(config: ReportStageConfig) -> tuple[bool, list[str]]:
    """Whether to draw the figures, and the report's notes (a warning, logged too, when matplotlib is missing)."""
    draw = config.figures and _has_matplotlib()
    notes = [] if draw or not config.figures else [NO_MATPLOTLIB]
    if notes:
        logger.warning(NO_MATPLOTLIB)
    return draw, notes


def _checked_evaluations(evaluations: Sequence[str | os.PathLike[str]]) -> tuple[list[Path], RunWorld]:
    """The evaluate stage directories and their one maze; :class:`ConfigError` (nothing written) if not."""
    dirs = [Path(d) for d in evaluations]
    if not dirs:
        raise ConfigError("the report needs at least one evaluate stage directory")
    for d in dirs:
        require_stage(d, "evaluate", what="the evaluation input")
    world = same_world(dirs, what="the evaluations")  # one maze, or a clear refusal before anything is written
    return dirs, world


def _pipeline_summaries(evaluation: Path) -> dict[str, Any]:
    """The summaries of the upstream stages (repertoire, annotate, describe, train) that an evaluation has."""
    return {
        stage_name: manifest.summary
        for stage_name in ("repertoire", "annotate", "describe", "train")
        if (manifest := upstream_manifest(evaluation, stage_name)) is not None
    }


def _report_inputs(dirs: Sequence[Path], scores_file: Path | None) -> dict[str, StageInput]:
    """The report stage's manifest inputs: every evaluation, and the human scores file if any."""
    inputs = {
        f"evaluation-{i}" if i else "evaluation": StageInput(d, ("judgements.jsonl", "report.json"))
        for i, d in enumerate(dirs)
    }
    if scores_file is not None:
        scored_deployment(scores_file)  # a scores file of a `langqd score` directory, before any work
        inputs["human_scores"] = StageInput(scores_file.parent, (scores_file.name,))
    return inputs


def _policy_report(directory: Path, label: str, folder: Path, draw: bool) -> dict[str, Any]:
    """Write one evaluation's report into ``folder/label``; return its row of ``report.json``."""
    deploy_dir = find_upstream(directory, "deploy")
    report = build_report(load_deployment(deploy_dir), read_judgements(directory))
    write_report(report, folder / label, figures=draw)
    return {
        "label": label,
        "policy": deployment_meta(deploy_dir).get("policy"),
        "evaluation": os.path.relpath(directory.resolve(), folder.resolve()),
        "cases": report.bd.n_cases,
        "rollouts": report.bd.n_rollouts,
        "bd": report.bd.to_json_dict(),
        "judges": {
            j.judge: {
                "n": j.n,
                "median": None if math.isnan(j.median) else j.median,
                "mean": None if math.isnan(j.mean) else j.mean,
                "unparsed": j.n_unparsed,
            }
            for j in report.judges
        },
        "report": f"{label}/report.md",
    }


def _report_manifest(
    policies: Sequence[dict[str, Any]], figures: Sequence[str], notes: Sequence[str], human: _HumanAgreement | None
) -> tuple[dict[str, str], dict[str, Any]]:
    """The report stage's manifest outputs and summary."""
    summary: dict[str, Any] = {
        "policies": [p["label"] for p in policies],
        "median_best_bd_error": {p["label"]: p["bd"]["median_best"] for p in policies},
        "figures": len(figures),
        "notes": notes,
    }
    outputs = {"report": "report.json", "markdown": "report.md", "figures": "figures"}
    if human is not None:
        summary["human_scored_cases"] = human.n_items
        summary["kendall_tau_b"] = {j: r.kendall_tau_b.value for j, r in human.reports.items()}
        outputs["agreement"] = "agreement.json"
    return outputs, summary
