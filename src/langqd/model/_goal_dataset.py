"""Goal-conditioned training samples with hindsight relabelling, for :class:`~langqd.model.SteeringModel`.

:class:`GoalDataset` holds, per trajectory, the observations, the grid actions, the pose the
robot *believed* it had before each step (:func:`~langqd.envs.dead_reckon`, the same
computation the deployed policy runs) and the true positions it reached; per description, the
tokenized text. :meth:`GoalDataset.batch` draws a batch as a pure function of ``(seed, step)``
(so training resumes exactly): ``n_traj`` (description, trajectory) slots, each with
``steps_per_traj`` random steps ``t``, and a goal per slot:

* with probability ``1 - relabel``: the trajectory's **final** position (its BD) with
  ``T - t`` steps remaining, and the description as the prompt (dropped to the empty prompt
  with probability ``text_dropout``, so that an empty prompt means "no instruction");
* with probability ``relabel``, **hindsight**: for each step, the position reached at a later
  step ``t_g`` drawn uniformly in ``[t, T - 1]``, with ``t_g - t + 1`` steps remaining, and the
  empty prompt, since the description talks about the final place, not about ``t_g``'s
  (``relabel_text="keep"`` keeps it there too: the measured alternative, see the model guide).

Hindsight relabelling multiplies the goals per trajectory by the horizon and teaches "be at g
after h steps" from every part of every trajectory; the text is kept only where it is true.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch

from langqd._core._options import RELABEL_TEXTS, RelabelText
from langqd._core._rng import as_generator
from langqd._core._validate import is_number
from langqd.envs import MazeConfig, MazeLayout, dead_reckon
from langqd.errors import ConfigError, InputError
from langqd.llm import Description
from langqd.model._configs import ActionGrid, SteeringConfig
from langqd.model._dataset import check_repertoire_and_tokenizer, described_rows, encode_described
from langqd.model._tokenizer import TextTokenizer
from langqd.qd import Repertoire

__all__ = ["GoalBatch", "GoalDataset"]


@dataclass(frozen=True, slots=True, eq=False)
class GoalBatch:
    """One training batch: ``n_traj`` prompts and ``n_traj * steps_per_traj`` steps.

    ``text_ids`` / ``text_mask`` (B, L): the prompts (empty where relabelled or dropped);
    ``rows`` (S,) int64: the prompt of each step; ``observations`` (S, D) raw; ``poses`` (S, 3)
    dead-reckoned; ``goals`` (S, 2) world frame; ``steps_left`` (S,) float; ``actions`` (S, 2)
    int64 grid indices; ``relabelled`` (S,) bool.
    """

    text_ids: torch.Tensor
    text_mask: torch.Tensor
    rows: torch.Tensor
    observations: torch.Tensor
    poses: torch.Tensor
    goals: torch.Tensor
    steps_left: torch.Tensor
    actions: torch.Tensor
    relabelled: torch.Tensor

    def __len__(self) -> int:
        return int(self.rows.shape[0])


class GoalDataset:
    """Trajectories, their dead-reckoned poses and their descriptions, sampled with hindsight goals.

    Build with :meth:`build`; draw batches with :meth:`batch`. See the module docstring.
    """

    def __init__(
        self,
        *,
        observations: npt.NDArray[np.float32],
        poses: npt.NDArray[np.float32],
        positions: npt.NDArray[np.float32],
        actions: npt.NDArray[np.int16],
        text_ids: npt.NDArray[np.int64],
        text_lengths: npt.NDArray[np.int64],
        example_rows: npt.NDArray[np.int64],
        trajectory_index: npt.NDArray[np.int64],
        empty_text: npt.NDArray[np.int64],
        pad_id: int,
        seed: int,
        relabel: float,
        text_dropout: float,
        n_missing: int,
        relabel_text: str = "drop",
        goal_noise: float = 0.0,
    ) -> None:
        """Store prepared columns; use :meth:`build` rather than calling this directly."""
        self.observations = observations
        self.poses = poses
        self.positions = positions
        self.actions = actions
        self.text_ids = text_ids
        self.text_lengths = text_lengths
        self.example_rows = example_rows
        self.trajectory_index = trajectory_index
        self.empty_text = empty_text
        self.pad_id = pad_id
        self.seed = seed
        self.relabel = relabel
        self.text_dropout = text_dropout
        self.relabel_text = relabel_text
        self.goal_noise = goal_noise
        #: Rows asked for that had no description and were skipped.
        self.n_missing = n_missing

    @classmethod
    def build(
        cls,
        repertoire: Repertoire,
        descriptions: Sequence[Description] | Mapping[int, str],
        tokenizer: TextTokenizer,
        config: SteeringConfig,
        *,
        rows: Sequence[int] | np.ndarray | None = None,
        layout: MazeLayout | None = None,
        maze: MazeConfig | None = None,
        relabel: float = 0.5,
        text_dropout: float = 0.1,
        relabel_text: RelabelText = "drop",
        goal_noise: float = 0.0,
        seed: int | np.random.Generator | None = 0,
    ) -> GoalDataset:
        """Pair the trajectories of ``rows`` with their descriptions; dead-reckon every trajectory once.

        ``layout`` / ``maze``: the maze the repertoire was made in (default: the paper's), used
        by the odometry (``config.walls``). ``relabel``: share of batch slots with hindsight
        goals; ``text_dropout``: share of final-goal slots whose prompt is emptied;
        ``relabel_text``: ``"drop"`` (hindsight goals get the empty prompt) or ``"keep"``;
        ``goal_noise``: standard deviation (world units) of Gaussian noise added to the final
        goals of slots that keep their prompt, so that the exact BD cannot name the demonstrator
        and the prompt has to tell the route.
        """
        # Long only with its docstring and keyword signature: the code itself is 48 lines.
        if not is_number(goal_noise) or not goal_noise >= 0:
            raise ConfigError(f"goal_noise must be a number >= 0 (world units), got {goal_noise!r}")
        if relabel_text not in RELABEL_TEXTS:
            raise ConfigError(f"relabel_text must be 'drop' or 'keep', got {relabel_text!r}")
        check_repertoire_and_tokenizer(repertoire, tokenizer)
        for name, value in (("relabel", relabel), ("text_dropout", text_dropout)):
            if not is_number(value) or not 0.0 <= value <= 1.0:
                raise ConfigError(f"{name} must be a number in [0, 1], got {value!r}")
        if repertoire.obs_dim != config.obs_dim:
            raise InputError(
                f"the model takes {config.obs_dim} observation channels, the repertoire has {repertoire.obs_dim}; "
                "build the SteeringConfig with obs_scale for this maze's sensors"
            )
        if repertoire.steps > config.horizon:
            raise InputError(f"trajectories of {repertoire.steps} steps exceed the model's horizon={config.horizon}")
        pairs, described, n_missing = described_rows(descriptions, rows, len(repertoire))
        used = np.asarray(described, dtype=np.int64)
        if used.size == 0:
            raise InputError("no trajectory of the rows asked for has a description; describe them first")
        obs = np.ascontiguousarray(repertoire.observations[used], dtype=np.float32)
        raw_actions = repertoire.actions[used]
        poses = dead_reckon(raw_actions, obs, layout=layout, config=maze, walls=config.walls).astype(np.float32)
        positions = np.ascontiguousarray(repertoire.poses[used, :, :2], dtype=np.float32)
        grid = ActionGrid(config.max_speed, config.grid_step).encode(raw_actions).astype(np.int16)
        texts = encode_described(pairs, used, tokenizer)
        if texts.text_ids.shape[1] > config.max_text:
            raise InputError(
                f"descriptions of up to {texts.text_ids.shape[1]} tokens exceed the model's max_text={config.max_text}"
            )
        empty, _ = tokenizer.encode_batch([""])
        return cls(
            observations=obs,
            poses=poses,
            positions=positions,
            actions=grid,
            text_ids=texts.text_ids,
            text_lengths=texts.text_lengths,
            example_rows=texts.example_rows,
            trajectory_index=texts.trajectory_index,
            empty_text=empty[0, : int(_.sum())].astype(np.int64),
            pad_id=tokenizer.pad_id,
            seed=int(as_generator(seed).integers(0, 2**63 - 1)),
            relabel=float(relabel),
            text_dropout=float(text_dropout),
            n_missing=n_missing,
            relabel_text=relabel_text,
            goal_noise=float(goal_noise),
        )

    def __len__(self) -> int:
        """Descriptions (one per (description, trajectory) pair)."""
        return int(self.example_rows.shape[0])

    @property
    def n_trajectories(self) -> int:
        """Distinct trajectories."""
        return int(self.observations.shape[0])

    @property
    def steps(self) -> int:
        """T: steps per trajectory."""
        return int(self.observations.shape[1])

    def batch(
        self,
        step: int,
        n_traj: int = 256,
        steps_per_traj: int = 4,
        *,
        relabel: float | None = None,
        text_dropout: float | None = None,
        examples: np.ndarray | None = None,
        shard: tuple[int, int] | None = None,
    ) -> GoalBatch:
        """The batch of optimiser step ``step``: a pure function of ``(seed, step)`` and the arguments.

        ``examples`` fixes the descriptions used (e.g. a validation set's); ``relabel`` and
        ``text_dropout`` override the dataset's shares (0 and 0 give the deployment's setting:
        final goal, prompt kept). ``shard=(r, n)`` keeps only the slots ``r, r + n, r + 2n, ...``
        of that batch (rank ``r`` of ``n`` data-parallel processes, the way a
        ``DistributedSampler`` deals out a batch): the ``n`` shards together are the whole
        batch, slot for slot and step for step.
        """
        # Long only with its docstring and keyword signature: the code itself is 50 lines.
        rng = np.random.default_rng([self.seed, int(step)])
        relabel = self.relabel if relabel is None else relabel
        drop = self.text_dropout if text_dropout is None else text_dropout
        ex = rng.integers(0, len(self), n_traj) if examples is None else np.asarray(examples, dtype=np.int64)
        b = ex.shape[0]
        k = int(steps_per_traj)
        traj = self.example_rows[ex]
        hindsight: np.ndarray = np.asarray(rng.random(b) < relabel)
        dropped: np.ndarray = np.asarray((rng.random(b) < drop) & ~(hindsight & (self.relabel_text == "drop")))
        horizon = self.steps
        t = rng.integers(0, horizon, (b, k))
        t_goal = np.where(hindsight[:, None], t + (rng.random((b, k)) * (horizon - t)).astype(np.int64), horizon - 1)
        t_goal = np.minimum(t_goal, horizon - 1)
        # the last draw, taken for the whole batch so that a shard gets its slots' share of it
        noise = rng.normal(0.0, self.goal_noise, (b * k, self.positions.shape[-1])) if self.goal_noise > 0 else None
        if shard is not None:
            keep = _shard_slots(b, shard)
            ex, traj, hindsight, dropped = ex[keep], traj[keep], hindsight[keep], dropped[keep]
            t, t_goal = t[keep], t_goal[keep]
            if noise is not None:
                noise = noise.reshape(b, k, -1)[keep].reshape(keep.size * k, -1)
            b = keep.size
        rows_flat = np.repeat(np.arange(b), k)
        traj_flat = traj[rows_flat]
        t_flat = t.reshape(-1)
        tg_flat = t_goal.reshape(-1)
        empty = dropped | (hindsight & (self.relabel_text == "drop"))
        lengths: np.ndarray = np.where(empty, self.empty_text.size, self.text_lengths[ex])
        width = int(lengths.max())
        ids = np.full((b, width), self.pad_id, dtype=np.int64)
        mask = np.zeros((b, width), dtype=bool)
        for i in range(b):
            src = self.empty_text if empty[i] else self.text_ids[ex[i], : lengths[i]]
            ids[i, : src.size] = src
            mask[i, : src.size] = True
        goals = self.positions[traj_flat, tg_flat]
        if noise is not None:
            noisy = np.repeat(~empty & ~hindsight, k)
            goals = goals + (noisy[:, None] * noise).astype(np.float32)
        return GoalBatch(
            text_ids=torch.from_numpy(ids),
            text_mask=torch.from_numpy(mask),
            rows=torch.from_numpy(rows_flat.astype(np.int64)),
            observations=torch.from_numpy(self.observations[traj_flat, t_flat]),
            poses=torch.from_numpy(self.poses[traj_flat, t_flat]),
            goals=torch.from_numpy(goals),
            steps_left=torch.from_numpy((tg_flat - t_flat + 1).astype(np.float32)),
            actions=torch.from_numpy(self.actions[traj_flat, t_flat].astype(np.int64)),
            relabelled=torch.from_numpy(np.repeat(hindsight, k)),
        )

    def __repr__(self) -> str:
        return (
            f"GoalDataset(descriptions={len(self)}, trajectories={self.n_trajectories}, steps={self.steps}, "
            f"relabel={self.relabel}, text_dropout={self.text_dropout}, missing={self.n_missing})"
        )


def _shard_slots(n_slots: int, shard: tuple[int, int]) -> np.ndarray:
    """The slots ``r, r + n, ...`` of a batch of ``n_slots`` that shard ``(r, n)`` keeps (checked)."""
    rank, processes = (int(v) for v in shard)
    if processes < 1 or not 0 <= rank < processes:
        raise InputError(f"shard must be (rank, processes) with 0 <= rank < processes, got {tuple(shard)}")
    if n_slots % processes:
        raise InputError(f"a batch of {n_slots} slots cannot be split evenly over {processes} processes")
    return np.arange(rank, n_slots, processes)
