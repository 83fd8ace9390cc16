"""The other commands: ``demo``, ``generate``, ``score``, ``config show`` and ``layout``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from langqd.cli._stages import fail

__all__ = ["cmd_config_show", "cmd_demo", "cmd_generate", "cmd_layout", "cmd_score"]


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


def cmd_demo(args: argparse.Namespace) -> int:
    from langqd.demo import DemoSettings, run_demo

    out = Path(args.out) if args.out else Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    layout = Path(args.layout) if args.layout else None
    run_demo(
        DemoSettings(out=out, seed=args.seed, quick=args.quick, resume=args.resume, quiet=args.quiet, layout=layout)
    )
    return 0


def cmd_generate(args: argparse.Namespace) -> int:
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


def cmd_score(args: argparse.Namespace) -> int:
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


def cmd_config_show(args: argparse.Namespace) -> int:
    from langqd.pipeline import STAGES, load_config

    extras = _extra_models()
    if args.stage in STAGES:
        print(load_config(args.stage, preset=args.preset).to_toml(), end="")
        return 0
    if args.stage in extras:
        if args.preset is not None:
            return fail(f"{args.stage} has no presets; --preset applies to the stages {list(STAGES)}")
        stage = extras[args.stage]
        config = load_config(stage)
        print(f"# the [{args.stage}] table, read by `langqd {stage} --config FILE` (see `langqd config show {stage}`)")
        if args.stage == "env":
            print(f"# episode_steps: the [{stage}] table's ({getattr(config, 'episode_steps', '?')}), or set it here")
        if args.stage == "map-elites":
            print(f'# used with [{stage}] algorithm = "map-elites"; generations, layer_sizes, eta, k, ...: [{stage}]')
        print(_toml_section(config.to_toml(), args.stage), end="")
        return 0
    return fail(f"unknown stage {args.stage!r}; choose from {[*STAGES, *extras]}")


def cmd_layout(args: argparse.Namespace) -> int:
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
        return fail("langqd layout show needs matplotlib: pip install 'langqd[plot]'", 1)
    figure = plot_layout(layout, frame="world")
    figure.savefig(args.out, dpi=150, bbox_inches="tight")
    if not args.quiet:
        print(f"{layout!r}\nfigure: {args.out}")
    return 0
