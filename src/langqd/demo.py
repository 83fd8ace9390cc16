"""The end-to-end demo on embedded defaults: ``langqd demo`` or ``python -m langqd demo``.

It runs every stage of :mod:`langqd.pipeline` into one run directory, each stage in its own
folder with its ``manifest.json``, on a CPU, without network, key or GPU:

1. ``repertoire/``: Novelty Search on the paper's maze, or on the layout file of ``--layout``
   (one run of 1000 generations);
2. ``annotate/``: the semantic annotation of every trajectory;
3. ``describe/``: offline descriptions in the three styles (request, instruction, narrative);
4. ``train/``: the ``cpu`` preset: the steering policy (goal-aware, dead-reckoning, text
   prefix), trained for a few minutes (1500 steps); on another layout than the paper's, the
   shipped ``paper-maze`` policy fine-tuned on this maze's rows instead (600 steps at a third
   of the learning rate, ``[train] init = "pretrained"``: it transfers, see ``docs/results.md``);
5. ``deploy/``: the trained policy on held-out test cases, 5 rollouts each;
   ``deploy-retrieval/``: the retrieval baseline on the same cases, for comparison;
   ``deploy-pretrained/``: the ``paper-maze`` policy shipped in the package (trained for
   issue 8 on three Novelty Search runs, seeds 0 to 2, which include this demo's seed-0
   run: its cases are not all held out for it), on the same cases; on another layout, the
   same policy zero-shot (``[deploy] any_layout = true``);
6. ``evaluate/``, ``evaluate-retrieval/``, ``evaluate-pretrained/``: the event and path judges;
7. ``report/``: Markdown + JSON report and PNG figures.

Then, first in the summary, **the words alone**: a route prompt with no target
(:data:`WORDS_PROMPT`, a waypoint off the shortest path to its end) is grounded by the
offline planner and followed by the pretrained policy and by the policy trained here, one
rollout each of :data:`WORDS_ROLLOUTS` robots; the table says how many passed the waypoint
and then ended at the place named (the annotator's radius).

``--resume`` continues an interrupted run (every stage resumes or is skipped when done) and
ends with the same result as an uninterrupted run; ``--quick`` shrinks every budget so that
the whole demo takes well under two minutes (what the tests run).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field

from langqd._core._io import atomic_write_json
from langqd.errors import LangQDError
from langqd.pipeline import (
    MANIFEST_FILE,
    STAGES,
    AnnotateStageConfig,
    DeployStageConfig,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    ReportStageConfig,
    StageConfig,
    StageRun,
    TrainStageConfig,
    read_manifest,
    run_annotate,
    run_deploy,
    run_describe,
    run_evaluate,
    run_repertoire,
    run_report,
    run_train,
)

__all__ = ["WORDS_PROMPT", "WORDS_ROLLOUTS", "DemoSettings", "run_demo"]

#: The prompt of the demo's "words alone" check: no target, a waypoint the shortest path misses.
WORDS_PROMPT = "Go to the couch, passing by the wood cabinet."
#: Robots (one rollout each) of that check, per policy.
WORDS_ROLLOUTS = 5


def _bf16_fast() -> bool:
    """Whether this CPU has AMX (bf16 matrix units): there bf16 autocast is about twice as fast, elsewhere slower."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as handle:
            return "amx_bf16" in handle.read()
    except OSError:
        return False


class _DemoConfig(StageConfig):
    """What a demo run directory was made with (its manifest's configuration)."""

    stage: ClassVar[str] = "demo"

    quick: bool = False
    stages: dict[str, Any] = Field(default_factory=dict)

    @classmethod
    def upgrade_recorded(cls, recorded: Mapping[str, Any]) -> dict[str, Any]:
        """The recorded settings, each stage's in today's layout (its directory name starts with the stage's)."""
        stages = dict(recorded.get("stages") or {})
        for name, values in stages.items():
            stage = STAGES.get(name.split("-")[0])
            if stage is not None and isinstance(values, Mapping):
                stages[name] = stage.upgrade_recorded(values)
        return {**recorded, "stages": stages}


@dataclass(frozen=True, slots=True)
class DemoSettings:
    """What the demo runs: ``quick`` shrinks every stage so that it finishes in well under two minutes."""

    out: Path
    seed: int = 0
    quick: bool = False
    resume: bool = False
    quiet: bool = False
    layout: Path | None = None  # a layout file (None: the paper's maze)

    @property
    def generations(self) -> int:
        """Novelty Search generations (the paper's 1000, or 40 when quick)."""
        return 40 if self.quick else 1000

    def configs(self) -> dict[str, StageConfig]:
        """The configuration of every stage directory of the run, by directory name, in running order."""
        if self.quick:
            trainer: dict[str, Any] = {
                "max_steps": 12,
                "warmup_steps": 4,
                "n_traj": 8,
                "steps_per_traj": 4,
                "eval_every": 12,
                "val_cases": 8,
                "checkpoint_every": 6,
                "log_every": 3,
                "num_threads": 1,
            }
            steering: dict[str, Any] = {"hidden": 64, "n_block": 2, "cross_at": [1]}
            cases, rollouts, val_rows, batch = 6, 2, 8, None
        else:
            trainer = {
                "max_steps": 1500,
                "warmup_steps": 100,
                "n_traj": 64,
                "steps_per_traj": 8,
                "bf16": _bf16_fast(),
                "eval_every": 500,
                "val_cases": 40,
                "checkpoint_every": 250,
                "log_every": 25,
                "num_threads": 1,
            }
            steering = {"hidden": 256, "text_layers": 1}
            cases, rollouts, val_rows, batch = 40, 5, 40, 50
        deploy = {"max_cases": cases, "n_rollouts": rollouts, "batch_size": batch, "num_threads": 1}
        env = {} if self.layout is None else {"env": {"layout": str(self.layout)}}
        fine_tunes = self.fine_tunes  # reads the layout file and the shipped checkpoint's layout: once
        if fine_tunes:  # another maze: the shipped policy, fine-tuned on this one's rows
            model: dict[str, Any] = {"init": "pretrained", "steering_trainer": {**trainer, **self.FINE_TUNE}}
            if self.quick:
                model["steering_trainer"].update(max_steps=12, warmup_steps=4, eval_every=12, checkpoint_every=6)
        else:
            model = {"steering": steering, "steering_trainer": trainer}
        configs: dict[str, StageConfig] = {
            "repertoire": RepertoireStageConfig.cpu(generations=self.generations, **env),
            "annotate": AnnotateStageConfig.cpu(),
            "describe": DescribeStageConfig.cpu(),
            "train": TrainStageConfig.cpu(max_val_rows=val_rows, **model),
            "deploy": DeployStageConfig.cpu(**deploy),
            "deploy-retrieval": DeployStageConfig.cpu(policy="retrieval", **deploy),
            "deploy-pretrained": DeployStageConfig.cpu(policy="pretrained", any_layout=fine_tunes, **deploy),
            "evaluate": EvaluateStageConfig.cpu(),
            "evaluate-retrieval": EvaluateStageConfig.cpu(),
            "evaluate-pretrained": EvaluateStageConfig.cpu(),
            "report": ReportStageConfig.cpu(title="langqd demo", gallery=3 if self.quick else 6),
        }
        return configs

    #: The train stage's optimiser settings on another maze than the paper's (fine-tuning the shipped
    #: policy): a third of the peak learning rate, 600 steps (measured: docs/results.md).
    FINE_TUNE: ClassVar[dict[str, Any]] = {
        "max_steps": 600,
        "warmup_steps": 50,
        "lr": 3e-4,
        "min_lr": 3e-5,
        "eval_every": 300,
        "checkpoint_every": 150,
    }

    @property
    def fine_tunes(self) -> bool:
        """Whether the train stage fine-tunes the shipped policy: on any other layout than the one it was trained on.

        On its own maze (the paper's) the demo trains from scratch, so that the shipped policy
        stays a comparison; elsewhere it starts from the shipped weights (``[train] init =
        "pretrained"``) and the shipped policy itself is deployed there zero-shot.
        """
        if self.layout is None:
            return False
        from langqd.envs import layout_to_json, load_layout
        from langqd.model import checkpoint_world, pretrained_path

        trained_on, _ = checkpoint_world(pretrained_path("paper-maze"))
        return trained_on is None or layout_to_json(trained_on) != layout_to_json(load_layout(self.layout))


_WHAT = {
    "repertoire": "Novelty Search on the maze (checkpointed)",
    "annotate": "objects and tiles near each path, every 40 steps (SPEC section 4)",
    "describe": "offline grammar backend, three styles (resumable log)",
    "train": "the cpu preset (the steering policy) on the training rows",
    "deploy": "the trained policy on held-out test cases",
    "deploy-retrieval": "the retrieval baseline on the same cases",
    "deploy-pretrained": "the pretrained paper-maze policy shipped in the package, same cases",
    "evaluate": "event and path judges of the trained policy's best rollouts",
    "evaluate-retrieval": "event and path judges of the retrieval baseline",
    "evaluate-pretrained": "event and path judges of the pretrained policy",
    "report": "Markdown + JSON report and PNG figures",
}


#: What differs on another maze than the paper's.
_WHAT_FINE_TUNE = {
    "train": "the shipped paper-maze policy, fine-tuned on the training rows of this maze",
    "deploy-pretrained": "the shipped paper-maze policy on this maze, zero-shot, same cases",
}


def _say(settings: DemoSettings, message: str) -> None:
    if not settings.quiet:
        print(message, flush=True)


def _complete(folder: Path) -> bool:
    try:
        return (folder / MANIFEST_FILE).is_file() and read_manifest(folder).complete
    except LangQDError:  # a damaged manifest: the stage itself reports it
        return False


def _run_stage(name: str, config: StageConfig, settings: DemoSettings) -> Path:
    out = settings.out
    common: dict[str, Any] = {
        "out": out / name,
        "seed": settings.seed,
        "resume": settings.resume,
        "progress": not settings.quiet,
    }
    if isinstance(config, RepertoireStageConfig):
        return run_repertoire(config, **common)
    if isinstance(config, AnnotateStageConfig):
        return run_annotate(config, out / "repertoire", **common)
    if isinstance(config, DescribeStageConfig):
        return run_describe(config, out / "annotate", **common)
    if isinstance(config, TrainStageConfig):
        return run_train(config, out / "describe", **common)
    if isinstance(config, DeployStageConfig):
        return run_deploy(config, out / "train", **common)
    if isinstance(config, EvaluateStageConfig):
        return run_evaluate(config, out / name.replace("evaluate", "deploy"), **common)
    assert isinstance(config, ReportStageConfig)
    names = ["evaluate", "evaluate-retrieval", "evaluate-pretrained"]
    return run_report(config, [out / n for n in names if n in settings.configs()], **common)


def _judge_median(summary: dict[str, Any], prefix: str) -> float | None:
    for name, values in summary.get("judges", {}).items():
        if name.startswith(prefix):
            median = values.get("median")
            return None if median is None else float(median)
    return None


def _fmt(value: float | None, pct: bool = False) -> str:
    if value is None:
        return "n/a"
    return f"{100 * value:.1f} %" if pct else f"{value:.2f}"


def run_demo(settings: DemoSettings) -> dict[str, Any]:
    """Run every stage into ``settings.out``; return the summary (also written to ``summary.json``)."""
    configs = settings.configs()
    demo_config = _DemoConfig(quick=settings.quick, stages={k: c.to_json() for k, c in configs.items()})
    if settings.layout is not None:  # a bad layout file: one clear error before anything is written
        from langqd.envs import load_layout

        load_layout(settings.layout)
    run = StageRun.prepare("demo", demo_config, out=settings.out, seed=settings.seed, resume=settings.resume)
    if not run.done:
        run.start()
    _say(settings, f"langqd demo -> {settings.out}" + (" (quick)" if settings.quick else ""))
    fine_tunes = settings.fine_tunes  # once: it reads the layout file and the shipped checkpoint's layout
    if fine_tunes:
        _say(
            settings,
            f"(on {settings.layout}: train fine-tunes the shipped paper-maze policy on this maze; "
            "deploy-pretrained runs the shipped policy zero-shot)",
        )
    started = time.perf_counter()
    for k, (name, config) in enumerate(configs.items(), start=1):
        folder = settings.out / name
        if _complete(folder):
            _say(settings, f"[{k}/{len(configs)}] {name}: done already ({folder})")
            continue
        what = _WHAT_FINE_TUNE.get(name, _WHAT[name]) if fine_tunes else _WHAT[name]
        _say(settings, f"[{k}/{len(configs)}] {name}: {what}")
        _run_stage(name, config, settings)
        _say(settings, f"      {name}: {read_manifest(folder).elapsed_s:.1f} s")
    summary = _summary(settings)
    atomic_write_json(settings.out / "summary.json", summary)
    if not run.done:
        run.complete({"report": "report/report.md", "summary": "summary.json"}, summary)
    if not settings.quiet:
        _print_table(summary, time.perf_counter() - started)
        print(f"\nreport: {settings.out / 'report' / 'report.md'}")
    return summary


def _summary(settings: DemoSettings) -> dict[str, Any]:
    out = settings.out
    m = {name: read_manifest(out / name) for name in settings.configs()}
    rep, desc, train = m["repertoire"].summary, m["describe"].summary, m["train"].summary
    policies = {}
    for label, name in (
        ("trained", "evaluate"),
        ("retrieval", "evaluate-retrieval"),
        ("pretrained", "evaluate-pretrained"),
    ):
        if name not in m:  # skipped: another layout than the pretrained policy's
            continue
        s = m[name].summary
        policies[label] = {
            "cases": s["cases"],
            "rollouts": s["rollouts"],
            "median_best_bd_error": s["median_best_bd_error"],
            "mean_all_bd_error": s["mean_all_bd_error"],
            "success_one": s.get("success_one"),
            "median_event_score": _judge_median(s, "event"),
            "median_path_score": _judge_median(s, "path"),
        }
    report = m["report"]
    return {
        "seed": settings.seed,
        "quick": settings.quick,
        "generations": rep["generations"],
        "elites": rep["elites"],
        "coverage": rep["coverage"],
        "layout": rep.get("layout", "paper-maze"),
        "descriptions": desc["descriptions"],
        "descriptions_valid": desc["valid"],
        "styles": desc["styles"],
        "train_steps": train["steps"],
        "parameters": train["parameters"],
        "model": train.get("model", "transformer"),
        "init": train.get("init"),
        "best_val_loss": train.get("best_val_loss"),
        "best_val_error": train.get("best_val_error"),
        "test_rows": train["test_rows"],
        "policies": policies,
        "report": str(report.output("markdown")),
        "figures": [f"report/{f}" for f in _report_figures(report.output("report"))],
        "notes": report.summary.get("notes", []),
        "stage_seconds": {name: mf.elapsed_s for name, mf in m.items()},
        "words": _words_alone(settings, m["train"].output("checkpoint")),
    }


def _words_alone(settings: DemoSettings, trained: Path) -> dict[str, Any]:
    """The words alone: :data:`WORDS_PROMPT`, no target, planned and followed; how many rollouts did what it says."""
    import numpy as np

    from langqd.envs import BatchSimulator, rollout
    from langqd.model import SteeringPolicy, checkpoint_world, load_policy, pretrained_path
    from langqd.plan import GroundingError, RulePlanner

    out: dict[str, Any] = {"prompt": WORDS_PROMPT, "rollouts": WORDS_ROLLOUTS, "plan": None, "policies": {}}
    checkpoints = {"trained": trained, "pretrained": pretrained_path("paper-maze")}
    layout = checkpoint_world(trained)[0] if settings.fine_tunes else None
    for label, directory in checkpoints.items():
        policy = load_policy(directory, seed=settings.seed, layout=layout, any_layout=layout is not None)
        if not isinstance(policy, SteeringPolicy):  # the transformer needs a target
            continue
        try:
            routes = policy.routes([WORDS_PROMPT] * WORDS_ROLLOUTS, planner=RulePlanner())
        except GroundingError as err:  # a layout without these objects: say so instead of failing the demo
            out["note"] = str(err)
            return out
        robots = policy.follow(routes, seed=settings.seed)
        plan = routes[0].plan
        out["plan"] = plan.describe()
        layout = policy.layout
        paths = layout.to_annotation_frame(rollout(robots, BatchSimulator(layout, n=WORDS_ROLLOUTS)).poses[..., :2])
        waypoint, end = (layout.to_annotation_frame(layout.position_of(p.name)) for p in plan.places)
        near_w = np.linalg.norm(paths - waypoint, axis=-1) <= 30.0
        ended = np.linalg.norm(paths[:, -1] - end, axis=-1) <= 30.0
        out["policies"][label] = int(np.sum(near_w.any(axis=1) & ended))
    return out


def _report_figures(path: Path) -> list[str]:
    import json

    return [str(f) for f in json.loads(path.read_text(encoding="utf-8")).get("figures", [])]


#: The policy columns of the summary table, in order: (key in ``summary["policies"]``, heading).
_COLUMNS = (("trained", "trained here"), ("retrieval", "retrieval"), ("pretrained", "pretrained"))
#: The numbers of each policy column.
_NUMBERS = ("median_best_bd_error", "mean_all_bd_error", "success_one", "median_event_score", "median_path_score")


def _print_table(summary: dict[str, Any], seconds: float) -> None:
    t = summary["policies"]["trained"]
    # a column that is n/a in every row (the pretrained policy, skipped on another layout) is left out
    shown = [
        (head, summary["policies"][key])
        for key, head in _COLUMNS
        if key in summary["policies"] and any(summary["policies"][key].get(n) is not None for n in _NUMBERS)
    ]
    columns = [c for _, c in shown]
    if summary["model"] == "steering":
        selection = f"best closed-loop val error {_fmt(summary['best_val_error'], True)}"
    else:
        selection = f"best val {_fmt(summary['best_val_loss'])}"
    words = summary["words"]
    done = ", ".join(f"{k} {v}/{words['rollouts']}" for k, v in words["policies"].items()) or "n/a"
    rows = [
        ("words alone (no target)", repr(words["prompt"])),
        ("  the plan", str(words["plan"] or words.get("note", "n/a"))),
        ("  one rollout did what it says", done),
        ("Novelty Search generations", str(summary["generations"])),
        ("elites in the archive", str(summary["elites"])),
        ("coverage of reachable 20x20 cells", f"{summary['coverage']:.1%}"),
        ("descriptions (valid / all)", f"{summary['descriptions_valid']} / {summary['descriptions']}"),
        ("styles", ", ".join(f"{k} {v}" for k, v in summary["styles"].items())),
        (
            f"{summary['model']} policy ("
            + ("fine-tuned from paper-maze" if summary.get("init") else "cpu preset")
            + ")",
            f"{summary['parameters']:,} parameters, {summary['train_steps']} steps, {selection}",
        ),
        ("held-out test cases", f"{t['cases']} x {t['rollouts']} rollouts"),
        ("", " | ".join(head for head, _ in shown)),
        (
            f"median BD error, best of {t['rollouts']}",
            " | ".join(_fmt(x.get("median_best_bd_error"), True) for x in columns),
        ),
        ("mean BD error, all rollouts", " | ".join(_fmt(x.get("mean_all_bd_error"), True) for x in columns)),
        ("success in one rollout (<= 5 %)", " | ".join(_fmt(x.get("success_one"), True) for x in columns)),
        ("median event-judge score", " | ".join(_fmt(x.get("median_event_score")) for x in columns)),
        ("median path-judge score", " | ".join(_fmt(x.get("median_path_score")) for x in columns)),
        ("wall time of this session", f"{seconds:.0f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    print()
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    for note in summary["notes"]:
        print(f"  ({note})")
