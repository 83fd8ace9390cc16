"""Training the text- and BD-conditioned transformer on a described repertoire.

What: builds its own training data (Novelty Search on the paper maze, annotation, offline
descriptions), splits the repertoire rows into train / validation / test, fits the
WordPiece tokenizer and the k-means action codec on the training rows, trains the
`TransformerConfig.cpu` preset with the `TrainConfig.cpu` schedule (warm-up, cosine
decay, validation, best checkpoint, resumable checkpoints) and plots the loss curve.
Everything it writes is what examples/06_deploy_evaluate.py reads with `--from DIR`.
Install: pip install -e ".[plot,fast]"
Run: python examples/05_train.py [--quick] [--out DIR]
Runtime: tens of minutes on 2 cores (the cpu preset, 2000 steps; --quick: a tiny model, 80 steps, about 15 s).
Run it again with the same --out: every stage resumes (the training from its last checkpoint).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from langqd.annotate import Annotator
from langqd.envs import paper_layout
from langqd.llm import Description, TemplateBackend, describe
from langqd.model import LanguageBDTransformer, TrainConfig, Trainer, TrainResult, prepare_training, read_metrics
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, run

FRACTIONS = (0.8, 0.1, 0.1)  # train / validation / test rows
SPLIT_SEED = 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small repertoire, tiny model, 80 training steps")
    parser.add_argument("--out", default="runs/example-train", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        # A tiny model: one thread avoids the threading overhead (and is much faster on a busy machine).
        torch.set_num_threads(1)
    repertoire, descriptions = make_data(out, quick=args.quick)
    result = train(repertoire, descriptions, out, quick=args.quick)
    plot(result, out)


def make_data(out: Path, *, quick: bool) -> tuple[Repertoire, list[Description]]:
    """Stages 2-4 of the pipeline, in a few lines."""
    layout = paper_layout()
    # Stages 2-4: repertoire, annotations, descriptions (offline grammar, resumable log).
    generations = 20 if quick else 200
    repertoire = run(NoveltySearch(NoveltySearchConfig(), seed=0), generations=generations, progress=False).repertoire
    repertoire.save(out / "repertoire")
    annotations = Annotator(layout=layout).annotate_many(repertoire)
    described = describe(
        annotations, TemplateBackend(seed=0), log_path=out / "descriptions.jsonl", seed=0, layout=layout, progress=False
    )
    descriptions = described.descriptions
    print(f"data: {len(repertoire)} trajectories of {repertoire.steps} steps, {len(descriptions)} descriptions")
    return repertoire, list(descriptions)


def train(repertoire: Repertoire, descriptions: list[Description], out: Path, *, quick: bool) -> TrainResult:
    """Split, tokenizer, codec and datasets (one call), then the transformer; what 06 needs is written."""
    # Split the rows (not the repertoire: descriptions refer to rows), fit text and action codecs on train,
    # size the model from them and build the datasets: one call.
    model_overrides = {"n_embd": 64, "offset_hidden": 128, "window": 16} if quick else {}
    data = prepare_training(
        repertoire, descriptions, FRACTIONS, split_seed=SPLIT_SEED, seed=0, transformer=model_overrides
    )
    tokenizer, codec, model_config = data.tokenizer, data.codec, data.model_config
    train_rows, val_rows, test_rows = data.rows
    print(f"split: {len(train_rows)} / {len(val_rows)} / {len(test_rows)} rows; vocabulary {tokenizer.vocab_size_}")
    print("action clusters per wheel:", [c.round(2).tolist() for c in codec.centres_])

    if quick:
        train_config = TrainConfig.cpu(
            max_steps=80,
            warmup_steps=8,
            batch_size=8,
            eval_every=20,
            checkpoint_every=40,
            log_every=2,
            num_threads=1,
        )
    else:
        train_config = TrainConfig.cpu()
    window = model_config.window
    train, val = data.train, data.val
    model = LanguageBDTransformer(model_config, seed=0)
    print(f"model: {model.num_parameters():,} parameters, n_embd {model_config.n_embd}, window {window} steps")

    start = time.perf_counter()
    result = Trainer(train_config).fit(
        model, train, val, out / "run", tokenizer=tokenizer, codec=codec, progress=not quick
    )
    seconds = time.perf_counter() - start
    resumed = f" (resumed from step {result.resumed_from})" if result.resumed_from else ""
    print(f"trained {train_config.max_steps} steps in {seconds:.1f} s{resumed}")
    print(f"best validation loss {result.best_val_loss:.3f} at step {result.best_step}: {result.checkpoint}")
    print("last record:", result.history[-1])
    print("metrics log:", out / "run" / "metrics.jsonl", f"({len(read_metrics(out / 'run'))} lines)")

    # What examples/06_deploy_evaluate.py needs to find everything again.
    manifest = {
        "repertoire": "repertoire",
        "descriptions": "descriptions.jsonl",
        "checkpoint": str(Path(result.checkpoint).relative_to(out)),
        "split": {"fractions": list(FRACTIONS), "seed": SPLIT_SEED},
    }
    (out / "05_train.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    print("for 06:", out / "05_train.json")
    return result


def plot(result: TrainResult, out: Path) -> None:
    """The loss and learning-rate curves (needs matplotlib)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    history = result.history
    steps = [r.step for r in history]
    fig, (ax_loss, ax_lr) = plt.subplots(1, 2, figsize=(11, 4))
    ax_loss.plot(steps, [r.train_loss for r in history], label="train (focal + offset)")
    ax_loss.plot(steps, [r.train_focal for r in history], "--", lw=1, label="train focal")
    ax_loss.plot(steps, [r.train_offset for r in history], ":", lw=1, label="train offset")
    val_points = [(r.step, r.val_loss) for r in history if r.val_loss is not None]
    if val_points:
        ax_loss.plot(*zip(*val_points, strict=True), "o-", label="validation criterion")
    ax_loss.axvline(result.best_step, color="gray", lw=0.8, ls="--")
    ax_loss.set_xlabel("optimiser step")
    ax_loss.set_ylabel("loss")
    ax_loss.set_title("loss (dashed line: best checkpoint)")
    ax_loss.legend(fontsize=8)
    ax_lr.plot(steps, [r.lr for r in history])
    ax_lr.set_xlabel("optimiser step")
    ax_lr.set_title("learning rate (warm-up, cosine decay)")
    fig.tight_layout()
    fig.savefig(out / "05_loss.png", dpi=110)
    print("figure:", out / "05_loss.png")


if __name__ == "__main__":
    main()
