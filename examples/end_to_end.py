"""The whole pipeline from the Python API: NS -> annotate -> describe -> train -> deploy -> evaluate -> report.

What: one function per stage, each handing the next a typed record, all written under
--out: a Novelty Search repertoire on the paper maze (stage 2), its semantic annotations
(3), offline descriptions in the three styles (4), a transformer trained on the described
training rows (5), deployed on the held-out prompts and targets, judged by the event judge
and written up as a Markdown + JSON report with figures (6). No CLI, no network, no GPU.
Install: pip install -e ".[plot,fast]"
Run: python examples/end_to_end.py [--quick] [--out DIR]
Runtime: tens of minutes on 2 cores, mostly training (--quick: tiny budgets everywhere, about 20 s).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from langqd.annotate import Annotation, Annotator
from langqd.envs import MazeConfig, paper_layout
from langqd.evaluate import EvalReport, EventJudge, build_report, cases_from_split, deploy, write_report
from langqd.llm import Description, TemplateBackend, describe
from langqd.model import (
    DescribedDataset,
    KMeansActionCodec,
    LanguageBDTransformer,
    TextTokenizer,
    TrainConfig,
    Trainer,
    TransformerConfig,
    TransformerPolicy,
    load_checkpoint,
)
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, coverage, run, split_rows


@dataclass(frozen=True)
class Budget:
    """How much each stage does."""

    generations: int  # Novelty Search generations (the paper: 1000, five seeds merged)
    train_steps: int  # optimiser steps (TrainConfig.cpu: 2000)
    tiny_model: bool  # n_embd 64 instead of the cpu preset's 128
    n_cases: int | None  # held-out cases to deploy (None: all)
    n_rollouts: int  # rollouts per case, best kept (the paper: 5)


QUICK = Budget(generations=20, train_steps=60, tiny_model=True, n_cases=8, n_rollouts=3)
FULL = Budget(generations=300, train_steps=2000, tiny_model=False, n_cases=None, n_rollouts=5)


def stage_repertoire(budget: Budget, out: Path) -> Repertoire:
    """Stage 2: Novelty Search (checkpointed: a rerun resumes), the archive saved to disk."""
    result = run(
        NoveltySearch(NoveltySearchConfig(), seed=0),
        generations=budget.generations,
        checkpoint_dir=out / "checkpoint",
        progress=False,
    )
    result.repertoire.save(out / "repertoire")
    return result.repertoire


def stage_annotate(repertoire: Repertoire) -> list[Annotation]:
    """Stage 3: eta, the factual record of where each robot went."""
    return Annotator(layout=paper_layout()).annotate_many(repertoire)


def stage_describe(annotations: list[Annotation], out: Path) -> tuple[Description, ...]:
    """Stage 4: Psi, one description per trajectory (offline grammar; any LLMBackend fits here)."""
    result = describe(annotations, TemplateBackend(seed=0), log_path=out / "descriptions.jsonl", seed=0, progress=False)
    print(f"      {result.stats.report}".replace("\n", "; "))
    return result.descriptions


def stage_train(
    repertoire: Repertoire, descriptions: tuple[Description, ...], train_rows, val_rows, budget: Budget, out: Path
) -> Path:
    """Stage 5: tokenizer and action codec fitted on the training rows, then the transformer."""
    train_set = set(train_rows.tolist())
    tokenizer = TextTokenizer().fit(d.text for d in descriptions if d.trajectory_index in train_set)
    codec = KMeansActionCodec(seed=0).fit(repertoire.actions[train_rows].reshape(-1, 2))
    small = {"n_embd": 64, "offset_hidden": 128, "window": 16} if budget.tiny_model else {}
    config = TransformerConfig.cpu(tokenizer.vocab_size_, head_bins=codec.n_bins, **small)
    train = DescribedDataset.build(
        repertoire, descriptions, tokenizer, codec, rows=train_rows, window=config.window, seed=0
    )
    val = DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=val_rows)
    schedule = TrainConfig.cpu(
        max_steps=budget.train_steps,
        warmup_steps=max(1, budget.train_steps // 20),
        batch_size=8 if budget.tiny_model else 30,
        eval_every=max(1, budget.train_steps // 4),
        checkpoint_every=max(1, budget.train_steps // 2),
        num_threads=1 if budget.tiny_model else None,
    )
    model = LanguageBDTransformer(config, seed=0)
    result = Trainer(schedule).fit(model, train, val, out, tokenizer=tokenizer, codec=codec, progress=False)
    print(f"      {model.num_parameters():,} parameters; best validation loss {result.best_val_loss:.3f}")
    return Path(result.checkpoint)


def stage_evaluate(
    repertoire: Repertoire,
    descriptions: tuple[Description, ...],
    test_rows,
    checkpoint: Path,
    budget: Budget,
    out: Path,
) -> EvalReport:
    """Stage 6: held-out cases, the trained policy deployed (best of n), the event judge, the report."""
    layout = paper_layout()
    cases = cases_from_split(repertoire, descriptions, test_rows)[: budget.n_cases]
    model, tokenizer, codec, meta = load_checkpoint(checkpoint)
    policy = TransformerPolicy(model, tokenizer, codec, seed=0, normalisation=meta.normalisation)
    deployment = deploy(
        policy, cases, n_rollouts=budget.n_rollouts, config=MazeConfig(episode_steps=repertoire.steps), progress=False
    )
    annotator, judge = Annotator(layout=layout), EventJudge(layout)
    judgements = [
        judge.judge(c.prompt, annotator.annotate(r.trajectory)) for c, r in zip(cases, deployment.best(), strict=True)
    ]
    report = build_report(deployment, {"event": judgements})
    write_report(report, out, figures=_plots())
    if _plots():
        from langqd.evaluate.plots import plot_gallery

        plot_gallery(layout, deployment, ncols=4, max_items=8).savefig(out / "gallery.png", dpi=100)
    return report


def _plots() -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="tiny budgets for every stage")
    parser.add_argument("--out", default="runs/example-end-to-end", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    budget = QUICK if args.quick else FULL
    if budget.tiny_model:
        torch.set_num_threads(1)  # a tiny model: one thread avoids the threading overhead
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def done(stage: str, message: str) -> None:
        nonlocal clock
        timings[stage] = time.perf_counter() - clock
        clock = time.perf_counter()
        print(f"[{len(timings)}/5] {stage:<9} {timings[stage]:6.1f} s  {message}")

    repertoire = stage_repertoire(budget, out / "qd")
    done("qd", f"{len(repertoire)} elites, coverage {coverage(repertoire, paper_layout()):.1%}")
    annotations = stage_annotate(repertoire)
    done("annotate", f"{len(annotations)} annotations")
    descriptions = stage_describe(annotations, out / "describe")
    done("describe", f"{len(descriptions)} descriptions, e.g. {descriptions[0].text!r}")
    train_rows, val_rows, test_rows = split_rows(len(repertoire), (0.8, 0.1, 0.1), seed=0)
    checkpoint = stage_train(repertoire, descriptions, train_rows, val_rows, budget, out / "train")
    done("train", f"checkpoint {checkpoint}")
    report = stage_evaluate(repertoire, descriptions, test_rows, checkpoint, budget, out / "evaluate")
    done("evaluate", f"{len(report.cases)} held-out cases")

    print(f"\nmedian BD error, best of {budget.n_rollouts}: {report.bd.median_best:.1%} (paper: about 7 %)")
    print(f"median event-judge score: {report.judge('event').median:.2f} (paper's judge: about 0.74)")
    print(f"total {sum(timings.values()):.1f} s; report: {out / 'evaluate' / 'report.md'}")


if __name__ == "__main__":
    main()
