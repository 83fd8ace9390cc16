"""The 900 held-out cases with a target, with and without the learned route reader (issue 22's no-regression check).

    python bench/reader_cases.py --reader runs/r22/reader [--data runs/reproduce/data] [--rollouts 5]

``--data`` is the reproduction's data folder (``python bench/reproduce.py --stage data``: three
Novelty Search runs of the paper maze, seeds 0-2, the 900-row test split, the offline grammar's
descriptions). The shipped ``paper-maze`` steering policy is deployed on every test case
(its description and its trajectory's final position as the target), ``--rollouts`` rollouts a
case, once as shipped and once with the reader setting the waypoints from the description
(``SteeringPolicy.with_reader``). Printed per row: one-rollout success (BD error <= 5 % of the
diagonal, over all rollouts), mean error over rollouts, median of the best, and the event
judge's median on the best rollout. Same seed for both rows.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from langqd.annotate import Annotator
from langqd.envs import paper_layout
from langqd.evaluate import EventJudge, cases_from_split, deploy
from langqd.llm import read_descriptions
from langqd.model import load_route_reader, pretrained_policy, pretrained_reader
from langqd.qd import Repertoire


def main() -> None:
    """Deploy both rows on the same cases and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--reader", required=True, help="a route reader directory, or 'pretrained'")
    parser.add_argument("--data", type=Path, default=Path("runs/reproduce/data"))
    parser.add_argument("--rollouts", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/reader_cases.json"))
    args = parser.parse_args()
    repertoire = Repertoire.load(args.data / "merged")
    descriptions = read_descriptions(args.data / "descriptions.jsonl")
    test = np.asarray(json.loads((args.data / "split.json").read_text())["test"], dtype=np.int64)
    cases = list(cases_from_split(repertoire, descriptions, test))
    reader = pretrained_reader() if args.reader == "pretrained" else load_route_reader(args.reader)
    policy = pretrained_policy("paper-maze", seed=args.seed, overflow="truncate")
    layout = paper_layout()
    annotator, judge = Annotator(layout=layout), EventJudge(layout)
    rows: dict[str, dict[str, Any]] = {}
    for name, pol in (
        ("steering policy (shipped)", policy),
        ("steering policy + route reader", policy.with_reader(reader)),
    ):
        t0 = time.perf_counter()
        deployment = deploy(pol, cases, n_rollouts=args.rollouts, seed=args.seed, batch_size=1500, progress=False)
        best = deployment.best()
        scores = [
            judge.judge(c.prompt, annotator.annotate(b.trajectory)).score for c, b in zip(cases, best, strict=True)
        ]
        rows[name] = {
            **deployment.summary().to_json_dict(),
            "event_median": float(np.nanmedian(scores)),
            "event_mean": float(np.nanmean(scores)),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        print(name, json.dumps(rows[name]), flush=True)
    args.out.write_text(json.dumps({"cases": len(cases), "rollouts": args.rollouts, "rows": rows}, indent=2) + "\n")
    print(f"\n{len(cases)} cases x {args.rollouts} rollouts")
    print(f"{'row':34s} {'success (1 rollout)':>20s} {'mean error':>11s} {'median best':>12s} {'event median':>13s}")
    for name, r in rows.items():
        cells = f"{r['success_one']:20.1%} {r['mean_all']:11.2%} {r['median_best']:12.2%} {r['event_median']:13.2f}"
        print(f"{name:34s} {cells}")


if __name__ == "__main__":
    main()
