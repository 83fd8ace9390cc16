"""Deploying a :class:`SteeringModel`: prompts and targets in, wheel commands for a batch of robots out.

:meth:`SteeringPolicy.condition` binds B prompts and B world-frame targets and returns a
:class:`SteeringConditioned` (an :class:`langqd.envs.Policy`). ``reset(B)`` encodes the prompts
once and starts an :class:`~langqd.envs.Odometry` at the layout's start pose; every ``act``
first updates the odometry with the previous command and the observation that followed it,
then computes :func:`~langqd.model.goal_features` from the observation, the *estimated* pose,
the target and the steps remaining, and samples one grid action per robot. The simulator's
pose is never read.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import torch

from langqd._core._types import FloatArray
from langqd.envs import MazeConfig, MazeLayout, Odometry, layout_or_paper, layout_to_json
from langqd.errors import ConfigError, InputError
from langqd.model._policy import ConditionedRobots, Overflow, check_targets, encode_prompts
from langqd.model._route_reader import LoadedReader, ReadRoute
from langqd.model._steering import PromptMemory, SteeringModel, goal_features
from langqd.model._tokenizer import TextTokenizer
from langqd.plan import Planner, Route, RulePlanner, route

if TYPE_CHECKING:
    from langqd.model._steering_checkpoint import LoadedSteering

__all__ = ["RouteConditioned", "SteeringConditioned", "SteeringPolicy"]


def _layout_difference(a: MazeLayout, b: MazeLayout) -> str:
    """Which parts of two layouts differ (``"name, objects"``), for messages."""
    ja, jb = layout_to_json(a), layout_to_json(b)
    return ", ".join(k for k in ja if ja[k] != jb.get(k)) or "nothing"


class SteeringPolicy:
    """A trained :class:`SteeringModel` with its tokenizer, ready to be conditioned (a ``GenerativePolicy``).

    Args:
        model: the network (put in ``eval()`` mode).
        tokenizer: the fitted tokenizer it was trained with.
        layout: the maze it is deployed in (start pose, and walls for the odometry); default the paper's.
        maze: robot and sensor settings (default :class:`~langqd.envs.MazeConfig`); its observation
            size must be the model's.
        sampling: ``"sample"`` from the head's distribution (default) or ``"argmax"`` (the most
            likely action: deterministic rollouts).
        temperature: divides the logits before sampling (1 = the trained distribution).
        seed: seeds the sampler at every ``reset``; ``deploy`` passes one per batch.
        overflow: a prompt over the text budget raises (``"error"``) or is cut (``"truncate"``).
        device: where the model runs.
        bf16: run each step under bfloat16 autocast; sampling still normalises in float32.
            Measured slower than fp32 for ``paper-maze`` even with AMX (``bench/steering.py``:
            the per-step matrices are small); it pays for wider models.
    """

    def __init__(
        self,
        model: SteeringModel,
        tokenizer: TextTokenizer,
        *,
        layout: MazeLayout | None = None,
        maze: MazeConfig | None = None,
        sampling: str = "sample",
        temperature: float = 1.0,
        seed: int = 0,
        overflow: Overflow = "error",
        device: str | torch.device = "cpu",
        bf16: bool = False,
    ) -> None:
        cfg = model.config
        if sampling not in ("sample", "argmax"):
            raise ConfigError(
                f"sampling must be 'sample' or 'argmax' for the steering policy, got {sampling!r} "
                "(nucleus sampling is the transformer's)"
            )
        if not temperature > 0:
            raise ConfigError(
                f"temperature must be > 0 (sampling='argmax' takes the likeliest action), got {temperature}"
            )
        if overflow not in ("error", "truncate"):
            raise ConfigError(f"overflow must be 'error' or 'truncate', got {overflow!r}")
        if not tokenizer.fitted or tokenizer.vocab_size_ > cfg.vocab_size:
            raise ConfigError("pass the fitted tokenizer the model was trained with (its vocabulary is too large)")
        self.layout = layout_or_paper(layout)
        self.maze = maze if maze is not None else MazeConfig(episode_steps=cfg.horizon)
        if self.maze.obs_dim != cfg.obs_dim:
            raise ConfigError(
                f"the maze gives {self.maze.obs_dim} observation channels but the model was trained on {cfg.obs_dim}"
            )
        if self.maze.max_wheel_speed != cfg.max_speed:
            raise ConfigError(f"the maze clips wheels at {self.maze.max_wheel_speed}, the model at {cfg.max_speed}")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.tokenizer = tokenizer
        self.temperature = float(temperature)
        self.sampling = sampling
        self.greedy = sampling == "argmax"
        self.seed = int(seed)
        self.overflow: Overflow = overflow
        self.grid = cfg.grid()
        self.bf16 = bool(bf16)
        #: The learned route reader :meth:`condition` uses when given none (see :meth:`with_reader`).
        self.reader: LoadedReader | None = None

    def condition(
        self,
        prompts: Sequence[str],
        target_bds: npt.ArrayLike | None = None,
        *,
        seed: int | None = None,
        planner: Planner | None = None,
        spacing: float = 60.0,
        reader: LoadedReader | None = None,
    ) -> SteeringConditioned:
        """Bind B prompts, and optionally (B, 2) world-frame targets, to B robots.

        With ``target_bds``, robot i follows ``prompts[i]`` to ``target_bds[i]`` (the numeric
        target sets the end). Without, each prompt is grounded by ``planner`` (default
        :class:`~langqd.plan.RulePlanner`) into a :class:`~langqd.plan.Plan` and a
        :class:`~langqd.plan.Route`, and the robot is steered along the route's subgoals
        (``spacing`` world units apart at most), one after another: see :class:`RouteConditioned`.
        A prompt that names nothing of the maze raises :class:`~langqd.plan.GroundingError`
        before anything runs.

        With ``reader`` (a :class:`~langqd.model.LoadedReader`, e.g. ``pretrained_reader()``),
        the **route is read by the learned reader**, not by the planner: robot i drives through
        the waypoints the reader finds in ``prompts[i]``, each within the steps it predicts,
        then to its target (``target_bds[i]``, or without targets the planner's end of the
        prompt, and nothing else of the plan). See :meth:`RouteConditioned.from_reading`.
        """
        chosen_seed = self.seed if seed is None else int(seed)
        reader = reader if reader is not None else self.reader
        if target_bds is None:
            routes = self.routes(prompts, planner=planner, spacing=spacing)
            if reader is None:
                return self.follow(routes, prompts, seed=seed)
            target_bds = np.array([r.points[-1] for r in routes])  # the plan's end only: the route is read
        ids, mask = encode_prompts(self.tokenizer, prompts, self.model.config.max_text, self.overflow)
        size = self.layout.world_size
        goals = check_targets(target_bds, ids.shape[0], 0, size, f"[0, {size:g}]^2")
        if reader is None:
            return SteeringConditioned(self, ids, mask, goals, chosen_seed)
        readings = reader.read(prompts, goals)
        return RouteConditioned.from_reading(self, ids, mask, readings, goals, chosen_seed)

    def with_reader(self, reader: LoadedReader | None) -> SteeringPolicy:
        """A copy of this policy whose :meth:`condition` reads each prompt's route with ``reader`` (None: no reader).

        The copy shares the model and tokenizer; use it wherever a policy is expected
        (``langqd.evaluate.deploy``, the CLI) so that the words set the route.
        """
        if reader is not None and not isinstance(reader, LoadedReader):
            raise InputError(
                "reader must be a LoadedReader (load_route_reader(...) or pretrained_reader()), "
                f"got {type(reader).__name__}"
            )
        out = copy.copy(self)
        out.reader = reader
        return out

    def routes(self, prompts: Sequence[str], *, planner: Planner | None = None, spacing: float = 60.0) -> list[Route]:
        """The :class:`~langqd.plan.Route` of each prompt in this policy's layout (grounded by ``planner``)."""
        chosen: Planner = planner if planner is not None else RulePlanner()
        if isinstance(prompts, str):
            raise InputError("prompts must be a sequence of strings (wrap one prompt in a list)")
        return [route(chosen.plan(p, self.layout), self.layout, spacing=spacing) for p in prompts]

    def follow(
        self,
        routes: Sequence[Route],
        prompts: Sequence[str] | None = None,
        *,
        seed: int | None = None,
        **leg_options: Any,
    ) -> RouteConditioned:
        """Steer robot i along ``routes[i]``'s subgoals, reading ``prompts[i]`` (default: each route's own prompt).

        ``leg_options`` (``reach``, ``speed``, ``slack``, ``hold``) go to :class:`RouteConditioned`.
        """
        texts = [r.plan.prompt for r in routes] if prompts is None else list(prompts)
        if len(texts) != len(routes):
            raise InputError(f"{len(routes)} routes but {len(texts)} prompts: give one prompt per route")
        ids, mask = encode_prompts(self.tokenizer, texts, self.model.config.max_text, self.overflow)
        return RouteConditioned(self, ids, mask, routes, self.seed if seed is None else int(seed), **leg_options)

    @classmethod
    def from_checkpoint(cls, checkpoint: LoadedSteering, *, any_layout: bool = False, **options: Any) -> SteeringPolicy:
        """The policy of :func:`~langqd.model.load_steering_checkpoint`'s result, on the maze it was trained for.

        ``options`` go to the constructor. ``layout`` defaults to the checkpoint's (the whole
        layout it records; the paper's for a checkpoint that records none); a ``layout`` that
        differs from it in anything (walls, start, tiles, objects, name) is refused, as a policy
        is best on the maze it learnt, unless ``any_layout=True``: then the policy runs on the
        layout given (zero-shot transfer; its odometry uses that layout's walls, its inputs are
        the lasers, the dead-reckoned pose and the goal; how well depends on the maze, see
        ``docs/results.md``, "Your own maze"). A checkpoint that
        records only another layout's name needs ``layout=`` of that name. ``maze`` defaults to
        the checkpoint's.
        """
        model, tokenizer, meta = checkpoint
        layout = options.get("layout")
        if any_layout and layout is not None:  # zero-shot transfer: the layout given, whatever it is
            return cls(model, tokenizer, **cls._maze_option(meta, options))
        if meta.layout is None:  # only a name is recorded
            if layout is None or layout.name != meta.layout_name:
                given = "no layout" if layout is None else f"layout {layout.name!r}"
                raise ConfigError(
                    f"the checkpoint {meta.path} records only the name of the layout it was trained on "
                    f"({meta.layout_name!r}), and {given} was given; pass that layout as layout="
                )
        elif layout is None:
            options["layout"] = meta.layout
        elif layout_to_json(layout) != layout_to_json(meta.layout):
            raise ConfigError(
                f"the checkpoint {meta.path} was trained on layout {meta.layout.name!r}, and the layout "
                f"{layout.name!r} given differs from it ({_layout_difference(meta.layout, layout)}); deploy it "
                "there anyway with any_layout=True (zero-shot transfer), or fine-tune it on this maze "
                "([train] init = the checkpoint)"
            )
        return cls(model, tokenizer, **cls._maze_option(meta, options))

    @staticmethod
    def _maze_option(meta: Any, options: dict[str, Any]) -> dict[str, Any]:
        """``options`` with ``maze`` defaulting to the checkpoint's recorded maze settings."""
        if options.get("maze") is None and meta.maze:
            options["maze"] = MazeConfig.model_validate(dict(meta.maze))
        return options

    def __repr__(self) -> str:
        cfg = self.model.config
        return (
            f"SteeringPolicy(hidden={cfg.hidden}, head={cfg.head!r}, walls={cfg.walls!r}, "
            f"sampling={self.sampling!r}, temperature={self.temperature})"
        )


class SteeringConditioned(ConditionedRobots):
    """B robots steered towards B targets by one :class:`SteeringPolicy`: an :class:`langqd.envs.Policy`."""

    def __init__(
        self,
        policy: SteeringPolicy,
        text_ids: npt.NDArray[np.int64],
        text_mask: npt.NDArray[np.bool_],
        goals: npt.NDArray[np.float64],
        seed: int,
    ) -> None:
        self.policy = policy
        self.text_ids = torch.from_numpy(np.ascontiguousarray(text_ids)).to(policy.device)
        self.text_mask = torch.from_numpy(np.ascontiguousarray(text_mask)).to(policy.device)
        self.goals = torch.from_numpy(goals.copy()).to(policy.device)
        self.seed = seed
        self.odometry = Odometry(policy.layout, policy.maze, walls=policy.model.config.walls)
        self._generator = torch.Generator(device=policy.device)
        self._memory: PromptMemory | None = None
        self._prev: np.ndarray | None = None
        self._t = 0

    @property
    def estimated_poses(self) -> np.ndarray:
        """(B, 3) where the robots believe they are (the odometry), world frame."""
        return self.odometry.poses

    def reset(self, n: int) -> None:
        """Start an episode of ``n`` robots (must equal the number of prompts): encode the prompts, reseed."""
        self._check_robots(n)
        with torch.inference_mode():
            self._memory = self.policy.model.encode_text(self.text_ids, self.text_mask)
        self.odometry.reset(n)
        self._generator.manual_seed(self.seed)
        self._prev = None
        self._t = 0

    def act(self, observations: FloatArray) -> FloatArray:
        """(B, D) raw observations -> (B, 2) float32 wheel commands on the 0.1 grid."""
        if self._memory is None:
            raise InputError("call reset(n) before act(observations)")
        policy = self.policy
        obs = self._observations(observations, policy.model.config.obs_dim)
        if self._prev is not None:
            self.odometry.update(self._prev, obs)
        self._update_goals()
        cfg = policy.model.config
        autocast = torch.autocast(self.policy.device.type, dtype=torch.bfloat16, enabled=policy.bf16)
        with torch.inference_mode(), autocast:
            left = self._steps_left()
            features = goal_features(
                torch.from_numpy(obs).to(policy.device),
                torch.from_numpy(self.odometry.poses).to(policy.device),
                self.goals,
                left,
                cfg,
            )
            ids = policy.model.sample(
                policy.model.hidden(features, self._memory),
                temperature=policy.temperature,
                generator=self._generator,
                greedy=policy.greedy,
            )
        action = policy.grid.decode(ids)
        self._prev = action
        self._t += 1
        return action

    def _update_goals(self) -> None:
        """Called each step once the odometry is up to date, before the goal features: the goals stay fixed here."""

    def _steps_left(self) -> torch.Tensor:
        """(B,) the steps-remaining input: the episode's rest."""
        horizon = self.policy.model.config.horizon
        return torch.full((self.batch_size,), float(horizon - self._t), device=self.policy.device)

    def __repr__(self) -> str:
        return f"SteeringConditioned(robots={self.batch_size}, steps_taken={self._t}, seed={self.seed})"


class RouteConditioned(SteeringConditioned):
    """B robots steered along B routes: each robot's goal is its route's current subgoal.

    A robot moves on to its next subgoal when it believes (odometry) it is within ``reach``
    world units of the current one, or when the current leg's step budget is spent (about
    the leg's length at ``speed`` world units a step, times ``slack``, plus five). Each leg's
    steps-remaining input is that leg's budget left (at least one), the last leg's too: told
    it has the whole episode's rest, the policy wandered off a goal it had reached (measured:
    the cactus, 4 of 5 rollouts ended 110-400 units away). With ``hold`` (default), a robot that
    believes it is within ``reach / 2`` of its route's end stands still from then on (zero wheel
    commands), as a navigation stack stops at its goal: measured on the route pairs of
    ``bench/words.py``, end success rose from 0.56 to about 0.9. :attr:`leg` says where each
    robot is.
    """

    def __init__(
        self,
        policy: SteeringPolicy,
        text_ids: npt.NDArray[np.int64],
        text_mask: npt.NDArray[np.bool_],
        routes: Sequence[Route],
        seed: int,
        *,
        reach: float = 20.0,
        speed: float = 3.5,
        slack: float = 1.0,
        hold: bool = True,
    ) -> None:
        if not routes:
            raise InputError("give at least one route")
        start = np.array([policy.layout.start.x, policy.layout.start.y], dtype=np.float64)
        legs = []
        for r in routes:
            goals = np.asarray(r.subgoals, dtype=np.float64)
            steps = np.linalg.norm(np.diff(np.vstack([start[None], goals]), axis=0), axis=1)
            legs.append((goals, np.ceil(steps / speed * slack).astype(np.int64) + 5))
        self._setup(policy, text_ids, text_mask, legs, seed, reach=reach, hold=hold)
        self.routes = tuple(routes)

    @classmethod
    def from_reading(
        cls,
        policy: SteeringPolicy,
        text_ids: npt.NDArray[np.int64],
        text_mask: npt.NDArray[np.bool_],
        readings: Sequence[ReadRoute],
        targets: npt.NDArray[np.float64],
        seed: int,
        *,
        reach: float = 20.0,
        hold: bool = True,
    ) -> RouteConditioned:
        """Robots steered through a :class:`~langqd.model.RouteReader`'s waypoints, then to their targets.

        Leg ``k`` heads for ``readings[i].points[k]`` with ``steps[k] - steps[k - 1]`` steps (the
        reader's prediction of when the robot passes it), the last leg for ``targets[i]`` with
        the rest of the episode. :attr:`routes` is empty (no plan was made).
        """
        if len(readings) != len(targets):
            raise InputError(f"{len(readings)} readings but {len(targets)} targets: give one target per reading")
        horizon = policy.model.config.horizon
        legs = []
        for reading, target in zip(readings, targets, strict=True):
            goals = np.vstack([np.asarray(reading.points, dtype=np.float64).reshape(-1, 2), target[None]])
            arrive = np.concatenate([[0], np.asarray(reading.steps, dtype=np.int64), [horizon]])
            legs.append((goals, np.maximum(np.diff(arrive), 5)))
        out = cls.__new__(cls)
        out._setup(policy, text_ids, text_mask, legs, seed, reach=reach, hold=hold)
        out.routes = ()
        return out

    def _setup(
        self,
        policy: SteeringPolicy,
        text_ids: npt.NDArray[np.int64],
        text_mask: npt.NDArray[np.bool_],
        legs: Sequence[tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]],
        seed: int,
        *,
        reach: float,
        hold: bool,
    ) -> None:
        """Pad the legs (subgoals, step budgets) of every robot to one array and start on the first."""
        b = len(legs)
        m = max(len(goals) for goals, _ in legs)
        subgoals = np.zeros((b, m, 2), dtype=np.float64)
        budgets = np.zeros((b, m), dtype=np.int64)
        counts = np.zeros(b, dtype=np.int64)
        for i, (goals, steps) in enumerate(legs):
            counts[i] = len(goals)
            subgoals[i, : len(goals)] = goals
            subgoals[i, len(goals) :] = goals[-1]
            budgets[i, : len(goals)] = steps
        SteeringConditioned.__init__(self, policy, text_ids, text_mask, subgoals[:, 0].copy(), seed)
        self.reach = float(reach)
        self.hold = bool(hold)
        self._arrived = np.zeros(b, dtype=bool)
        self._subgoals = subgoals
        self._budgets = budgets
        self._counts = counts
        self._leg = np.zeros(b, dtype=np.int64)
        self._leg_t = np.zeros(b, dtype=np.int64)

    @property
    def leg(self) -> npt.NDArray[np.int64]:
        """(B,) the index of each robot's current subgoal."""
        return self._leg.copy()

    def reset(self, n: int) -> None:
        """Start an episode: every robot heads for its first subgoal."""
        super().reset(n)
        self._leg[:] = 0
        self._leg_t[:] = 0
        self._arrived[:] = False
        self.goals = torch.from_numpy(self._subgoals[:, 0].copy()).to(self.policy.device)

    def act(self, observations: FloatArray) -> FloatArray:
        """Steer as the base class (which advances the robots that reached their subgoal); hold still at the end."""
        action = super().act(observations)
        self._leg_t += 1
        if self.hold and self._arrived.any():
            action = action.copy()
            action[self._arrived] = 0.0  # at the route's end: stand still (the odometry sees a zero command)
            self._prev = action
        return action

    def _update_goals(self) -> None:
        """Move each robot that reached its subgoal (or spent its budget) on to the next one."""
        rows = np.arange(self.batch_size)
        while True:
            current = self._subgoals[rows, self._leg]
            near = np.linalg.norm(self.odometry.poses[:, :2] - current, axis=1) < self.reach
            spent = self._leg_t >= self._budgets[rows, self._leg]
            move = (near | spent) & (self._leg < self._counts - 1)
            if not move.any():
                break
            self._leg[move] += 1
            self._leg_t[move] = 0
        last = self._leg >= self._counts - 1
        at_end = np.linalg.norm(self.odometry.poses[:, :2] - self._subgoals[rows, self._leg], axis=1) < self.reach / 2
        self._arrived |= last & at_end
        self.goals = torch.from_numpy(self._subgoals[rows, self._leg].copy()).to(self.policy.device)

    def _steps_left(self) -> torch.Tensor:
        horizon = self.policy.model.config.horizon
        rows = np.arange(self.batch_size)
        leg_left = np.maximum(self._budgets[rows, self._leg] - self._leg_t, 1)
        left = np.maximum(np.minimum(leg_left, horizon - self._t), 1)
        return torch.from_numpy(left.astype(np.float32)).to(self.policy.device)

    def __repr__(self) -> str:
        return f"RouteConditioned(robots={self.batch_size}, steps_taken={self._t}, seed={self.seed})"
