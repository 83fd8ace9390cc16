"""Reproduce the paper's protocol on this machine (issue 8): data, training, deployment, judges.

Run by hand:

    python bench/reproduce.py --out runs/reproduce            # everything, resumable
    python bench/reproduce.py --out runs/reproduce --stage data  # one stage only

Stages, each cached in its own folder of ``--out`` (rerun the command to resume):

1. ``data``: ``--runs`` Novelty Search runs (1000 generations each, seeds 0..runs-1) on the
   paper's maze, merged (duplicate genomes dropped), annotated, described by the offline
   grammar in the three styles (train wording); test rows re-described with the held-out
   wording; split train / val / test (test ~900 rows).
2. ``train``: tokenizer + action codec on the training rows, the model preset of
   ``--preset`` trained with the library's ``Trainer`` for ``--minutes`` of wall time
   budgeted as optimiser steps.
3. ``evaluate``: test sets (i) test split, (ii) held-out wording, (iii) 300 uniform reachable
   targets with generated prompts, plus ablations (empty prompt, swapped prompt, BD removed);
   5 rollouts per case, best by BD error; event judge; retrieval baseline on (i) and (iii);
   random training elites on (i), the floor a policy that ignores its conditioning reaches.

Results land in ``<out>/results.json`` and ``<out>/results.md`` (copied into docs/results.md
by hand after a run).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from langqd._core._io import atomic_write_json
from langqd.annotate import Annotation, Annotator
from langqd.envs import paper_layout
from langqd.llm import TemplateBackend, describe, read_descriptions
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, merge, run, split_rows

LAYOUT = paper_layout()


def _log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def stage_data(out: Path, runs: int, generations: int, n_test: int, seed: int) -> None:
    """NS runs -> merged repertoire -> annotations -> descriptions (train wording + held-out wording)."""
    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    reps = []
    for r in range(runs):
        final = data / f"ns{r}" / "final"
        if not (final / "repertoire.json").exists():
            _log(f"Novelty Search run {r + 1}/{runs} ({generations} generations, seed {seed + r})")
            result = run(
                NoveltySearch(NoveltySearchConfig(generations=generations), seed=seed + r),
                generations=generations,
                checkpoint_dir=data / f"ns{r}" / "checkpoint",
                progress=False,
            )
            result.repertoire.save(final)
        reps.append(Repertoire.load(final))
    merged_dir = data / "merged"
    if not (merged_dir / "repertoire.json").exists():
        merge(reps, dedupe="genome").save(merged_dir)
    repertoire = Repertoire.load(merged_dir)
    _log(f"merged repertoire: {len(repertoire)} trajectories")
    ann_path = data / "annotations.jsonl"
    if not ann_path.exists():
        annotations = Annotator(layout=LAYOUT).annotate_many(repertoire)
        ann_path.write_text("".join(json.dumps(a.to_dict(), sort_keys=True) + "\n" for a in annotations))
    annotations = [Annotation.from_dict(json.loads(line)) for line in ann_path.read_text().splitlines() if line]
    n = len(repertoire)
    test_frac = n_test / n
    train_rows, val_rows, test_rows = split_rows(n, (1.0 - 2 * test_frac, test_frac, test_frac), seed=seed)
    atomic_write_json(
        data / "split.json",
        {"train": train_rows.tolist(), "val": val_rows.tolist(), "test": test_rows.tolist()},
    )
    describe(annotations, TemplateBackend(seed=seed), log_path=data / "descriptions.jsonl", seed=seed, progress=False)
    held = [annotations[i] for i in test_rows]
    describe(
        held,
        TemplateBackend(seed=seed + 1000, wording="test"),
        log_path=data / "descriptions_heldout.jsonl",
        seed=seed,
        progress=False,
    )
    _log(
        f"descriptions: {len(read_descriptions(data / 'descriptions.jsonl'))} train wording, "
        f"{len(read_descriptions(data / 'descriptions_heldout.jsonl'))} held-out wording; "
        f"split {len(train_rows)} / {len(val_rows)} / {len(test_rows)}"
    )


def _load_data(out: Path) -> tuple[Repertoire, list[Any], dict[str, np.ndarray]]:
    data = out / "data"
    repertoire = Repertoire.load(data / "merged")
    descriptions = read_descriptions(data / "descriptions.jsonl")
    split = json.loads((data / "split.json").read_text())
    return repertoire, descriptions, {k: np.asarray(v, dtype=np.int64) for k, v in split.items()}


def stage_train(out: Path, args: argparse.Namespace) -> None:
    """Tokenizer + codec on the training rows, then the model trained for ``args.max_steps`` steps."""
    from langqd.model import (
        DescribedDataset,
        KMeansActionCodec,
        LanguageBDTransformer,
        TextTokenizer,
        TrainConfig,
        Trainer,
        TransformerConfig,
    )

    repertoire, descriptions, split = _load_data(out)
    train_set = set(split["train"].tolist())
    train_dir = out / "train"
    train_dir.mkdir(parents=True, exist_ok=True)
    tokenizer = TextTokenizer().fit(d.text for d in descriptions if d.trajectory_index in train_set)
    codec = KMeansActionCodec(mode=args.codec, clusters=(4, 4) if args.codec == "per_dim" else args.joint_bins, seed=0)
    codec.fit(repertoire.actions[split["train"]].reshape(-1, 2))
    window = None if args.window == 0 else args.window
    train = DescribedDataset.build(
        repertoire,
        descriptions,
        tokenizer,
        codec,
        rows=split["train"],
        window=window,
        start_fraction=args.start_fraction,
    )
    val = DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=split["val"][:300], window=window)
    overrides: dict[str, Any] = {"head_bins": codec.n_bins, "window": window}
    if args.n_embd:
        overrides["n_embd"] = args.n_embd
    if args.no_action_inputs:
        overrides["action_inputs"] = False
    if args.bd_frequencies:
        overrides["bd_frequencies"] = args.bd_frequencies
    preset = TransformerConfig.cpu if args.preset == "cpu" else TransformerConfig.paper
    if args.preset == "paper":
        overrides["dropout"] = 0.0
    model_config = preset(tokenizer.vocab_size_, **overrides)
    model = LanguageBDTransformer(model_config, seed=args.seed)
    config = TrainConfig.cpu(
        max_steps=args.max_steps,
        warmup_steps=min(500, args.max_steps // 10),
        lr=args.lr,
        min_lr=args.lr / 10,
        batch_size=args.batch_size,
        bf16=args.bf16,
        eval_every=max(1, args.max_steps // 10),
        checkpoint_every=max(1, args.max_steps // 20),
        log_every=50,
        seed=args.seed,
        num_threads=args.threads or None,
    )
    _log(f"train: {model.num_parameters():,} parameters, {len(train)} examples, {config.max_steps} steps")
    command = " ".join(["python", "bench/reproduce.py", *sys.argv[1:]])
    atomic_write_json(train_dir / "command.json", {"command": command})
    start = time.perf_counter()
    result = Trainer(config).fit(model, train, val, train_dir, tokenizer=tokenizer, codec=codec, progress=True)
    seconds = time.perf_counter() - start
    _log(f"train: done in {seconds:.0f} s, best val {result.best_val_loss:.4f} at step {result.best_step}")


class _Ablated:
    """Wrap a generative policy: replace every prompt by ``prompt`` and/or every target by ``bd``."""

    def __init__(self, inner: Any, prompt: str | None = None, bd: np.ndarray | None = None) -> None:
        self.inner, self.prompt, self.bd = inner, prompt, bd

    def condition(self, prompts: Any, target_bds: Any, *, seed: int | None = None) -> Any:
        prompts = [self.prompt] * len(prompts) if self.prompt is not None else list(prompts)
        bds = np.asarray(target_bds, dtype=np.float64)
        if self.bd is not None:
            bds = np.broadcast_to(self.bd, bds.shape).copy()
        return self.inner.condition(prompts, bds, seed=seed)


def _uniform_cases(
    out: Path, repertoire: Repertoire, annotations: list[Annotation], train_rows: np.ndarray, n: int, seed: int
) -> list[Any]:
    """``n`` targets uniform over the reachable maze; prompts: the grammar describing the nearest training entry."""
    from scipy.spatial import cKDTree

    from langqd.envs import reachable_mask
    from langqd.evaluate import EvalCase

    rng = np.random.default_rng(seed + 7)
    mask = reachable_mask(LAYOUT)
    rows, cols = np.nonzero(mask)
    res = LAYOUT.world_size / mask.shape[1]  # row i holds y in [i res, (i + 1) res)
    pick = rng.choice(len(rows), size=n, replace=False)
    x = (cols[pick] + rng.uniform(0, 1, n)) * res
    y = (rows[pick] + rng.uniform(0, 1, n)) * res
    targets = np.stack([x, y], axis=1)
    tree = cKDTree(repertoire.bds[train_rows])
    dist, near = tree.query(targets)
    nearest = train_rows[near]
    log = out / "evaluate" / "uniform_descriptions.jsonl"
    result = describe(
        [annotations[i] for i in np.unique(nearest)],  # two targets may share a neighbour
        TemplateBackend(seed=seed + 2000),
        log_path=log,
        seed=seed + 2000,
        progress=False,
    )
    text = {d.trajectory_index: d for d in result.descriptions}
    cases = [
        EvalCase(text[int(r)].text, targets[i], case_id=f"u{i}", style=text[int(r)].style)
        for i, r in enumerate(nearest)
        if int(r) in text
    ]
    atomic_write_json(out / "evaluate" / "uniform_nearest.json", {"nearest": nearest.tolist(), "dist": dist.tolist()})
    return cases


def _judge(cases: Any, trajectories: Any) -> np.ndarray:
    """Event-judge score of each trajectory against its case's prompt."""
    from langqd.evaluate import EventJudge

    annotator = Annotator(layout=LAYOUT)
    judge = EventJudge(LAYOUT)
    scores = [
        judge.judge(case.prompt, annotator.annotate(trajectory)).score
        for case, trajectory in zip(cases, trajectories, strict=True)
    ]
    return np.asarray(scores, dtype=np.float64)


def stage_evaluate(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Deploy the trained policy on the test sets and ablations; BD errors and event-judge scores."""
    import torch

    from langqd.evaluate import RandomElitePolicy, RetrievalPolicy, cases_from_split, deploy
    from langqd.model import TransformerPolicy, load_checkpoint

    repertoire, descriptions, split = _load_data(out)
    data = out / "data"
    heldout = read_descriptions(data / "descriptions_heldout.jsonl")
    ann_path = data / "annotations.jsonl"
    annotations = [Annotation.from_dict(json.loads(line)) for line in ann_path.read_text().splitlines() if line]
    (out / "evaluate").mkdir(parents=True, exist_ok=True)
    loaded = load_checkpoint(out / "train" / "best")
    torch.set_num_threads(args.threads or torch.get_num_threads())
    policy = TransformerPolicy.from_checkpoint(loaded, sampling=args.sampling, seed=args.seed, overflow="truncate")
    test = split["test"][: args.n_cases] if args.n_cases else split["test"]
    sets: dict[str, tuple[Any, Any]] = {}
    cases_i = list(cases_from_split(repertoire, descriptions, test))
    cases_ii = list(cases_from_split(repertoire, heldout, test))
    cases_iii = _uniform_cases(out, repertoire, annotations, split["train"], args.n_uniform, args.seed)
    mean_bd = repertoire.bds[split["train"]].mean(axis=0)
    rng = np.random.default_rng(args.seed + 11)
    cases_abl = cases_i[: args.n_ablation] if args.n_ablation else cases_i  # the ablations' cases
    perm = rng.permutation(len(cases_abl))
    swapped = np.roll(perm, 1)[np.argsort(perm)]  # a derangement: case k gets case swapped[k]'s prompt
    from langqd.evaluate import EvalCase

    cases_swap = [
        EvalCase(cases_abl[int(j)].prompt, c.target_bd, case_id=c.case_id, style=c.style)
        for c, j in zip(cases_abl, swapped, strict=True)
    ]
    sets["i_test"] = (policy, cases_i)
    sets["ii_heldout_wording"] = (policy, cases_ii)
    sets["iii_uniform"] = (policy, cases_iii)
    sets["iii_uniform_retrieval"] = (RetrievalPolicy(repertoire.select(split["train"])), cases_iii)
    sets["i_retrieval"] = (RetrievalPolicy(repertoire.select(split["train"])), cases_i)
    sets["i_random_elite"] = (RandomElitePolicy(repertoire.select(split["train"]), args.seed), cases_i)
    sets["ablation_empty_prompt"] = (_Ablated(policy, prompt=""), cases_abl)
    sets["ablation_swapped_prompt"] = (policy, cases_swap)
    sets["ablation_no_bd"] = (_Ablated(policy, bd=mean_bd), cases_abl)
    results: dict[str, Any] = {}
    path = out / "evaluate" / "results_partial.json"
    if path.exists():
        results = json.loads(path.read_text())
    for name, (pol, cases) in sets.items():
        if name in results:
            continue
        start = time.perf_counter()
        n_roll = 1 if "retrieval" in name else args.n_rollouts
        deployment = deploy(pol, cases, n_rollouts=n_roll, seed=args.seed, batch_size=args.deploy_batch, progress=True)
        judged = cases_abl if name == "ablation_swapped_prompt" else cases  # judge against the original prompt
        scores = _judge(judged, [best.trajectory for best in deployment.best()])
        summary = deployment.summary().to_json_dict()
        results[name] = {
            **summary,
            "event_median": float(np.nanmedian(scores)),
            "event_mean": float(np.nanmean(scores)),
            "event_parsed": int(np.isfinite(scores).sum()),
            "seconds": time.perf_counter() - start,
        }
        if name == "i_test":  # the ablations' baseline: the same cases, not all of them
            results[name]["event_median_ablation_cases"] = float(np.nanmedian(scores[: len(cases_abl)]))
        _log(f"{name}: {results[name]}")
        atomic_write_json(path, results)
    # the ceiling: the event-judge score of the reference trajectories themselves
    if "reference_event" not in results:
        judge_scores = _judge(cases_i, [c.reference for c in cases_i])
        results["reference_event"] = {"event_median": float(np.nanmedian(judge_scores))}
        atomic_write_json(path, results)
    return results


def stage_ship(out: Path, args: argparse.Namespace) -> Path:
    """Copy the best checkpoint into the package as ``langqd/model/pretrained/paper-maze``, with its provenance."""
    from langqd.model import load_checkpoint, read_metrics, save_checkpoint

    model, tokenizer, codec, meta = load_checkpoint(out / "train" / "best")
    start = next((r for r in read_metrics(out / "train") if r.get("event") == "start"), {})
    results_path = out / "evaluate" / "results_partial.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    command_path = out / "train" / "command.json"
    command = json.loads(command_path.read_text())["command"] if command_path.exists() else "bench/reproduce.py"
    command += " (see docs/results.md)"
    extra = {
        "training": {
            "steps": int(meta.extra.get("step", 0)),
            "val_loss": meta.extra.get("val_loss"),
            "data": "3 Novelty Search runs (seeds 0-2, 1000 generations) of the paper maze, merged: "
            "15 839 trajectories, offline grammar descriptions (train wording), split seed 0",
            "trainer": start.get("config", {}),
            "command": command,
        },
        "results": {k: {m: v.get(m) for m in ("median_best", "mean_all", "event_median")} for k, v in results.items()},
    }
    target = Path(__file__).resolve().parents[1] / "src" / "langqd" / "model" / "pretrained" / "paper-maze"
    save_checkpoint(target, model, tokenizer, codec, extra=extra, normalisation=meta.normalisation)
    size = sum(f.stat().st_size for f in target.iterdir())
    _log(f"shipped {target} ({size / 2**20:.1f} MiB)")
    return target


_LABELS = {
    "i_test": "(i) test split",
    "ii_heldout_wording": "(ii) held-out wording",
    "iii_uniform": "(iii) uniform targets",
    "iii_uniform_retrieval": "(iii) retrieval baseline",
    "i_retrieval": "(i) retrieval baseline",
    "i_random_elite": "(i) random elites (the floor)",
    "ablation_empty_prompt": "(i) prompt removed",
    "ablation_swapped_prompt": "(i) prompt swapped",
    "ablation_no_bd": "(i) BD removed",
}


def results_markdown(results: dict[str, Any]) -> str:
    """The results table of ``docs/results.md`` from the evaluate stage's numbers."""
    lines = [
        "| test set | cases x rollouts | median BD error, best | mean BD error, best | mean BD error, all "
        "| mean std over rollouts | event judge median | event judge mean |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for key, label in _LABELS.items():
        r = results.get(key)
        if r is None:
            continue
        lines.append(
            f"| {label} | {r['n_cases']} x {r['n_rollouts']} | {r['median_best']:.1%} | {r['mean_best']:.1%} | "
            f"{r['mean_all']:.1%} | {r['mean_case_std']:.1%} | {r['event_median']:.2f} | {r['event_mean']:.2f} |"
        )
    if "reference_event" in results:
        lines.append(
            f"\nEvent-judge median of the test trajectories themselves (the ceiling): "
            f"{results['reference_event']['event_median']:.2f}."
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/reproduce")
    parser.add_argument("--stage", choices=["data", "train", "evaluate", "ship", "all"], default="all")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--generations", type=int, default=1000)
    parser.add_argument("--n-test", type=int, default=900)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preset", choices=["cpu", "paper"], default="cpu")
    parser.add_argument("--n-embd", type=int, default=0)
    parser.add_argument("--window", type=int, default=64, help="0: whole episode")
    parser.add_argument("--no-action-inputs", action="store_true", help="zero the action tokens (no copycat)")
    parser.add_argument("--bd-frequencies", type=int, default=0, help="Fourier octaves of the target BD")
    parser.add_argument("--codec", choices=["per_dim", "joint"], default="per_dim")
    parser.add_argument("--joint-bins", type=int, default=16)
    parser.add_argument("--max-steps", type=int, default=5000)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--start-fraction", type=float, default=0.5, help="crops that start at step 0")
    parser.add_argument("--bf16", action="store_true")
    parser.add_argument("--sampling", choices=["sample", "argmax", "nucleus"], default="sample")
    parser.add_argument("--n-rollouts", type=int, default=5)
    parser.add_argument("--n-cases", type=int, default=0, help="0: all test rows")
    parser.add_argument("--n-uniform", type=int, default=300)
    parser.add_argument("--n-ablation", type=int, default=300, help="test cases of the ablations (0: all)")
    parser.add_argument("--deploy-batch", type=int, default=1500)
    parser.add_argument("--threads", type=int, default=0, help="torch threads for training and deployment (0: default)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    info: dict[str, Any] = {}
    if args.stage in ("data", "all"):
        stage_data(out, args.runs, args.generations, args.n_test, args.seed)
    if args.stage in ("train", "all"):
        stage_train(out, args)
    if args.stage in ("evaluate", "all"):
        info["results"] = stage_evaluate(out, args)
        atomic_write_json(out / "results.json", info)
        table = results_markdown(info["results"])
        (out / "results.md").write_text(table, encoding="utf-8")
        print(table)
    if args.stage == "ship":
        stage_ship(out, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
