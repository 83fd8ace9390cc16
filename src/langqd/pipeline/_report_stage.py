"""Stage ``report``: one Markdown + JSON report (and PNG figures) over one or several evaluations."""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from langqd._core._io import atomic_write_json, atomic_write_text
from langqd._core._jsonl import read_jsonl
from langqd.errors import ConfigError
from langqd.evaluate import agreement, build_report, write_report
from langqd.evaluate._cases import readable_prompt
from langqd.evaluate._report import (
    PAPER_MAZE,
    is_paper_maze,
    markdown_link_target,
    markdown_text,
)
from langqd.evaluate.human import read_scores
from langqd.evaluate.selection import AgreementReport
from langqd.pipeline._annotate_stage import load_repertoire
from langqd.pipeline._deploy_stage import deployment_meta, load_deployment
from langqd.pipeline._evaluate_stage import read_judgements
from langqd.pipeline._manifest import Manifest, StageInput, StageRun, find_upstream, read_manifest, require_stage
from langqd.pipeline._score_stage import scored_deployment
from langqd.pipeline._stage_config import StageConfig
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


def _png(fig: Any, path: Path) -> str:
    from langqd.evaluate.plots import save_png

    return save_png(fig, path, dpi=110).name


def _upstream(directory: Path, stage: str) -> Manifest | None:
    try:
        return read_manifest(find_upstream(directory, stage))
    except ConfigError:
        return None


def _labels(dirs: Sequence[Path]) -> list[str]:
    labels: list[str] = []
    for d in dirs:
        base = str(deployment_meta(find_upstream(d, "deploy")).get("policy", "policy"))
        if base == "transformer":  # the policy of the train stage: name it by its model
            train = _upstream(d, "train")
            base = str(train.summary.get("model", "transformer")) if train is not None else base
        label, k = base, 2
        while label in labels:
            label, k = f"{base}-{k}", k + 1
        labels.append(label)
    return labels


def _fmt_pct(value: Any) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * float(value):.1f} %"


def _fmt_num(value: Any) -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{float(value):.2f}"


def _training_curve(metrics: Path) -> tuple[list[int], list[float], list[int], list[float]]:
    """(steps, training loss, validation steps, validation values) of either trainer's metrics log.

    The transformer's rows hold ``train_loss`` / ``val_loss``; the steering trainer's ``loss``
    (action NLL) / ``val_mean_error`` (closed-loop mean BD error, a fraction of the diagonal).
    """
    by_step: dict[int, dict[str, Any]] = {}
    for row in read_jsonl(metrics, what="metrics log"):
        if "step" in row and ("train_loss" in row or "loss" in row):
            by_step[int(row["step"])] = row
    steps = sorted(by_step)
    train = [float(by_step[s]["train_loss"] if "train_loss" in by_step[s] else by_step[s]["loss"]) for s in steps]
    key = "val_loss" if any("val_loss" in by_step[s] for s in steps) else "val_mean_error"
    val_steps = [s for s in steps if by_step[s].get(key) is not None]
    return steps, train, val_steps, [float(by_step[s][key]) for s in val_steps]


def _repertoire_figures(rep_manifest: Manifest, layout: Any, figures: Path, seed: int) -> list[str]:
    """The repertoire's BDs, its archive fill and ``seed``-picked sample trajectories; their file names."""
    from langqd.envs.plots import plot_layout
    from langqd.qd.plots import plot_repertoire, plot_repertoire_coverage

    names: list[str] = []
    rep = load_repertoire(rep_manifest.directory)
    names.append(_png(plot_repertoire(rep, layout), figures / "repertoire_bds.png"))
    if len(rep):
        names.append(_png(plot_repertoire_coverage(rep, layout), figures / "coverage.png"))
    picks = np.random.default_rng(seed).choice(len(rep), size=min(12, len(rep)), replace=False)
    fig = plot_layout(layout, rep.select(np.sort(picks)).trajectories(), color_by="trajectory")
    fig.axes[0].set_title(f"{len(picks)} trajectories of the repertoire (one colour each)")
    names.append(_png(fig, figures / "trajectories.png"))
    return names


#: Below this many logged training points, the training curve marks every point and the title says how many.
_FEW_POINTS = 20


def _training_figure(train_manifest: Manifest, figures: Path) -> str | None:
    """The training curve (either trainer's, see :func:`_training_curve`); its file name, None without steps."""
    import matplotlib.pyplot as plt

    steps, train, val_steps, val = _training_curve(train_manifest.output("metrics"))
    if not steps:
        return None
    steering = train_manifest.summary.get("model") == "steering"
    total = int(train_manifest.summary.get("steps", steps[-1]))
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    # few logged points (a short run): a marker on each, so a reader sees how little there is
    few = len(steps) < _FEW_POINTS
    ax.plot(steps, train, "o-" if few else "-", ms=4, label=f"training loss ({len(steps)} logged points)")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("action NLL (nats)" if steering else "loss (focal + offset)")
    ax.set_title(f"Training: {total} optimiser steps" + (f", loss logged {len(steps)} times" if few else ""))
    evaluations = f"{len(val_steps)} evaluation{'s' if len(val_steps) != 1 else ''}"
    top = ax  # the axes the one legend goes on (drawn above both curves)
    if val and steering:  # another unit: its own axis
        top = ax.twinx()
        top.plot(val_steps, [100 * v for v in val], "o-", color="C1", label=f"closed-loop val BD error ({evaluations})")
        top.set_ylabel("mean BD error of one rollout (% of diagonal)")
    elif val:
        ax.plot(val_steps, val, "o-", label=f"validation criterion ({evaluations})")
    handles, names = ax.get_legend_handles_labels()
    if top is not ax:
        more, more_names = top.get_legend_handles_labels()
        handles, names = handles + more, names + more_names
    top.legend(handles, names, fontsize=8)
    return _png(fig, figures / "training_loss.png")


def _figures(
    config: ReportStageConfig,
    out: Path,
    evaluations: Sequence[Path],
    labels: Sequence[str],
    seed: int,
    human: _HumanAgreement | None = None,
) -> list[str]:
    """Draw the report's PNG figures into ``out/figures``; return their file names.

    Every map is in the world frame (that of ``langqd generate --target``: x right, y down,
    world units); the coverage curve is the quantity of the repertoire summary.
    """
    from langqd.evaluate.plots import plot_agreement, plot_gallery

    figures = out / "figures"
    names: list[str] = []
    layout = same_world(evaluations, what="the evaluations").layout  # the one layout of every input
    rep_manifest = _upstream(evaluations[0], "repertoire")
    if rep_manifest is not None:
        names += _repertoire_figures(rep_manifest, layout, figures, seed)
    train_manifest = _upstream(evaluations[0], "train")
    if train_manifest is not None:
        name = _training_figure(train_manifest, figures)
        if name is not None:
            names.append(name)
    if config.gallery:
        for directory, label in zip(evaluations, labels, strict=True):
            dep = load_deployment(find_upstream(directory, "deploy"))
            fig = plot_gallery(layout, dep, max_items=config.gallery, ncols=3)
            names.append(_png(fig, figures / f"gallery-{label}.png"))
    if human is not None and human.reports:
        fig = plot_agreement(human.reports, title=f"{human.label}: judges against {human.n_items} human-scored cases")
        names.append(_png(fig, figures / "agreement.png"))
    return names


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


#: The agreement table's metrics (AgreementReport names) and their column headings.
_AGREEMENT_COLUMNS = (
    ("mse", "MSE"),
    ("mae", "MAE"),
    ("kendall_tau_b", "Kendall tau-b"),
    ("pearson", "Pearson r"),
    ("spearman", "Spearman rho"),
)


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
    figures = _figures(config, folder, dirs, labels, seed, human) if draw else []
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
    atomic_write_text(folder / "report.md", _markdown(config, data))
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
        if (manifest := _upstream(evaluation, stage_name)) is not None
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


def _pipeline_rows(pipe: dict[str, Any]) -> list[tuple[str, str]]:
    """The rows (quantity, value) of the report's pipeline table, from the upstream stage summaries."""
    rows: list[tuple[str, str]] = []
    if "repertoire" in pipe:
        r = pipe["repertoire"]
        rows += [
            (
                "MAP-Elites" if r.get("algorithm") == "map-elites" else "Novelty Search",
                f"{r['runs']} run(s) x {r['generations']} generations, {r['episode_steps']} steps",
            ),
            ("elites in the repertoire", str(r["elites"])),
            ("coverage of reachable 20x20 cells", _fmt_pct(r["coverage"])),
        ]
    if "describe" in pipe:
        d = pipe["describe"]
        styles = ", ".join(f"{markdown_text(k)} {v}" for k, v in d["styles"].items())
        rows += [
            ("descriptions (valid / all)", f"{d['valid']} / {d['descriptions']} ({markdown_text(d['backend'])})"),
            ("styles", styles),
        ]
    if "train" in pipe:
        t = pipe["train"]
        rows += [
            ("rows train / val / test", f"{t['train_rows']} / {t['val_rows']} / {t['test_rows']}"),
            (
                markdown_text(t.get("model", "transformer")),
                f"{t['parameters']:,} parameters, {t['steps']} steps, vocabulary {t['vocab_size']}",
            ),
        ]
        if t.get("model") == "steering":
            best = _fmt_pct(t.get("best_val_error")) + f" (step {t['best_step']})"
            rows.append(("best closed-loop validation BD error", best))
        else:
            rows.append(("best validation criterion", _fmt_num(t["best_val_loss"]) + f" (step {t['best_step']})"))
    return rows


def _policies_markdown(policies: list[dict[str, Any]]) -> list[str]:
    """The report's policies section: one row per policy, with each judge's median (a judge n/a for all: none)."""
    judges = sorted({name for p in policies for name, j in p["judges"].items() if _fmt_num(j.get("median")) != "n/a"})
    header = "| policy | cases x rollouts | median BD error (best) | mean BD error (all) |"
    header += "".join(f" median {markdown_text(j)} |" for j in judges)
    lines = ["## Policies", "", header, "|---" * (4 + len(judges)) + "|"]
    for p in policies:
        row = (
            f"| [{markdown_text(p['label'])}]({markdown_link_target(p['report'])}) | {p['cases']} x {p['rollouts']} "
            f"| {_fmt_pct(p['bd']['median_best'])} "
            f"| {_fmt_pct(p['bd']['mean_all'])} |"
        )
        row += "".join(f" {_fmt_num(p['judges'].get(j, {}).get('median'))} |" for j in judges)
        lines.append(row)
    return lines


def _markdown(config: ReportStageConfig, data: dict[str, Any]) -> str:
    """The top-level ``report.md``: pipeline, policies, examples, agreement, figures and notes."""
    layout = str(data.get("layout", {}).get("name", PAPER_MAZE))
    lines = [f"# {markdown_text(config.title)} ({markdown_text(layout)})", ""]
    pipe = data["pipeline"]
    rows = _pipeline_rows(pipe)
    if rows:
        lines += ["## Pipeline", "", "| quantity | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in rows]
        lines.append("")
    lines += _policies_markdown(data["policies"])
    lines.append("")
    if is_paper_maze(layout):  # the paper's numbers are of its maze: no comparison on another one
        lines += ["The paper: median BD error of the best of 5 about 7 %, median judge score about 0.74.", ""]
    if "describe" in pipe and pipe["describe"].get("examples"):
        lines += ["## Example descriptions", ""]
        lines += [
            f"- *{markdown_text(e['style'])}* (trajectory {markdown_text(e['trajectory_index'])}): "
            f"{markdown_text(readable_prompt(str(e['text'])))}"
            for e in pipe["describe"]["examples"]
        ]
        lines.append("")
    if data.get("human_agreement"):
        lines += _agreement_markdown(data["human_agreement"])
    if data["figures"]:
        lines += ["## Figures", ""]
        lines += [f"![{markdown_text(Path(f).stem)}]({markdown_link_target(f)})" for f in data["figures"]]
        lines.append("")
    for note in data["notes"]:
        lines += [f"> {note}", ""]  # the stage's own words, not data
    return "\n".join(lines)


def _code(text: str) -> str:
    """``text`` as a Markdown code span, or as escaped text when it holds anything a code span cannot show safely.

    Entities are not decoded inside a code span, so text that needs escaping (see
    :func:`~langqd.evaluate._report.markdown_text`) or holds a backtick is written as plain text.
    """
    if "`" in text or markdown_text(text) != text:
        return markdown_text(text)
    return f"`{text}`"


def _agreement_markdown(human: dict[str, Any]) -> list[str]:
    """The report's section on the judges against the human scores: one row per judge, value [CI] per metric."""
    judges = human["judges"]
    level = next((f"{j['confidence']:.0%}" for j in judges.values()), "95%")
    lines = [
        "## Agreement with human scores",
        "",
        f"Policy {markdown_text(human['policy'])}: {human['scored_cases']} cases scored by {human['raters']} "
        f"rater(s) ({_code(human['human_scores'])}; human score = mean rating / 10). "
        f"Values with {level} bootstrap intervals.",
        "",
        "| judge | pairs | " + " | ".join(name for _, name in _AGREEMENT_COLUMNS) + " |",
        "|---" * (2 + len(_AGREEMENT_COLUMNS)) + "|",
    ]
    for judge, report in judges.items():
        cells = []
        for key, _ in _AGREEMENT_COLUMNS:
            est = report[key]
            if est["value"] is None:
                cells.append("n/a")
            elif est["ci_low"] is None or est["ci_high"] is None:
                cells.append(f"{est['value']:.3f}")
            else:
                cells.append(f"{est['value']:.3f} [{est['ci_low']:.3f}, {est['ci_high']:.3f}]")
        lines.append(f"| {markdown_text(judge)} | {report['n']} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines
