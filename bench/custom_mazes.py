"""Custom mazes as good as the paper's: ``langqd demo --layout`` on generated mazes of several seeds.

For each seed: ``langqd layout generate --seed S`` (a 5 x 5 maze with the paper's twelve
objects), then the whole demo on it (Novelty Search, annotation, offline descriptions, the
shipped ``paper-maze`` policy fine-tuned on this maze's training rows, deployment on 40
held-out cases x 5 rollouts). The table: one-rollout success (within 5 % of the diagonal) of
the fine-tuned policy, of the shipped policy zero-shot, and of the retrieval baseline (an
upper bound: it replays the training elite nearest the target); the goal is >= 60 % for the
fine-tuned policy on every maze. ``--scratch`` adds the baseline the demo ran before: the ``cpu``
preset trained from scratch (1500 steps, the paper-maze demo's settings) on the same data,
deployed on the same cases.

Run: python bench/custom_mazes.py [--seeds 1 2 3] [--out runs/custom] [--reuse] [--scratch]
(about 7 to 16 minutes a maze on 2 cores, and 10 more with ``--scratch``; ``--reuse`` reads the
demo directories already there, and every stage resumes or is skipped when done).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from langqd.demo import DemoSettings, run_demo
from langqd.envs import generate_maze, save_layout
from langqd.pipeline import read_manifest, run_deploy, run_train

COLUMNS = (
    ("trained", "fine-tuned"),
    ("pretrained", "shipped, zero-shot"),
    ("scratch", "cpu preset from scratch"),
    ("retrieval", "retrieval"),
)


def _from_scratch(demo: Path, maze: Path, out: Path) -> float:
    """The paper-maze demo's train stage (the cpu preset from scratch) on ``demo``'s data, deployed on its cases."""
    train_config = DemoSettings(out=demo).configs()["train"]  # the paper maze's settings: no init
    deploy_config = DemoSettings(out=demo, layout=maze).configs()["deploy"]
    train = run_train(train_config, demo / "describe", out=out / "train", seed=0, resume=True, progress=False)
    deployed = run_deploy(deploy_config, train, out=out / "deploy", seed=0, resume=True, progress=False)
    return float(read_manifest(deployed).summary["success_one"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="maze seeds")
    parser.add_argument("--out", type=Path, default=Path("runs/custom"), help="where the demos go")
    parser.add_argument("--reuse", action="store_true", help="read demo directories that exist instead of rerunning")
    parser.add_argument("--scratch", action="store_true", help="also the cpu preset trained from scratch (baseline)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in args.seeds:
        maze, demo = args.out / f"maze{seed}.json", args.out / f"demo{seed}"
        summary_file = demo / "summary.json"
        if not (args.reuse and summary_file.is_file()):
            save_layout(generate_maze(seed=seed), maze)
            started = time.perf_counter()
            run_demo(DemoSettings(out=demo, seed=0, layout=maze, quiet=True, resume=demo.exists()))
            print(f"seed {seed}: demo in {time.perf_counter() - started:.0f} s", flush=True)
        summary = json.loads(summary_file.read_text(encoding="utf-8"))
        if args.scratch:
            summary["policies"]["scratch"] = {"success_one": _from_scratch(demo, maze, args.out / f"scratch{seed}")}
        rows.append((seed, summary))
    print(f"\n| maze seed | cases x rollouts | {' | '.join(head for _, head in COLUMNS)} |")
    print("|---|---|" + "---:|" * len(COLUMNS))
    for seed, summary in rows:
        policies = summary["policies"]
        cases = f"{policies['trained']['cases']} x {policies['trained']['rollouts']}"
        cells = [f"{100 * policies[key]['success_one']:.1f} %" if key in policies else "n/a" for key, _ in COLUMNS]
        print(f"| {seed} | {cases} | {' | '.join(cells)} |")
    means = [f"{100 * statistics.mean(s['policies'][key]['success_one'] for _, s in rows):.1f} %" for key, _ in COLUMNS]
    print(f"| mean | | {' | '.join(means)} |")
    worst = min(s["policies"]["trained"]["success_one"] for _, s in rows)
    verdict = "met" if worst >= 0.6 else "missed"
    print(f"\nfine-tuned, worst maze: {100 * worst:.1f} % (goal >= 60 % on every maze: {verdict})")


if __name__ == "__main__":
    main()
