"""The steering policy: a generative policy that goes where it is told, from its own history.

What: builds its own training data (Novelty Search on the paper maze, annotation, offline
descriptions), checks the dead reckoning against the truth (`dead_reckon`, `odometry_drift`),
trains a `SteeringModel` on hindsight-relabelled goals (`GoalDataset`, `SteeringTrainer`, chosen
in closed loop), then deploys it on held-out cases three ways: as asked, with every target
replaced by the mean BD (a policy that reads its target must get much worse), and with a push
of 30 units at step 100 (`Perturbation`: the policy's belief stays behind). It prints the BD
errors of ONE rollout per case and of the best of 5, and draws the rollouts of a few cases.
Install: pip install -e ".[plot,fast]"
Run: python examples/07_steering.py [--quick] [--out DIR]
Runtime: about 15 minutes on 2 cores (300 generations, 1500 steps; --quick: 20 generations, 40 steps, seconds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from langqd.annotate import Annotator
from langqd.envs import MazeConfig, Perturbation, dead_reckon, odometry_drift, paper_layout
from langqd.evaluate import EvalCase, cases_from_split, deploy
from langqd.llm import TemplateBackend, describe
from langqd.model import (
    GoalDataset,
    SteeringConfig,
    SteeringModel,
    SteeringPolicy,
    SteeringTrainConfig,
    SteeringTrainer,
    TextTokenizer,
)
from langqd.qd import NoveltySearch, NoveltySearchConfig, run, split_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small repertoire, tiny model, 40 training steps")
    parser.add_argument("--out", default="runs/example-steering", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1 if args.quick else 2)
    layout = paper_layout()

    generations = 20 if args.quick else 300
    repertoire = run(NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, progress=False).repertoire
    annotations = Annotator(layout=layout).annotate_many(repertoire)
    descriptions = describe(
        annotations, TemplateBackend(seed=0), log_path=out / "descriptions.jsonl", seed=0, progress=False
    ).descriptions
    train_rows, val_rows, test_rows = split_rows(len(repertoire), (0.8, 0.1, 0.1), seed=0)
    print(f"data: {len(repertoire)} trajectories, split {len(train_rows)} / {len(val_rows)} / {len(test_rows)}")

    # The policy's belief about its pose, from its own commands and bumpers (and the map).
    for walls in ("bumpers", "map"):
        drift = odometry_drift(dead_reckon(repertoire.actions, repertoire.observations, walls=walls), repertoire.poses)
        print(f"odometry walls={walls}: drift median {drift['median']:.1f}, 95th percentile {drift['p95']:.1f} units")

    train_set = set(train_rows.tolist())
    tokenizer = TextTokenizer().fit(d.text for d in descriptions if d.trajectory_index in train_set)
    if args.quick:
        config = SteeringConfig(vocab_size=tokenizer.vocab_size_, hidden=64, n_block=2, cross_at=(1,), text_layers=1)
        settings = SteeringTrainConfig(
            max_steps=40, warmup_steps=4, n_traj=16, eval_every=20, val_cases=10, checkpoint_every=20
        )
    else:
        config = SteeringConfig(vocab_size=tokenizer.vocab_size_, hidden=256, text_layers=1)
        settings = SteeringTrainConfig(max_steps=1500, warmup_steps=100, n_traj=64, eval_every=250, val_cases=60)
    train = GoalDataset.build(repertoire, descriptions, tokenizer, config, rows=train_rows, relabel=0.5, seed=0)
    val = GoalDataset.build(repertoire, descriptions, tokenizer, config, rows=val_rows, seed=1)
    model = SteeringModel(config, seed=0)
    print(f"model: {model.num_parameters():,} parameters; {train}")
    result = SteeringTrainer(settings).fit(model, train, val, out / "run", tokenizer=tokenizer, progress=not args.quick)
    print(f"best closed-loop validation error {result.best_val_error:.1%} at step {result.best_step}")

    policy = SteeringPolicy(model, tokenizer, seed=0)
    cases = list(cases_from_split(repertoire, descriptions, test_rows[: 10 if args.quick else 100]))
    mean_bd = repertoire.bds[train_rows].mean(axis=0)
    blind = [EvalCase(c.prompt, mean_bd, case_id=c.case_id) for c in cases]
    pushed = MazeConfig(perturbation=Perturbation(step=100, distance=30.0))
    runs = {
        "as asked": deploy(policy, cases, n_rollouts=5, seed=0, progress=False),
        "target replaced by the mean BD": deploy(policy, blind, n_rollouts=5, seed=0, progress=False),
        "pushed 30 units at step 100": deploy(policy, cases, n_rollouts=5, seed=0, config=pushed, progress=False),
    }
    targets = np.stack([c.target_bd for c in cases])
    for name, dep in runs.items():
        errors = np.linalg.norm(dep.reached - targets[:, None], axis=-1) / layout.diagonal  # against the true target
        print(
            f"{name:32s} one rollout: mean {errors.mean():.1%}, success {np.mean(errors <= 0.05):.0%}; "
            f"best of 5: median {np.median(errors.min(axis=1)):.1%}"
        )

    try:
        import matplotlib

        matplotlib.use("Agg")
        from langqd.evaluate.plots import plot_gallery, save_png
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    first = runs["as asked"]
    fig = plot_gallery(layout, [first.result(c, 0) for c in range(min(6, first.n_cases))], ncols=3)
    fig.suptitle("the steering policy, one rollout per case (target: the red star)")
    print("figure:", save_png(fig, out / "07_steering.png", dpi=110))


if __name__ == "__main__":
    main()
