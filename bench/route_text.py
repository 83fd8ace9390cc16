"""Do a repertoire's descriptions name its routes, in order, in both wordings? (issue 22, item 2)

    python bench/route_text.py --run runs/r22 [--sample 2000]

For ``--sample`` described trajectories of the run (``repertoire/``, ``annotate/``,
``describe/``), and for the same trajectories described again in the offline grammar's
held-out wording (``TemplateBackend(wording="test")``), the rule planner reads each text's
waypoints (as a reader of people's prompts would: a description's start, "from the fridge",
reads as one) and the trajectory's places are its annotated objects in order of first visit,
start and end included (``EventProgram.objects``). Printed: the share of trajectories that pass
an object on the way (``annotate.route_of``), the share of their descriptions naming at least one
waypoint, and the share whose named waypoints are all among the places in the places' order.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from langqd.annotate import Annotation, event_program, route_of
from langqd.llm import TemplateBackend, describe, read_descriptions
from langqd.pipeline import run_world
from langqd.plan import GroundingError, RulePlanner


def in_order(named: list[str], route: tuple[str, ...]) -> bool:
    """Whether ``named`` is a subsequence of ``route``."""
    it = iter(route)
    return all(any(name == r for r in it) for name in named)


def shares(texts: dict[int, str], routes: dict[int, tuple[str, ...]], layout: object) -> dict[str, float]:
    """Naming and order shares of the descriptions of trajectories with a non-empty route."""
    planner = RulePlanner()
    rows = [i for i in texts if routes.get(i)]
    named, ordered = 0, 0
    for i in rows:
        try:
            plan = planner.plan(texts[i], layout)  # type: ignore[arg-type]
        except GroundingError:
            continue
        names = [w.name for w in plan.waypoints if w.kind == "object"]
        if names:
            named += 1
            ordered += in_order(names, routes[i])
    return {"described": len(rows), "name_a_waypoint": named / max(len(rows), 1), "in_order": ordered / max(named, 1)}


def main() -> None:
    """Both wordings on the same sample; prints and writes ``route_text.json`` beside the run."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--run", type=Path, required=True)
    parser.add_argument("--sample", type=int, default=2000)
    args = parser.parse_args()
    layout = run_world(args.run / "repertoire").layout
    lines = (args.run / "annotate" / "annotations.jsonl").read_text().splitlines()
    annotations = [Annotation.from_dict(json.loads(line)) for line in lines if line.strip()]
    pick = np.random.default_rng(0).permutation(len(annotations))[: args.sample]
    chosen = [annotations[int(i)] for i in sorted(pick)]
    programs = {a.trajectory_index: event_program(a) for a in chosen}
    routes = {i: p.objects for i, p in programs.items() if route_of(p)}  # start, passes and end, in order
    train = {d.trajectory_index: d.text for d in read_descriptions(args.run / "describe" / "descriptions.jsonl")}
    train = {i: t for i, t in train.items() if i in routes}
    with tempfile.TemporaryDirectory() as tmp:
        result = describe(
            chosen, TemplateBackend(seed=1, wording="test"), log_path=Path(tmp) / "d.jsonl", seed=1, progress=False
        )
    test = {d.trajectory_index: d.text for d in result.descriptions}
    out = {
        "sample": len(chosen),
        "with_route": len(routes) / max(len(chosen), 1),
        "train_wording": shares(train, routes, layout),
        "held_out_wording": shares(test, routes, layout),
    }
    print(json.dumps(out, indent=2))
    (args.run / "route_text.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
