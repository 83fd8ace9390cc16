"""Describing trajectories in natural language, offline, in the paper's three styles.

What: annotates a small Novelty Search repertoire, realises one trajectory in the three
styles (request, instruction, narrative) with the offline grammar backend, shows a
held-out wording, runs the resumable describer job over the whole repertoire (a second
call sends nothing), validates the descriptions (hallucinated places, numbers, data
references) and plots the style mix and the description lengths. No network, no key.
To use a real LLM instead, see the comments next to `TemplateBackend` below.
Install: pip install -e ".[plot]"
Run: python examples/04_describe.py [--quick] [--out DIR]
Runtime: about 15 s on 2 cores (--quick: about 4 s).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from langqd.annotate import Annotator, event_program
from langqd.envs import paper_layout
from langqd.llm import STYLES, DescribeConfig, TemplateBackend, Validator, build_request, describe, read_descriptions
from langqd.qd import NoveltySearch, NoveltySearchConfig, run

# Swapping in a real LLM: any `langqd.llm.LLMBackend` takes the TemplateBackend's place,
# with the very same requests (nothing below changes). For example
#
#     from langqd.llm import OpenAICompatibleBackend, OllamaBackend
#     backend = OpenAICompatibleBackend("https://api.openai.com/v1", "gpt-4o-mini")   # reads OPENAI_API_KEY
#     backend = OpenAICompatibleBackend("http://127.0.0.1:8000/v1", "Qwen/Qwen2.5-7B-Instruct",
#                                       api_key_env=None)                               # a local vLLM server
#     backend = OllamaBackend("http://127.0.0.1:11434", "llama3.1:8b", num_ctx=16384)   # Ollama
#
# and pass `cache=out / "cache.jsonl"` to `describe` so that a rerun never pays twice.
# This example never builds one: it runs without any network.


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="20 generations instead of 200")
    parser.add_argument("--out", default="runs/example-describe", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout = paper_layout()

    generations = 20 if args.quick else 200
    repertoire = run(NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, progress=False).repertoire
    annotations = Annotator(layout=layout).annotate_many(repertoire)
    print(f"{len(annotations)} annotated trajectories from {generations} generations of Novelty Search")

    # One trajectory, three styles. The backend realises the event program with a seeded grammar.
    backend = TemplateBackend(seed=0)  # a real LLM would go here (see the comments at the top)
    busiest = max(annotations, key=lambda a: len(event_program(a).objects))
    program = event_program(busiest)
    print(f"\ntrajectory {busiest.trajectory_index}: {program.summary()}")
    for style in STYLES:
        request = build_request(busiest, program, style, layout=layout, seed=1)
        print(f"  {style:>11}: {backend.complete(request).text}")
    held_out = TemplateBackend(seed=0, wording="test").complete(
        build_request(busiest, program, "narrative", layout=layout, seed=1)
    )
    print(f"  held-out wording (never used for training): {held_out.text}")
    print("  (a real LLM gets the same request: a system prompt with the rules and the annotation as JSON)")

    # The describer job: a style drawn per trajectory, an append-only log, resumable.
    log = out / "descriptions.jsonl"
    config = DescribeConfig(style_weights=(0.4, 0.3, 0.3))
    result = describe(annotations, backend, log_path=log, config=config, seed=0, layout=layout, progress=False)
    print(f"\ndescribed {result.stats.n_described}, failed {result.stats.n_failed}; log: {log}")
    again = describe(annotations, backend, log_path=log, config=config, layout=layout, progress=False)
    print(f"second call: {again.stats.n_requests} requests sent (everything was already in the log)")
    assert read_descriptions(log) == list(result.descriptions)

    # Validation: what the validator flags on a made-up answer, and the job's report.
    validator = Validator(layout)
    bad = validator.validate("After forty steps the robot reaches the sofa, as the dictionary says.", busiest)
    print("validator on a made-up answer:", bad.issues)
    print("job report:", result.stats.report)

    styles = Counter(d.style for d in result.descriptions)
    lengths = {s: [len(d.text.split()) for d in result.descriptions if d.style == s] for s in STYLES}
    for style in STYLES:
        if lengths[style]:
            mean = sum(lengths[style]) / len(lengths[style])
            print(f"  {style:>11}: {styles[style]:3d} descriptions, {mean:.1f} words")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    fig, (ax_styles, ax_len) = plt.subplots(1, 2, figsize=(11, 4))
    ax_styles.bar(list(STYLES), [styles[s] for s in STYLES], color=["tab:blue", "tab:orange", "tab:green"])
    ax_styles.set_ylabel("descriptions")
    ax_styles.set_title("style drawn per trajectory (weights 0.4 / 0.3 / 0.3)")
    ax_len.hist([lengths[s] for s in STYLES], bins=12, label=list(STYLES), stacked=True)
    ax_len.set_xlabel("words per description")
    ax_len.set_title("description length")
    ax_len.legend()
    fig.tight_layout()
    fig.savefig(out / "04_describe.png", dpi=110)
    print("figure:", out / "04_describe.png")


if __name__ == "__main__":
    main()
