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
alone given the prompt and the plan's end as its target (the route left to the model). With
``--reader DIR`` (a :func:`langqd.model.save_route_reader` directory; ``--reader pretrained``
for the shipped one), the learned route reader + steering policy, given the plan's end only:
the words of the route are read by the learned reader, nothing else of the plan is used.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from langqd.annotate import Annotator
from langqd.envs import BatchSimulator, MazeLayout, Trajectory, rollout
from langqd.evaluate import EventJudge
from langqd.model import (
    LoadedReader,
    SteeringPolicy,
    load_policy,
    load_route_reader,
    pretrained_policy,
    pretrained_reader,
)
from langqd.plan import GroundingError, Landmark, Plan, Route, RulePlanner, route, shortest_route
from langqd.qd import Repertoire

RADIUS = 30.0
READER_ROW = "learned reader + steering, plan's end only"
README_PROMPT = "Go to the sofa, then stop on the blue tile."  # annotation units: the annotator's radius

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
    ("go to the far corner", ("corner", "far")),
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


class Judge:
    """The gold-label judge of one layout: places from the set's labels, geometry from the trajectory."""

    def __init__(self, layout: MazeLayout) -> None:
        self.layout = layout

    def annotation(self, points: np.ndarray) -> np.ndarray:
        return self.layout.to_annotation_frame(np.asarray(points, dtype=np.float64))

    def near(self, obj: str, points: np.ndarray) -> np.ndarray:
        position = self.annotation(self.layout.position_of(obj))
        return np.linalg.norm(self.annotation(points) - position, axis=-1) <= RADIUS

    def far_corner(self) -> str:
        a = self.annotation(np.array([self.layout.start.x, self.layout.start.y]))
        half = self.layout.annotation_size / 2
        return ("south" if a[1] > half else "north") + " " + ("west" if a[0] > half else "east")

    def end_ok(self, gold: tuple[str, str], final: np.ndarray) -> bool:
        kind, name = gold
        if kind == "object":
            return bool(self.near(name, final[None])[0])
        a = self.annotation(final)
        if kind == "tile":
            return self.layout.tile_at(final) == name
        name = self.far_corner() if name == "far" else name
        half = self.layout.annotation_size / 2
        return (("north" in name) == (a[1] > half)) and (("east" in name) == (a[0] > half))

    def event_score(self, prompt: str, positions: np.ndarray) -> float:
        """The event judge's score of a path for a prompt (the repository's own judge, the describer's grammar)."""
        t = len(positions)
        poses = np.concatenate([positions, np.zeros((t, 1))], axis=1)
        traj = Trajectory(np.zeros((t, 5), np.float32), np.zeros((t, 2), np.float32), poses, self.layout.name)
        return float(EventJudge(self.layout).judge(prompt, Annotator(layout=self.layout).annotate(traj)).score)

    def event_reads(self, prompt: str, waypoint: str, end: str) -> bool:
        """Whether the event judge reads ``prompt`` as the gold plan (its parser knows the describer's grammar only)."""
        parsed = EventJudge(self.layout).parse(prompt)
        names = [p.name for p in parsed.places]
        return parsed.parsed and parsed.final is not None and parsed.final.name == end and waypoint in names

    def first_visit(self, obj: str, positions: np.ndarray) -> int | None:
        hits = np.nonzero(self.near(obj, positions))[0]
        return int(hits[0]) if len(hits) else None


def ndtw(path: np.ndarray, reference: np.ndarray, threshold: float = 90.0) -> float:
    """Normalised dynamic time warping (Ilharco et al. 2019) of a trajectory against a reference path."""
    q = path[::4]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(reference, axis=0), axis=1))])
    stops = np.linspace(0.0, arc[-1], max(2, int(arc[-1] // 15)))
    r = np.stack([np.interp(stops, arc, reference[:, 0]), np.interp(stops, arc, reference[:, 1])], axis=1)
    cost = np.linalg.norm(q[:, None, :] - r[None, :, :], axis=-1)
    acc = np.full((len(q) + 1, len(r) + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, len(q) + 1):
        row, prev = acc[i], acc[i - 1]
        for j in range(1, len(r) + 1):
            row[j] = cost[i - 1, j - 1] + min(prev[j], row[j - 1], prev[j - 1])
    return float(np.exp(-acc[-1, -1] / (len(r) * threshold)))


def route_pairs(layout: MazeLayout, judge: Judge) -> list[tuple[str, str, str, str]]:
    """(end, waypoint a, waypoint b, wording) for pairs whose waypoints the shortest path to the end misses."""
    names = [o.name for o in layout.objects]
    start = np.array([layout.start.x, layout.start.y])
    pairs = []
    for end in names:
        direct = shortest_route(Plan("", (), Landmark("object", end)), layout)
        off = [
            w
            for w in names
            if w != end and not judge.near(w, direct.path).any() and not judge.near(w, start[None]).any()
        ]
        feasible = []
        for w in off:
            r = route(Plan("", (Landmark("object", w),), Landmark("object", end)), layout)
            if r.length <= 1100:  # the policy moves about 3 units a step: 400 steps
                feasible.append(w)
        pairs += [(end, a, b) for a, b in itertools.combinations(feasible, 2)]
    return [(e, a, b, ROUTE_WORDINGS[i % len(ROUTE_WORDINGS)]) for i, (e, a, b) in enumerate(pairs)]


class Runner:
    """Rolls out one policy (ONE rollout a prompt) in one layout, and the repertoire baselines."""

    def __init__(
        self,
        policy: SteeringPolicy,
        layout: MazeLayout,
        seed: int,
        repertoire: Repertoire | None,
        reader: LoadedReader | None = None,
    ) -> None:
        self.policy, self.layout, self.seed = policy, layout, seed
        self.repertoire = repertoire
        self.reader = reader

    def read(self, ends: list[np.ndarray], prompts: list[str]) -> list[np.ndarray]:
        """The learned reader sets the waypoints, the steering policy drives; only the plan's end is given."""
        return self.target(ends, prompts, reader=self.reader)

    def follow(self, routes: list[Route], prompts: list[str]) -> list[np.ndarray]:
        robots = self.policy.follow(routes, prompts, seed=self.seed)
        return list(rollout(robots, BatchSimulator(self.layout, n=len(prompts))).poses[:, :, :2])

    def target(
        self, ends: list[np.ndarray], prompts: list[str], reader: LoadedReader | None = None
    ) -> list[np.ndarray]:
        robots = self.policy.condition(prompts, np.array(ends), seed=self.seed, reader=reader)
        return list(rollout(robots, BatchSimulator(self.layout, n=len(prompts))).poses[:, :, :2])

    def random_elites(self, n: int) -> list[np.ndarray]:
        assert self.repertoire is not None
        rows = np.random.default_rng(self.seed).integers(0, len(self.repertoire.bds), n)
        return list(self.repertoire.poses[rows, :, :2])

    def retrieval(self, routes: list[Route], judge: Judge) -> list[np.ndarray]:
        """The elite that visits the plan's objects in order, nearest the plan's end (else the nearest end)."""
        assert self.repertoire is not None
        poses = self.repertoire.poses[:, :, :2]
        finals = poses[:, -1]
        out = []
        for r in routes:
            d = np.linalg.norm(finals - r.points[-1], axis=1)
            order = np.argsort(d)[:400]
            pick = int(order[0])
            wanted = [w.name for w in r.plan.waypoints if w.kind == "object"]
            for row in order:
                visits = [judge.first_visit(w, poses[row]) for w in wanted]
                if all(v is not None for v in visits) and visits == sorted(visits):  # type: ignore[type-var]
                    pick = int(row)
                    break
            out.append(poses[pick])
        return out


def prompt_only(
    runner: Runner, judge: Judge, planner: RulePlanner, layout: MazeLayout
) -> tuple[dict[str, float], list[tuple[str, str]], float]:
    """End success of each row on the prompt-only set; the refused prompts; the planner's median time."""
    plans: list[Plan | None] = []
    refused, times = [], []
    for prompt, _ in PROMPT_ONLY:
        t0 = time.perf_counter()
        try:
            plans.append(planner.plan(prompt, layout))
        except GroundingError as err:
            refused.append((prompt, str(err)))
            plans.append(None)
        times.append((time.perf_counter() - t0) * 1e3)
    kept = [(p, g, pl) for (p, g), pl in zip(PROMPT_ONLY, plans, strict=True) if pl is not None]
    routes = [route(pl, layout) for _, _, pl in kept]
    prompts = [p for p, _, _ in kept]
    trajs = {
        "planner + steering": runner.follow(routes, prompts),
        "steering, plan's end as target": runner.target([r.points[-1] for r in routes], prompts),
    }
    if runner.reader is not None:
        trajs[READER_ROW] = runner.read([r.points[-1] for r in routes], prompts)
    if runner.repertoire is not None:
        trajs["retrieval reading the plan"] = runner.retrieval(routes, judge)
        trajs["random elites"] = runner.random_elites(len(prompts))
    rows = {}
    for name, ts in trajs.items():
        ok = [judge.end_ok(g, t[-1]) for (_, g, _), t in zip(kept, ts, strict=True)]
        rows[name] = float(np.sum(ok)) / len(PROMPT_ONLY)  # refused prompts count as failures
    return rows, refused, float(np.median(times[1:]))


def pairs_rows(
    runner: Runner, judge: Judge, planner: RulePlanner, layout: MazeLayout, max_pairs: int
) -> tuple[dict[str, dict[str, float]], dict[str, float]]:
    """Route lift, ordered success, SDTW, prompt swap of each row on the route pairs."""
    every = route_pairs(layout, judge)
    pairs = [every[i] for i in np.random.default_rng(0).permutation(len(every))[:max_pairs]]
    prompts, goldw, golde = [], [], []
    for end, a, b, wording in pairs:
        for w in (a, b):
            prompts.append(wording.format(w=w, e=end))
            goldw.append(w)
            golde.append(end)
    plans = [planner.plan(p, layout) for p in prompts]
    reads = [
        pl.end is not None and pl.end.name == e and [x.name for x in pl.waypoints] == [w]
        for pl, w, e in zip(plans, goldw, golde, strict=True)
    ]
    routes = [route(pl, layout) for pl in plans]
    event_ok = [judge.event_reads(p, w, e) for p, w, e in zip(prompts, goldw, golde, strict=True)]
    trajs = {
        "planner + steering": runner.follow(routes, prompts),
        "shortest path (waypoints ignored)": runner.follow([shortest_route(pl, layout) for pl in plans], prompts),
        "steering, plan's end as target": runner.target([r.points[-1] for r in routes], prompts),
    }
    if runner.reader is not None:
        trajs[READER_ROW] = runner.read([r.points[-1] for r in routes], prompts)
    if runner.repertoire is not None:
        trajs["retrieval reading the plan"] = runner.retrieval(routes, judge)
        trajs["random elites"] = runner.random_elites(len(prompts))
    rows: dict[str, dict[str, float]] = {}
    for name, ts in trajs.items():
        own, other, ordered, sdtw, score_own, score_swap = [], [], [], [], [], []
        event_own, event_swap = [], []
        for i, traj in enumerate(ts):
            j = i + 1 if i % 2 == 0 else i - 1  # the partner prompt
            visit = judge.first_visit(goldw[i], traj)
            end = judge.end_ok(("object", golde[i]), traj[-1])
            own.append(visit is not None)
            other.append(judge.first_visit(goldw[j], traj) is not None)  # the partner's waypoint under this prompt
            ordered.append(visit is not None and end)
            sdtw.append(float(visit is not None and end) * ndtw(traj, routes[i].path))
            score_own.append((float(visit is not None) + float(end)) / 2)
            partner = ts[j]  # a rollout of the partner's prompt, judged against this prompt
            hit = judge.first_visit(goldw[i], partner) is not None
            score_swap.append((float(hit) + float(judge.end_ok(("object", golde[i]), partner[-1]))) / 2)
            if event_ok[i]:
                event_own.append(judge.event_score(prompts[i], traj))
                event_swap.append(judge.event_score(prompts[i], partner))
        rows[name] = {
            "route_lift": float(np.mean(own) - np.mean(other)),
            "waypoint_visited": float(np.mean(own)),
            "ordered_success": float(np.mean(ordered)),
            "end_success": float(np.mean([judge.end_ok(("object", e), t[-1]) for e, t in zip(golde, ts, strict=True)])),
            "sdtw": float(np.mean(sdtw)),
            "swap_drop_median": float(np.median(score_own) - np.median(score_swap)),
            "swap_drop_mean": float(np.mean(score_own) - np.mean(score_swap)),
            "event_swap_drop_median": float(np.median(event_own) - np.median(event_swap)),
            "event_swap_drop_mean": float(np.mean(event_own) - np.mean(event_swap)),
        }
    info = {
        "n_pairs": len(pairs),
        "n_prompts": len(prompts),
        "planner_reads_gold": float(np.mean(reads)),
        "event_judge_reads_gold": int(np.sum(event_ok)),
    }
    return rows, info


def readme_prompt(policy: SteeringPolicy, judge: Judge, prompt: str) -> int:
    """How many of 10 seeds (one rollout each) of the README's prompt, without a target, end on the sofa's blue tile."""
    hits = 0
    for seed in range(10):
        robots = policy.condition([prompt], seed=seed)
        final = rollout(robots, BatchSimulator(judge.layout, n=1)).poses[0, -1, :2]
        hits += judge.end_ok(("object", "sofa"), final) and judge.end_ok(("tile", "blue"), final)
    return hits


def _table(rows: dict[str, dict[str, float]], keys: list[str]) -> str:
    lines = ["| row | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    lines += [f"| {n} | " + " | ".join(f"{r[k]:.2f}" if k in r else "-" for k in keys) + " |" for n, r in rows.items()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-pairs", type=int, default=60)
    parser.add_argument("--repertoire", help="a repertoire directory of the paper's maze, for the retrieval rows")
    parser.add_argument("--gen-checkpoint", help="a steering checkpoint trained on a generated maze (its layout)")
    parser.add_argument("--gen-repertoire", help="that maze's repertoire directory, for its retrieval rows")
    parser.add_argument("--reader", help="a route reader directory, or 'pretrained', for the learned-reader row")
    parser.add_argument("--out", default="runs/words")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    planner = RulePlanner()
    summary: dict[str, Any] = {"seed": args.seed}
    worlds: list[tuple[str, SteeringPolicy, str | None]] = [
        ("paper", pretrained_policy("paper-maze", seed=args.seed), args.repertoire)
    ]
    if args.gen_checkpoint:
        gen = load_policy(args.gen_checkpoint, seed=args.seed)
        assert isinstance(gen, SteeringPolicy)
        worlds.append(("generated", gen, args.gen_repertoire))
    for world, policy, rep_dir in worlds:
        layout = policy.layout
        judge = Judge(layout)
        repertoire = Repertoire.load(rep_dir) if rep_dir else None
        reader = None
        if args.reader and world == "paper":
            reader = pretrained_reader() if args.reader == "pretrained" else load_route_reader(args.reader)
        runner = Runner(policy, layout, args.seed, repertoire, reader)
        only, refused, ms = prompt_only(runner, judge, planner, layout)
        pair_rows, info = pairs_rows(runner, judge, planner, layout, args.max_pairs)
        for name, value in only.items():
            pair_rows.setdefault(name, {})["prompt_only_end"] = value
        entry: dict[str, Any] = {"layout": layout.name, "prompt_only_n": len(PROMPT_ONLY), "refused": refused}
        entry.update(planner_median_ms=ms, pairs=info, rows=pair_rows)
        if world == "paper":
            entry["readme_prompt_10_seeds"] = readme_prompt(
                policy, judge, "Go to the sofa, then stop on the blue tile."
            )
        summary[world] = entry
        print(f"== {world} maze ({layout.name})")
        print(f"prompt-only set: {len(PROMPT_ONLY)} prompts, refused by the planner: {len(refused)}")
        for prompt, why in refused:
            print(f"  refused: {prompt!r}: {why[:110]}")
        print(f"planner: median {ms:.2f} ms a prompt")
        print(
            f"route pairs: {info['n_pairs']} pairs ({info['n_prompts']} prompts); "
            f"the planner reads the gold plan of {info['planner_reads_gold']:.0%}"
        )
        if "readme_prompt_10_seeds" in entry:
            hits = entry["readme_prompt_10_seeds"]
            print(f"README prompt, no target, 10 seeds x 1 rollout: {hits}/10 on the sofa's blue tile")
        keys = ["prompt_only_end", "route_lift", "waypoint_visited", "ordered_success", "end_success", "sdtw"]
        print(f"event judge: reads {info['event_judge_reads_gold']} of the {info['n_prompts']} pair prompts as written")
        print(_table(pair_rows, keys + ["swap_drop_median", "swap_drop_mean", "event_swap_drop_median"]))
    (out / "words.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    print(f"wrote {out / 'words.json'}")


if __name__ == "__main__":
    main()
