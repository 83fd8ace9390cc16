"""``langqd generate``: roll out a trained policy for one prompt (and optionally a target), save the figure.

Without a target, the prompt is grounded by :class:`~langqd.plan.RulePlanner` into a plan
(the places to pass, in order, and the end) and a route, and the steering policy follows the
route's subgoals; the BD error is then measured to the plan's end point, and the figure draws
the plan (numbered waypoints, the end) over the rollouts. With a target, the pretrained
``paper-maze`` policy (or any checkpoint directory) is conditioned on the
prompt and the world-frame target, rolled out ``rollouts`` times in the maze the checkpoint
was trained on (its recorded layout and robot settings; a checkpoint that records none is the
paper's maze), and
every rollout is drawn with the target and its BD error; the best rollout (smallest BD
error, the paper's protocol) is scored by the deterministic event judge.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from langqd._core._io import atomic_write_json
from langqd._core._validate import is_int
from langqd.envs import MazeLayout, layout_to_json, load_layout
from langqd.errors import ConfigError, InputError
from langqd.plan import Plan, Planner, Route

if TYPE_CHECKING:
    from langqd.annotate import Annotator
    from langqd.evaluate import RolloutResult

__all__ = ["GenerateResult", "GeneratedRollout", "generate"]

#: The file a checkpoint directory holds (``langqd.model.save_checkpoint``).
_CHECKPOINT_FILE = "checkpoint.json"


@dataclass(frozen=True, slots=True)
class GeneratedRollout:
    """One rollout of :func:`generate`: its path, the objects it passed and its BD error.

    ``path`` is every world-frame position (x, y; y down) of the rollout, rounded to 0.1 world
    unit; ``passed`` the objects it passes, in order of first visit (the annotator's radius;
    :func:`~langqd.annotate.route_of` of its :func:`~langqd.annotate.event_program`, the start
    and end places excluded).
    """

    path: tuple[tuple[float, float], ...]
    passed: tuple[str, ...]
    bd_error: float

    def to_json_dict(self, number: int) -> dict[str, Any]:
        """The record as JSON-ready values; ``number`` is the rollout's number, counted from 1."""
        return {
            "rollout": number,
            "bd_error": self.bd_error,
            "passed": list(self.passed),
            "path": [list(p) for p in self.path],
        }


@dataclass(frozen=True, slots=True)
class GenerateResult:
    """What :func:`generate` produced: the BD error of every rollout, the best one's event-judge score, files.

    ``best`` is the best rollout's 0-based index into ``bd_errors`` and ``rollouts``; the screen,
    the figure and ``generate.json`` (``best_rollout``) number rollouts from 1, so they show ``best + 1``.
    """

    prompt: str
    target: tuple[float, float]  # the given target, or the plan's end point (world frame)
    bd_errors: tuple[float, ...]  # fraction of the maze diagonal, one per rollout
    best: int  # 0-based index of the best rollout (the smallest BD error)
    final_position: tuple[float, float]  # of the best rollout, world frame
    event_score: float | None  # None: the event judge could not score the prompt (e.g. it names no event)
    figure: Path | None
    summary: Path
    layout: str = "paper-maze"  # the name of the layout of the rollouts
    plan: Plan | None = None  # the grounded plan, when no target was given
    waypoints: tuple[tuple[float, float], ...] = ()  # the plan's points before the end, world frame
    rollouts: tuple[GeneratedRollout, ...] = ()  # every rollout's path and the objects it passed, in order

    def to_json_dict(self) -> dict[str, Any]:
        """The record as JSON-ready values (paths as strings); rollouts are numbered from 1 (``best_rollout``)."""
        return {
            "prompt": self.prompt,
            "target": list(self.target),
            "bd_errors": list(self.bd_errors),
            "best_rollout": self.best + 1,
            "final_position": list(self.final_position),
            "event_score": self.event_score,
            "figure": None if self.figure is None else str(self.figure),
            "layout": self.layout,
            "plan": None if self.plan is None else self.plan.to_json(),
            "waypoints": [list(w) for w in self.waypoints],
            "rollouts": [r.to_json_dict(k) for k, r in enumerate(self.rollouts, start=1)],
        }


def _checked_request(prompt: str, target: Any, rollouts: int) -> np.ndarray | None:
    """The target as a (2,) float array (None: none given); :class:`InputError` for a bad prompt, target or rollouts."""
    if not isinstance(prompt, str) or not prompt.strip():
        raise InputError(f"the prompt must be a non-empty string, got {prompt!r}")
    if not is_int(rollouts) or rollouts < 1:
        raise InputError(f"rollouts must be a positive int, got {rollouts!r}")
    if target is None:
        return None
    xy = np.asarray(target, dtype=np.float64)
    if xy.shape != (2,) or not np.isfinite(xy).all():
        raise InputError(f"the target must be two finite numbers X Y (world frame), got {target!r}")
    if not is_int(rollouts) or rollouts < 1:
        raise InputError(f"rollouts must be a positive int, got {rollouts!r}")
    return xy


def _figure(
    maze_layout: MazeLayout, deployment: Any, rollouts: int, score: float, path: Path, planned: Route | None = None
) -> Path | None:
    """Draw the ``rollouts`` rollouts of the deployment's one case to ``path``; its path, or None without matplotlib.

    With ``planned``, every panel also shows the route (dashed), its numbered waypoints and its end.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        from langqd.evaluate.plots import plot_gallery, save_png
    except ImportError:
        return None
    results = list(deployment.rollouts[0])
    prompts = [f"rollout {k}: {r.case.prompt}" for k, r in enumerate(results, start=1)]  # numbered as on screen
    fig = plot_gallery(maze_layout, results, prompts, ncols=min(rollouts, 5), max_items=None)
    shown = f"{score:.2f}" if math.isfinite(score) else "n/a"
    title = f"best rollout {int(deployment.best_index[0]) + 1}: event-judge score {shown}"
    if planned is not None:
        title = f"plan: {planned.plan.describe()}\n{title}"
        for ax in fig.axes[:rollouts]:
            ax.plot(planned.path[:, 0], planned.path[:, 1], ls="--", lw=1.0, color="0.35", zorder=4)
            for k, (x, y) in enumerate(planned.points[:-1]):
                ax.annotate(
                    str(k + 1),
                    (x, y),
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white",
                    zorder=6,
                    bbox={"boxstyle": "circle,pad=0.2", "fc": "tab:purple", "ec": "none"},
                )
            ex, ey = planned.points[-1]
            ax.plot([ex], [ey], marker="*", ms=12, color="tab:purple", mec="white", zorder=6)
    fig.suptitle(title)
    return save_png(fig, path, dpi=110, tight=False)


def generate(
    prompt: str,
    target: tuple[float, float] | list[float] | np.ndarray | None = None,
    *,
    out: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str] | None = None,
    pretrained: str = "paper-maze",
    rollouts: int = 5,
    sampling: str = "sample",
    seed: int = 0,
    figure: bool = True,
    layout: MazeLayout | str | os.PathLike[str] | None = None,
    planner: Planner | None = None,
    any_layout: bool = False,
) -> GenerateResult:
    """Roll out a policy for ``prompt`` (to ``target``, world frame, if given); write ``out/generate.{png,json}``.

    Without ``target``, the prompt is grounded by ``planner`` (default
    :class:`~langqd.plan.RulePlanner`): a prompt naming nothing of the maze raises
    :class:`~langqd.plan.GroundingError` (the ``langqd`` command exits 2) before anything runs;
    this needs a steering checkpoint (the shipped ``paper-maze``), the transformer needs a target.

    ``checkpoint``: a checkpoint directory of :func:`~langqd.model.save_checkpoint` (the one
    holding ``checkpoint.json``: a train stage's is ``<train>/run/best``; any other directory is
    refused with a :class:`~langqd.errors.ConfigError` before any work); None uses the shipped
    ``pretrained`` one. ``generate.json`` numbers rollouts from 1 (``best_rollout``) and holds
    every rollout's path and the objects it passed (see ``docs/formats.md``). ``figure=False`` (or
    no matplotlib) writes only the JSON summary. ``layout`` (a :class:`~langqd.envs.MazeLayout`
    or a layout file's path; None: the checkpoint's) must be the layout the checkpoint was
    trained on: another one is refused with a :class:`~langqd.errors.ConfigError` (a
    checkpoint that records no layout is the paper's maze; one that records only a layout's
    name takes a ``layout`` of that name), unless ``any_layout=True``: then a steering policy
    runs on the layout given (zero-shot transfer, e.g. the shipped policy on your own maze).
    """
    from langqd.annotate import Annotator
    from langqd.evaluate import EvalCase, EventJudge, deploy
    from langqd.evaluate._deploy import RouteFollower, check_deploy_memory
    from langqd.model import checkpoint_world, load_policy, pretrained_path

    xy = _checked_request(prompt, target, rollouts)
    if checkpoint is not None:
        _check_checkpoint_dir(Path(checkpoint))
    directory = checkpoint if checkpoint is not None else pretrained_path(pretrained)
    recorded, maze = checkpoint_world(directory)
    check_deploy_memory(1, rollouts, maze)  # before the policy is loaded or anything is written
    maze_layout = _deploy_layout(directory, recorded, layout, any_layout)
    policy = load_policy(
        directory, sampling=sampling, seed=seed, overflow="truncate", layout=maze_layout, any_layout=any_layout
    )
    planned: Route | None = None
    deployed: Any = policy
    if xy is None:
        if not hasattr(policy, "routes"):
            raise ConfigError(
                f"the checkpoint {directory} is not a steering policy, which alone can follow a prompt without a "
                "target: give --target X Y, or use the pretrained paper-maze"
            )
        planned = policy.routes([prompt], planner=planner)[0]
        xy = np.asarray(planned.points[-1], dtype=np.float64)
        deployed = RouteFollower(policy, {prompt: planned})
    case = EvalCase(prompt, xy, case_id="prompt")
    deployment = deploy(
        deployed, [case], n_rollouts=rollouts, seed=seed, layout=maze_layout, config=maze, progress=False
    )
    best = deployment.best()[0]
    judgement = EventJudge(maze_layout).judge(prompt, Annotator(layout=maze_layout).annotate(best.trajectory))
    directory = Path(out)
    directory.mkdir(parents=True, exist_ok=True)
    png = (
        _figure(maze_layout, deployment, rollouts, judgement.score, directory / "generate.png", planned)
        if figure
        else None
    )
    final = best.trajectory.positions[-1]
    annotator = Annotator(layout=maze_layout)
    result = GenerateResult(
        prompt=prompt,
        target=(float(xy[0]), float(xy[1])),
        bd_errors=tuple(float(e) for e in deployment.bd_errors[0]),
        best=int(deployment.best_index[0]),
        final_position=(float(final[0]), float(final[1])),
        event_score=float(judgement.score) if math.isfinite(judgement.score) else None,
        figure=png,
        summary=directory / "generate.json",
        layout=maze_layout.name,
        plan=None if planned is None else planned.plan,
        waypoints=() if planned is None else tuple((float(x), float(y)) for x, y in planned.points[:-1]),
        rollouts=tuple(_rollout_record(annotator, r) for r in deployment.rollouts[0]),
    )
    atomic_write_json(result.summary, result.to_json_dict())
    return result


def _rollout_record(annotator: Annotator, result: RolloutResult) -> GeneratedRollout:
    """A :class:`GeneratedRollout` of one :class:`~langqd.evaluate.RolloutResult`: path (0.1), passed objects."""
    from langqd.annotate import event_program, route_of

    program = event_program(annotator.annotate(result.trajectory))
    path = np.round(np.asarray(result.trajectory.positions, dtype=np.float64), 1)
    return GeneratedRollout(
        path=tuple((float(x), float(y)) for x, y in path),
        passed=route_of(program),
        bd_error=float(result.bd_error),
    )


def _check_checkpoint_dir(directory: Path) -> None:
    """:class:`ConfigError` (one line, exit 2) unless ``directory`` holds a checkpoint (its ``checkpoint.json``)."""
    if (directory / _CHECKPOINT_FILE).is_file():
        return
    if not directory.exists():
        problem = "does not exist"
    elif not directory.is_dir():
        problem = "is not a directory"
    else:
        problem = f"holds no checkpoint (no {_CHECKPOINT_FILE})"
    nearby = next(
        (d for d in (directory / "run" / "best", directory / "best") if (d / _CHECKPOINT_FILE).is_file()), None
    )
    hint = f"; did you mean {nearby}?" if nearby is not None else ""
    raise ConfigError(
        f"the checkpoint directory {directory} {problem}: a train stage puts its checkpoints in "
        f"<train>/run/best (and <train>/run/final){hint}"
    )


def _deploy_layout(
    checkpoint: str | os.PathLike[str],
    recorded: MazeLayout | None,
    given: MazeLayout | str | os.PathLike[str] | None,
    any_layout: bool = False,
) -> MazeLayout:
    """The layout to deploy ``checkpoint`` on: its recorded one, or ``given`` if the same (or ``any_layout``)."""
    wanted = given if isinstance(given, MazeLayout) or given is None else load_layout(given)
    where = "" if given is None or isinstance(given, MazeLayout) else f" (--layout {given})"
    if any_layout and wanted is not None:
        return wanted
    if recorded is None:  # a checkpoint that records only the name of its layout
        if wanted is None:
            raise ConfigError(
                f"the checkpoint {checkpoint} records only the name of its layout; pass that layout file with --layout"
            )
        return wanted
    if wanted is not None and layout_to_json(wanted) != layout_to_json(recorded):
        raise ConfigError(
            f"the checkpoint {checkpoint} was trained on layout {recorded.name!r} ({len(recorded.objects)} objects), "
            f"but the layout given{where} is {wanted.name!r} ({len(wanted.objects)} objects) and differs from it: a "
            "policy is best on the maze it was trained on; leave --layout out to deploy it on its own layout, add "
            "--any-layout to run it on this one anyway (zero-shot transfer), or fine-tune it there ([train] init)"
        )
    return recorded
