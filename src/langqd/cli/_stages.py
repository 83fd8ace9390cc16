"""The stage subcommands: their table (:data:`COMMANDS`), their settings and flags, and how each runs."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["COMMANDS", "PLUGIN_FLAGS", "InputFlag", "StageCommand", "cmd_stage", "fail"]


@dataclass(frozen=True, slots=True)
class InputFlag:
    """A command-line input of a stage: ``--flag DIR``, the stage it must come from, passed as ``keyword``."""

    flag: str
    stage: str
    help: str
    keyword: str | None = None  # None: passed positionally (the stage's main input)
    required: bool = True
    many: bool = False
    metavar: str = "DIR"  # "FILE" for an input that is one file


@dataclass(frozen=True, slots=True)
class StageCommand:
    """One stage subcommand: its help text, its inputs and an example."""

    stage: str
    help: str
    inputs: tuple[InputFlag, ...]
    example: str


#: The stage subcommands, in pipeline order.
COMMANDS: tuple[StageCommand, ...] = (
    StageCommand(
        "repertoire",
        "build a Novelty Search repertoire of MLP policies (one or several runs, merged)",
        (),
        "langqd repertoire --preset cpu --generations 200 --out runs/x/repertoire",
    ),
    StageCommand(
        "annotate",
        "annotate every trajectory of a repertoire (objects and tiles near the path)",
        (InputFlag("--repertoire", "repertoire", "the repertoire stage directory"),),
        "langqd annotate --repertoire runs/x/repertoire --out runs/x/annotate",
    ),
    StageCommand(
        "describe",
        "describe every annotated trajectory in words (offline grammar or an LLM server)",
        (InputFlag("--annotations", "annotate", "the annotate stage directory"),),
        "langqd describe --annotations runs/x/annotate --out runs/x/describe --config describe.toml",
    ),
    StageCommand(
        "train",
        "split the rows, fit tokenizer and action codec, train the transformer policy",
        (
            InputFlag("--descriptions", "describe", "the describe stage directory"),
            InputFlag(
                "--repertoire",
                "repertoire",
                "the repertoire stage directory (default: the one the descriptions came from)",
                keyword="repertoire",
                required=False,
            ),
        ),
        "langqd train --descriptions runs/x/describe --preset cpu --out runs/x/train",
    ),
    StageCommand(
        "deploy",
        "roll a policy (transformer, retrieval or random) out on the held-out test cases",
        (InputFlag("--train", "train", "the train stage directory (its test split, its model)"),),
        "langqd deploy --train runs/x/train --preset cpu --out runs/x/deploy",
    ),
    StageCommand(
        "evaluate",
        "score the best rollout of every test case with the judges",
        (InputFlag("--deployment", "deploy", "the deploy stage directory"),),
        "langqd evaluate --deployment runs/x/deploy --out runs/x/evaluate",
    ),
    StageCommand(
        "report",
        "write the Markdown + JSON report and figures of one or several evaluations",
        (
            InputFlag("--evaluation", "evaluate", "an evaluate stage directory (repeat to compare)", many=True),
            InputFlag(
                "--human-scores",
                "score",
                "the scores.jsonl of a `langqd score` directory: adds each judge's agreement with the human "
                "scores (MSE, MAE, Kendall, Pearson, Spearman with bootstrap intervals; table and figure)",
                keyword="human_scores",
                required=False,
                metavar="FILE",
            ),
        ),
        "langqd report --evaluation runs/x/evaluate --evaluation runs/x/evaluate-retrieval --out runs/x/report",
    ),
)


def fail(message: str, status: int = 2) -> int:
    print(f"langqd: error: {message}", file=sys.stderr)
    return status


def _runner(stage: str) -> Callable[..., Path]:
    from langqd import pipeline

    runner: Callable[..., Path] = getattr(pipeline, f"run_{stage}")
    return runner


#: The plugin flags of each stage command: ``(flag, config field, help)``; a dotted field is one of a
#: sub-table (``backend.kind``: ``kind`` of ``[<stage>.backend]``). The value is a spec: a built-in name,
#: ``package.module:Attr`` or an installed entry point; see docs/extending/).
PLUGIN_FLAGS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "repertoire": (("--algorithm", "algorithm", "the QD algorithm: novelty-search, map-elites or a plugin"),),
    "describe": (("--backend", "backend.kind", "the LLM backend: offline, openai-compatible, ollama or a plugin"),),
    "deploy": (("--planner", "planner", "who grounds the prompts of targets = 'planned': rule or a plugin"),),
    "evaluate": (
        ("--backend", "backend.kind", "the LLM judge's backend: openai-compatible, ollama or a plugin"),
        ("--judge", "judges", "a judge, repeated for several: event, path, llm or a plugin"),
    ),
}


def _plugin_path() -> None:
    """Put the current directory first on ``sys.path``, as ``python -m langqd`` does, for ``module:Attr`` plugins."""
    import os

    here = os.getcwd()
    if here not in sys.path and "" not in sys.path:
        sys.path.insert(0, here)


def _load_stage_config(stage: str, args: argparse.Namespace) -> Any:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DeprecationWarning)
        config = _read_stage_config(stage, args)
    for warning in caught:  # a setting in its old place (read for one release): say where it goes now
        if issubclass(warning.category, DeprecationWarning):
            print(f"langqd: warning: {warning.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
    return config


def _read_stage_config(stage: str, args: argparse.Namespace) -> Any:
    from langqd.pipeline import STAGES, load_config

    config = load_config(stage, Path(args.config) if args.config else None, preset=args.preset)
    overrides: dict[str, Any] = {"generations": getattr(args, "generations", None)}
    for flag, field, _ in PLUGIN_FLAGS.get(stage, ()):
        overrides[field] = getattr(args, flag.lstrip("-"), None)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides:
        values = config.to_json()
        for field, value in overrides.items():  # "backend.kind": into the sub-table, beside its other keys
            *tables, key = field.split(".")
            target = values
            for table in tables:
                target = target.setdefault(table, {})
            target[key] = value
        config = STAGES[stage].create(**values)
    return config


def _print_summary(stage: str, out: Path) -> None:
    from langqd.pipeline import read_manifest

    manifest = read_manifest(out)
    shown = {k: v for k, v in manifest.summary.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)}
    shown.pop("incomplete", None)  # the reason is printed as the error line
    parts = [f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in list(shown.items())[:8]]
    ended = "done" if manifest.complete else manifest.status
    print(f"{stage}: {ended} ({manifest.elapsed_s:.1f} s)  " + "  ".join(parts))
    print(f"{stage} directory: {out}")


def cmd_stage(command: StageCommand, args: argparse.Namespace) -> int:
    _plugin_path()
    config = _load_stage_config(command.stage, args)  # every value checked before any work
    if command.stage == "train":  # --nproc N: torchrun runs N `langqd train` workers (see langqd.pipeline._torchrun)
        from langqd.pipeline._torchrun import check_processes, join_torchrun, launch_train, launched_by_torchrun

        if launched_by_torchrun():
            join_torchrun(args)
        else:
            check_processes(config, args.nproc, out=Path(args.out), resume=args.resume)
            if args.nproc > 1:
                return launch_train(args, args.nproc)
    positional: list[Any] = []
    keywords: dict[str, Any] = {}
    for item in command.inputs:
        value = getattr(args, item.flag.lstrip("-").replace("-", "_"))
        if value is None:
            continue
        paths: Any = [Path(v) for v in value] if item.many else Path(value)
        if item.keyword is None:
            positional.append(paths)
        else:
            keywords[item.keyword] = paths
    from langqd.errors import IncompleteStageError

    try:
        out = _runner(command.stage)(
            config,
            *positional,
            out=Path(args.out),
            seed=args.seed,
            resume=args.resume,
            progress=not args.quiet,
            **keywords,
        )
    except IncompleteStageError as exc:  # the stage ran to its end with items undone: say so, even with --quiet
        if not args.quiet:
            _print_summary(command.stage, exc.directory)
        return fail(str(exc), 1)
    if not args.quiet:
        _print_summary(command.stage, out)
    return 0
