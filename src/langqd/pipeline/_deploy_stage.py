"""Stage ``deploy``: roll a policy out on the held-out test cases, n rollouts each (SPEC section 7)."""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from langqd._core._io import atomic_write_json, atomic_write_npz, check_header, read_json, read_npz
from langqd._core._options import Checkpoint, Sampling
from langqd._core._plugins import build, check_spec, resolve
from langqd.errors import ConfigError, FormatError, InputError
from langqd.evaluate import (
    Deployment,
    EvalCase,
    GenerativePolicy,
    RandomMLPPolicy,
    RetrievalPolicy,
    cases_from_split,
    deploy,
    load_cases,
    save_cases,
)
from langqd.evaluate._deploy import check_deploy_memory
from langqd.llm import read_descriptions
from langqd.pipeline._annotate_stage import load_repertoire
from langqd.pipeline._manifest import find_upstream, require_stage
from langqd.pipeline._stage_config import StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._train_stage import read_split
from langqd.pipeline._world import RunWorld, repertoire_files, run_world
from langqd.plan import Planner, RulePlanner, route

__all__ = ["DeployStageConfig", "load_deployment", "run_deploy"]

#: The built-in planners of ``[deploy] planner`` (it also takes plugins: see :func:`make_planner`).
BUILTIN_PLANNERS: tuple[str, ...] = ("rule",)

_FORMAT = "langqd.pipeline-deployment"
_VERSION = 1


class DeployStageConfig(StageConfig):
    """Settings of the ``deploy`` stage.

    * ``policy``: ``"transformer"`` (the trained model of the train stage), ``"pretrained"``
      (the checkpoint shipped in the package named by ``pretrained``, see
      :func:`langqd.model.load_pretrained`), ``"retrieval"`` (replays the training elite
      nearest to the target BD, prompt ignored) or ``"random"`` (a fresh random MLP per
      robot: chance level);
    * ``checkpoint``: the transformer's ``"best"`` (by validation loss) or ``"final"`` weights;
    * ``n_rollouts``: rollouts per test case (the paper: 5, the best one by BD error is scored);
    * ``sampling``, ``temperature``, ``top_p``: how the transformer picks action clusters
      (``"sample"``, the paper; ``"argmax"``; ``"nucleus"``);
    * ``max_cases``: deploy on at most this many test cases, evenly spaced over the test set
      (None: all; ``cpu()``: 100);
    * ``batch_size``: robots simulated at once (None: all), ``device``: where the model runs,
      ``num_threads``: torch threads while deploying (None: torch's choice);
    * ``targets``: ``"given"`` (each test case's final position, the paper's protocol) or
      ``"planned"`` (the words alone: the targets are dropped, each prompt is grounded by
      the ``planner`` and the policy follows the plan; a steering policy
      follows its route, any other is given the plan's end; prompts the planner cannot
      ground are left out and counted as ``refused`` in the summary);
    * ``planner``: who grounds the prompts of ``targets = "planned"``: ``"rule"``
      (:class:`~langqd.plan.RulePlanner`, the default) or a plugin, ``"package.module:Factory"``
      or the name of an entry point of the group ``langqd.planners``, called as
      ``Factory(**planner_options)`` and returning a :class:`~langqd.plan.Planner`;
    * ``planner_options`` (TOML table ``[deploy.planner_options]``): a plugin's keyword arguments;
    * ``reader``: the words of each prompt set the route through the learned
      :class:`~langqd.model.RouteReader` (the train stage's ``reader/``, written with ``[train]
      reader = true``, or ``<pretrained>-reader`` for ``policy = "pretrained"``); with
      ``targets = "planned"`` only the plan's end is used, the route is the reader's;
    * ``any_layout``: deploy a steering checkpoint trained on another layout than the
      repertoire's (zero-shot transfer, e.g. the shipped policy on a generated maze); by default
      such a checkpoint is refused.
    """

    stage: ClassVar[str] = "deploy"
    CPU_PRESET: ClassVar[dict[str, Any]] = {"max_cases": 100}

    policy: Literal["transformer", "pretrained", "retrieval", "random"] = Field(
        "transformer", description="the policy deployed"
    )
    pretrained: str = Field("paper-maze", min_length=1, description="shipped checkpoint of policy = 'pretrained'")
    checkpoint: Checkpoint = Field("best", description="which transformer weights")
    n_rollouts: int = Field(5, ge=1, description="rollouts per test case")
    sampling: Sampling = Field("sample", description="cluster choice of the transformer")
    temperature: float = Field(1.0, gt=0, allow_inf_nan=False, description="softmax temperature")
    top_p: float = Field(0.9, gt=0, le=1, description="nucleus mass")
    max_cases: int | None = Field(None, ge=1, description="at most this many test cases (None: all)")
    batch_size: int | None = Field(None, ge=1, description="robots per simulated batch (None: all at once)")
    device: str = Field("cpu", min_length=1, description="torch device of the transformer")
    num_threads: int | None = Field(None, ge=1, description="torch threads while deploying (None: unchanged)")
    targets: Literal["given", "planned"] = Field(
        "given", description="the cases' own targets, or none: each prompt grounded by the rule planner"
    )
    reader: bool = Field(
        False, description="steering: the learned route reader sets each prompt's waypoints (train stage's reader/)"
    )
    planner: str = Field("rule", description="who grounds the prompts of targets = 'planned': 'rule' or a plugin")
    planner_options: dict[str, Any] = Field(
        default_factory=dict, description="keyword arguments of a plugin planner's factory"
    )
    any_layout: bool = Field(
        False, description="deploy a steering checkpoint of another layout on this one (zero-shot transfer)"
    )

    @field_validator("planner")
    @classmethod
    def _check_planner(cls, value: str) -> str:
        return check_spec("planners", value, BUILTIN_PLANNERS)

    @model_validator(mode="after")
    def _check_planner_use(self) -> DeployStageConfig:
        if self.planner != "rule" and self.targets != "planned":
            raise ValueError(f"planner = {self.planner!r} grounds prompts only with targets = 'planned': set it too")
        if self.planner_options and self.planner in BUILTIN_PLANNERS:
            raise ValueError(
                f"planner_options are the keyword arguments of a plugin planner's factory; planner = "
                f"{self.planner!r} takes none: remove planner_options"
            )
        return self


def make_planner(config: DeployStageConfig) -> Planner:
    """The planner of ``config.planner``: :class:`~langqd.plan.RulePlanner` or a plugin's, checked.

    A plugin's factory is called with ``planner_options`` as keyword arguments and must return a
    :class:`~langqd.plan.Planner` with a non-empty ``name`` (a one-line ConfigError otherwise).
    """
    setting = "[deploy] planner"
    chosen = resolve("planners", config.planner, {"rule": RulePlanner}, setting=setting)
    if config.planner in BUILTIN_PLANNERS:
        rule: Planner = chosen()
        return rule
    planner: Planner = build(
        chosen,
        spec=config.planner,
        setting=setting,
        protocol=Planner,
        what="langqd.plan.Planner (it needs a `name` property and `plan(prompt, layout)`)",
        options=config.planner_options,
        named="planner",
    )
    return planner


def _case_row(case_id: str) -> int:
    return int(case_id.split(":", 1)[0])


def _policy(
    config: DeployStageConfig, train_dir: Path, train_rows: np.ndarray, seed: int, rep: Any, world: RunWorld
) -> GenerativePolicy:
    if config.reader and config.policy in ("retrieval", "random"):
        raise ConfigError(
            f"[deploy] reader = true needs a steering policy, not policy = {config.policy!r} "
            "(the route reader sets its goals)"
        )
    if config.policy == "retrieval":
        return RetrievalPolicy(rep.select(train_rows))
    if config.policy == "random":
        return RandomMLPPolicy(seed)
    from langqd.model import load_policy, pretrained_path
    from langqd.pipeline._train_stage import checkpoint_dir

    if config.policy == "pretrained":
        directory = pretrained_path(config.pretrained)
    else:
        directory = checkpoint_dir(train_dir, config.checkpoint)
    policy = load_policy(
        directory,
        sampling=config.sampling,
        temperature=config.temperature,
        top_p=config.top_p,
        device=config.device,
        seed=seed,
        overflow="truncate",
        layout=world.layout,  # a steering checkpoint of another layout is refused unless any_layout
        any_layout=config.any_layout,
    )
    if not config.reader:
        return policy
    from langqd.model import SteeringPolicy, load_route_reader, pretrained_reader
    from langqd.pipeline._train_reader import READER_DIR

    if not isinstance(policy, SteeringPolicy):
        raise ConfigError("[deploy] reader = true needs a steering policy (the route reader sets its goals)")
    if config.policy == "pretrained":
        return policy.with_reader(pretrained_reader(config.pretrained))
    if not (train_dir / READER_DIR / "reader.json").is_file():
        raise ConfigError(
            f"[deploy] reader = true but {train_dir} holds no route reader; train with [train] reader = true"
        )
    return policy.with_reader(load_route_reader(train_dir / READER_DIR))


def run_deploy(
    config: DeployStageConfig,
    train: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Deploy ``config.policy`` on the test rows of the ``train`` stage directory; return ``out``.

    The test cases are the held-out rows' descriptions and final positions
    (:func:`~langqd.evaluate.cases_from_split`), at most ``max_cases`` of them. The
    repertoire and the descriptions are the ones the train stage used (found through the
    manifests), and so is the maze: the layout and ``[env]`` settings the repertoire stage
    recorded. Writes ``cases.jsonl`` (:func:`~langqd.evaluate.save_cases`), ``rollouts.npz``
    (``observations`` (C, R, T, 5), ``actions`` (C, R, T, 2), ``poses`` (C, R, T, 3)),
    ``deployment.json`` (policy, rollouts, seed, the repertoire row of each case) and
    ``manifest.json``. Read it back with :func:`load_deployment`.
    """
    train_dir = Path(train)
    require_stage(train_dir, "train", what="the train input")
    rep_dir = find_upstream(train_dir, "repertoire")
    describe_dir = find_upstream(train_dir, "describe")
    stage = StageRun.prepare(
        "deploy",
        config,
        out=out,
        seed=seed,
        resume=resume,
        inputs=_deploy_inputs(config, train_dir, rep_dir, describe_dir),
    )
    if stage.done:
        return stage.out
    rep = load_repertoire(rep_dir)
    world = run_world(train_dir)  # the maze the repertoire recorded: layout, robot and sensors
    maze = world.maze.model_copy(update={"episode_steps": rep.steps})
    train_rows, cases = _test_cases(config, train_dir, describe_dir, rep)
    refused = 0
    planner = make_planner(config) if config.targets == "planned" else None
    if planner is not None:
        cases, refused = _prompt_only(cases, world.layout, planner)
    check_deploy_memory(len(cases), config.n_rollouts, maze)  # before the stage starts: no "running" manifest
    policy = _policy(config, train_dir, train_rows, seed, rep, world)
    stage.start()
    with _torch_threads(config):
        deployment = deploy(
            policy,
            cases,
            n_rollouts=config.n_rollouts,
            seed=seed,
            layout=world.layout,
            config=maze,
            batch_size=config.batch_size,
            progress=progress,
            planner=planner,
        )
    folder = stage.out
    _write_deployment(folder, config, deployment, seed)
    summary: dict[str, Any] = {"policy": config.policy, **deployment.summary().to_json_dict()}
    if config.targets == "planned":
        summary.update(targets="planned", refused=refused)
    stage.complete({"cases": "cases.jsonl", "rollouts": "rollouts.npz", "deployment": "deployment.json"}, summary)
    return folder


def _prompt_only(
    cases: tuple[EvalCase, ...], layout: Any, planner: Planner | None = None
) -> tuple[tuple[EvalCase, ...], int]:
    """The cases without their targets, those ``planner`` (default: the rule planner) grounds into a route.

    Returns them and how many were refused.
    """
    planner = planner if planner is not None else RulePlanner()
    kept = []
    for case in cases:
        try:
            route(planner.plan(case.prompt, layout), layout)
        except InputError:  # GroundingError, or a place with no reachable point ("west of" a wall-side object)
            continue
        kept.append(dataclasses.replace(case, target_bd=None))
    if not kept:
        who = "the rule planner" if isinstance(planner, RulePlanner) else f"the planner {planner.name!r}"
        raise ConfigError(
            f'{who} grounds none of the {len(cases)} test prompts in {layout.name!r}: deploy with targets = "given"'
        )
    return tuple(kept), len(cases) - len(kept)


def _deploy_inputs(
    config: DeployStageConfig, train_dir: Path, rep_dir: Path, describe_dir: Path
) -> dict[str, StageInput]:
    """The deploy stage's manifest inputs: the split (and the checkpoint deployed), repertoire and descriptions."""
    train_files = ["split.json"]
    if config.policy == "transformer":
        manifest = require_stage(train_dir, "train")
        train_files.append(manifest.outputs["checkpoint" if config.checkpoint == "best" else "final_checkpoint"])
    return {
        "train": StageInput(train_dir, train_files),
        "repertoire": StageInput(rep_dir, repertoire_files(rep_dir)),
        "descriptions": StageInput(describe_dir, ("descriptions.jsonl",)),
    }


def _test_cases(
    config: DeployStageConfig, train_dir: Path, describe_dir: Path, rep: Any
) -> tuple[np.ndarray, tuple[EvalCase, ...]]:
    """The train rows and the test cases (at most ``max_cases``, evenly spaced) of the train stage's split."""
    train_rows, _, test_rows = read_split(train_dir)
    if len(test_rows) == 0:
        raise ConfigError(f"{train_dir} has no test rows: train with a split whose test fraction is > 0")
    # the train stage decided whether an incomplete describe input was acceptable
    descriptions = read_descriptions(
        require_stage(describe_dir, "describe", allow_incomplete=True).output("descriptions")
    )
    cases = cases_from_split(rep, descriptions, test_rows)
    if config.max_cases is not None and len(cases) > config.max_cases:
        # evenly spaced over the test cases (rows are in archive order: early and late elites alike)
        picks = np.unique(np.linspace(0, len(cases) - 1, config.max_cases).round().astype(np.int64))
        cases = tuple(cases[int(i)] for i in picks)
    return train_rows, cases


@contextlib.contextmanager
def _torch_threads(config: DeployStageConfig) -> Iterator[None]:
    """Run the block with ``config.num_threads`` torch threads (a torch policy only), then restore them."""
    previous_threads: int | None = None
    if config.policy in ("transformer", "pretrained") and config.num_threads is not None:
        import torch

        previous_threads = torch.get_num_threads()
        torch.set_num_threads(config.num_threads)
    try:
        yield
    finally:
        if previous_threads is not None:
            import torch

            torch.set_num_threads(previous_threads)


def _write_deployment(folder: Path, config: DeployStageConfig, deployment: Deployment, seed: int) -> None:
    """Write ``cases.jsonl``, ``rollouts.npz`` and ``deployment.json`` of a deployment into ``folder``."""
    save_cases(deployment.cases, folder / "cases.jsonl")
    atomic_write_npz(
        folder / "rollouts.npz",
        {"observations": deployment.observations, "actions": deployment.actions, "poses": deployment.poses},
    )
    atomic_write_json(
        folder / "deployment.json",
        {
            "format": _FORMAT,
            "version": _VERSION,
            "policy": config.policy,
            "n_cases": deployment.n_cases,
            "n_rollouts": deployment.n_rollouts,
            "seed": seed,
            "seeded": deployment.seeded,
            "diagonal": deployment.diagonal,
            "layout_name": deployment.layout_name,
            "reference_rows": [_case_row(c.case_id) for c in deployment.cases],
        },
    )


def load_deployment(directory: str | os.PathLike[str]) -> Deployment:
    """The :class:`~langqd.evaluate.Deployment` stored in a complete ``deploy`` stage directory.

    The cases come back without reference trajectories (``deployment.json`` lists the
    repertoire row of each case, from which the evaluate stage rebuilds them).
    """
    manifest = require_stage(directory, "deploy")
    meta = read_json(manifest.output("deployment"), what="deployment file")
    if not isinstance(meta, dict):
        raise FormatError(f"{manifest.output('deployment')} is not a langqd deployment file")
    check_header(meta, kind=_FORMAT, versions=(_VERSION,), source=manifest.output("deployment"))
    arrays = read_npz(manifest.output("rollouts"), what="rollouts file")
    cases = load_cases(manifest.output("cases"))
    try:
        return Deployment(
            cases,
            arrays["observations"],
            arrays["actions"],
            arrays["poses"],
            float(meta["diagonal"]),
            layout_name=str(meta["layout_name"]),
            seed=meta["seed"],
            seeded=bool(meta["seeded"]),
        )
    except KeyError as exc:
        raise FormatError(f"{directory} lacks {exc} in its deployment files; re-run the deploy stage") from None


def deployment_meta(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """``deployment.json`` of a complete ``deploy`` stage directory."""
    data = read_json(require_stage(directory, "deploy").output("deployment"), what="deployment file")
    if not isinstance(data, dict):
        raise FormatError(f"{directory}: deployment.json is not a JSON object")
    return data
