"""pyribs' MAP-Elites and langqd's Novelty Search on the paper maze, at the same number of evaluations.

What: builds a pyribs MAP-Elites (a 50 x 50 `GridArchive` over the maze, two `GaussianEmitter`s
of different step sizes, a `Scheduler`) and drives it on the paper maze with `ribs_search` (the
solutions are the paper's MLP genomes, the measures their final positions, no objective: pure
diversity); runs langqd's `NoveltySearch` with as many evaluations (pop_size = offspring = the
scheduler's batch, generations = its iterations); prints for both the elites, the coverage of
the reachable maze (`coverage`) and the QD score (`qd_score`, 20 x 20 cells), exports the
Novelty Search repertoire as a pyribs archive (`to_ribs_archive`) and prints its pyribs stats,
and draws both repertoires' final positions side by side on the maze.
Install: pip install -e ".[ribs,plot,fast]"
Run: python examples/10_pyribs.py [--quick] [--out DIR]
Runtime: about 75 s on 2 cores with numba (1000 iterations of 50: 50 000 episodes each; --quick: 10, about 8 s).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from ribs.archives import GridArchive
from ribs.emitters import GaussianEmitter
from ribs.schedulers import Scheduler

from langqd.envs import MazeLayout, paper_layout
from langqd.qd import (
    NoveltySearch,
    NoveltySearchConfig,
    Repertoire,
    coverage,
    genome_size,
    qd_score,
    ribs_search,
    run,
    to_ribs_archive,
)

BATCH = 25  # genomes per emitter and iteration
SIGMAS = (0.05, 0.2)  # one small-step and one large-step Gaussian emitter


def map_elites(layout: MazeLayout, seed: int) -> Scheduler:
    """pyribs MAP-Elites over the maze's BD box; round 1 is uniform genomes in [-1, 1], as Novelty Search's."""
    size = genome_size()
    (x0, y0), (x1, y1) = layout.bd_bounds
    archive = GridArchive(solution_dim=size, dims=(50, 50), ranges=[(x0, x1), (y0, y1)], seed=seed)
    rng = np.random.default_rng(seed)
    emitters = [
        GaussianEmitter(
            archive,
            sigma=sigma,
            initial_solutions=rng.uniform(-1.0, 1.0, (BATCH, size)),
            bounds=[(-1.0, 1.0)] * size,
            batch_size=BATCH,
            seed=seed + i,
        )
        for i, sigma in enumerate(SIGMAS)
    ]
    return Scheduler(archive, emitters)


def report(name: str, repertoire: Repertoire, layout: MazeLayout) -> str:
    """Print a repertoire's elites, coverage and QD score; return a short figure title."""
    cov, score = coverage(repertoire, layout), qd_score(repertoire, layout)
    print(f"{name}: {len(repertoire)} elites, coverage {cov:.1%}, QD score {score:.0f} (filled 20 x 20 cells)")
    return f"{name}\n{len(repertoire)} elites, coverage {cov:.1%}, QD score {score:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="10 iterations instead of 1000")
    parser.add_argument("--out", default="runs/example-pyribs", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    iterations = 10 if args.quick else 1000
    per_round = BATCH * len(SIGMAS)
    layout = paper_layout()
    print(f"budget: {iterations} rounds of {per_round} evaluations = {iterations * per_round} episodes of 400 steps")

    scheduler = map_elites(layout, seed=0)
    ribs = ribs_search(scheduler, iterations, layout=layout, seed=0, progress=not args.quick)
    ribs_title = report("pyribs MAP-Elites", ribs, layout)
    print(f"  its own archive (50 x 50 cells): {scheduler.archive.stats.num_elites} elites")

    config = NoveltySearchConfig(pop_size=per_round, offspring=per_round, generations=iterations)
    result = run(NoveltySearch(config, seed=0), progress=not args.quick)
    assert result.history[-1].evaluations == iterations * per_round, "the same budget for both"
    novelty = result.repertoire
    ns_title = report("langqd Novelty Search", novelty, layout)

    stats = to_ribs_archive(novelty, layout).stats  # one elite per 20 x 20 cell, objective 1
    same = bool(stats.qd_score == qd_score(novelty, layout))
    print(
        f"Novelty Search as a pyribs GridArchive: {stats.num_elites} elites, coverage {float(stats.coverage):.1%} "
        f"of the 400 cells, QD score {float(stats.qd_score):.0f} (the same as qd_score: {same})"
    )

    novelty.save(out / "novelty-search")  # a pyribs search does not resume: keep what it found instead
    ribs.save(out / "pyribs")
    print("repertoires:", out / "pyribs", out / "novelty-search")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from langqd.qd.plots import plot_repertoire
    except ImportError:
        return
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 5.6))
    plot_repertoire(ribs, layout, ax=left, color_by=None)
    plot_repertoire(novelty, layout, ax=right, color_by=None)
    left.set_title(ribs_title, fontsize=10)
    right.set_title(ns_title, fontsize=10)
    fig.suptitle(f"final positions after {iterations * per_round} evaluations each")
    fig.savefig(out / "10_pyribs.png", dpi=110, bbox_inches="tight")
    print("figure:", out / "10_pyribs.png")


if __name__ == "__main__":
    main()
