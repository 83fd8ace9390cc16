"""Steering-policy speed: the paper's test protocol (900 cases x 5 rollouts) deployed in one run.

Run by hand (not in CI), on an otherwise idle machine:

    python bench/steering.py                 # about 10 minutes on 2 CPU cores
    python bench/steering.py --cases 300     # a third of it

What is timed: ``langqd.evaluate.deploy`` of the shipped ``paper-maze`` steering policy on
``--cases`` cases x 5 rollouts of 400 steps (4500 episodes by default) in batches of
``--batch`` robots; the simulator, the odometry, the goal features, the network and the
sampling are all inside the time. Prompts and targets are the reproduction's test cases when
``--data DIR`` (a ``bench/reproduce.py`` data folder) exists, else prompts of the grammar and
targets drawn from the reachable maze (speed does not depend on which). Rows: 1 and 2 torch
threads, fp32 and bf16 autocast; the baseline, measured in the same run on the same cases,
is the earlier shipped transformer (``paper-maze-v1``, KV cache, 8-step window), which the
issue's "12 minutes on one thread" refers to. Medians of ``--repeats`` runs (the machines are
noisy); ratios against the baseline.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from langqd.envs import paper_layout, reachable_mask
from langqd.evaluate import EvalCase, cases_from_split, deploy
from langqd.model import pretrained_policy


def _cases(data: Path, n: int) -> list[EvalCase]:
    if (data / "split.json").exists():
        from langqd.llm import read_descriptions
        from langqd.qd import Repertoire

        repertoire = Repertoire.load(data / "merged")
        descriptions = read_descriptions(data / "descriptions.jsonl")
        test = np.asarray(json.loads((data / "split.json").read_text())["test"][:n])
        return list(cases_from_split(repertoire, descriptions, test))
    layout = paper_layout()
    mask = reachable_mask(layout)
    rows, cols = np.nonzero(mask)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(rows), size=n, replace=len(rows) < n)
    res = layout.world_size / mask.shape[1]
    targets = np.stack([(cols[pick] + 0.5) * res, (rows[pick] + 0.5) * res], axis=1)
    prompts = ["Go past the statue, then stop on the green tile.", "Head to the sofa and wait there."]
    return [EvalCase(prompts[i % 2], targets[i], case_id=str(i)) for i in range(n)]


def _time(policy: Any, cases: list[EvalCase], batch: int, repeats: int) -> float:
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        deploy(policy, cases, n_rollouts=5, seed=0, batch_size=batch, progress=False)
        seconds.append(time.perf_counter() - start)
    return statistics.median(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default="runs/reproduce/data", help="a bench/reproduce.py data folder")
    parser.add_argument("--cases", type=int, default=900)
    parser.add_argument("--batch", type=int, default=1500, help="robots per deploy batch")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--skip-baseline", action="store_true")
    args = parser.parse_args()
    cases = _cases(Path(args.data), args.cases)
    episodes = len(cases) * 5
    print(f"{len(cases)} cases x 5 rollouts = {episodes} episodes of 400 steps, batches of {args.batch}")
    rows: list[tuple[str, float]] = []
    if not args.skip_baseline:
        torch.set_num_threads(1)
        baseline = _time(pretrained_policy("paper-maze-v1", seed=0), cases, args.batch, args.repeats)
        rows.append(("paper-maze-v1 (transformer), 1 thread, fp32", baseline))
    for threads in (1, 2):
        for bf16 in (False, True):
            torch.set_num_threads(threads)
            policy = pretrained_policy("paper-maze", seed=0, bf16=bf16)
            seconds = _time(policy, cases, args.batch, args.repeats)
            rows.append((f"paper-maze (steering), {threads} thread(s), {'bf16' if bf16 else 'fp32'}", seconds))
    reference = rows[0][1]
    print(f"\n| policy, threads, precision | wall time | episodes / s | vs {rows[0][0].split(',')[0]} |")
    print("|---|---:|---:|---:|")
    for name, seconds in rows:
        print(f"| {name} | {seconds:.0f} s | {episodes / seconds:.1f} | {reference / seconds:.2f}x |")


if __name__ == "__main__":
    main()
