"""Semantic annotation: what a trajectory passed near, on which side, over which tiles.

What: runs a short Novelty Search on the paper maze, annotates every trajectory of the
repertoire (the function eta of the paper: a point every 40 steps plus the last, the
objects within 30 units with their compass relation, the tile colour), prints a few
annotations and their event programs (the route as an ordered list of places), counts
which objects and tiles the repertoire visits, saves the annotations as JSON Lines and
draws four annotated trajectories next to the visit counts.
Install: pip install -e ".[plot]"
Run: python examples/03_annotate.py [--quick] [--out DIR]
Runtime: about 15 s on 2 cores (--quick: about 4 s).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from pathlib import Path

import numpy as np

from langqd.annotate import Annotation, Annotator, event_program
from langqd.envs import paper_layout
from langqd.qd import NoveltySearch, NoveltySearchConfig, run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="20 generations instead of 200")
    parser.add_argument("--out", default="runs/example-annotate", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout = paper_layout()

    # Stage 2 in one call: a small Novelty Search repertoire (400-step episodes, paper maze).
    generations = 20 if args.quick else 200
    repertoire = run(NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, progress=False).repertoire
    print(f"repertoire: {len(repertoire)} elites after {generations} generations")

    # Stage 3: annotate every trajectory at once (vectorized over the whole repertoire).
    start = time.perf_counter()
    annotations = Annotator(layout=layout).annotate_many(repertoire)
    print(f"annotated {len(annotations)} trajectories in {time.perf_counter() - start:.2f} s")

    first = annotations[0]
    print("first annotation:", first)
    for point in first.to_json()[:3]:
        print("   ", point)

    programs = [event_program(a) for a in annotations]
    print("event programs (the route, in order):")
    for program in programs[:5]:
        print("   ", program.summary())

    # Which objects and tiles does the repertoire pass? (counted once per trajectory)
    objects = Counter(name for p in programs for name in set(p.objects))
    tiles = Counter(name for p in programs for name in set(p.tiles))
    idle = sum(p.idle for p in programs)
    print("objects visited (trajectories):", dict(objects.most_common()))
    print("tiles crossed (trajectories):", dict(tiles.most_common()))
    print(f"idle trajectories (never leave the start area): {idle} of {len(programs)}")

    # Annotations on disk: one versioned record per line; they read back equal.
    path = out / "annotations.jsonl"
    path.write_text("".join(json.dumps(a.to_dict(), sort_keys=True) + "\n" for a in annotations), encoding="utf-8")
    reloaded = [Annotation.from_dict(json.loads(line)) for line in path.read_text(encoding="utf-8").splitlines()]
    assert reloaded == annotations
    print("annotations:", path)

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from langqd.envs.plots import plot_layout
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    # The four trajectories that visit the most objects, with their annotated points.
    picks = sorted(range(len(programs)), key=lambda i: -len(programs[i].objects))[:4]
    fig, (ax_map, ax_bar) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [1.1, 1]})
    plot_layout(layout, [repertoire.trajectories()[i] for i in picks], ax=ax_map, color_by="trajectory")
    for i in picks:
        for point in annotations[i].points:  # annotation frame -> the figure's world frame
            x, y = layout.from_annotation_frame(np.asarray(point.position))
            ax_map.plot(x, y, "o", ms=5, mfc="white", mec="black", zorder=5)
        last = annotations[i].points[-1]
        ax_map.annotate(
            f"#{i}: " + (last.semantics[0] if last.semantics else f"{last.color} tile"),
            tuple(layout.from_annotation_frame(np.asarray(last.position))),
            fontsize=7,
            xytext=(4, 4),
            textcoords="offset points",
        )
    ax_map.set_title("annotated points (every 40 steps + last) of 4 trajectories")
    names = [name for name, _ in objects.most_common()] + [f"{t} tile" for t, _ in tiles.most_common()]
    counts = [c for _, c in objects.most_common()] + [c for _, c in tiles.most_common()]
    colours = ["tab:blue"] * len(objects) + ["tab:orange"] * len(tiles)
    ax_bar.barh(names[::-1], counts[::-1], color=colours[::-1])
    ax_bar.set_xlabel("trajectories")
    ax_bar.set_title(f"places on the route of {len(programs)} trajectories")
    fig.tight_layout()
    fig.savefig(out / "03_annotate.png", dpi=110)
    print("figure:", out / "03_annotate.png")


if __name__ == "__main__":
    main()
