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
    """The model of ``--model`` trained on the training rows (the steering policy by default)."""
    if args.model == "steering":
        repertoire, descriptions, split = _load_data(out)
        train_steering(out / "train", repertoire, descriptions, split["train"], split["val"], args)
    else:
        stage_train_transformer(out, args)


def steering_config(tokenizer: Any, args: argparse.Namespace) -> Any:
    """The SteeringConfig of the command line (the defaults are the shipped model's)."""
    from langqd.model import SteeringConfig

    return SteeringConfig(
        vocab_size=tokenizer.vocab_size_,
        hidden=args.hidden,
        n_block=args.blocks,
        text_layers=args.text_layers,
        head=args.head,
        walls=args.walls,
    )


def train_steering(
    train_dir: Path,
    repertoire: Repertoire,
    descriptions: list[Any],
    train_rows: np.ndarray,
    val_rows: np.ndarray,
    args: argparse.Namespace,
    *,
    max_steps: int | None = None,
) -> Path:
    """Tokenizer on the training rows' descriptions, then a SteeringModel trained on them; returns ``best``."""
    from langqd.model import GoalDataset, SteeringModel, SteeringTrainConfig, SteeringTrainer, TextTokenizer

    train_dir.mkdir(parents=True, exist_ok=True)
    if (train_dir / "final" / "checkpoint.json").exists():
        return train_dir / "best"
    wanted = set(train_rows.tolist())
    tokenizer = TextTokenizer().fit(d.text for d in descriptions if d.trajectory_index in wanted)
    config = steering_config(tokenizer, args)
    train = GoalDataset.build(
        repertoire,
        descriptions,
        tokenizer,
        config,
        rows=train_rows,
        relabel=args.relabel,
        text_dropout=args.text_dropout,
        seed=args.seed,
    )
    val = GoalDataset.build(repertoire, descriptions, tokenizer, config, rows=val_rows, seed=args.seed + 1)
    steps = max_steps if max_steps is not None else args.max_steps
    settings = SteeringTrainConfig(
        max_steps=steps,
        warmup_steps=min(200, steps // 10),
        lr=args.lr,
        min_lr=args.lr / 20,
        n_traj=args.n_traj,
        steps_per_traj=args.steps_per_traj,
        bf16=args.bf16,
        eval_every=max(1, steps // 10),
        checkpoint_every=max(1, steps // 10),
        val_cases=args.val_cases,
        num_threads=args.threads or None,
        seed=args.seed,
    )
    model = SteeringModel(config, seed=args.seed)
    _log(
        f"train {train_dir}: {model.num_parameters():,} parameters, {train.n_trajectories} trajectories, {steps} steps"
    )
    command = " ".join(["python", "bench/reproduce.py", *sys.argv[1:]])
    atomic_write_json(train_dir / "command.json", {"command": command})
    start = time.perf_counter()
    result = SteeringTrainer(settings).fit(model, train, val, train_dir, tokenizer=tokenizer, progress=True)
    _log(
        f"train: done in {time.perf_counter() - start:.0f} s, best closed-loop val error "
        f"{result.best_val_error:.4f} at step {result.best_step}"
    )
    return result.checkpoint


def stage_train_transformer(out: Path, args: argparse.Namespace) -> None:
    """Tokenizer + codec on the training rows, then the transformer trained for ``args.max_steps`` steps."""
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

    repertoire, descriptions, split = _load_data(out)
    data = out / "data"
    heldout = read_descriptions(data / "descriptions_heldout.jsonl")
    ann_path = data / "annotations.jsonl"
    annotations = [Annotation.from_dict(json.loads(line)) for line in ann_path.read_text().splitlines() if line]
    (out / "evaluate").mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.eval_threads or torch.get_num_threads())
    policy = _steering_policy(out / "train" / "best", args)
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
    """Copy the best checkpoint into the package as ``langqd/model/pretrained/<--ship-name>``, with its provenance."""
    from langqd.model import (
        checkpoint_kind,
        load_checkpoint,
        load_steering_checkpoint,
        read_metrics,
        save_checkpoint,
        save_steering_checkpoint,
    )

    source = out / "train" / "best"
    results_path = out / "evaluate" / "results_partial.json"
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    command_path = out / "train" / "command.json"
    command = json.loads(command_path.read_text())["command"] if command_path.exists() else "bench/reproduce.py"
    command += " (see docs/results.md)"
    start = next((r for r in read_metrics(out / "train") if r.get("event") == "start"), {})
    metrics = ("median_best", "mean_all", "success_one", "event_median")
    extra: dict[str, Any] = {
        "training": {
            "data": "3 Novelty Search runs (seeds 0-2, 1000 generations) of the paper maze, merged: "
            "15 839 trajectories, offline grammar descriptions (train wording), split seed 0",
            "trainer": start.get("train_config", start.get("config", {})),
            "command": command,
        },
        "results": {k: {m: v.get(m) for m in metrics} for k, v in results.items()},
    }
    target = Path(__file__).resolve().parents[1] / "src" / "langqd" / "model" / "pretrained" / args.ship_name
    if checkpoint_kind(source) == "steering":
        model, tokenizer, meta = load_steering_checkpoint(source)
        extra["training"].update(
            {"steps": int(meta.extra.get("step", 0)), "val_mean_error": meta.extra.get("val_mean_error")}
        )
        save_steering_checkpoint(
            target, model, tokenizer, layout=meta.layout, maze=dict(meta.maze), extra=extra, weights_dtype="bfloat16"
        )
    else:
        tmodel, ttok, codec, tmeta = load_checkpoint(source)
        extra["training"].update({"steps": int(tmeta.extra.get("step", 0)), "val_loss": tmeta.extra.get("val_loss")})
        save_checkpoint(target, tmodel, ttok, codec, extra=extra, normalisation=tmeta.normalisation)
    size = sum(f.stat().st_size for f in target.iterdir())
    _log(f"shipped {target} ({size / 2**20:.1f} MiB)")
    return target


# -- fair tests: where a generative policy must beat retrieval (issue 13, item 6) ----------------------
T1_CENTRE = (300.0, 300.0)  # world frame: the middle of the maze
T1_RADIUS = 90.0
T2_SIZES = (250, 1000, 4000)
T3_PAIRS = (("bathtub", "green"), ("statue", "red"), ("wood cabinet", "purple"))
T3_TEMPLATE = "Please go past the {obj}, and finally finish on the {tile} tile."
T4_PUSH = {"step": 100, "distance": 30.0, "seed": 0}


def _deploy_summary(
    policy: Any, cases: list[Any], args: argparse.Namespace, *, rollouts: int, config: Any = None
) -> Any:
    from langqd.evaluate import deploy

    return deploy(
        policy, cases, n_rollouts=rollouts, seed=args.seed, batch_size=args.deploy_batch, config=config, progress=False
    )


def _row(deployment: Any, scores: np.ndarray | None = None) -> dict[str, Any]:
    row: dict[str, Any] = dict(deployment.summary().to_json_dict())
    if scores is not None:
        row["event_median"] = float(np.nanmedian(scores))
        row["event_mean"] = float(np.nanmean(scores))
    return row


def _steering_policy(best: Path, args: argparse.Namespace) -> Any:
    """The deployable policy of a checkpoint (either kind) with the command line's sampling options."""
    from langqd.model import checkpoint_kind, load_policy

    options: dict[str, Any] = {"bf16": args.deploy_bf16} if checkpoint_kind(best) == "steering" else {}
    return load_policy(
        best, sampling=args.sampling, temperature=args.temperature, seed=args.seed, overflow="truncate", **options
    )


def fair_t1(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """T1: every trajectory ending in a disc of radius 90 is dropped from training and retrieval; targets inside it."""
    from langqd.evaluate import RetrievalPolicy, cases_from_split

    repertoire, descriptions, split = _load_data(out)
    centre = np.asarray(T1_CENTRE)
    inside = np.linalg.norm(repertoire.bds - centre, axis=1) < T1_RADIUS
    train_rows = split["train"][~inside[split["train"]]]
    test_rows = split["test"][inside[split["test"]]]
    best = train_steering(
        out / "fair" / "t1" / "train",
        repertoire,
        descriptions,
        train_rows,
        split["val"][~inside[split["val"]]],  # nothing inside the region selects a checkpoint either
        args,
        max_steps=args.fair_steps,
    )
    cases = list(cases_from_split(repertoire, descriptions, test_rows))
    ours = _deploy_summary(_steering_policy(best, args), cases, args, rollouts=args.n_rollouts)
    retrieval = _deploy_summary(RetrievalPolicy(repertoire.select(train_rows)), cases, args, rollouts=1)
    depth = T1_RADIUS - np.linalg.norm(np.stack([c.target_bd for c in cases]) - centre, axis=1)
    bins = []
    for lo, hi in ((0, 30), (30, 60), (60, 90)):
        m = (depth >= lo) & (depth < hi)
        if m.any():
            bins.append(
                {
                    "depth": [lo, hi],
                    "cases": int(m.sum()),
                    "ours_median_best": float(np.median(ours.best_bd_errors[m])),
                    "ours_mean_all": float(ours.bd_errors[m].mean()),
                    "ours_success_one": float((ours.bd_errors[m] <= 0.05).mean()),
                    "retrieval_median": float(np.median(retrieval.best_bd_errors[m])),
                }
            )
    return {
        "train_trajectories": int(train_rows.size),
        "dropped": int(inside[split["train"]].sum()),
        "ours": _row(ours),
        "retrieval": _row(retrieval),
        "by_depth": bins,
    }


def fair_t2(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """T2: training and retrieval from 250 / 1000 / 4000 random training elites; the first test cases."""
    from langqd.evaluate import RetrievalPolicy, cases_from_split

    repertoire, descriptions, split = _load_data(out)
    cases = list(cases_from_split(repertoire, descriptions, split["test"][: args.n_ablation]))
    results: dict[str, Any] = {}
    for size in T2_SIZES:
        rows = np.sort(np.random.default_rng(args.seed + size).choice(split["train"], size, replace=False))
        best = train_steering(
            out / "fair" / f"t2_{size}" / "train",
            repertoire,
            descriptions,
            rows,
            split["val"],
            args,
            max_steps=args.fair_steps,
        )
        ours = _deploy_summary(_steering_policy(best, args), cases, args, rollouts=args.n_rollouts)
        retrieval = _deploy_summary(RetrievalPolicy(repertoire.select(rows)), cases, args, rollouts=1)
        results[str(size)] = {"ours": _row(ours), "retrieval": _row(retrieval)}
        _log(
            f"T2 {size}: ours {results[str(size)]['ours']['median_best']:.3f}, retrieval "
            f"{results[str(size)]['retrieval']['median_best']:.3f}"
        )
    return results


def _passes(program: Any, obj: str) -> bool:
    return any(e.kind == "object" and e.name == obj for e in program.events[:-1]) or any(
        o.endswith(obj) for o in program.end_objects
    )


def fair_t3(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """T3: "pass A, then end on tile T" for pairs whose trajectories are all dropped from training."""
    from langqd.annotate import event_program
    from langqd.evaluate import EvalCase, EventJudge

    repertoire, descriptions, split = _load_data(out)
    annotations = [
        Annotation.from_dict(json.loads(line))
        for line in (out / "data" / "annotations.jsonl").read_text().splitlines()
        if line
    ]
    programs = [event_program(a) for a in annotations]
    both = np.zeros(len(repertoire), dtype=bool)
    for obj, tile in T3_PAIRS:
        both |= np.asarray([_passes(p, obj) and p.end_tile == tile for p in programs])
    train_rows = split["train"][~both[split["train"]]]
    val_rows = split["val"][~both[split["val"]]]  # val rows that are T3 cases never select a checkpoint
    best = train_steering(
        out / "fair" / "t3" / "train",
        repertoire,
        descriptions,
        train_rows,
        val_rows,
        args,
        max_steps=args.fair_steps,
    )
    judge = EventJudge(LAYOUT)
    annotator = Annotator(layout=LAYOUT)
    cases: list[Any] = []
    for obj, tile in T3_PAIRS:
        rows = [
            int(r)
            for r in np.concatenate([split["test"], split["val"]])
            if _passes(programs[r], obj) and programs[r].end_tile == tile
        ]
        prompt = T3_TEMPLATE.format(obj=obj, tile=tile)
        cases += [EvalCase(prompt, repertoire.bds[r], case_id=f"{obj}-{tile}-{r}") for r in rows[: args.t3_cases]]
    # text-aware retrieval: the nearest BD among training trajectories the judge scores >= 0.7 for the prompt
    chosen = []
    pools: dict[str, np.ndarray] = {}
    for case in cases:
        if case.prompt not in pools:  # one template per pair: judge the training set once per prompt
            scores = np.asarray([judge.judge(case.prompt, annotations[r]).score for r in train_rows])
            pools[case.prompt] = train_rows[scores >= 0.7]
        good = pools[case.prompt]
        pool = good if good.size else train_rows
        chosen.append(int(pool[np.argmin(np.linalg.norm(repertoire.bds[pool] - case.target_bd, axis=1))]))
    from langqd.evaluate import RetrievalPolicy

    retrieval = RetrievalPolicy(repertoire.select(np.asarray(chosen)))
    ours = _deploy_summary(_steering_policy(best, args), cases, args, rollouts=args.n_rollouts)
    text_retrieval = _deploy_summary(retrieval, cases, args, rollouts=1)
    plain = _deploy_summary(RetrievalPolicy(repertoire.select(train_rows)), cases, args, rollouts=1)

    def scores_of(dep: Any) -> np.ndarray:
        return np.asarray(
            [
                judge.judge(c.prompt, annotator.annotate(b.trajectory)).score
                for c, b in zip(cases, dep.best(), strict=True)
            ]
        )

    reference = np.asarray([judge.judge(c.prompt, annotations[int(c.case_id.rsplit("-", 1)[1])]).score for c in cases])
    return {
        "pairs": [list(p) for p in T3_PAIRS],
        "cases": len(cases),
        "dropped": int(both[split["train"]].sum()),
        "text_pool_sizes": {prompt: int(pool.size) for prompt, pool in pools.items()},
        "ours": _row(ours, scores_of(ours)),
        "text_retrieval": _row(text_retrieval, scores_of(text_retrieval)),
        "retrieval": _row(plain, scores_of(plain)),
        "reference_event_median": float(np.median(reference)),
    }


def fair_t4(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """T4: every robot is pushed 30 units at step 100; the shipped-settings model against retrieval."""
    from langqd.envs import MazeConfig, Perturbation
    from langqd.evaluate import RetrievalPolicy, cases_from_split

    repertoire, descriptions, split = _load_data(out)
    cases = list(cases_from_split(repertoire, descriptions, split["test"][: args.n_ablation]))
    pushed = MazeConfig(perturbation=Perturbation(**T4_PUSH))
    policy = _steering_policy(out / "train" / "best", args)
    retrieval = RetrievalPolicy(repertoire.select(split["train"]))
    return {
        "push": T4_PUSH,
        "ours": _row(_deploy_summary(policy, cases, args, rollouts=args.n_rollouts, config=pushed)),
        "retrieval": _row(_deploy_summary(retrieval, cases, args, rollouts=1, config=pushed)),
        "ours_unpushed": _row(_deploy_summary(policy, cases, args, rollouts=args.n_rollouts)),
    }


def stage_drift(out: Path) -> dict[str, Any]:
    """How far dead reckoning ends from the truth over the whole repertoire, with and without the map."""
    from langqd.envs import dead_reckon, odometry_drift

    repertoire = Repertoire.load(out / "data" / "merged")
    drift = {}
    for walls in ("bumpers", "map"):
        beliefs = dead_reckon(repertoire.actions, repertoire.observations, walls=walls)
        drift[walls] = odometry_drift(beliefs, repertoire.poses)
        _log(f"odometry drift, walls={walls}: {drift[walls]}")
    atomic_write_json(out / "drift.json", drift)
    return drift


#: Prompts in a person's own words (issue 13), each with the object whose free neighbourhood is the target.
OWN_WORDS = (
    ("Go to the sofa, then stop on the blue tile.", None),  # the README's prompt, target (500, 100)
    ("Head over to the couch and wait there.", "sofa"),
    ("Take me to the fridge.", "fridge"),
    ("Drive to the bed and stop next to it.", "bed"),
    ("Go and stand by the statue.", "statue"),
    ("Park next to the bathtub.", "bathtub"),
    ("Please end up near the wood cabinet.", "wood cabinet"),
    ("Find the cactus and stay close to it.", "cactus"),
)
README_TARGET = (500.0, 100.0)


def _free_target_near(name: str) -> np.ndarray:
    """The reachable free point nearest to an object's place (world frame), at least 12 units off walls."""
    from langqd.envs import reachable_mask

    centre = LAYOUT.position_of(name)
    mask = reachable_mask(LAYOUT)
    res = LAYOUT.world_size / mask.shape[1]
    rows, cols = np.nonzero(mask)
    points = np.stack([(cols + 0.5) * res, (rows + 0.5) * res], axis=1)
    free = ~LAYOUT.disc_overlaps_wall(points, 12.0)
    points = points[free]
    return np.asarray(points[np.argmin(np.linalg.norm(points - centre, axis=1))])


def stage_prompts(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Each prompt of :data:`OWN_WORDS` with its target, 10 seeds x ONE rollout: how often it gets there."""
    from langqd.evaluate import EvalCase, deploy

    policy = _steering_policy(out / "train" / "best", args)
    rows = []
    for prompt, name in OWN_WORDS:
        target = np.asarray(README_TARGET) if name is None else _free_target_near(name)
        case = EvalCase(prompt, target, case_id="p")
        errors = [
            float(deploy(policy, [case], n_rollouts=1, seed=s, progress=False).bd_errors[0, 0]) for s in range(10)
        ]
        rows.append(
            {
                "prompt": prompt,
                "target": target.tolist(),
                "errors": errors,
                "reached": int(sum(e <= 0.05 for e in errors)),
            }
        )
        _log(f"{prompt!r} -> {target.round(1).tolist()}: {rows[-1]['reached']} / 10 within 5 %")
    result = {"prompts": rows, "reached_total": sum(r["reached"] for r in rows), "rollouts": 10 * len(rows)}
    atomic_write_json(out / "prompts.json", result)
    return result


FAIR = {"t1": fair_t1, "t2": fair_t2, "t3": fair_t3, "t4": fair_t4}


def stage_fair(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Run the fair tests of ``--fair``, each cached in ``<out>/fair/<test>.json`` (two commands may share the work)."""
    folder = out / "fair"
    folder.mkdir(parents=True, exist_ok=True)
    for name in args.fair.split(","):
        path = folder / f"{name}.json"
        if path.exists():
            continue
        start = time.perf_counter()
        result = {**FAIR[name](out, args), "seconds": time.perf_counter() - start}
        _log(f"{name}: {json.dumps(result)[:400]}")
        atomic_write_json(path, result)
    results = {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("t*.json"))}
    atomic_write_json(folder / "results.json", results)
    return results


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
        "| mean std over rollouts | success in one rollout | event judge median | event judge mean |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for key, label in _LABELS.items():
        r = results.get(key)
        if r is None:
            continue
        lines.append(
            f"| {label} | {r['n_cases']} x {r['n_rollouts']} | {r['median_best']:.1%} | {r['mean_best']:.1%} | "
            f"{r['mean_all']:.1%} | {r['mean_case_std']:.1%} | {r.get('success_one', float('nan')):.1%} | "
            f"{r['event_median']:.2f} | {r['event_mean']:.2f} |"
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
    parser.add_argument(
        "--stage", choices=["data", "drift", "train", "evaluate", "prompts", "fair", "ship", "all"], default="all"
    )
    parser.add_argument("--fair", default="t1,t2,t3,t4", help="fair tests to run (comma-separated)")
    parser.add_argument("--fair-steps", type=int, default=3000, help="training steps of each fair-test model")
    parser.add_argument("--t3-cases", type=int, default=100, help="T3 cases per (object, tile) pair")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--generations", type=int, default=1000)
    parser.add_argument("--n-test", type=int, default=900)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", choices=["steering", "transformer"], default="steering")
    parser.add_argument("--hidden", type=int, default=384, help="steering: trunk width")
    parser.add_argument("--blocks", type=int, default=4, help="steering: residual blocks")
    parser.add_argument("--text-layers", type=int, default=1, help="steering: text encoder blocks")
    parser.add_argument("--head", choices=["autoregressive", "independent"], default="autoregressive")
    parser.add_argument("--walls", choices=["map", "bumpers"], default="map", help="steering: odometry rule")
    parser.add_argument("--relabel", type=float, default=0.5, help="steering: share of hindsight goals")
    parser.add_argument("--text-dropout", type=float, default=0.1, help="steering: final goals with no prompt")
    parser.add_argument("--n-traj", type=int, default=128, help="steering: prompts per batch")
    parser.add_argument("--steps-per-traj", type=int, default=8, help="steering: steps per prompt")
    parser.add_argument("--val-cases", type=int, default=200, help="steering: closed-loop validation cases")
    parser.add_argument("--temperature", type=float, default=1.0)
    parser.add_argument("--deploy-bf16", action="store_true", help="steering: deploy under bf16 autocast (AMX)")
    parser.add_argument("--eval-threads", type=int, default=0, help="torch threads while deploying (0: default)")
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
    parser.add_argument("--ship-name", default="paper-maze", help="ship: the pretrained name to write")
    parser.add_argument("--threads", type=int, default=0, help="torch threads for training and deployment (0: default)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    info: dict[str, Any] = {}
    if args.stage in ("data", "all"):
        stage_data(out, args.runs, args.generations, args.n_test, args.seed)
    if args.stage in ("drift", "all"):
        info["drift"] = stage_drift(out)
    if args.stage in ("train", "all"):
        stage_train(out, args)
    if args.stage in ("evaluate", "all"):
        info["results"] = stage_evaluate(out, args)
        atomic_write_json(out / "results.json", info)
        table = results_markdown(info["results"])
        (out / "results.md").write_text(table, encoding="utf-8")
        print(table)
    if args.stage in ("prompts", "all"):
        info["prompts"] = stage_prompts(out, args)
    if args.stage in ("fair", "all"):
        info["fair"] = stage_fair(out, args)
    if args.stage == "ship":
        stage_ship(out, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
