"""Words that set the route: a route-diverse repertoire, a learned route reader, and the steering policy.

What: runs Novelty Search on the paper maze twice at the same budget, once on the paper's
final-position descriptor and once on the route descriptor (positions at four times), and
prints the distinct routes per end place of each (`route_counts`); describes the route-diverse
repertoire with the offline grammar and fits a `RouteReader` on it (the words of a
description -> the waypoints its trajectory passed, in order, with when), printing the held-out
waypoint error with each trajectory's own description and with a swapped one; then gives the
shipped steering policy two prompts with the same end and different waypoints, with the route
read by the reader (no planner), and draws both rollouts with the waypoints the reader found.
Install: pip install -e ".[plot,fast]"
Run: python examples/08_route_reader.py [--quick] [--out DIR]
Runtime: about 12 minutes on 2 cores (1000 generations, 2000 reader steps; --quick: 30 generations, 60 steps).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

from langqd.annotate import Annotator, event_program, route_counts
from langqd.envs import BatchSimulator, paper_layout, rollout
from langqd.envs.plots import plot_layout
from langqd.llm import TemplateBackend, describe
from langqd.model import RouteReaderConfig, TextTokenizer, load_route_reader, pretrained_policy, save_route_reader
from langqd.model.training import RouteExamples, RouteReaderTrainConfig, RouteReaderTrainer
from langqd.plan import Landmark, Plan, route
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, run


def routes_per_end(repertoire: Repertoire) -> float:
    """Median distinct routes (ordered objects passed) per end cell of a 10 x 10 grid."""
    layout = paper_layout()
    programs = [event_program(a) for a in Annotator(layout=layout).annotate_many(repertoire)]
    return route_counts(programs, repertoire.bds, low=layout.bd_bounds[0], high=layout.bd_bounds[1]).median


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a few generations and steps (seconds)")
    parser.add_argument("--out", type=Path, default=Path("runs/example-route-reader"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    generations, steps = (30, 60) if args.quick else (1000, 2000)

    searches = {}
    for descriptor in ("final", "route"):
        config = NoveltySearchConfig(descriptor=descriptor, route_points=4)
        searches[descriptor] = run(NoveltySearch(config, seed=0), generations=generations, progress=False).repertoire
        print(
            f"descriptor={descriptor!r}: {len(searches[descriptor])} elites, "
            f"median {routes_per_end(searches[descriptor]):.0f} routes per end cell"
        )

    repertoire = searches["route"]
    layout = paper_layout()
    annotations = Annotator(layout=layout).annotate_many(repertoire)
    descriptions = describe(
        annotations, TemplateBackend(seed=0), log_path=args.out / "descriptions.jsonl", seed=0, progress=False
    ).descriptions
    tokenizer = TextTokenizer(overflow="truncate").fit(d.text for d in descriptions)
    examples = RouteExamples.build(repertoire, descriptions, tokenizer, layout=layout)
    trainer = RouteReaderTrainer(RouteReaderTrainConfig(max_steps=steps, eval_every=max(steps // 4, 1)))
    result = trainer.fit(examples, RouteReaderConfig(vocab_size=tokenizer.vocab_size_), progress=False)
    for row in result.history:
        print(
            f"step {row['step']:5.0f}: held-out waypoint error {row['val_point_error']:6.1f} units; "
            f"with a swapped prompt {row.get('val_swap_point_error', float('nan')):6.1f}"
        )
    reader_dir = save_route_reader(args.out / "reader", result.reader, tokenizer)
    print(f"saved the reader to {reader_dir}")

    reader = load_route_reader(reader_dir)
    policy = pretrained_policy("paper-maze", seed=0)
    end = route(Plan("", (), Landmark("object", "sofa")), layout).points[-1]  # a reachable point by the sofa
    prompts = ["pass the statue, then go to the sofa", "pass the fan, then go to the sofa"]
    readings = reader.read(prompts, np.array([end, end]))
    robots = policy.condition(prompts, np.array([end, end]), reader=reader, seed=0)
    poses = rollout(robots, BatchSimulator(layout, n=2)).poses
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    plot_layout(layout, poses[:, :, :2], ax=ax, color_by="trajectory", legend=False)
    for prompt, reading in zip(prompts, readings, strict=True):
        if len(reading):
            ax.scatter(reading.points[:, 0], reading.points[:, 1], marker="x", s=80, color="black")
        print(f"{prompt!r}: the reader found {len(reading)} waypoint(s) {np.round(reading.points).tolist()}")
    ax.set_title("the route read from the words (x: the reader's waypoints)", fontsize=9)
    fig.savefig(args.out / "route_reader.png", dpi=120)
    print(f"wrote {args.out / 'route_reader.png'}")


if __name__ == "__main__":
    main()
