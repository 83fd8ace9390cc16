"""Train the learned route reader on a described repertoire, and watch the words matter during training.

    python bench/reader.py --run runs/r22 [--steps 2000] [--out runs/r22/reader]
    python bench/reader.py --repertoire runs/reproduce/data/merged \
        --descriptions runs/reproduce/data/descriptions.jsonl --limit 9859 --out runs/reader-final

``--run`` is a pipeline run directory holding ``repertoire/`` and ``describe/`` (``langqd
repertoire``, ``annotate``, ``describe``); or give a repertoire and its descriptions on the paper
maze (``--limit N``: a seeded sample of N described trajectories, to compare data sets at equal
size). Prints, at every evaluation, the held-out waypoint
error with each trajectory's own description and with a swapped one (a held-out trajectory
ending within 60 units by another route): the gap is what the words carry. Saves the reader
(``save_route_reader``) with its history.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from langqd.envs import paper_layout
from langqd.llm import read_descriptions
from langqd.model import RouteReaderConfig, TextTokenizer, save_route_reader
from langqd.model.training import RouteExamples, RouteReaderTrainConfig, RouteReaderTrainer
from langqd.pipeline import run_world
from langqd.qd import Repertoire


def main() -> None:
    """Build the examples, fit, print the history, save."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--run", type=Path, default=None)
    parser.add_argument("--repertoire", type=Path, default=None, help="without --run: a repertoire of the paper maze")
    parser.add_argument("--descriptions", type=Path, default=None, help="without --run: its descriptions.jsonl")
    parser.add_argument("--limit", type=int, default=None, help="at most this many described trajectories")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--d-model", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if args.run is not None:
        out = args.out or args.run / "reader"
        layout = run_world(args.run / "repertoire").layout
        repertoire = Repertoire.load(args.run / "repertoire" / "repertoire")
        descriptions = read_descriptions(args.run / "describe" / "descriptions.jsonl", drop_invalid=True)
    else:
        if args.repertoire is None or args.descriptions is None or args.out is None:
            parser.error("give --run, or --repertoire, --descriptions and --out")
        out, layout = args.out, paper_layout()
        repertoire = Repertoire.load(args.repertoire)
        descriptions = read_descriptions(args.descriptions, drop_invalid=True)
    if args.limit is not None:
        rows = np.random.default_rng(args.seed).permutation(sorted({d.trajectory_index for d in descriptions}))
        keep = set(rows[: args.limit].tolist())
        descriptions = [d for d in descriptions if d.trajectory_index in keep]
    tokenizer = TextTokenizer(overflow="truncate").fit(d.text for d in descriptions)
    t0 = time.perf_counter()
    examples = RouteExamples.build(repertoire, descriptions, tokenizer, layout=layout)
    print(f"{len(examples)} examples from {len(repertoire)} trajectories in {time.perf_counter() - t0:.1f} s")
    config = RouteReaderConfig(vocab_size=tokenizer.vocab_size_, d_model=args.d_model, world_size=layout.world_size)
    trainer = RouteReaderTrainer(RouteReaderTrainConfig(max_steps=args.steps, seed=args.seed, num_threads=args.threads))
    t0 = time.perf_counter()
    result = trainer.fit(examples, config, progress=sys.stderr.isatty())
    seconds = time.perf_counter() - t0
    print(f"trained {args.steps} steps in {seconds:.0f} s")
    print(f"{'step':>6s} {'loss':>7s} {'own err':>8s} {'swap err':>9s} {'count acc':>9s}")
    for row in result.history:
        print(
            f"{row['step']:6.0f} {row['loss']:7.3f} {row['val_own_point_error_paired']:8.1f} "
            f"{row['val_swap_point_error']:9.1f} {row['val_count_accuracy']:9.3f}"
        )
    extra = {
        "trained_on": str(args.run or args.repertoire),
        "examples": len(examples),
        "trajectories": len(repertoire),
        "train_seconds": round(seconds, 1),
        "trainer": trainer.config.model_dump(mode="json"),
        "history": list(result.history),
        "command": "python bench/reader.py " + " ".join(sys.argv[1:]),
    }
    save_route_reader(out, result.reader, tokenizer, extra=extra)
    (out / "history.json").write_text(json.dumps(result.history, indent=2) + "\n")
    print(f"saved {out}")


if __name__ == "__main__":
    main()
