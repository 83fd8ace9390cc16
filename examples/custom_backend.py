"""A custom LLM backend: a rule-based describer that reads the prompt like a real model would.

What: implements the `langqd.llm.LLMBackend` protocol with a small rule-based "model" that
reads only the chat messages (the system prompt for the style, the user message for the
annotated path as JSON), never the structured context that the offline `TemplateBackend`
uses; so it stands exactly where an HTTP model would. It is validated with `check_backend`,
then used by the resumable `describe` job over a Novelty Search repertoire; the validator
checks its answers and a figure shows trajectories titled with their descriptions.
The pipeline's describe stage takes it by name, from this folder:
    [describe.backend]
    kind = "custom_backend:RuleBasedBackend"      # in describe.toml
    langqd describe --annotations runs/x/annotate --out runs/x/describe --config describe.toml
    langqd describe --annotations runs/x/annotate --out runs/x/describe --backend custom_backend:RuleBasedBackend
(docs/extending/llm_backend.md: the request format, factory options, entry points).
Install: pip install -e ".[plot,fast]"
Run: python examples/custom_backend.py [--quick] [--out DIR]
Runtime: about 15 s on 2 cores (--quick: about 5 s).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from langqd.annotate import Annotator, event_program
from langqd.envs import paper_layout
from langqd.llm import Completion, CompletionRequest, LLMBackend, build_request, check_backend, describe
from langqd.llm.errors import LLMBadRequest, LLMResponseError
from langqd.qd import NoveltySearch, NoveltySearchConfig, run


class RuleBasedBackend:
    """Describes the path in the user message with fixed rules; deterministic, no network, thread-safe.

    The rules: start at the first point's nearest object (or tile), pass every new object in
    time order, end at the last point's nearest object (or tile); the style comes from the
    system prompt ("as a request", "as a concise instruction", "as a concise narrative").
    """

    @property
    def name(self) -> str:
        return "rule-based:v1"  # stable: caches and logs key on it

    def complete(self, request: CompletionRequest) -> Completion:
        if not isinstance(request, CompletionRequest):
            raise LLMBadRequest("RuleBasedBackend.complete needs a langqd.llm.CompletionRequest")
        system = " ".join(m.content for m in request.messages if m.role == "system")
        user = next((m.content for m in reversed(request.messages) if m.role == "user"), "")
        points = _path_from(user)
        places = _places(points)
        start, middle, end = places[0], places[1:-1], places[-1]
        passes = f", passes {_listing(middle)}," if middle else ""
        if "as a request" in system:
            text = f"Can you make a policy that starts {start}{passes} and stops {end}?"
        elif "instruction" in system:
            if start == end and not middle:
                text = "Stay near the starting point."
            else:
                text = f"Pass {_listing(middle)}, then stop {end}." if middle else f"Stop {end}."
        else:
            text = f"The robot starts {start}{passes} and ends {end}."
        words = text.split()
        finish = "stop" if len(words) <= request.max_tokens else "length"  # "length" is an error for describe
        return Completion(text=" ".join(words[: request.max_tokens]), model=self.name, finish_reason=finish)


def _path_from(user: str) -> list[dict]:
    """The JSON list of annotated points in the user message (what a model would read)."""
    start = user.find("[")
    try:
        points, _ = json.JSONDecoder().raw_decode(user[start:]) if start >= 0 else (None, 0)
    except json.JSONDecodeError as err:
        raise LLMResponseError(f"no readable path in the user message: {err}") from err
    if not isinstance(points, list) or not points:
        raise LLMResponseError("the user message holds no annotated path (a JSON list of points)")
    return points


def _listing(items: list[str]) -> str:
    """'a', 'a and b', 'a, b and c'."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def _object_of(entry: str) -> str:
    """'north west of fridge' -> 'fridge'; 'on fridge' -> 'fridge'."""
    return entry.split(" of ", 1)[1] if " of " in entry else entry.removeprefix("on ")


def _places(points: list[dict]) -> list[str]:
    """'north of the fridge' / 'on the pink tile' for the first point, every new object, the last point."""

    def here(point: dict) -> str:
        if not point.get("semantics"):
            return f"on the {point.get('colors', 'unknown')} tile"
        nearest = point["semantics"][0]  # nearest first, e.g. "north west of fridge"
        if " of " in nearest:
            relation, obj = nearest.split(" of ", 1)
            return f"{relation} of the {obj}"
        return f"at the {_object_of(nearest)}"

    seen = {_object_of(e) for e in points[0].get("semantics", [])[:1]}
    places = [here(points[0])]
    for point in points[1:-1]:
        for obj in map(_object_of, point.get("semantics", [])):
            if obj not in seen:
                seen.add(obj)
                places.append(f"the {obj}")
    places.append(here(points[-1]))
    return places


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="20 generations instead of 100")
    parser.add_argument("--out", default="runs/example-custom-backend", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout = paper_layout()

    generations = 20 if args.quick else 100
    repertoire = run(NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, progress=False).repertoire
    annotations = Annotator(layout=layout).annotate_many(repertoire)

    backend = RuleBasedBackend()
    assert isinstance(backend, LLMBackend)  # the protocol is runtime-checkable
    # The contract: a name, a Completion from complete(), an LLMError on bad input, the same text twice;
    # check_backend sends a describer's request (a path in the user message) unless given another one.
    check_backend(backend)  # raises InputError naming the broken rule
    print(f"check_backend: {backend.name} follows the LLMBackend contract")
    probe = build_request(annotations[0], event_program(annotations[0]), "narrative", layout=layout, seed=0)
    print("  its answer to a describer's request:", backend.complete(probe).text)
    result = describe(annotations, backend, log_path=out / "descriptions.jsonl", seed=0, layout=layout, progress=False)
    stats = result.stats
    print(f"described {stats.n_described} trajectories with {backend.name} ({stats.n_failed} failed)")
    print("validator:", str(stats.report).replace("\n", "; "))
    for d in result.descriptions[:6]:
        print(f"  #{d.trajectory_index:<3} {d.style:>11}: {d.text}{'' if d.valid else f'  [invalid: {d.issues}]'}")

    try:
        import matplotlib

        matplotlib.use("Agg")
        from langqd.evaluate.plots import plot_gallery
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    # Per style, the two trajectories with the longest descriptions, titled with what the backend said.
    by_length = sorted(result.descriptions, key=lambda d: -len(d.text))
    shown = [
        d for style in ("request", "instruction", "narrative") for d in [x for x in by_length if x.style == style][:2]
    ]
    trajectories = repertoire.trajectories()
    fig = plot_gallery(layout, [trajectories[d.trajectory_index] for d in shown], [d.text for d in shown], ncols=3)
    fig.savefig(out / "custom_backend.png", dpi=100)
    print("figure:", out / "custom_backend.png")


if __name__ == "__main__":
    main()
