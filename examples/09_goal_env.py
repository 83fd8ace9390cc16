"""The goal-conditioned maze env, driven by the shipped steering policy (nothing is trained).

What: builds `gymnasium.make("langqd/SemanticMazeGoal-v0")` (a `GoalMazeEnv`: a `Dict`
observation with `observation`, `achieved_goal` and `desired_goal`, the instruction text in
`info["mission"]`, a sparse reward of 0 within 5 % of the maze diagonal of the goal and -1
elsewhere, truncation at the spec's `max_episode_steps` = 400) and rolls the shipped steering
policy (`pretrained_policy("paper-maze")`) through it for a few goals: two given with their
own missions, the others drawn by the env (seeded, reachable) with its default mission. Each
step feeds the env's `observation` to the policy as a batch of one. It prints, per episode,
the mission, the return, the final distance and whether the robot ended at the goal, checks
`compute_reward` on the whole episode at once (as hindsight relabelling would), and draws the
paths with their goals.
Install: pip install -e ".[plot]"
Run: python examples/09_goal_env.py [--quick] [--out DIR]
Runtime: about 15 seconds on 2 cores (6 episodes of 400 steps; --quick: 3 episodes, about 10 seconds).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from langqd.envs import SEMANTIC_MAZE_GOAL_ID, GoalMazeEnv
from langqd.model import pretrained_policy

#: Goals given with their missions (world frame, y down): the sofa's corner and the bed's room.
GIVEN: list[tuple[str, tuple[float, float]]] = [
    ("Go to the sofa.", (500.0, 100.0)),
    ("Stop near the bed, on the white tile.", (480.0, 520.0)),
]


def episode(env: gym.Env[Any, Any], policy: Any, seed: int, options: dict[str, Any] | None) -> dict[str, Any]:
    """One episode: the policy, conditioned on the episode's mission and goal, drives until truncation."""
    obs, info = env.reset(seed=seed, options=options)
    robots = policy.condition([info["mission"]], [obs["desired_goal"]])
    robots.reset(1)
    positions, rewards = [obs["achieved_goal"]], []
    done = False
    while not done:
        action = robots.act(obs["observation"][None])[0]  # (1, obs_dim) in, (1, 2) wheel speeds out
        obs, reward, terminated, truncated, info = env.step(action)
        positions.append(obs["achieved_goal"])
        rewards.append(reward)
        done = terminated or truncated
    return {
        "mission": info["mission"],
        "goal": obs["desired_goal"],
        "positions": np.array(positions),
        "rewards": np.array(rewards),
        "success": info["is_success"],
        "distance": info["distance"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="three episodes instead of six")
    parser.add_argument("--out", default="runs/example-goal-env", help="output directory")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)

    env = gym.make(SEMANTIC_MAZE_GOAL_ID, reward_type="sparse")
    goal_env = env.unwrapped
    assert isinstance(goal_env, GoalMazeEnv)
    assert env.spec is not None
    print(f"{SEMANTIC_MAZE_GOAL_ID}: max_episode_steps={env.spec.max_episode_steps}, {goal_env!r}")
    print(f"observation space: {env.observation_space}")
    policy = pretrained_policy("paper-maze", seed=0)

    n_sampled = 1 if args.quick else 4
    plans: list[dict[str, Any] | None] = [{"mission": m, "goal": g} for m, g in GIVEN] + [None] * n_sampled
    runs = []
    for i, options in enumerate(plans):
        run = episode(env, policy, seed=i, options=options)
        runs.append(run)
        # the same rewards from compute_reward on the whole episode at once (what HER relabels with)
        batch = goal_env.compute_reward(run["positions"][1:], run["goal"], None)
        assert np.array_equal(batch, run["rewards"])
        reached = np.flatnonzero(run["rewards"] == 0.0)
        first = f"first within the radius at step {reached[0] + 1}" if reached.size else "never within the radius"
        print(
            f"episode {i}: {run['mission']!r} goal {np.round(run['goal']).tolist()}: "
            f"return {run['rewards'].sum():.0f} over {len(run['rewards'])} steps ({first}), "
            f"final distance {run['distance']:.1f}, success {run['success']}"
        )
    env.close()
    print(f"success rate {np.mean([r['success'] for r in runs]):.0%} over {len(runs)} episodes")

    try:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.patches import Circle

        from langqd.envs.plots import add_map_legend, mark_target, plot_layout
    except ImportError:
        print("matplotlib missing: pip install 'langqd[plot]' for the figure")
        return
    layout = goal_env.layout
    fig = plot_layout(layout, [r["positions"] for r in runs], color_by="trajectory", legend=False)
    ax = fig.axes[0]
    for r in runs:
        mark_target(ax, layout, r["goal"])
        ax.add_patch(Circle(tuple(r["goal"]), goal_env.distance_threshold, fill=False, color="crimson", lw=0.8))
    add_map_legend(ax, target=True, end=True, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3)
    ax.set_title("the steering policy in the goal env (circles: the success radius)", fontsize=9)
    path = out / "09_goal_env.png"
    fig.savefig(path, dpi=110, bbox_inches="tight")
    print("figure:", path)


if __name__ == "__main__":
    main()
