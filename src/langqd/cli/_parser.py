"""The argument parser: every subcommand, its flags, help and examples."""

from __future__ import annotations

import argparse
from typing import Any, TypeAlias

from langqd._core._options import SAMPLINGS
from langqd.cli._commands import cmd_config_show, cmd_demo, cmd_generate, cmd_layout, cmd_score
from langqd.cli._export import cmd_export
from langqd.cli._stages import COMMANDS, PLUGIN_FLAGS, StageCommand, cmd_stage

__all__ = ["build_parser"]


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
    demo.set_defaults(func=cmd_demo)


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
    for flag, field, text in PLUGIN_FLAGS.get(command.stage, ()):
        action = "append" if field == "judges" else "store"
        table, _, key = field.rpartition(".")
        setting = f"[{command.stage}.{table}] {key}" if table else field
        help_text = f"override the config's {setting}: {text}"
        p.add_argument(flag, metavar="SPEC", action=action, default=None, help=help_text)
    if command.stage == "train":
        p.add_argument(
            "--nproc",
            type=int,
            default=1,
            metavar="N",
            help="train the policy (transformer or steering) with N data-parallel processes on this machine "
            "(DDP over gloo, launched by torchrun; default 1: this process)",
        )
    p.set_defaults(func=lambda args, c=command: cmd_stage(c, args))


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
    gen.set_defaults(func=cmd_generate)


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
    score.set_defaults(func=cmd_score)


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
    lay.set_defaults(func=cmd_layout)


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
    minari.set_defaults(func=cmd_export)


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
    show.set_defaults(func=cmd_config_show)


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
