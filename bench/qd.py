"""The original Novelty Search run end to end, against the original's per-agent evaluation style.

Run by hand (not in CI):

    python bench/qd.py                                  # the full original run: ~20 M robot-steps
    python bench/qd.py --generations 50 --repeats 3     # shorter

What is measured, all in the same process on the same machine:

1. **langqd**: ``qd.run(NoveltySearch(...))`` with the original settings (mu = lambda = 50,
   ``--generations`` generations, ``--steps``-step episodes, i.e. 50 x 1000 x 400 = 20 M
   robot-steps by default), each generation's 50 genomes rolled out in lockstep by
   ``evaluate_genomes`` (one batched MLP forward and one batched simulator step per time
   step). Wall time, median seconds per generation, and the coverage of the final archive
   (``langqd.qd.coverage`` on the paper maze, 20 x 20 reachable cells).
2. **baseline**: the same algorithm for ``--baseline-generations`` generations, but each
   genome evaluated the way the original code does it: one robot at a time
   (``BatchSimulator(n=1)``), one per-genome float64 NumPy MLP forward and one single-robot
   simulator step per time step. Its median seconds per generation is extrapolated to
   ``--generations`` and the ratio to (1) is printed.
3. **novelty bookkeeping**: the cost of one ``tell`` (novelty of parents + children against
   archive + population with a k-d tree, archive update, selection, stats) with no evaluation,
   at archive sizes ``--archive-sizes`` (default 1k, 4k, 16k).

Medians over ``--repeats`` repeats (the full run is done ``--full-repeats`` times, default 1).
"""

from __future__ import annotations

import argparse
import statistics
import time
from itertools import pairwise

import numpy as np

from langqd.envs import BatchSimulator, MazeConfig, Rollouts, paper_layout
from langqd.qd import (
    GenerationStats,
    NoveltySearch,
    NoveltySearchConfig,
    evaluate_genomes,
    genome_size,
    run,
)


class PerGenomeMLP:
    """One genome's MLP as plain float64 NumPy: the original per-agent controller."""

    def __init__(self, genome: np.ndarray, layer_sizes: tuple[int, ...]) -> None:
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        offset = 0
        for fan_in, fan_out in pairwise(layer_sizes):
            w = genome[offset : offset + fan_in * fan_out].reshape(fan_in, fan_out)
            offset += fan_in * fan_out
            b = genome[offset : offset + fan_out]
            offset += fan_out
            self.layers.append((w, b))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = obs
        for i, (w, b) in enumerate(self.layers):
            x = x @ w + b
            if i < len(self.layers) - 1:
                x = np.tanh(x)
        return x


def per_agent_evaluate(
    genomes: np.ndarray, *, steps: int, layer_sizes: tuple[int, ...], backend: str = "auto"
) -> Rollouts:
    """The original's evaluation: genome by genome, step by step, one robot."""
    sim = BatchSimulator(config=MazeConfig(episode_steps=steps, backend=backend), n=1)  # type: ignore[arg-type]
    n = len(genomes)
    obs_buf = np.empty((n, steps, sim.config.obs_dim), np.float32)
    act_buf = np.empty((n, steps, 2), np.float32)
    pose_buf = np.empty((n, steps, 3), np.float64)
    for i, genome in enumerate(genomes):
        policy = PerGenomeMLP(genome, layer_sizes)
        obs = sim.reset()[0].astype(np.float64)
        for t in range(steps):
            action = np.round(policy(obs), 1)
            obs_buf[i, t] = obs
            act_buf[i, t] = action
            obs = sim.step(action[None, :])[0].astype(np.float64)
            pose_buf[i, t] = (sim.x[0], sim.y[0], sim.theta[0])
    return Rollouts(obs_buf, act_buf, pose_buf, sim.layout.name)


def timed_run(
    cfg: NoveltySearchConfig, generations: int, evaluate: object, seed: int
) -> tuple[float, list[float], object]:
    """Wall time, per-generation times and the result of one ``qd.run``."""
    marks = [time.perf_counter()]

    def tick(generation: int, stats: GenerationStats) -> None:
        marks.append(time.perf_counter())

    start = time.perf_counter()
    result = run(
        NoveltySearch(cfg, seed=seed),
        generations=generations,
        evaluate=evaluate,  # type: ignore[arg-type]
        callbacks=[tick],
        progress=False,
    )
    wall = time.perf_counter() - start
    return wall, list(np.diff(marks)), result


def bookkeeping_cost(cfg: NoveltySearchConfig, archive_size: int, steps: int, repeats: int, seed: int) -> float:
    """Median seconds of one ``tell`` (no evaluation) with ``archive_size`` individuals in the archive."""
    rng = np.random.default_rng(seed)
    big = cfg.model_copy(update={"archive_max": max(cfg.archive_max, 2 * archive_size)})
    ns = NoveltySearch(big, seed=seed)

    def fake(n: int) -> Rollouts:
        poses = np.zeros((n, steps, 3))
        poses[:, :, :2] = rng.uniform(20.0, 580.0, (n, 1, 2))
        return Rollouts(np.zeros((n, steps, 5), np.float32), np.zeros((n, steps, 2), np.float32), poses)

    g = ns.ask()
    ns.tell(g, fake(len(g)))
    filler = fake(archive_size)
    ns._archive.store.append(  # type: ignore[union-attr]
        {
            "genomes": rng.uniform(-1, 1, (archive_size, genome_size(cfg.layer_sizes))),
            "observations": filler.observations,
            "actions": filler.actions,
            "poses": filler.poses,
            "generation": np.zeros(archive_size, np.int64),
            "novelty": np.ones(archive_size),
        }
    )
    g = ns.ask()  # warm-up: the first append past the filler grows the archive's buffers once
    ns.tell(g, fake(len(g)))
    times = []
    for _ in range(repeats):
        g = ns.ask()
        rollouts = fake(len(g))
        t = time.perf_counter()
        ns.tell(g, rollouts)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--generations", type=int, default=1000, help="generations of the full run (1000)")
    parser.add_argument("--steps", type=int, default=400, help="steps per episode (400)")
    parser.add_argument("--pop", type=int, default=50, help="mu = lambda (50)")
    parser.add_argument("--baseline-generations", type=int, default=3, help="generations timed for the baseline")
    parser.add_argument("--archive-sizes", type=int, nargs="*", default=[1000, 4000, 16000])
    parser.add_argument("--repeats", type=int, default=3, help="repeats of the short measurements")
    parser.add_argument("--full-repeats", type=int, default=1, help="repeats of the full run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--backends", nargs="+", default=["numba", "numpy"], help="simulator backends to time")
    args = parser.parse_args()

    cfg = NoveltySearchConfig(pop_size=args.pop, offspring=args.pop)
    robot_steps = args.pop * args.generations * args.steps
    print(f"Novelty Search, mu = lambda = {args.pop}, {args.generations} generations, {args.steps} steps")
    print(f"= {robot_steps / 1e6:.1f} M robot-steps per full run\n")
    ours_by_backend = {}
    for backend in args.backends:
        ours_by_backend[backend] = full_run(cfg, args, backend, robot_steps)
    for backend in args.backends:

        def baseline(genomes: np.ndarray, backend: str = backend) -> Rollouts:
            return per_agent_evaluate(genomes, steps=args.steps, layer_sizes=cfg.layer_sizes, backend=backend)

        base = []
        for r in range(args.repeats):
            _, gens, _ = timed_run(cfg, args.baseline_generations, baseline, args.seed + r)
            base.extend(gens)
        base_gen = statistics.median(base)
        print(f"baseline (per agent: one robot, one per-genome MLP forward, one {backend} step at a time):")
        print(f"  per generation     {base_gen * 1e3:9.1f} ms (median of {len(base)})")
        print(f"  extrapolated run   {base_gen * args.generations:9.1f} s")
        for ours_backend, ours_gen in ours_by_backend.items():
            print(
                f"  ratio              {base_gen / ours_gen:9.1f} x  (baseline / langqd {ours_backend}, per generation)"
            )
        print()

    print(f"novelty bookkeeping per generation (one tell, no evaluation; median of {args.repeats}):")
    for size in args.archive_sizes:
        cost = bookkeeping_cost(cfg, size, args.steps, args.repeats, args.seed)
        print(f"  archive {size:6d}     {cost * 1e3:9.2f} ms")


def full_run(cfg: NoveltySearchConfig, args: argparse.Namespace, backend: str, robot_steps: int) -> float:
    """Time the full run with one simulator backend; print its figures; return seconds per generation."""
    maze = MazeConfig(episode_steps=args.steps, backend=backend)  # type: ignore[arg-type]

    def ours(genomes: np.ndarray) -> Rollouts:
        return evaluate_genomes(genomes, layer_sizes=cfg.layer_sizes, round_actions=cfg.round_actions, config=maze)

    walls, per_gen = [], []
    result = None
    for r in range(args.full_repeats):
        wall, gens, result = timed_run(cfg, args.generations, ours, args.seed + r)
        walls.append(wall)
        per_gen.extend(gens[1:])  # the first (random) generation is like any other but warms caches
    assert result is not None
    from langqd.qd import coverage

    rep = result.repertoire  # type: ignore[attr-defined]
    cov = coverage(rep, paper_layout())
    ours_gen = statistics.median(per_gen)
    print(f"langqd, {backend} backend (lockstep batch of {args.pop}):")
    print(f"  wall time          {statistics.median(walls):9.1f} s  (median of {len(walls)})")
    print(f"  per generation     {ours_gen * 1e3:9.1f} ms (median)")
    print(f"  robot-steps / s    {robot_steps / statistics.median(walls):9.3g}")
    print(f"  archive            {len(rep):9d} trajectories")
    print(f"  coverage           {cov:9.3f}  (reachable 20 x 20 cells of the paper maze)\n")
    return ours_gen


if __name__ == "__main__":
    main()
