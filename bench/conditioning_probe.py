"""Which inputs make the policy read its target BD? Short trainings, deployed with ablations (issue 8).

Run by hand (after ``python bench/reproduce.py --stage data``, whose data it reuses via
``--reproduction``, that command's ``--out``):

    python bench/conditioning_probe.py --variant none --out runs/probe/none
    python bench/conditioning_probe.py --variant pose_goal --window 8 --no-action-inputs --out runs/probe/pg8

Each run trains the ``cpu`` preset (one thread, bf16, batch 32) for ``--steps`` steps on the
reproduction's training rows, then deploys it on the first ``--n-cases`` test cases (or, with
``--split val``, validation rows the checkpoint selection did not use), 5 rollouts each, three
ways: as asked, with the target BD replaced by the mean training BD, and with an empty prompt.
When the policy reads its BD, the second is worse than the first.

``--variant`` adds inputs to every observation token (computed from the simulator's pose
before each step, so they are a probe, not a library feature):

* ``none``: the paper's 3 lasers + 2 bumpers;
* ``pose``: + the robot's pose (x / 600, y / 600, cos theta, sin theta): odometry;
* ``pose_goal``: + the pose and the target minus the position (/ 600);
* ``fourier``: + Fourier features (5 octaves) of the position and of the target, and the heading;
* ``fourier_goal``: + Fourier features of the target only (constant over the episode).

``--no-action-inputs`` and ``--bd-frequencies`` are :class:`langqd.model.TransformerConfig`
options. Results: ``<out>/res<tag>.json`` and one line per deployment on stdout.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from reproduce import _load_data  # bench/ is on the path when this script runs

from langqd.envs import BatchSimulator, paper_layout, rollout
from langqd.model import (
    NORMALISATION,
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

FREQS = 2.0 ** np.arange(5)
WORLD = 600.0
EXTRA_SCALE: dict[str, tuple[float, ...]] = {
    "none": (),
    "pose": (WORLD, WORLD, 1.0, 1.0),
    "pose_goal": (WORLD, WORLD, 1.0, 1.0, WORLD, WORLD),
    "fourier": (1.0,) * (2 * 4 * len(FREQS) + 2),
    "fourier_goal": (1.0,) * (4 * len(FREQS)),
}


def _waves(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(..., 2) world points -> (..., 4F) sin / cos of 2^k * 2 pi * (xy / 600)."""
    u = (xy / WORLD)[..., None] * FREQS * 2 * np.pi
    return np.concatenate([np.sin(u), np.cos(u)], -1).reshape(xy.shape[:-1] + (-1,))


def extra_inputs(variant: str, poses: np.ndarray, bd: np.ndarray) -> npt.NDArray[np.float32]:
    """(..., k) raw extra inputs of ``variant`` from the (..., 3) pose before a step and the (..., 2) target."""
    x, y, th = poses[..., 0], poses[..., 1], poses[..., 2]
    if variant == "none":
        return np.zeros(poses.shape[:-1] + (0,), np.float32)
    if variant == "fourier":
        parts = [_waves(poses[..., :2]), np.cos(th)[..., None], np.sin(th)[..., None], _waves(bd)]
        return np.concatenate(parts, -1).astype(np.float32)
    if variant == "fourier_goal":
        return _waves(bd).astype(np.float32)
    cols = [x, y, np.cos(th), np.sin(th)]
    if variant == "pose_goal":
        cols += [bd[..., 0] - x, bd[..., 1] - y]
    return np.stack(cols, -1).astype(np.float32)


class _WithExtras:
    """Feeds a conditioned transformer policy its observations plus the variant's inputs, read off ``sim``."""

    def __init__(self, inner: Any, sim: BatchSimulator, bd: np.ndarray, variant: str) -> None:
        self.inner, self.sim, self.bd, self.variant = inner, sim, bd, variant

    def reset(self, n: int) -> None:
        self.inner.reset(n)

    def act(self, obs: np.ndarray) -> Any:
        return self.inner.act(np.concatenate([obs, extra_inputs(self.variant, self.sim.poses, self.bd)], -1))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", choices=sorted(EXTRA_SCALE), default="none")
    p.add_argument("--reproduction", default="runs/reproduce", help="bench/reproduce.py's --out (its data stage)")
    p.add_argument("--out", default="runs/probe/none")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--window", type=int, default=64)
    p.add_argument("--start-fraction", type=float, default=0.5)
    p.add_argument("--no-action-inputs", action="store_true")
    p.add_argument("--bd-frequencies", type=int, default=0)
    p.add_argument("--n-cases", type=int, default=150)
    p.add_argument("--split", choices=["test", "val"], default="test", help="deploy on these rows (val: to select)")
    p.add_argument("--sampling", choices=["sample", "argmax", "nucleus"], default="sample")
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--checkpoint", default=None, help="deploy this checkpoint instead of training")
    p.add_argument("--tag", default="", help="suffix of the results file")
    args = p.parse_args()
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rep, descs, split = _load_data(Path(args.reproduction))
    start = paper_layout().start
    start_pose = np.array([start.x, start.y, start.theta])  # where every episode begins
    scale = EXTRA_SCALE[args.variant]
    norm = Normalisation(NORMALISATION.obs_scale + scale, NORMALISATION.bd_low, NORMALISATION.bd_high)

    def augment(ds: DescribedDataset, rows: np.ndarray) -> DescribedDataset:
        rows = np.sort(rows)  # the dataset's trajectories, in its order (every row is described)
        before = np.concatenate([np.broadcast_to(start_pose, (len(rows), 1, 3)), rep.poses[rows][:, :-1]], axis=1)
        bd = np.broadcast_to(rep.bds[rows][:, None, :], before.shape[:2] + (2,))
        extra = extra_inputs(args.variant, before, bd) / np.asarray(scale, np.float32)
        ds.observations = np.concatenate([ds.observations, extra], -1).astype(np.float32)
        ds.normalisation = norm
        return ds

    if args.checkpoint is None and not (out / "train" / "best").exists():
        train_set = set(split["train"].tolist())
        tok = TextTokenizer().fit(d.text for d in descs if d.trajectory_index in train_set)
        codec = KMeansActionCodec(mode="per_dim", clusters=(4, 4), seed=0).fit(
            rep.actions[split["train"]].reshape(-1, 2)
        )
        tr = DescribedDataset.build(
            rep, descs, tok, codec, rows=split["train"], window=args.window, start_fraction=args.start_fraction
        )
        va = DescribedDataset.build(rep, descs, tok, codec, rows=split["val"][:300], window=args.window)
        tr, va = augment(tr, split["train"]), augment(va, split["val"][:300])
        cfg = TransformerConfig.cpu(
            tok.vocab_size_,
            head_bins=codec.n_bins,
            window=args.window,
            obs_dim=norm.obs_dim,
            action_inputs=not args.no_action_inputs,
            bd_frequencies=args.bd_frequencies,
        )
        steps = args.steps
        tc = TrainConfig.cpu(
            max_steps=steps,
            warmup_steps=min(500, steps // 10),
            lr=1e-3,
            min_lr=1e-4,
            batch_size=32,
            bf16=True,
            eval_every=max(1, steps // 5),
            checkpoint_every=max(1, steps // 10),
            log_every=100,
            seed=0,
            num_threads=1,
        )
        began = time.perf_counter()
        Trainer(tc).fit(LanguageBDTransformer(cfg, seed=0), tr, va, out / "train", tokenizer=tok, codec=codec)
        print(f"trained in {time.perf_counter() - began:.0f} s", flush=True)

    loaded = load_checkpoint(Path(args.checkpoint) if args.checkpoint else out / "train" / "best")
    policy = TransformerPolicy.from_checkpoint(
        loaded, seed=0, overflow="truncate", sampling=args.sampling, temperature=args.temperature
    )
    first: dict[int, str] = {}
    for d in descs:
        first.setdefault(d.trajectory_index, d.text)
    rows = split["test"] if args.split == "test" else split["val"][300:]  # val[:300] chose the checkpoint
    test = np.array([r for r in rows[: args.n_cases] if r in first])
    prompts, targets = [first[r] for r in test], rep.bds[test]
    mean_bd = rep.bds[split["train"]].mean(0)
    diagonal = paper_layout().diagonal

    def deploy(prompts: list[str], bds: np.ndarray, name: str, reps: int = 5) -> dict[str, float]:
        many_prompts = [q for q in prompts for _ in range(reps)]
        many_bds = np.repeat(bds, reps, axis=0)
        sim = BatchSimulator(paper_layout(), n=len(many_prompts))
        conditioned = policy.condition(many_prompts, many_bds, seed=1)
        result = rollout(_WithExtras(conditioned, sim, many_bds, args.variant), sim)
        err = np.linalg.norm(result.poses[:, -1, :2] - np.repeat(targets, reps, axis=0), axis=1) / diagonal
        err = err.reshape(-1, reps)
        res = {"median_best": float(np.median(err.min(1))), "mean_all": float(err.mean())}
        print(name, res, flush=True)
        return res

    res = {
        "test": deploy(prompts, targets, "test"),
        "no_bd": deploy(prompts, np.broadcast_to(mean_bd, targets.shape), "no_bd"),
        "empty": deploy([""] * len(prompts), targets, "empty"),
    }
    (out / f"res{args.tag}.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
