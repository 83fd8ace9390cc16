"""A new semantic environment: a generated maze dressed up as a garden, checked, searched, described.

What: generates a seeded 4 x 4 maze with loops (`generate_maze`), replaces its semantic
layer with our own (2 x 2 ground tiles and seven garden objects with aliases, placed at
the centres of distinct cells), checks the environment against the `SemanticEnv` /
`SemanticLayout` contract (`check_semantic_env`), runs a short Novelty Search in it,
measures the coverage of the reachable area, and annotates and describes a few
trajectories in the new vocabulary: every later stage works unchanged on a new layout.
Install: pip install -e ".[plot,fast]"
Run: python examples/custom_environment.py [--quick] [--out DIR]
Runtime: about 15 s on 2 cores (--quick: about 5 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
from pathlib import Path

import numpy as np

from langqd.annotate import Annotator, event_program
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
)
from langqd.llm import STYLES, TemplateBackend, build_request
from langqd.qd import NoveltySearch, NoveltySearchConfig, coverage, evaluate_genomes, run

#: The garden's objects: name and aliases (describers may use either; judges read both).
GARDEN_OBJECTS = (
    ("fountain", ("water feature",)),
    ("bench", ("park bench",)),
    ("oak tree", ("oak",)),
    ("flower bed", ("flowers",)),
    ("greenhouse", ("glasshouse",)),
    ("pond", ()),
    ("sundial", ()),
)


def garden_layout(rows: int = 4, cols: int = 4, *, loops: int = 3, seed: int = 3) -> MazeLayout:
    """A generated maze (walls and start) with a garden's semantic layer instead of the household one."""
    maze = generate_maze(rows, cols, loops=loops, seed=seed, objects=0)
    # The interior, in the annotation frame (200 x 200, y north): inside the 30-unit border (10 annotation units).
    low, high = 10.0, maze.annotation_size - 10.0
    cell_w, cell_h = (high - low) / cols, (high - low) / rows
    start_xy = maze.to_annotation_frame(np.array([maze.start.x, maze.start.y]))
    start_cell = (int((high - start_xy[1]) // cell_h), int((start_xy[0] - low) // cell_w))  # (row from north, col)
    cells = [(r, c) for r in range(rows) for c in range(cols) if (r, c) != start_cell]
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(cells), size=len(GARDEN_OBJECTS), replace=False)
    objects = tuple(
        SemanticObject(name, (low + (cells[k][1] + 0.5) * cell_w, high - (cells[k][0] + 0.5) * cell_h), aliases)
        for (name, aliases), k in zip(GARDEN_OBJECTS, picks, strict=True)
    )
    tiles = TileGrid((("green", "blue"), ("brown", "gray")), bounds=(low, low, high, high))  # row 0 is the north
    # MazeLayout validates on construction: an object or the start inside a wall raises LayoutError.
    return dataclasses.replace(maze, name=f"garden-{rows}x{cols}-seed{seed}", tiles=tiles, objects=objects)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="30 generations instead of 150")
    parser.add_argument("--out", default="runs/example-custom-environment", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    garden = garden_layout()
    assert isinstance(garden, SemanticLayout)
    print(garden)
    for obj in garden.objects:
        print(f"  {obj.name:<11} at {obj.position} on the {garden.tile_at(obj.position)} tile, aliases {obj.aliases}")

    maze = MazeConfig()  # the paper's robot and 400-step episodes
    check_semantic_env(SemanticMazeEnv(layout=garden, config=maze))  # raises AssertionError naming a broken rule
    print("check_semantic_env: the garden env satisfies the SemanticEnv / SemanticLayout contract")
    print(f"reachable area: {reachable_mask(garden).mean():.0%} of the square")

    # Stage 2 in the new maze: the same Novelty Search, evaluated in the garden.
    generations = 30 if args.quick else 150
    evaluate = functools.partial(evaluate_genomes, layout=garden, config=maze)
    result = run(
        NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, evaluate=evaluate, progress=False
    )
    repertoire = result.repertoire
    print(
        f"Novelty Search, {generations} generations: {len(repertoire)} elites, "
        f"coverage of the reachable garden {coverage(repertoire, garden):.1%}"
    )

    # Stages 3 and 4 in the new vocabulary, unchanged: annotate, then describe one route per style.
    annotations = Annotator(layout=garden).annotate_many(repertoire)
    busiest = sorted(annotations, key=lambda a: -len(event_program(a).objects))[:3]
    backend = TemplateBackend(seed=0)
    for annotation, style in zip(busiest, STYLES, strict=True):
        program = event_program(annotation)
        text = backend.complete(build_request(annotation, program, style, layout=garden, seed=0)).text
        print(f"  #{annotation.trajectory_index}: {program.summary()}\n    {style}: {text}")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from langqd.envs.plots import plot_layout
        from langqd.qd.plots import plot_repertoire
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    fig, (ax_paths, ax_bds) = plt.subplots(1, 2, figsize=(12, 6))
    picks = [a.trajectory_index for a in busiest]
    plot_layout(garden, [repertoire.trajectories()[i] for i in picks], ax=ax_paths, color_by="trajectory")
    ax_paths.set_title("the garden: three trajectories that pass the most objects")
    plot_repertoire(repertoire, garden, ax=ax_bds, frame="annotation")
    ax_bds.set_title(f"{len(repertoire)} Novelty Search elites (final positions)")
    fig.tight_layout()
    fig.savefig(out / "custom_environment.png", dpi=110)
    print("figure:", out / "custom_environment.png")


if __name__ == "__main__":
    main()
