"""Stage ``evaluate``: judge the best rollout of every test case (deterministic judges, optionally an LLM)."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal, get_args

from pydantic import Field, field_validator, model_validator

from langqd._core._io import atomic_write_text
from langqd._core._jsonl import read_jsonl
from langqd._core._plugins import build, check_spec, resolve
from langqd.annotate import Annotation, Annotator
from langqd.envs import MazeLayout, Trajectory
from langqd.errors import ConfigError, FormatError
from langqd.evaluate import (
    Deployment,
    EventJudge,
    Judge,
    Judgement,
    LLMJudge,
    PathJudge,
    build_report,
    write_report,
)
from langqd.evaluate.judges import PROMPT_VARIANTS
from langqd.evaluate.report import EvalReport
from langqd.pipeline._annotate_stage import load_repertoire, write_annotations
from langqd.pipeline._backend import close_backend, make_backend, probe_backend
from langqd.pipeline._deploy_stage import deployment_meta, load_deployment
from langqd.pipeline._manifest import find_upstream, require_stage
from langqd.pipeline._stage_config import BackendSettings, BackendStage, StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._world import repertoire_files, run_world

__all__ = ["EvaluateStageConfig", "read_judgements", "run_evaluate"]

#: The built-in judges; ``judges`` also takes plugins (``"package.module:Judge"`` or an entry point).
JudgeName = Literal["event", "path", "llm"]
#: :data:`JudgeName` as a tuple.
BUILTIN_JUDGES: tuple[str, ...] = get_args(JudgeName)


class EvaluateStageConfig(BackendStage, StageConfig):
    """Settings of the ``evaluate`` stage.

    * ``judges``: which judges score each case's best rollout: ``"event"``
      (:class:`~langqd.evaluate.EventJudge`, reads the prompt), ``"path"``
      (:class:`~langqd.evaluate.PathJudge`, nDTW against the reference trajectory) and
      ``"llm"`` (:class:`~langqd.evaluate.LLMJudge`, the paper's judge, through the backend), and
      plugins: ``"package.module:Factory"`` or the name of an entry point of the group
      ``langqd.judges``. A plugin's factory is called with ``layout=`` (the run's layout) when
      its signature takes a ``layout``, must return a :class:`~langqd.evaluate.Judge`, and is
      asked ``judge(prompt, annotation, reference=...)`` with the case's reference trajectory;
    * ``path_d_th``: the path judge's success radius (annotation units; 15 = 45 world units);
    * ``backend`` (:class:`BackendSettings`, the sub-table ``[evaluate.backend]``) serves the
      LLM judge only: ``"llm"`` needs ``kind = "openai-compatible"``, ``"ollama"`` or a plugin
      backend there (the keys written flat in ``[evaluate]`` before 0.1 are still read, with a
      :class:`DeprecationWarning`);
    * ``llm_prompt_variant``, ``llm_temperature``, ``llm_concurrency``, ``llm_on_error``
      (``"missing"``: a failed request is a missing score; ``"raise"``: stop).
    """

    stage: ClassVar[str] = "evaluate"

    judges: tuple[str, ...] = Field(
        ("event", "path"), min_length=1, description="judges of each best rollout: built-in names or plugins"
    )
    path_d_th: float = Field(15.0, gt=0, allow_inf_nan=False, description="path judge success radius")
    backend: BackendSettings = Field(
        default_factory=BackendSettings, description="the LLM judge's backend: the table [evaluate.backend]"
    )
    llm_prompt_variant: str = Field("default", description="LLM judge prompt variant")
    llm_temperature: float = Field(0.0, ge=0, allow_inf_nan=False, description="LLM judge temperature")
    llm_concurrency: int = Field(8, ge=1, description="LLM judge requests in flight")
    llm_on_error: Literal["missing", "raise"] = Field("missing", description="what a failed LLM request gives")

    @field_validator("judges")
    @classmethod
    def _check_judge_specs(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for i, spec in enumerate(value):
            check_spec("judges", spec, BUILTIN_JUDGES, setting=f"judges[{i}]")
        return value

    @model_validator(mode="after")
    def _check_judges(self) -> EvaluateStageConfig:
        if len(set(self.judges)) != len(self.judges):
            raise ValueError(f"judges must not repeat, got {list(self.judges)}")
        if "llm" in self.judges and self.backend.kind == "offline":
            raise ValueError(
                "the 'llm' judge needs a server: set [evaluate.backend] kind = 'openai-compatible' or 'ollama' "
                "(with model and base_url) or a plugin backend, or drop 'llm' from judges (the offline grammar "
                "cannot judge)"
            )
        if "llm" not in self.judges and self.backend.kind != "offline":
            raise ValueError(
                f"[evaluate.backend] kind = {self.backend.kind!r} serves only the LLM judge: add 'llm' to judges"
            )
        if self.llm_prompt_variant not in PROMPT_VARIANTS:
            raise ValueError(
                f"llm_prompt_variant must be one of {list(PROMPT_VARIANTS)}, got {self.llm_prompt_variant!r}"
            )
        return self


def read_judgements(directory: str | os.PathLike[str]) -> dict[str, list[Judgement]]:
    """``{judge name: one Judgement per case, in case order}`` of a complete ``evaluate`` stage directory."""
    manifest = require_stage(directory, "evaluate")
    found: dict[str, dict[str, Judgement]] = {}
    order: list[str] = []
    for record in read_jsonl(manifest.output("judgements"), what="judgements file"):
        try:
            case_id, judgement = str(record["case_id"]), Judgement.from_json(record["judgement"])
        except (KeyError, TypeError) as exc:
            raise FormatError(f"{manifest.output('judgements')}: a line lacks {exc}") from None
        if case_id not in order:
            order.append(case_id)
        found.setdefault(judgement.judge, {})[case_id] = judgement
    return {name: [by_case[c] for c in order] for name, by_case in found.items()}


def references(deploy_dir: Path, deployment: Deployment) -> list[Trajectory]:
    """The reference trajectory (the held-out repertoire row) of every case of a deployment."""
    rows = deployment_meta(deploy_dir)["reference_rows"]
    trajectories = load_repertoire(find_upstream(deploy_dir, "repertoire")).trajectories()
    return [trajectories[int(r)] for r in rows]


def plugin_judges(config: EvaluateStageConfig, layout: MazeLayout) -> dict[str, Judge]:
    """``{spec: judge}`` of the plugins among ``config.judges``, built and checked (one-line ConfigError).

    Each factory is called with ``layout=layout`` when its signature takes a ``layout``; the
    result must be a :class:`~langqd.evaluate.Judge` with a non-empty ``name`` that no other
    configured judge has (judgements are filed by name).
    """
    built: dict[str, Judge] = {}
    names = {
        "event": EventJudge(layout).name,
        "path": PathJudge(config.path_d_th, layout=layout).name,
    }
    taken = {names[n]: n for n in config.judges if n in names}
    for spec in config.judges:
        if spec in BUILTIN_JUDGES:
            continue
        setting = "[evaluate] judges"
        factory = resolve("judges", spec, {}, setting=setting)
        judge: Judge = build(
            factory,
            spec=spec,
            setting=setting,
            protocol=Judge,
            what="langqd.evaluate.Judge (it needs a `name` property and `judge(prompt, annotation, *, reference)`)",
            offered={"layout": layout},
            named="judge",
        )
        name = judge.name
        if name in taken:
            raise ConfigError(
                f"{setting}: {spec!r} and {taken[name]!r} give judges of one name, {name!r}; "
                "judgements are filed by name: give each judge its own"
            )
        taken[name] = spec
        built[spec] = judge
    return built


def _judge(
    config: EvaluateStageConfig,
    deploy_dir: Path,
    dep: Deployment,
    prompts: Sequence[str],
    annotations: Sequence[Annotation],
    llm: LLMJudge | None,
    progress: bool,
    layout: MazeLayout,
    plugins: dict[str, Judge] | None = None,
) -> dict[str, Sequence[Judgement]]:
    """``{judge name: one judgement per case}`` of the configured judges (``plugins``: from :func:`plugin_judges`)."""
    judgements: dict[str, Sequence[Judgement]] = {}
    refs: list[Trajectory] | None = None
    for name in config.judges:
        if name in (plugins or {}):
            judge = (plugins or {})[name]
            refs = refs if refs is not None else references(deploy_dir, dep)
            judgements[judge.name] = [
                judge.judge(p, a, reference=ref) for p, a, ref in zip(prompts, annotations, refs, strict=True)
            ]
        elif name == "event":
            event = EventJudge(layout)
            judgements[event.name] = [event.judge(p, a) for p, a in zip(prompts, annotations, strict=True)]
        elif name == "path":
            path = PathJudge(config.path_d_th, layout=layout)
            refs = refs if refs is not None else references(deploy_dir, dep)
            judgements[path.name] = [
                path.judge(p, a, reference=ref) for p, a, ref in zip(prompts, annotations, refs, strict=True)
            ]
        else:
            assert llm is not None
            judgements[llm.name] = llm.judge_many(
                prompts,
                annotations,
                concurrency=config.llm_concurrency,
                progress=progress,
                on_error=config.llm_on_error,
            )
    return judgements


def run_evaluate(
    config: EvaluateStageConfig,
    deployment: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Judge the best rollout of every case of the ``deploy`` stage directory; return ``out``.

    Writes ``annotations.jsonl`` (the annotation of each best rollout), ``judgements.jsonl``
    (one line per case and judge: ``case_id``, ``judge``, ``judgement``), ``report.json`` and
    ``report.md`` (:func:`~langqd.evaluate.write_report`, no figures: the report stage draws
    them) and ``manifest.json``. The judges and the annotation use the layout the repertoire
    stage recorded. With an LLM judge, the server is probed first.
    """
    deploy_dir = Path(deployment)
    require_stage(deploy_dir, "deploy", what="the deployment input")
    inputs = _evaluate_inputs(config, deploy_dir)
    stage = StageRun.prepare("evaluate", config, out=out, seed=seed, resume=resume, inputs=inputs)
    if stage.done:
        return stage.out
    layout = run_world(deploy_dir).layout  # the layout the repertoire recorded
    plugins = plugin_judges(config, layout)
    llm = _llm_judge(config, layout, seed)
    clash = [spec for spec, judge in plugins.items() if llm is not None and judge.name == llm.name]
    if llm is not None and clash:
        close_backend(llm.backend)
        raise ConfigError(f"[evaluate] judges: {clash[0]!r} gives a judge named {llm.name!r}, as the 'llm' judge")
    dep = load_deployment(deploy_dir)
    stage.start()
    best = dep.best()
    prompts = [r.case.prompt for r in best]
    annotations = Annotator(layout=layout).annotate_many([r.trajectory for r in best])
    try:
        judgements = _judge(config, deploy_dir, dep, prompts, annotations, llm, progress, layout, plugins)
    finally:
        close_backend(llm.backend if llm is not None else None)
    folder = stage.out
    write_annotations(folder / "annotations.jsonl", annotations)
    lines = [
        json.dumps(
            {"case_id": case.case_id, "judge": name, "judgement": items[i].to_json()}, sort_keys=True, allow_nan=False
        )
        for i, case in enumerate(dep.cases)
        for name, items in judgements.items()
    ]
    atomic_write_text(folder / "judgements.jsonl", "".join(line + "\n" for line in lines))
    report = build_report(dep, judgements)
    write_report(report, folder, figures=False)
    stage.complete(
        {"judgements": "judgements.jsonl", "annotations": "annotations.jsonl", "report": "report.json"},
        _evaluate_summary(deploy_dir, layout.name, dep, report),
    )
    return folder


def _evaluate_inputs(config: EvaluateStageConfig, deploy_dir: Path) -> dict[str, StageInput]:
    """The evaluate stage's manifest inputs: the deployment, and the repertoire for the path and plugin judges."""
    inputs = {"deployment": StageInput(deploy_dir, ("cases.jsonl", "rollouts.npz", "deployment.json"))}
    if any(name == "path" or name not in BUILTIN_JUDGES for name in config.judges):
        rep_dir = find_upstream(deploy_dir, "repertoire")
        inputs["repertoire"] = StageInput(rep_dir, repertoire_files(rep_dir))
    return inputs


def _llm_judge(config: EvaluateStageConfig, layout: MazeLayout, seed: int) -> LLMJudge | None:
    """The LLM judge of the configured backend (probed first), or None without ``"llm"`` in the judges."""
    if "llm" not in config.judges:
        return None
    backend = make_backend(config.backend, seed=seed, table="evaluate")
    if config.backend.probe:
        probe_backend(config.backend, table="evaluate", backend=backend)
    return LLMJudge(
        backend,
        layout,
        prompt_variant=config.llm_prompt_variant,  # type: ignore[arg-type]
        temperature=config.llm_temperature,
        seed=seed,
    )


def _evaluate_summary(deploy_dir: Path, layout: str, dep: Deployment, report: EvalReport) -> dict[str, Any]:
    """The evaluate stage's manifest summary: the policy, BD errors and each judge's statistics."""
    return {
        "policy": deployment_meta(deploy_dir).get("policy"),
        "layout": layout,
        "cases": dep.n_cases,
        "rollouts": dep.n_rollouts,
        "median_best_bd_error": report.bd.median_best,
        "mean_all_bd_error": report.bd.mean_all,
        "success_one": report.bd.success_one,
        "judges": {
            j.judge: {
                "n": j.n,
                "median": None if j.median != j.median else j.median,
                "mean": None if j.mean != j.mean else j.mean,
                "unparsed": j.n_unparsed,
            }
            for j in report.judges
        },
    }
