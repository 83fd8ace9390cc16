"""The semantic maze: single gymnasium env, vector env, the batched simulator, and a figure.

What: drives the paper's robot with a hand-written wall-following rule in the gymnasium
env, then 256 random paper-style MLP policies in one batched simulator, and plots their
trajectories on the maze (tiles, walls, objects).
Install: pip install -e ".[plot]"
Run: python examples/01_environment.py [--quick] [--out DIR]
Runtime: about 5 s on a 2-core laptop (--quick: under 2 s).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from langqd.envs import BatchSimulator, SemanticMazeEnv, paper_layout, rollout
from langqd.qd import MLPPolicy, genome_size


def wall_follower(obs: np.ndarray) -> np.ndarray:
    """Turn away from the closer side laser, slow down when the front laser sees a wall."""
    left, front, right = obs[0], obs[1], obs[2]
    speed = 3.0 if front > 30.0 else 0.5
    turn = 0.8 if right < left else -0.8
    return np.array([speed - turn, speed + turn], dtype=np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer robots and steps")
    parser.add_argument("--out", default=".", help="where to write the figure")
    args = parser.parse_args()

    env = SemanticMazeEnv()
    obs, info = env.reset(seed=0)
    for _ in range(100 if args.quick else 400):
        obs, _, _, truncated, info = env.step(wall_follower(obs))
        if truncated:
            break
    print("wall follower ends at", np.round(info["pose"][:2], 1), "(world frame, y down)")

    n = 32 if args.quick else 256
    genomes = np.random.default_rng(0).uniform(-1.0, 1.0, size=(n, genome_size()))
    runs = rollout(MLPPolicy(genomes), BatchSimulator(n=n), steps=100 if args.quick else 400)
    layout = paper_layout()
    spread = np.ptp(runs.bds, axis=0)
    print(f"{n} random MLPs: final positions spread over {spread[0]:.0f} x {spread[1]:.0f} world units")
    print("tile under the first robot's end point:", layout.tile_at(runs.bds[0]))

    try:
        import matplotlib

        matplotlib.use("Agg")
        from langqd.envs.plots import plot_layout
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    fig = plot_layout(layout, [runs[i] for i in range(min(n, 24))], color_by="trajectory")
    path = Path(args.out) / "01_environment.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print("figure:", path)


if __name__ == "__main__":
    main()
