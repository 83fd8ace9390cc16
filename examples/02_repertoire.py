"""A Novelty Search repertoire: checkpointed run, coverage, save/load, merge and split.

What: runs the paper's Novelty Search (mu = lambda = 50) on the paper maze with checkpoints
(run it twice: the second run resumes), reports the archive's coverage of the reachable
maze, saves the repertoire (.npz + JSON), merges two seeds and splits train/val/test.
Install: pip install -e ".[plot,fast]"
Run: python examples/02_repertoire.py [--quick] [--out DIR]
Runtime: about 15 s with numba (--quick: a few seconds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from langqd.envs import paper_layout
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, coverage, merge, run, split_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="20 generations instead of 300")
    parser.add_argument("--out", default="runs/example-repertoire", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    generations = 20 if args.quick else 300
    layout = paper_layout()

    repertoires = []
    for seed in (0, 1):
        result = run(
            NoveltySearch(NoveltySearchConfig(), seed=seed),
            generations=generations,
            checkpoint_dir=out / f"seed{seed}" / "checkpoint",
            progress=not args.quick,
        )
        rep = result.repertoire
        print(
            f"seed {seed}: {len(rep)} elites, coverage {coverage(rep, layout):.1%}, resumed_from={result.resumed_from}"
        )
        rep.save(out / f"seed{seed}" / "repertoire")
        repertoires.append(Repertoire.load(out / f"seed{seed}" / "repertoire"))

    merged = merge(repertoires, dedupe="genome")
    train, val, test = (merged.select(rows) for rows in split_rows(len(merged), (0.9, 0.05, 0.05), seed=0))
    print(f"merged: {len(merged)} elites from {len(merged.runs)} runs; split {len(train)}/{len(val)}/{len(test)}")

    try:
        import matplotlib

        matplotlib.use("Agg")
        from langqd.qd.plots import plot_repertoire
    except ImportError:
        return
    fig = plot_repertoire(merged, layout, color_by="source")
    fig.savefig(out / "02_repertoire.png", dpi=110)
    print("figure:", out / "02_repertoire.png")


if __name__ == "__main__":
    main()
