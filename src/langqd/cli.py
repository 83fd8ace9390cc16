"""The ``langqd`` command line: one subcommand per pipeline stage, ``demo`` and ``config show``.

Every stage subcommand reads its settings from the ``[<stage>]`` table of ``--config FILE``
over ``--preset`` (default: the paper's settings), checks them before any work (a bad value
exits with status 2 and a message naming the field, the value and what is allowed), reads
the previous stage's directory and writes its own into ``--out``. The parser is built from
the table :data:`COMMANDS`, so a new subcommand is one more entry.
"""

from __future__ import annotations

import argparse
import errno
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

from langqd._core._options import SAMPLINGS
from langqd.errors import ConfigError, InputError, LangQDError

__all__ = ["COMMANDS", "InputFlag", "StageCommand", "build_parser", "main"]

_EPILOG = """examples:
  langqd demo                                   the whole pipeline on embedded defaults (CPU, offline)
  langqd demo --quick --out runs/q              a reduced run in under two minutes
  langqd demo --out runs/q --resume             continue an interrupted run
  langqd config show train --preset cpu         print a stage's settings as TOML
  langqd generate --prompt "Go to the sofa, then stop on the blue tile." --target 500 100 --out runs/g
                                                the pretrained policy for one prompt; saves the figure

  a pipeline, stage by stage (each --out is the next stage's input):
  langqd repertoire --preset cpu --out runs/x/repertoire
  langqd annotate   --repertoire runs/x/repertoire  --out runs/x/annotate
  langqd describe   --annotations runs/x/annotate   --out runs/x/describe
  langqd train      --descriptions runs/x/describe  --out runs/x/train --preset cpu
  langqd deploy     --train runs/x/train            --out runs/x/deploy --preset cpu
  langqd evaluate   --deployment runs/x/deploy      --out runs/x/evaluate
  langqd report     --evaluation runs/x/evaluate    --out runs/x/report

exit status: 0 done, 1 failed, 2 bad arguments or configuration, 130 interrupted (--resume continues)
"""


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


def _fail(message: str, status: int = 2) -> int:
    print(f"langqd: error: {message}", file=sys.stderr)
    return status


def _extra_models() -> dict[str, str]:
    """The tables besides the stages' own that ``config show`` also prints, and the stage that reads each."""
    from langqd.pipeline import STAGES

    return {table: stage for stage, cls in STAGES.items() for table in cls.EXTRA_TABLES}


def _toml_section(text: str, table: str) -> str:
    """The ``[table]`` part of TOML written by ``to_toml`` (with its ``[table.sub]`` tables)."""
    kept: list[str] = []
    keep = False
    for line in text.splitlines():
        if line.startswith("["):
            name = line.strip("[]")
            keep = name == table or name.startswith(f"{table}.")
        if keep:
            kept.append(line)
    return "\n".join(kept).rstrip("\n") + "\n"


def _runner(stage: str) -> Callable[..., Path]:
    from langqd import pipeline

    runner: Callable[..., Path] = getattr(pipeline, f"run_{stage}")
    return runner


#: The plugin flags of each stage command: ``(flag, config field, help)`` (a spec: a built-in name,
#: ``package.module:Attr`` or an installed entry point; see docs/extending/).
_PLUGIN_FLAGS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "repertoire": (("--algorithm", "algorithm", "the QD algorithm: novelty-search, map-elites or a plugin"),),
    "describe": (("--backend", "backend", "the LLM backend: offline, openai-compatible, ollama or a plugin"),),
    "deploy": (("--planner", "planner", "who grounds the prompts of targets = 'planned': rule or a plugin"),),
    "evaluate": (
        ("--backend", "backend", "the LLM judge's backend: openai-compatible, ollama or a plugin"),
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
    from langqd.pipeline import STAGES, load_config

    config = load_config(stage, Path(args.config) if args.config else None, preset=args.preset)
    overrides: dict[str, Any] = {"generations": getattr(args, "generations", None)}
    for flag, field, _ in _PLUGIN_FLAGS.get(stage, ()):
        overrides[field] = getattr(args, flag.lstrip("-"), None)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if overrides:
        config = STAGES[stage].create(**{**config.to_json(), **overrides})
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


def _cmd_stage(command: StageCommand, args: argparse.Namespace) -> int:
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
        return _fail(str(exc), 1)
    if not args.quiet:
        _print_summary(command.stage, out)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from langqd.demo import DemoSettings, run_demo

    out = Path(args.out) if args.out else Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    layout = Path(args.layout) if args.layout else None
    run_demo(
        DemoSettings(out=out, seed=args.seed, quick=args.quick, resume=args.resume, quiet=args.quiet, layout=layout)
    )
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from langqd.generate import generate

    result = generate(
        args.prompt,
        None if args.target is None else tuple(args.target),
        out=Path(args.out),
        checkpoint=Path(args.checkpoint) if args.checkpoint else None,
        pretrained=args.model,
        rollouts=args.rollouts,
        sampling=args.sampling,
        seed=args.seed,
        layout=Path(args.layout) if args.layout else None,
        any_layout=args.any_layout,
    )
    if not args.quiet:
        errors = ", ".join(f"{e:.1%}" for e in result.bd_errors)
        x, y = result.final_position
        print(f"prompt: {result.prompt}")
        if result.plan is not None:
            print(f"plan: {result.plan.describe()}")
            print(f"end point: ({result.target[0]:.0f}, {result.target[1]:.0f}), world frame (from the plan)")
        else:
            print(f"target: ({result.target[0]:g}, {result.target[1]:g}), world frame")
        print(f"BD error of the {len(result.bd_errors)} rollouts (fraction of the diagonal): {errors}")
        score = "n/a" if result.event_score is None else f"{result.event_score:.2f}"
        passed = ", ".join(result.rollouts[result.best].passed) if result.rollouts else ""
        print(
            f"best rollout {result.best + 1}: ends at ({x:.0f}, {y:.0f}), "
            f"passed {passed or 'no object'}, event-judge score {score}"
        )
        print(f"figure: {result.figure}" if result.figure else "figure skipped: pip install 'langqd[plot]'")
        print(f"summary: {result.summary}")
    return 0


def _cmd_score(args: argparse.Namespace) -> int:
    """Serve the human-scoring page of a deployment until Ctrl-C; the scores go to ``--out``."""
    from urllib.parse import quote

    from langqd.pipeline import ScoreStageConfig, open_scoring

    server = open_scoring(ScoreStageConfig(), Path(args.deployment), out=Path(args.out), port=args.port)
    try:
        url = server.url + (f"?rater={quote(args.rater)}" if args.rater else "")
        done = server.session.progress()
        print(f"scoring page: {url}", flush=True)
        print(
            f"{len(server.session)} items; scores go to {server.session.scores_path} "
            f"({sum(done.values())} already given by {len(done)} rater(s)); Ctrl-C to stop",
            flush=True,
        )
        server.wait()
    finally:
        server.close()
    done = server.session.progress()
    print(f"stopped; scores of {len(done)} rater(s): " + ", ".join(f"{r} {n}" for r, n in done.items()), flush=True)
    return 0


def _cmd_config_show(args: argparse.Namespace) -> int:
    from langqd.pipeline import STAGES, load_config

    extras = _extra_models()
    if args.stage in STAGES:
        print(load_config(args.stage, preset=args.preset).to_toml(), end="")
        return 0
    if args.stage in extras:
        if args.preset is not None:
            return _fail(f"{args.stage} has no presets; --preset applies to the stages {list(STAGES)}")
        stage = extras[args.stage]
        config = load_config(stage)
        print(f"# the [{args.stage}] table, read by `langqd {stage} --config FILE` (see `langqd config show {stage}`)")
        if args.stage == "env":
            print(f"# episode_steps: the [{stage}] table's ({getattr(config, 'episode_steps', '?')}), or set it here")
        if args.stage == "map-elites":
            print(f'# used with [{stage}] algorithm = "map-elites"; generations, layer_sizes, eta, k, ...: [{stage}]')
        print(_toml_section(config.to_toml(), args.stage), end="")
        return 0
    return _fail(f"unknown stage {args.stage!r}; choose from {[*STAGES, *extras]}")


def _cmd_layout(args: argparse.Namespace) -> int:
    from langqd.envs import generate_maze, load_layout, paper_layout, save_layout

    if args.layout_command == "generate":
        spec = str(args.objects)
        objects: int | list[str] = int(spec) if spec.isdigit() else [o.strip() for o in spec.split(",") if o.strip()]
        layout = generate_maze(args.rows, args.cols, loops=args.loops, seed=args.seed, objects=objects, name=args.name)
        out = save_layout(layout, args.out)
        if not args.quiet:
            print(f"{layout!r}\nlayout file: {out}")
        return 0
    layout = paper_layout() if args.file == "paper" else load_layout(args.file)  # "paper": as [env] layout
    try:
        from langqd.envs.plots import plot_layout
    except ImportError:  # pragma: no cover - matplotlib is an optional extra
        return _fail("langqd layout show needs matplotlib: pip install 'langqd[plot]'", 1)
    figure = plot_layout(layout, frame="world")
    figure.savefig(args.out, dpi=150, bbox_inches="tight")
    if not args.quiet:
        print(f"{layout!r}\nfigure: {args.out}")
    return 0


def _export_descriptions(path: Path, source: Path, layout_name: str) -> tuple[list[Any], Path | None]:
    """``export minari --descriptions``: the description records, checked to be of the ``--repertoire`` ``source``.

    ``path`` is a describe stage directory (or its descriptions.jsonl): the repertoire files its
    annotate stage read (SHA-256 in that manifest) must be those of ``source`` (a repertoire
    stage, or a saved Repertoire folder), and a stage ``source`` must have the same maze
    (:func:`~langqd.pipeline.same_world`), else a ConfigError. A describer log outside a stage
    directory records no repertoire: only its layout name is checked. Returns the records and
    the describe stage directory (None for a lone log).
    """
    import hashlib
    import json

    from langqd.llm import read_descriptions
    from langqd.pipeline import find_upstream, read_manifest, require_stage, same_world

    stage_dir = path if path.is_dir() else path.parent
    if not path.exists() or (path.is_dir() and not (path / "manifest.json").is_file()):
        raise InputError(
            f"--descriptions {path} is neither a describe stage directory (manifest.json) nor a describer log; "
            "pass e.g. runs/x/describe"
        )
    if not (stage_dir / "manifest.json").is_file():  # a lone describer log: its header names the layout
        try:
            with open(path, encoding="utf-8") as handle:
                head = json.loads(handle.readline())
        except ValueError:  # not JSON, or not UTF-8: not a describer log, read_descriptions says so
            head = None
        if isinstance(head, dict) and head.get("layout") not in (None, layout_name):
            raise ConfigError(
                f"--descriptions {path} describe trajectories of layout {head.get('layout')!r}, but the repertoire "
                f"{source} was made on {layout_name!r}; pass the descriptions of this repertoire"
            )
        return read_descriptions(path), None
    manifest = require_stage(stage_dir, "describe", what="the --descriptions input", allow_incomplete=True)
    log = manifest.output("descriptions")
    if path.is_file() and path.resolve() != log.resolve():
        raise InputError(f"--descriptions {path} is not the describe stage's log {log}; pass {stage_dir}")
    described = find_upstream(stage_dir, "repertoire")
    staged = (source / "manifest.json").is_file()
    if staged:
        same_world([stage_dir, source], what="the descriptions and the repertoire")
    recorded = dict(read_manifest(find_upstream(stage_dir, "annotate")).inputs["repertoire"]["files"])
    differ = []
    for name, sha in recorded.items():
        if not staged and name.startswith("repertoire/"):
            name = name.removeprefix("repertoire/")  # a saved Repertoire folder holds the stage's repertoire/ files
        elif not staged:
            continue  # layout.json: a saved folder has none; the descriptions' maze is used
        file = source / name
        if not file.is_file():
            differ.append(name)
            continue
        with open(file, "rb") as handle:
            if hashlib.file_digest(handle, "sha256").hexdigest() != sha:
                differ.append(name)
    if differ:
        raise ConfigError(
            f"--descriptions {stage_dir} describe the repertoire {described}, not --repertoire {source} "
            f"({', '.join(differ)} differ from what its annotate stage read); pass the describe stage made "
            "from this repertoire"
        )
    return read_descriptions(log), stage_dir


def _cmd_export(args: argparse.Namespace) -> int:
    """``langqd export minari``: a repertoire (stage directory or saved folder) as a local Minari dataset."""
    import os

    from langqd.envs import MazeConfig, MazeLayout
    from langqd.qd import Repertoire, minari_dataset_exists, to_minari

    source = Path(args.repertoire)
    layout: MazeLayout | None = None  # None: the paper's maze (a saved Repertoire folder records no layout)
    if (source / "manifest.json").is_file():  # a repertoire stage: its recorded layout and [env] settings
        from langqd.pipeline import require_stage, run_world

        manifest = require_stage(source, "repertoire", what="the --repertoire input")
        repertoire = Repertoire.load(manifest.output("repertoire"))
        world = run_world(source)  # not the config again: a relative layout path was relative to another cwd
        layout, maze = world.layout, world.maze
    elif (source / "repertoire.json").is_file():  # a folder written by Repertoire.save
        repertoire = Repertoire.load(source)
        maze = MazeConfig(episode_steps=repertoire.steps)
    else:
        raise InputError(
            f"--repertoire {source} is neither a repertoire stage directory (manifest.json) nor a saved "
            "Repertoire (repertoire.json); pass e.g. runs/x/repertoire"
        )
    descriptions: list[Any] | None = None
    if args.descriptions is not None:
        descriptions, described = _export_descriptions(Path(args.descriptions), source, repertoire.layout_name)
        if layout is None and described is not None:  # a saved folder: the maze its descriptions' run recorded
            from langqd.pipeline import run_world

            world = run_world(described)
            layout, maze = world.layout, world.maze.model_copy(update={"episode_steps": repertoire.steps})
    root = os.environ.get("MINARI_DATASETS_PATH") or None  # made absolute: Minari breaks on a relative one
    try:
        exists = minari_dataset_exists(args.dataset_id, root=root)
    except ImportError as exc:
        return _fail(str(exc), 1)
    if exists and not args.overwrite:
        return _fail(
            f"the Minari dataset {args.dataset_id!r} exists already (under $MINARI_DATASETS_PATH or "
            "~/.minari/datasets); pass --overwrite to replace it, or choose another --dataset-id"
        )
    dataset = to_minari(
        repertoire,
        args.dataset_id,
        descriptions=descriptions,
        root=root,
        layout=layout,
        config=maze,
        overwrite=args.overwrite,
        progress=not args.quiet,
    )
    if not args.quiet:
        texts = (  # one record per described elite (to_minari refused duplicates)
            "" if descriptions is None else f", {len(descriptions)} of them with a description"
        )
        print(
            f"minari: wrote {dataset.total_episodes} episodes ({dataset.total_steps} steps){texts} as "
            f"{args.dataset_id!r}; load it with minari.load_dataset(...), rebuild the env (its layout recorded in "
            "the dataset) with dataset.recover_environment()"
        )
    return 0


def _common(p: argparse.ArgumentParser, *, out_required: bool) -> None:
    p.add_argument(
        "--out", required=out_required, metavar="DIR", help="output directory (created; must be empty unless --resume)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out (same settings)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or summary")


#: The parser's sub-command table (what ``add_subparsers`` returns).
_Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"


def _installed_version() -> str:
    """The installed distribution's version (the source tree's when it was never installed)."""
    from importlib.metadata import PackageNotFoundError, version

    from langqd import __version__

    try:
        return version("langqd")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return __version__


def _add_demo(sub: _Subparsers) -> None:
    """The ``demo`` command."""
    demo = sub.add_parser(
        "demo",
        help="run the whole pipeline on embedded defaults (no network, no key, no GPU)",
        description="Run every stage on embedded defaults into one run directory and print a summary.",
        epilog="examples:\n  langqd demo --out runs/demo\n  langqd demo --quick --out runs/q\n"
        "  langqd demo --out runs/demo --resume",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(demo, out_required=False)
    demo.add_argument("--quick", action="store_true", help="a reduced run that finishes in under two minutes")
    demo.add_argument(
        "--layout", metavar="FILE", help="a layout file (langqd layout generate) instead of the paper's maze"
    )
    demo.set_defaults(func=_cmd_demo)


def _add_stage_command(sub: _Subparsers, command: StageCommand) -> None:
    """One stage command (``repertoire``, ..., ``report``) of :data:`COMMANDS`."""
    p = sub.add_parser(
        command.stage,
        help=command.help,
        description=command.help[0].upper() + command.help[1:] + ".",
        epilog=f"example:\n  {command.example}\n\nsee the settings: langqd config show {command.stage}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    for item in command.inputs:
        kwargs: dict[str, Any] = {"metavar": item.metavar, "help": item.help}
        if item.many:
            kwargs["action"] = "append"
        p.add_argument(item.flag, required=item.required, **kwargs)
    _common(p, out_required=True)
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help=f"TOML file with a [{command.stage}] table (over the preset)"
        + (", [env] and [map-elites]" if command.stage == "repertoire" else "")
        + "; other stages' tables may sit beside it, a table no stage reads is refused",
    )
    p.add_argument("--preset", choices=("paper", "cpu"), default=None, help="start from this preset (default: paper)")
    if command.stage == "repertoire":
        p.add_argument("--generations", type=int, default=None, help="override the config's generations")
    for flag, field, text in _PLUGIN_FLAGS.get(command.stage, ()):
        action = "append" if field == "judges" else "store"
        p.add_argument(flag, metavar="SPEC", action=action, default=None, help=f"override the config's {field}: {text}")
    if command.stage == "train":
        p.add_argument(
            "--nproc",
            type=int,
            default=1,
            metavar="N",
            help="train the policy (transformer or steering) with N data-parallel processes on this machine "
            "(DDP over gloo, launched by torchrun; default 1: this process)",
        )
    p.set_defaults(func=lambda args, c=command: _cmd_stage(c, args))


def _add_stage_commands(sub: _Subparsers) -> None:
    """Every stage command, in pipeline order."""
    for command in COMMANDS:
        _add_stage_command(sub, command)


def _add_generate(sub: _Subparsers) -> None:
    """The ``generate`` command."""
    gen = sub.add_parser(
        "generate",
        help="roll out the pretrained (or a trained) policy for one prompt (and target); save the figure",
        description="Condition a trained policy on one prompt (grounded into a plan: the places to pass, in order, "
        "and the end) or on a prompt and a target position, roll it out in the paper's maze, save every rollout as "
        "a figure (generate.png, with the plan drawn) and a JSON summary.",
        epilog="examples:\n"
        '  langqd generate --prompt "Go to the sofa, passing by the statue." --out runs/g\n'
        '  langqd generate --prompt "Go to the sofa, then stop on the blue tile." --target 500 100 --out runs/g\n'
        '  langqd generate --prompt "Stop near the fridge." --target 120 480 --checkpoint runs/x/train/run/best '
        "--rollouts 3 --out runs/g2\n\n"
        "targets are world-frame positions (x, y in [0, 600]; y grows downwards, the start is at (60, 450))",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    gen.add_argument("--prompt", required=True, help="the instruction, in quotes")
    gen.add_argument(
        "--target", nargs=2, type=float, metavar=("X", "Y"), help="target final position (default: the plan's end)"
    )
    gen.add_argument("--out", required=True, help="directory for generate.png and generate.json")
    gen.add_argument("--model", default="paper-maze", help="a pretrained checkpoint name (default paper-maze)")
    gen.add_argument(
        "--checkpoint", metavar="DIR", help="a checkpoint directory instead (a train stage's: <train>/run/best)"
    )
    gen.add_argument(
        "--layout",
        metavar="FILE",
        help="the layout file to deploy on (default: the checkpoint's own; another one is refused unless --any-layout)",
    )
    gen.add_argument(
        "--any-layout",
        action="store_true",
        help="run a steering checkpoint on a --layout it was not trained on (zero-shot transfer)",
    )
    gen.add_argument("--rollouts", type=int, default=5, help="rollouts, the best by BD error is judged (default 5)")
    gen.add_argument("--sampling", choices=SAMPLINGS, default="sample", help="default sample")
    gen.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    gen.add_argument("--quiet", action="store_true", help="print nothing")
    gen.set_defaults(func=_cmd_generate)


def _add_score(sub: _Subparsers) -> None:
    """The ``score`` command."""
    score = sub.add_parser(
        "score",
        help="serve the human-scoring page of a deployment (loopback only; resumable)",
        description="Serve a local web page where raters score how well the best rollout of every case of a "
        "deployment follows its prompt (0-10). Scores are saved in --out as they are given (fsynced), and a "
        "restart on the same --out continues where each rater stopped. Only 127.0.0.1 is served: the page has "
        "no authentication (forward the port, e.g. ssh -L, for a remote rater).",
        epilog="examples:\n  langqd score --deployment runs/x/deploy --out runs/x/score --port 8000 --rater alice\n"
        "  langqd report --evaluation runs/x/evaluate --human-scores runs/x/score/scores.jsonl --out runs/x/report",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    score.add_argument("--deployment", required=True, metavar="DIR", help="the deploy stage directory to score")
    score.add_argument("--out", required=True, metavar="DIR", help="the score directory (scores.jsonl; reused)")
    score.add_argument("--port", type=int, default=8000, help="loopback port (default 8000; 0: any free port)")
    score.add_argument("--rater", metavar="NAME", help="open the page as this rater (else the page asks)")
    score.set_defaults(func=_cmd_score)


def _add_layout(sub: _Subparsers) -> None:
    """The ``layout generate`` and ``layout show`` commands."""
    lay = sub.add_parser("layout", help="write a generated maze as a layout file, or draw one")
    lay_sub = lay.add_subparsers(dest="layout_command", required=True, metavar="ACTION")
    lgen = lay_sub.add_parser(
        "generate",
        help="a seeded cell maze as a layout file (JSON, see docs/formats.md)",
        epilog="examples:\n  langqd layout generate --seed 3 --out maze.json\n"
        "  langqd layout generate --seed 3 --rows 4 --cols 6 --loops 2 --objects lamp,piano,aquarium --out maze.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    lgen.add_argument("--seed", type=int, default=0, help="random seed (default 0); same seed, same maze")
    lgen.add_argument("--rows", type=int, default=5, help="cell rows (default 5)")
    lgen.add_argument("--cols", type=int, default=5, help="cell columns (default 5)")
    lgen.add_argument("--loops", type=int, default=0, help="extra walls removed to make cycles (default 0)")
    lgen.add_argument("--objects", default="12", help="a count (household names) or comma-separated names (default 12)")
    lgen.add_argument("--name", default=None, help="the layout's name (default: from the settings)")
    lgen.add_argument("--out", required=True, metavar="FILE.json", help="the layout file to write")
    lgen.add_argument("--quiet", action="store_true", help="print nothing")
    lshow = lay_sub.add_parser(
        "show",
        help="draw a layout file (or the paper's maze: paper): walls, tiles, named objects, start (world frame)",
        epilog="examples:\n  langqd layout show maze.json --out maze.png\n  langqd layout show paper --out paper.png",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    lshow.add_argument("file", metavar="FILE.json", help="a layout file, or paper (the paper's maze)")
    lshow.add_argument("--out", required=True, metavar="FILE.png", help="the figure to write")
    lshow.add_argument("--quiet", action="store_true", help="print nothing")
    lay.set_defaults(func=_cmd_layout)


def _add_export(sub: _Subparsers) -> None:
    """The ``export minari`` command."""
    export = sub.add_parser("export", help="write a repertoire in another ecosystem's format (Minari)")
    export_sub = export.add_subparsers(dest="export_command", required=True, metavar="FORMAT")
    minari = export_sub.add_parser(
        "minari",
        help="a repertoire as a local Minari offline-RL dataset (one episode per elite; extra minari)",
        description="Write a repertoire as a local Minari dataset: one episode per elite, the actions the "
        "simulator applied, on the layout and [env] settings the repertoire stage recorded, and an env_spec "
        "(the layout embedded) that dataset.recover_environment() turns back into the maze. With --descriptions, "
        "each described elite's text (and its style) goes into its episode's metadata ('description'). "
        "Minari keeps datasets under $MINARI_DATASETS_PATH (default ~/.minari/datasets).",
        epilog="examples:\n  langqd export minari --repertoire runs/x/repertoire --dataset-id langqd/maze-v0\n"
        "  langqd export minari --repertoire runs/x/repertoire --descriptions runs/x/describe "
        "--dataset-id langqd/maze-text-v0\n"
        "  MINARI_DATASETS_PATH=data/minari langqd export minari --repertoire runs/x/repertoire "
        "--dataset-id langqd/maze-v0 --overwrite",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    minari.add_argument(
        "--repertoire", required=True, metavar="DIR", help="a repertoire stage directory, or a saved Repertoire"
    )
    minari.add_argument("--dataset-id", required=True, metavar="ID", help="Minari id, e.g. langqd/maze-v0")
    minari.add_argument(
        "--descriptions",
        default=None,
        metavar="DIR",
        help="a describe stage directory (or its descriptions.jsonl) of this repertoire: the texts go into "
        "the episodes' metadata",
    )
    minari.add_argument("--overwrite", action="store_true", help="replace an existing dataset with this id")
    minari.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    minari.set_defaults(func=_cmd_export)


def _add_config(sub: _Subparsers) -> None:
    """The ``config show`` command."""
    cfg = sub.add_parser("config", help="inspect configurations")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = cfg_sub.add_parser(
        "show",
        help="print a stage's settings as TOML",
        epilog="examples:\n  langqd config show train --preset cpu > train.toml\n  langqd config show env",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    show.add_argument(
        "stage", help="a stage (repertoire, annotate, ..., report), or env / map-elites (repertoire tables)"
    )
    show.add_argument("--preset", choices=("paper", "cpu"), default=None, help="the preset to show (default: paper)")
    show.set_defaults(func=_cmd_config_show)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="langqd",
        description="Language-grounded generative Quality-Diversity: the pipeline as command-line stages.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"langqd {_installed_version()}",
        help="print the installed version and exit",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_demo(sub)
    _add_stage_commands(sub)
    _add_generate(sub)
    _add_score(sub)
    _add_layout(sub)
    _add_export(sub)
    _add_config(sub)
    return parser


def _not_utf8(argv: Sequence[str]) -> str | None:
    """The message for the first argument that is not valid UTF-8 (None: every one is).

    Python passes the bytes of such an argument as lone surrogates (``surrogateescape``); every
    text argument (prompts, names, paths: they end up in UTF-8 files) is checked here, in one place.
    """
    for index, arg in enumerate(argv):
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError:
            pass
        else:
            continue
        try:
            shown = arg.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        except UnicodeEncodeError:  # a surrogate that no byte gave (passed from Python)
            shown = arg.encode("utf-8", "backslashreplace").decode("ascii")
        if arg.startswith("--") and "=" in arg:
            name, shown = f"the value of {arg.split('=', 1)[0]}", shown.split("=", 1)[1]
        elif index > 0 and argv[index - 1].startswith("-"):
            name = f"the value of {argv[index - 1]}"
        else:
            name = f"argument {index + 1}"
        return (
            f"{name} is not valid UTF-8 ('{shown}'); langqd reads text arguments (prompts, names, paths) "
            "as UTF-8: convert it (e.g. iconv -t utf-8) or set a UTF-8 locale in the terminal"
        )
    return None


#: errno of a failed write -> what to do about it (the path is named before).
_WRITE_ERRORS: dict[int, str] = {
    errno.ENOSPC: "the disk is full: free some space or choose another --out",
    errno.EDQUOT: "the disk quota is used up: free some space or choose another --out",
    errno.EFBIG: "the file is larger than allowed (ulimit -f): raise the limit or choose another --out",
    errno.EROFS: "the file system is read-only: choose another --out",
    errno.EACCES: "no permission: change the permissions or choose another --out",
    errno.EPERM: "not permitted: change the permissions or choose another --out",
    errno.ENOTDIR: "a part of the path is a file, not a folder: choose another --out",
    errno.EEXIST: "a file is in the way of a folder: choose another --out",
    errno.EISDIR: "the path is a folder: choose another --out",
    errno.ENAMETOOLONG: "the name is too long: choose another --out",
}
#: The temporary file of an atomic write (``langqd._core._io``): ``.NAME.XXXXXXXX.tmp`` beside NAME.
_TEMP_FILE = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]{8}\.tmp$")


def _os_error(exc: OSError, args: argparse.Namespace) -> str:
    """One line for an :class:`OSError`: the path, the system's reason and what to do."""
    reason = exc.strerror or str(exc)
    path: str | None = None
    if exc.filename is not None:
        found = Path(str(exc.filename))
        temp = _TEMP_FILE.match(found.name)
        path = str(found.with_name(temp["name"])) if temp else str(found)
    hint = _WRITE_ERRORS.get(exc.errno or 0)
    if hint is None:
        return f"cannot use {path}: {reason}" if path else reason
    if path is None and getattr(args, "out", None) is not None:  # a failed write() names no file
        path = str(args.out)
    resume = "; what was written is intact: run the same command with --resume to continue"
    return (
        f"cannot write {path or 'the output'}: {reason} \N{EM DASH} {hint}{resume if hasattr(args, 'resume') else ''}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``langqd`` command; returns the exit status (2 for bad arguments or configuration).

    Every text argument must be valid UTF-8 (exit 2 otherwise). An :class:`OSError` (a full disk, a
    read-only or non-folder ``--out``, a file over ``ulimit -f``) is one line naming the path and
    what to do, with exit status 1; the atomic writes leave a resumable run.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    problem = _not_utf8(argv)
    if problem is not None:
        return _fail(problem, 2)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, InputError) as exc:
        return _fail(str(exc), 2)
    except LangQDError as exc:
        return _fail(str(exc), 1)
    except OSError as exc:
        return _fail(_os_error(exc, args), 1)
    except KeyboardInterrupt:
        print("\ninterrupted: run again with --resume to continue", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
