"""Train the learned route reader on a described repertoire, and watch the words matter during training.

    python bench/reader.py --run runs/r22 [--steps 3000] [--out runs/r22/reader]

``--run`` is a pipeline run directory holding ``repertoire/`` and ``describe/`` (``langqd
repertoire``, ``annotate``, ``describe``). Prints, at every evaluation, the held-out waypoint
error with each trajectory's own description and with a swapped one (a held-out trajectory
ending within 60 units by another route): the gap is what the words carry. Saves the reader
(``save_route_reader``) with its history.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from langqd.llm import read_descriptions
from langqd.model import RouteReaderConfig, TextTokenizer, save_route_reader
from langqd.model.training import RouteExamples, RouteReaderTrainConfig, RouteReaderTrainer
from langqd.pipeline import run_world
from langqd.qd import Repertoire


def main() -> None:
    """Build the examples, fit, print the history, save."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--d-model", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or args.run / "reader"
    world = run_world(args.run / "repertoire")
    repertoire = Repertoire.load(args.run / "repertoire" / "repertoire")
    descriptions = read_descriptions(args.run / "describe" / "descriptions.jsonl", drop_invalid=True)
    tokenizer = TextTokenizer(overflow="truncate").fit(d.text for d in descriptions)
    t0 = time.perf_counter()
    examples = RouteExamples.build(repertoire, descriptions, tokenizer, layout=world.layout)
    print(f"{len(examples)} examples from {len(repertoire)} trajectories in {time.perf_counter() - t0:.1f} s")
    config = RouteReaderConfig(
        vocab_size=tokenizer.vocab_size_, d_model=args.d_model, world_size=world.layout.world_size
    )
    trainer = RouteReaderTrainer(RouteReaderTrainConfig(max_steps=args.steps, seed=args.seed, num_threads=args.threads))
    t0 = time.perf_counter()
    result = trainer.fit(examples, config)
    seconds = time.perf_counter() - t0
    print(f"trained {args.steps} steps in {seconds:.0f} s")
    print(f"{'step':>6s} {'loss':>7s} {'own err':>8s} {'swap err':>9s} {'count acc':>9s}")
    for row in result.history:
        print(
            f"{row['step']:6.0f} {row['loss']:7.3f} {row['val_own_point_error_paired']:8.1f} "
            f"{row['val_swap_point_error']:9.1f} {row['val_count_accuracy']:9.3f}"
        )
    extra = {
        "trained_on": str(args.run),
        "examples": len(examples),
        "trajectories": len(repertoire),
        "train_seconds": round(seconds, 1),
        "trainer": trainer.config.model_dump(mode="json"),
        "history": list(result.history),
        "command": f"python bench/reader.py --run {args.run} --steps {args.steps} --seed {args.seed}",
    }
    save_route_reader(out, result.reader, tokenizer, extra=extra)
    (out / "history.json").write_text(json.dumps(result.history, indent=2) + "\n")
    print(f"saved {out}")


if __name__ == "__main__":
    main()
