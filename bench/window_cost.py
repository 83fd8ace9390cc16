"""What an attention window costs the robot: the same model trained with windows of W steps and with the whole episode.

Run by hand after ``python bench/reproduce.py --stage data`` (it reuses that data):

    python bench/window_cost.py --data runs/reproduce/data --out runs/window_cost

The robot observes no position (5 readings: 3 lasers, 2 bumpers), so a model that sees only
the last W steps cannot integrate its whole path. For each window (and None, the whole
episode) the script trains the same small model (same seed, data, steps and batch) on a
subset of the training rows, then reports, on held-out rows:

* the validation criterion over whole 400-step trajectories (the windowed model applies its
  banded mask, so the numbers compare the same predictions);
* the deployed median BD error (fraction of the diagonal) of one argmax rollout per case;
* the training wall time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from langqd.evaluate import cases_from_split, deploy
from langqd.llm import read_descriptions
from langqd.model import (
    DescribedDataset,
    KMeansActionCodec,
    LanguageBDTransformer,
    TextTokenizer,
    TrainConfig,
    Trainer,
    TransformerConfig,
    TransformerPolicy,
)
from langqd.qd import Repertoire


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default="runs/reproduce/data")
    parser.add_argument("--out", default="runs/window_cost")
    parser.add_argument("--windows", default="16,64,0", help="comma-separated; 0 = the whole episode")
    parser.add_argument("--train-rows", type=int, default=3000)
    parser.add_argument("--cases", type=int, default=150)
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--n-embd", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data, out = Path(args.data), Path(args.out)
    repertoire = Repertoire.load(data / "merged")
    descriptions = read_descriptions(data / "descriptions.jsonl")
    split = json.loads((data / "split.json").read_text())
    train_rows = np.asarray(split["train"][: args.train_rows])
    val_rows = np.asarray(split["val"][:200])
    test_rows = np.asarray(split["test"][: args.cases])
    in_train = set(train_rows.tolist())
    tokenizer = TextTokenizer().fit(d.text for d in descriptions if d.trajectory_index in in_train)
    codec = KMeansActionCodec(seed=0).fit(repertoire.actions[train_rows].reshape(-1, 2))
    cases = cases_from_split(repertoire, descriptions, test_rows)
    print(f"{len(train_rows)} training rows, {len(cases)} test cases, {args.steps} steps of batch {args.batch}\n")
    print("| window | parameters | train s | val criterion (whole episodes) | median BD error | mean BD error |")
    print("|---|---:|---:|---:|---:|---:|")
    for w in (int(x) for x in args.windows.split(",")):
        window = None if w == 0 else w
        train = DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=train_rows, window=window)
        val = DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=val_rows)
        cfg = TransformerConfig.cpu(
            tokenizer.vocab_size_, n_embd=args.n_embd, offset_hidden=128, head_bins=codec.n_bins, window=window
        )
        model = LanguageBDTransformer(cfg, seed=0)
        config = TrainConfig.cpu(
            max_steps=args.steps,
            warmup_steps=args.steps // 10,
            batch_size=args.batch,
            bf16=True,
            eval_every=args.steps,
            checkpoint_every=args.steps,
            log_every=max(1, args.steps // 10),
            num_threads=args.threads,
        )
        start = time.perf_counter()
        result = Trainer(config).fit(
            model, train, val, out / f"w{w}", tokenizer=tokenizer, codec=codec, progress=False, resume=True
        )
        seconds = time.perf_counter() - start
        policy = TransformerPolicy(model.eval(), tokenizer, codec, sampling="argmax", overflow="truncate")
        deployment = deploy(policy, cases, n_rollouts=1, seed=0, progress=False)
        errors = deployment.best_bd_errors
        name = "whole episode" if window is None else f"{w} steps"
        print(
            f"| {name} | {model.num_parameters():,} | {seconds:.0f} | {result.best_val_loss:.3f} | "
            f"{statistics.median(errors):.1%} | {float(np.mean(errors)):.1%} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
