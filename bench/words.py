"""Do the words matter? Prompt-only and route-pair benchmark of the planner + steering policy, ONE rollout each.

    python bench/words.py [--seed 0] [--out runs/words]

Sets (written here, in people's phrasing, judged by the gold labels written beside each
prompt, never by the planner's own reading):

* prompt-only: prompts naming where to end (objects by name and synonym, tiles, relations,
  corners); success = the final position is within the annotator's radius (30 annotation
  units) of the gold object, or on the gold tile, or in the gold corner's quarter;
* route pairs: two prompts with the same end and different waypoints, each waypoint one that
  the shortest path to the end does not pass (checked here with A*); route lift = P(visit a
  prompt's own waypoint | its prompt) - P(visit it | the partner's prompt); ordered success =
  the waypoint visited, then the end reached; prompt swap = the drop of the route score
  (mean of waypoint-visited and end-reached) when a rollout of the partner's prompt is judged
  against the prompt.

Rows, one rollout per prompt, same seed: the planner + steering policy (ours), the shortest
path to the plan's end followed by the same policy (waypoints ignored), and the learned policy
alone given the prompt and the plan's end as its target (the route left to the model).
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np

from langqd.envs import BatchSimulator, paper_layout, rollout
from langqd.model import pretrained_policy
from langqd.plan import GroundingError, Landmark, Plan, RulePlanner, route, shortest_route

LAYOUT = paper_layout()
RADIUS = 30.0  # annotation units: the annotator's radius

# (prompt, gold end): ("object", name) | ("tile", colour) | ("corner", name)
PROMPT_ONLY: list[tuple[str, tuple[str, str]]] = [
    ("Go to the sofa.", ("object", "sofa")),
    ("Take me to the couch please", ("object", "sofa")),
    ("head over to the settee", ("object", "sofa")),
    ("I want you to end up by the sofa", ("object", "sofa")),
    ("Drive to the fridge.", ("object", "fridge")),
    ("go to the refrigerator", ("object", "fridge")),
    ("finish next to the fridge", ("object", "fridge")),
    ("Find the stove", ("object", "stove")),
    ("go to the oven", ("object", "stove")),
    ("can you get to the cooker?", ("object", "stove")),
    ("go sit on the chair", ("object", "chair")),
    ("move to the seat", ("object", "chair")),
    ("go to the table", ("object", "table")),
    ("end up at the desk", ("object", "table")),
    ("go to bed", ("object", "bed")),
    ("Please navigate to the bed.", ("object", "bed")),
    ("go to the cactus", ("object", "cactus")),
    ("water the plant", ("object", "cactus")),
    ("head to the potted plant", ("object", "cactus")),
    ("take a bath: go to the bathtub", ("object", "bathtub")),
    ("go to the tub", ("object", "bathtub")),
    ("stop at the bath", ("object", "bathtub")),
    ("go look at the statue", ("object", "statue")),
    ("admire the sculpture", ("object", "statue")),
    ("end your trip at the statue", ("object", "statue")),
    ("turn on the fan", ("object", "fan")),
    ("go to the fan", ("object", "fan")),
    ("stop by the fan and stay there", ("object", "fan")),
    ("go to the file cabinet", ("object", "file cabinet")),
    ("fetch something from the filing cabinet", ("object", "file cabinet")),
    ("go to the wood cabinet", ("object", "wood cabinet")),
    ("open the wooden cupboard", ("object", "wood cabinet")),
    ("go to the wooden cabinet", ("object", "wood cabinet")),
    ("go to the sofà", ("object", "sofa")),
    ("go to the frige", ("object", "fridge")),
    ("stop on the blue tile", ("tile", "blue")),
    ("go to the green square", ("tile", "green")),
    ("end on the red floor", ("tile", "red")),
    ("park on the purple area", ("tile", "purple")),
    ("finish in the yellow zone", ("tile", "yellow")),
    ("go to the orange tile", ("tile", "orange")),
    ("stop on the white tile", ("tile", "white")),
    ("end on the grey tile", ("tile", "gray")),
    ("get to the pink square", ("tile", "pink")),
    ("go to the sofa, then stop on the blue tile", ("object", "sofa")),
    ("go to the statue and stop on the orange tile", ("object", "statue")),
    ("end on the white tile next to the bed", ("object", "bed")),
    ("go just north of the statue", ("object", "statue")),
    ("stop to the left of the statue", ("object", "statue")),
    ("go right of the bathtub", ("object", "bathtub")),
    ("end south of the sofa", ("object", "sofa")),
    ("go below the fan", ("object", "fan")),
    ("stop east of the fridge", ("object", "fridge")),
    ("go to the top right corner", ("corner", "north east")),
    ("head for the upper left corner", ("corner", "north west")),
    ("go to the bottom right corner", ("corner", "south east")),
    ("go to the far corner", ("corner", "north east")),
    ("drive to the north west corner of the maze", ("corner", "north west")),
    ("go near the bed", ("object", "bed")),
    ("finish close to the stove", ("object", "stove")),
    ("Could you make your way to the table?", ("object", "table")),
    ("the sofa, please", ("object", "sofa")),
]

#: Route-pair wordings: {w} the waypoint, {e} the end (the wording of a pair's two prompts is the same).
ROUTE_WORDINGS = (
    "pass the {w}, then go to the {e}",
    "go to the {e}, passing by the {w}",
    "go past the {w} and end at the {e}",
    "Visit the {w} first, then head to the {e}.",
    "on your way to the {e}, swing by the {w}",
    "take the route via the {w} to the {e}",
)


def _annotation(points: np.ndarray) -> np.ndarray:
    return LAYOUT.to_annotation_frame(np.asarray(points, dtype=np.float64))


def _near(obj: str, points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(_annotation(points) - np.asarray(LAYOUT.object_named(obj).position), axis=-1) <= RADIUS


def _end_ok(gold: tuple[str, str], final: np.ndarray) -> bool:
    kind, name = gold
    if kind == "object":
        return bool(_near(name, final[None])[0])
    a = _annotation(final)
    if kind == "tile":
        return LAYOUT.tile_at(a) == name
    half = LAYOUT.annotation_size / 2
    north, east = a[1] > half, a[0] > half
    return (("north" in name) == north) and (("east" in name) == east)


def _first_visit(obj: str, positions: np.ndarray) -> int | None:
    hits = np.nonzero(_near(obj, positions))[0]
    return int(hits[0]) if len(hits) else None


def route_pairs() -> list[tuple[str, str, str, str]]:
    """(end, waypoint a, waypoint b, wording) for pairs whose waypoints the shortest path to the end misses."""
    names = [o.name for o in LAYOUT.objects]
    start = np.array([LAYOUT.start.x, LAYOUT.start.y])
    pairs = []
    for end in names:
        direct = shortest_route(Plan("", (), Landmark("object", end)), LAYOUT)
        off = [w for w in names if w != end and not _near(w, direct.path).any() and not _near(w, start[None]).any()]
        feasible = []
        for w in off:
            r = route(Plan("", (Landmark("object", w),), Landmark("object", end)), LAYOUT)
            if r.length <= 1100:  # the policy moves about 3 units a step: 400 steps
                feasible.append(w)
        pairs += [(end, a, b) for a, b in itertools.combinations(feasible, 2)]
    return [(e, a, b, ROUTE_WORDINGS[i % len(ROUTE_WORDINGS)]) for i, (e, a, b) in enumerate(pairs)]


def main() -> None:  # noqa: C901 - a benchmark script, read top to bottom
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-pairs", type=int, default=60)
    parser.add_argument("--speed", type=float, default=3.5, help="RouteConditioned speed (world units a step)")
    parser.add_argument("--out", default="runs/words")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    planner = RulePlanner()
    policy = pretrained_policy("paper-maze", seed=args.seed)

    # -- the planner alone: grounding rate and time --------------------------------------
    plans, refused, times = [], [], []
    for prompt, _ in PROMPT_ONLY:
        t0 = time.perf_counter()
        try:
            plans.append(planner.plan(prompt, LAYOUT))
        except GroundingError as err:
            refused.append((prompt, str(err)))
            plans.append(None)
        times.append((time.perf_counter() - t0) * 1e3)
    planner_ms = float(np.median(times[1:]))

    def run(routes_or_targets: list, prompts: list[str], mode: str) -> list[np.ndarray]:
        sim = BatchSimulator(LAYOUT, n=len(prompts))
        if mode == "route":
            robots = policy.follow(routes_or_targets, prompts, seed=args.seed, speed=args.speed)
        else:
            robots = policy.condition(prompts, np.array(routes_or_targets), seed=args.seed)
        runs = rollout(robots, sim)
        return [runs.poses[i, :, :2] for i in range(len(prompts))]

    # -- prompt-only ----------------------------------------------------------------------
    kept = [(p, g, plan) for (p, g), plan in zip(PROMPT_ONLY, plans, strict=True) if plan is not None]
    only_routes = [route(plan, LAYOUT) for _, _, plan in kept]
    only_prompts = [p for p, _, _ in kept]
    rows: dict[str, dict[str, float]] = {}
    ours = run(only_routes, only_prompts, "route")
    learned = run([r.points[-1] for r in only_routes], only_prompts, "target")
    for name, trajs in (("planner + steering", ours), ("steering, plan's end as target", learned)):
        ok = [_end_ok(g, t[-1]) for (_, g, _), t in zip(kept, trajs, strict=True)]
        rows.setdefault(name, {})["prompt_only_end"] = float(np.sum(ok)) / len(PROMPT_ONLY)

    # -- route pairs ----------------------------------------------------------------------
    every = route_pairs()
    pairs = [every[i] for i in np.random.default_rng(0).permutation(len(every))[: args.max_pairs]]
    prompts, goldw, golde = [], [], []
    for end, a, b, wording in pairs:
        for w in (a, b):
            prompts.append(wording.format(w=w, e=end))
            goldw.append(w)
            golde.append(end)
    pair_plans = [planner.plan(p, LAYOUT) for p in prompts]
    plan_ok = [
        pl.end is not None and pl.end.name == e and [x.name for x in pl.waypoints] == [w]
        for pl, w, e in zip(pair_plans, goldw, golde, strict=True)
    ]
    routes = [route(pl, LAYOUT) for pl in pair_plans]
    shortest = [shortest_route(pl, LAYOUT) for pl in pair_plans]
    runs = {
        "planner + steering": run(routes, prompts, "route"),
        "shortest path (waypoints ignored)": run(shortest, prompts, "route"),
        "steering, plan's end as target": run([r.points[-1] for r in routes], prompts, "target"),
    }
    for name, trajs in runs.items():
        own, other, ordered, score_own, score_swap = [], [], [], [], []
        for i, traj in enumerate(trajs):
            j = i + 1 if i % 2 == 0 else i - 1  # the partner prompt
            w, e = goldw[i], golde[i]
            visit = _first_visit(w, traj)
            end = _end_ok(("object", e), traj[-1])
            own.append(visit is not None)
            other.append(_first_visit(goldw[j], traj) is not None)  # the partner's waypoint under this prompt
            ordered.append(visit is not None and end)
            score_own.append((float(visit is not None) + float(end)) / 2)
            partner = trajs[j]
            score_swap.append((float(_first_visit(w, partner) is not None) + float(_end_ok(("object", e), partner[-1]))) / 2)
        row = rows.setdefault(name, {})
        row["route_lift"] = float(np.mean(own) - np.mean(other))
        row["waypoint_visited"] = float(np.mean(own))
        row["ordered_success"] = float(np.mean(ordered))
        row["end_success_pairs"] = float(np.mean([_end_ok(("object", e), t[-1]) for e, t in zip(golde, trajs, strict=True)]))
        row["swap_drop_median"] = float(np.median(score_own) - np.median(score_swap))
        row["swap_drop_mean"] = float(np.mean(score_own) - np.mean(score_swap))

    summary = {
        "seed": args.seed,
        "prompt_only": {"n": len(PROMPT_ONLY), "refused": refused, "planner_median_ms": planner_ms},
        "route_pairs": {"n_pairs": len(pairs), "n_prompts": len(prompts), "planner_reads_gold": float(np.mean(plan_ok))},
        "rows": rows,
    }
    (out / "words.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    print(f"prompt-only set: {len(PROMPT_ONLY)} prompts, refused by the planner: {len(refused)}")
    for prompt, why in refused:
        print(f"  refused: {prompt!r}: {why[:100]}")
    print(f"planner: median {planner_ms:.2f} ms a prompt")
    print(f"route pairs: {len(pairs)} pairs ({len(prompts)} prompts); planner reads the gold plan: {np.mean(plan_ok):.0%}")
    keys = ["prompt_only_end", "route_lift", "waypoint_visited", "ordered_success", "end_success_pairs"]
    keys += ["swap_drop_median", "swap_drop_mean"]
    print("| row | " + " | ".join(keys) + " |")
    print("|---|" + "---|" * len(keys))
    for name, row in rows.items():
        print(f"| {name} | " + " | ".join(f"{row.get(k, float('nan')):.2f}" for k in keys) + " |")


if __name__ == "__main__":
    main()
