"""Deploying the transformer policy on held-out prompts and judging what it does.

What: loads the model, repertoire and descriptions written by examples/05_train.py
(`--from DIR`), or, run alone, builds a small described repertoire and trains a tiny model
briefly. Then it turns the held-out test rows into evaluation cases (a prompt plus the
target behaviour descriptor, the row's final position), deploys a `TransformerPolicy` on
them (all rollouts in one lockstep simulator, the best of n kept), deploys the retrieval
baseline (replays the training elite nearest to the target, ignoring the text) on the same
cases, scores both with the `EventJudge` (does the route match the prompt?) and the
`PathJudge` (nDTW against the reference trajectory), writes the Markdown + JSON report and
draws the deployed trajectories next to their targets and references.
Install: pip install -e ".[plot,fast]"
Run: python examples/06_deploy_evaluate.py [--quick] [--out DIR] [--from DIR_OF_05]
Runtime: alone, a few minutes on 2 cores (--quick: about 15 s); with --from, the training is skipped.
"""

from __future__ import annotations

import argparse
import json
import textwrap
from pathlib import Path

import numpy as np
import torch

from langqd.annotate import Annotator
from langqd.envs import MazeConfig, paper_layout
from langqd.evaluate import (
    EventJudge,
    PathJudge,
    RetrievalPolicy,
    build_report,
    cases_from_split,
    deploy,
    write_report,
)
from langqd.llm import TemplateBackend, describe, read_descriptions
from langqd.model import (
    DescribedDataset,
    KMeansActionCodec,
    LanguageBDTransformer,
    Normalisation,
    TextTokenizer,
    TrainConfig,
    Trainer,
    TransformerConfig,
    TransformerPolicy,
    load_checkpoint,
)
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, run, split_rows


def load_from_05(folder: Path):
    """The repertoire, descriptions, test rows and trained model that examples/05_train.py saved."""
    manifest = json.loads((folder / "05_train.json").read_text(encoding="utf-8"))
    repertoire = Repertoire.load(folder / manifest["repertoire"])
    descriptions = read_descriptions(folder / manifest["descriptions"])
    split = manifest["split"]
    train_rows, _, test_rows = split_rows(len(repertoire), tuple(split["fractions"]), seed=split["seed"])
    model, tokenizer, codec, meta = load_checkpoint(folder / manifest["checkpoint"])
    print(f"loaded {folder / manifest['checkpoint']} (step {meta.extra.get('step')}) and its data")
    return repertoire, descriptions, train_rows, test_rows, model, tokenizer, codec, meta.normalisation


def train_briefly(out: Path, quick: bool):
    """Run alone: a small described repertoire and a tiny model, trained for a few seconds."""
    layout = paper_layout()
    generations = 20 if quick else 100
    repertoire = run(NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, progress=False).repertoire
    annotations = Annotator(layout=layout).annotate_many(repertoire)
    descriptions = describe(
        annotations, TemplateBackend(seed=0), log_path=out / "descriptions.jsonl", seed=0, progress=False
    ).descriptions
    train_rows, val_rows, test_rows = split_rows(len(repertoire), (0.8, 0.1, 0.1), seed=0)
    train_set = set(train_rows.tolist())
    tokenizer = TextTokenizer().fit(d.text for d in descriptions if d.trajectory_index in train_set)
    codec = KMeansActionCodec(seed=0).fit(repertoire.actions[train_rows].reshape(-1, 2))
    config = TransformerConfig.cpu(
        tokenizer.vocab_size_, head_bins=codec.n_bins, n_embd=64, offset_hidden=128, window=16
    )
    train = DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=train_rows, window=16, seed=0)
    val = DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=val_rows)
    model = LanguageBDTransformer(config, seed=0)
    steps = 80 if quick else 400
    schedule = TrainConfig.cpu(
        max_steps=steps,
        warmup_steps=steps // 10,
        batch_size=8,
        eval_every=steps // 2,
        checkpoint_every=steps,
        num_threads=1,
    )
    result = Trainer(schedule).fit(model, train, val, out / "run", tokenizer=tokenizer, codec=codec, progress=False)
    model, tokenizer, codec, meta = load_checkpoint(result.checkpoint)
    print(f"trained a {model.num_parameters():,}-parameter model for {steps} steps: {result.checkpoint}")
    return repertoire, descriptions, train_rows, test_rows, model, tokenizer, codec, meta.normalisation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer cases and rollouts (and a tiny model if alone)")
    parser.add_argument("--out", default="runs/example-evaluate", help="output directory")
    parser.add_argument("--from", dest="source", default=None, help="the --out folder of examples/05_train.py")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    layout = paper_layout()
    if args.quick:
        torch.set_num_threads(1)  # a tiny model: one thread avoids the threading overhead

    if args.source:
        data = load_from_05(Path(args.source))
    else:
        data = train_briefly(out, args.quick)
    repertoire, descriptions, train_rows, test_rows, model, tokenizer, codec, normalisation = data
    normalisation = normalisation or Normalisation.from_env(layout, MazeConfig())

    # Evaluation cases: one per description of each held-out row; the target is the row's final position.
    cases = cases_from_split(repertoire, descriptions, test_rows)
    if args.quick:
        cases = cases[:8]
    n_rollouts = 3 if args.quick else 5
    maze = MazeConfig(episode_steps=repertoire.steps)  # deploy with the repertoire's episode length
    print(f"{len(cases)} held-out cases, {n_rollouts} rollouts each; first: {cases[0].prompt!r}")

    policy = TransformerPolicy(model, tokenizer, codec, sampling="sample", seed=0, normalisation=normalisation)
    deployments = {
        "transformer": deploy(policy, cases, n_rollouts=n_rollouts, seed=0, config=maze, progress=False),
        "retrieval": deploy(
            RetrievalPolicy(repertoire.select(train_rows)), cases, n_rollouts=1, config=maze, progress=False
        ),
    }

    annotator = Annotator(layout=layout)
    event_judge, path_judge = EventJudge(layout), PathJudge(d_th=15.0)
    reports = {}
    print(f"\n{'policy':>12} | median BD error (best of n) | median event score | median path score")
    for name, deployment in deployments.items():
        best = deployment.best()
        annotations = [annotator.annotate(r.trajectory) for r in best]
        judgements = {
            "event": [event_judge.judge(c.prompt, a) for c, a in zip(cases, annotations, strict=True)],
            "path": [
                path_judge.judge(c.prompt, a, reference=c.reference) for c, a in zip(cases, annotations, strict=True)
            ],
        }
        report = build_report(deployment, judgements)
        write_report(report, out / f"report-{name}", figures=_has_matplotlib())
        reports[name] = report
        print(
            f"{name:>12} | {report.bd.median_best:27.1%} | {report.judge('event').median:17.2f} |"
            f" {report.judge('path').median:17.2f}"
        )
    print("\nreports:", ", ".join(str(out / f"report-{n}" / "report.md") for n in reports))
    print("(paper, after full training: median BD error about 7 %, median judge score about 0.74)")

    if not _has_matplotlib():
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    import matplotlib.pyplot as plt

    from langqd.envs.plots import plot_layout

    transformer = deployments["transformer"]
    retrieval = deployments["retrieval"].best()
    shown = min(6, len(cases))
    fig, axes = plt.subplots(2, 3, figsize=(13, 9.5))
    for c, ax in enumerate(axes.flat):
        if c >= shown:
            ax.axis("off")
            continue
        case, best = cases[c], transformer.best()[c]
        plot_layout(layout, None, ax=ax, labels=False, legend=False)
        for path, style, label in (
            (case.reference.positions, dict(color="0.35", ls="--", lw=1.5), "reference (repertoire)"),
            (retrieval[c].trajectory.positions, dict(color="tab:orange", lw=1.2), "retrieval baseline"),
            (best.trajectory.positions, dict(color="tab:blue", lw=2), f"transformer, best of {n_rollouts}"),
        ):
            xy = np.asarray(path)  # world frame, as the figure
            ax.plot(xy[:, 0], xy[:, 1], label=label, **style)
        target = np.asarray(case.target_bd)
        ax.plot(*target, marker="*", ms=16, color="red", mec="black", label="target BD", zorder=6)
        ax.set_title("")  # plot_layout titles every panel with the layout name
        ax.set_title(
            "\n".join(textwrap.wrap(case.prompt, 55)[:3]) + f"\nBD error {best.bd_error:.1%}", fontsize=7.5, loc="left"
        )
        ax.set_xlabel("")
        ax.set_ylabel("")
    axes.flat[0].legend(fontsize=7, loc="upper right")
    fig.suptitle("held-out prompts: deployed trajectories vs targets (world frame, y down)")
    fig.tight_layout()
    fig.savefig(out / "06_trajectories.png", dpi=110)
    print("figure:", out / "06_trajectories.png")


def _has_matplotlib() -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        return False
    return True


if __name__ == "__main__":
    main()
