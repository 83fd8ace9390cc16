"""A new semantic environment, end to end: a generated maze dressed up as a garden, through the whole pipeline.

What: generates a seeded 4 x 4 maze with loops (`generate_maze`), replaces its semantic
layer with our own (2 x 2 ground tiles and seven garden objects with aliases, none of the
paper's names, placed at the centres of distinct cells), checks the environment against the
`SemanticEnv` / `SemanticLayout` contract (`check_semantic_env`) and writes it as a layout
file (`save_layout`). Then every pipeline stage runs on it from Python, exactly as the
`langqd <stage>` commands would with `[env] layout = "garden.json"`: repertoire (Novelty
Search in the garden), annotate, describe (offline grammar), train (the steering policy),
deploy, evaluate (event and path judges) and report. The stages take the garden from the
repertoire stage's recorded layout, never from a default: the descriptions, judgements and
report speak of fountains and greenhouses.
Install: pip install -e ".[plot,fast]"
Run: python examples/custom_environment.py [--quick] [--out DIR]
Runtime: about 30 s on 2 cores (--quick: about 10 s).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from langqd.envs import (
    MazeConfig,
    MazeLayout,
    SemanticLayout,
    SemanticMazeEnv,
    SemanticObject,
    TileGrid,
    check_semantic_env,
    generate_maze,
    reachable_mask,
    save_layout,
)
from langqd.llm import read_descriptions
from langqd.pipeline import (
    AnnotateStageConfig,
    DeployStageConfig,
    DescribeStageConfig,
    EvaluateStageConfig,
    RepertoireStageConfig,
    ReportStageConfig,
    TrainStageConfig,
    read_judgements,
    read_manifest,
    run_annotate,
    run_deploy,
    run_describe,
    run_evaluate,
    run_repertoire,
    run_report,
    run_train,
    run_world,
)

#: The garden's objects: name and aliases (describers may use either; judges read both).
GARDEN_OBJECTS = (
    ("fountain", ("water feature",)),
    ("bench", ("park bench",)),
    ("oak tree", ("oak",)),
    ("rose bush", ("roses",)),
    ("greenhouse", ("glasshouse",)),
    ("pond", ()),
    ("sundial", ()),
)


def garden_layout(rows: int = 4, cols: int = 4, *, loops: int = 3, seed: int = 3) -> MazeLayout:
    """A generated maze (walls and start) with a garden's semantic layer instead of the household one."""
    maze = generate_maze(rows, cols, loops=loops, seed=seed, objects=0)
    # The interior, in the world frame (x right, y down, like the walls and the start): inside the 30-unit border.
    low, high = 30.0, maze.world_size - 30.0
    cell_w, cell_h = (high - low) / cols, (high - low) / rows
    start_cell = (int((maze.start.y - low) // cell_h), int((maze.start.x - low) // cell_w))  # (row from north, col)
    cells = [(r, c) for r in range(rows) for c in range(cols) if (r, c) != start_cell]
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(cells), size=len(GARDEN_OBJECTS), replace=False)
    objects = tuple(  # each at its cell's centre; row 0 is the northern (top) row, the smallest y
        SemanticObject(name, (low + (cells[k][1] + 0.5) * cell_w, low + (cells[k][0] + 0.5) * cell_h), aliases)
        for (name, aliases), k in zip(GARDEN_OBJECTS, picks, strict=True)
    )
    tiles = TileGrid((("green", "blue"), ("brown", "gray")), bounds=(low, low, high, high))  # row 0: the north (top)
    # MazeLayout validates on construction: an object or the start inside a wall raises LayoutError.
    return dataclasses.replace(maze, name=f"garden-{rows}x{cols}-seed{seed}", tiles=tiles, objects=objects)


def stage_configs(layout_file: Path, *, quick: bool) -> dict[str, Any]:
    """Every stage's configuration: the ``cpu`` presets, shrunk (like ``langqd demo --quick``) when ``quick``."""
    steps = 12 if quick else 300
    trainer = {
        "max_steps": steps,
        "warmup_steps": max(1, steps // 10),
        "n_traj": 8,
        "steps_per_traj": 4,
        "eval_every": steps,
        "val_cases": 8,
        "checkpoint_every": max(1, steps // 2),
        "log_every": max(1, steps // 4),
        "num_threads": 1,
    }
    steering = {"hidden": 64, "n_block": 2, "cross_at": [1]}
    cases, rollouts = (6, 2) if quick else (20, 3)
    return {
        # [env] layout = "<the layout file>": the one setting that moves the whole pipeline to the garden
        "repertoire": RepertoireStageConfig.cpu(generations=40 if quick else 300, env={"layout": str(layout_file)}),
        "annotate": AnnotateStageConfig.cpu(),
        "describe": DescribeStageConfig.cpu(),
        "train": TrainStageConfig.cpu(max_val_rows=8, steering=steering, steering_trainer=trainer),
        "deploy": DeployStageConfig.cpu(max_cases=cases, n_rollouts=rollouts, num_threads=1),
        "evaluate": EvaluateStageConfig.cpu(),
        "report": ReportStageConfig.cpu(title="the garden maze", gallery=3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="tiny budgets everywhere (like `langqd demo --quick`)")
    parser.add_argument("--out", default="runs/example-custom-environment", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    garden = garden_layout()
    assert isinstance(garden, SemanticLayout)
    print(garden)
    for obj in garden.objects:
        print(f"  {obj.name:<11} at {obj.position} on the {garden.tile_at(obj.position)} tile, aliases {obj.aliases}")
    check_semantic_env(SemanticMazeEnv(layout=garden, config=MazeConfig()))  # AssertionError names a broken rule
    print("check_semantic_env: the garden env satisfies the SemanticEnv / SemanticLayout contract")
    print(f"reachable area: {reachable_mask(garden).mean():.0%} of the square")
    layout_file = save_layout(garden, out / "garden.json")  # what `langqd layout generate --out` writes
    print(f"layout file: {layout_file}")

    # The whole pipeline, one stage directory each; resume=True: a rerun with the same settings continues.
    configs = stage_configs(layout_file, quick=args.quick)
    common: dict[str, Any] = {"seed": 0, "resume": True, "progress": False}
    rep = run_repertoire(configs["repertoire"], out=out / "repertoire", **common)
    ann = run_annotate(configs["annotate"], rep, out=out / "annotate", **common)
    desc = run_describe(configs["describe"], ann, out=out / "describe", **common)
    train = run_train(configs["train"], desc, out=out / "train", **common)
    dep = run_deploy(configs["deploy"], train, out=out / "deploy", **common)
    ev = run_evaluate(configs["evaluate"], dep, out=out / "evaluate", **common)
    report = run_report(configs["report"], [ev], out=out / "report", **common)

    world = run_world(report)  # every stage took the maze from the repertoire stage's record
    summary = read_manifest(rep).summary
    print(f"pipeline on {world.layout.name!r}: {summary.get('elites', '?')} elites in {rep}")
    names = [o.name for o in garden.objects]
    descriptions = read_descriptions(read_manifest(desc).output("descriptions"))
    naming = [d for d in descriptions if any(name in d.text for name in names)]
    print(f"descriptions naming the garden's objects: {len(naming)} of {len(descriptions)}, e.g.")
    for d in naming[:3]:
        print(f"  {d.style}: {d.text}")
    event = read_judgements(ev)["event"]
    print(f"event judge, {len(event)} held-out cases: mean score {np.mean([j.score for j in event]):.2f}")
    print(f"report: {report / 'report.md'} (figures in {report / 'figures'})")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from langqd.envs.plots import plot_layout
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    fig, ax = plt.subplots(figsize=(6, 6))
    plot_layout(garden, ax=ax)
    ax.set_title(garden.name)
    fig.tight_layout()
    fig.savefig(out / "custom_environment.png", dpi=110)
    print("figure:", out / "custom_environment.png")


if __name__ == "__main__":
    main()
