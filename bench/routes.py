"""Routes per end place: the paper's final-position search against route descriptors, at equal evaluations.

    python bench/routes.py [--generations 1000] [--seed 0] [--out runs/routes]

Each search gets the same budget (``--generations`` x 50 genomes of 400 steps on the paper
maze). For each: coverage (``langqd.qd.coverage``, 20 x 20 reachable cells), elites, and
distinct routes per occupied end cell (``langqd.annotate.route_counts``: the ordered objects a
trajectory passes, per cell of a 10 x 10 grid over the final positions), median, mean, the
fraction of end cells with >= 4 routes, and the distribution. Writes ``<out>/routes.json`` and
each repertoire under ``<out>/<name>/repertoire`` (the training data of a route-aware policy).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from langqd.annotate import Annotator, event_program, route_counts
from langqd.envs import paper_layout
from langqd.qd import MapElites, MapElitesConfig, NoveltySearch, NoveltySearchConfig, QDAlgorithm, coverage, run

SEARCHES: dict[str, Any] = {
    "novelty-search, final position (paper)": lambda seed: NoveltySearch(NoveltySearchConfig(), seed=seed),
    "novelty-search, route (4 points)": lambda seed: NoveltySearch(
        NoveltySearchConfig(descriptor="route", route_points=4), seed=seed
    ),
    "map-elites, final position 50x50": lambda seed: MapElites(MapElitesConfig(), seed=seed),
    "map-elites, route (4 points, 4^6 x 10x10 cells)": lambda seed: MapElites(
        MapElitesConfig(descriptor="route", route_points=4, route_cells=4, cells=(10, 10)), seed=seed
    ),
    "map-elites, route (3 points, 8^4 x 20x20 cells)": lambda seed: MapElites(
        MapElitesConfig(descriptor="route", route_points=3, route_cells=8, cells=(20, 20)), seed=seed
    ),
}


def measure(name: str, algorithm: QDAlgorithm, generations: int, out: Path) -> dict[str, Any]:
    """Run one search, save its repertoire, and count its routes per end cell."""
    t0 = time.perf_counter()
    result = run(algorithm, generations=generations, progress=False)
    seconds = time.perf_counter() - t0
    repertoire = result.repertoire
    slug = "".join(c if c.isalnum() else "-" for c in name).strip("-")
    slug = "-".join(part for part in slug.split("-") if part)
    repertoire.save(out / slug / "repertoire")
    layout = paper_layout()
    programs = [event_program(a) for a in Annotator(layout=layout).annotate_many(repertoire)]
    counts = route_counts(programs, repertoire.bds, low=layout.bd_bounds[0], high=layout.bd_bounds[1])
    row = {
        "search": name,
        "saved": str(out / slug / "repertoire"),
        "evaluations": result.history[-1].evaluations if result.history else 0,
        "seconds": round(seconds, 1),
        "elites": len(repertoire),
        "coverage": round(coverage(repertoire, layout), 4),
        "occupied_end_cells": counts.occupied,
        "routes_per_end_median": counts.median,
        "routes_per_end_mean": round(counts.mean, 2),
        "end_cells_with_4_routes": round(counts.fraction_at_least(4), 3),
        "histogram": counts.histogram(),
    }
    print(json.dumps(row), flush=True)
    return row


def main() -> None:
    """Run every search at the same budget and print one table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--generations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/routes"))
    parser.add_argument("--only", default=None, help="run only the searches whose name contains this text")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = [
        measure(name, make(args.seed), args.generations, args.out)
        for name, make in SEARCHES.items()
        if args.only is None or args.only in name
    ]
    (args.out / "routes.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(f"\n{'search':50s} {'evals':>7s} {'elites':>6s} {'cover':>6s} {'ends':>5s} {'median':>6s} {'>=4':>5s}")
    for r in rows:
        print(
            f"{r['search']:50s} {r['evaluations']:7d} {r['elites']:6d} {r['coverage']:6.3f} "
            f"{r['occupied_end_cells']:5d} {r['routes_per_end_median']:6.1f} {r['end_cells_with_4_routes']:5.2f}"
        )


if __name__ == "__main__":
    main()
