"""Human scoring of a deployment: the ``score`` directory behind ``langqd score`` (SPEC section 7).

:func:`open_scoring` serves the scoring page of :mod:`langqd.evaluate` (``ScoringSession``
and ``serve_scoring``) for the best rollout of every case of a ``deploy`` stage directory: the
prompt, the path and the target, drawn in the world frame. The output directory holds
``scores.jsonl`` (one line per score, fsynced before the page hears back) and a
``manifest.json`` (stage ``score``) naming the deployment, so the report stage
(``langqd report --human-scores DIR/scores.jsonl``) knows which trajectories were scored. Run it
again on the same directory to continue: the scores already given are reloaded and every
rater goes on where they stopped.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field

from langqd.errors import ConfigError, FormatError
from langqd.evaluate import Deployment
from langqd.evaluate.human import ScoringItem, ScoringServer, ScoringSession, serve_scoring
from langqd.pipeline._deploy_stage import deployment_meta, load_deployment
from langqd.pipeline._manifest import read_manifest, require_stage
from langqd.pipeline._stage_config import StageConfig
from langqd.pipeline._stage_run import StageInput, StageRun
from langqd.pipeline._world import run_world

__all__ = ["SCORES_FILE", "ScoreStageConfig", "open_scoring", "scored_deployment", "scoring_items"]

#: The scores file of a ``score`` directory.
SCORES_FILE = "scores.jsonl"
_DEPLOY_FILES = ("cases.jsonl", "rollouts.npz", "deployment.json")


class ScoreStageConfig(StageConfig):
    """Settings of a ``score`` directory (human scoring of a deployment).

    * ``shuffle_seed``: each rater sees the items in an order shuffled with this seed and
      their name (None: the deployment's case order for everyone);
    * ``scale``: pixels per world unit of the pictures (1.0: 600 x 600 for the paper's maze).
    """

    stage: ClassVar[str] = "score"

    shuffle_seed: int | None = Field(0, ge=0, description="seed of each rater's item order (None: case order)")
    scale: float = Field(1.0, gt=0, le=4, allow_inf_nan=False, description="pixels per world unit of the pictures")


def scoring_items(deployment: Deployment) -> list[ScoringItem]:
    """One :class:`~langqd.evaluate.ScoringItem` per case: its prompt, best rollout and target (item id: case id)."""
    return [
        ScoringItem(r.case.case_id, r.case.prompt, r.trajectory, target_bd=r.case.target_bd) for r in deployment.best()
    ]


def open_scoring(
    config: ScoreStageConfig,
    deployment: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str],
    host: str = "127.0.0.1",
    port: int = 0,
) -> ScoringServer:
    """Serve the scoring page of ``deployment`` (a ``deploy`` stage directory) with its scores in ``out``.

    ``out`` is created with a ``manifest.json`` on the first call; a later call on the same
    ``out`` (same deployment and settings, else ConfigError) resumes: the scores in
    ``out/scores.jsonl`` are reloaded. Only loopback hosts are served (the page has no
    authentication); ``port=0`` picks a free port. Returns the running
    :class:`~langqd.evaluate.ScoringServer` (its ``url``; ``close()`` it when done).
    """
    deploy_dir = Path(deployment)
    require_stage(deploy_dir, "deploy", what="the deployment to score")
    layout = run_world(deploy_dir).layout  # the layout the repertoire recorded: the page draws its walls
    folder = Path(out)
    inputs = {"deployment": StageInput(deploy_dir, _DEPLOY_FILES)}
    stage = StageRun.prepare("score", config, out=folder, seed=0, resume=True, inputs=inputs)
    dep = load_deployment(deploy_dir)
    items = scoring_items(dep)
    if not stage.done:
        stage.start()
        summary: dict[str, Any] = {"items": len(items), "policy": deployment_meta(deploy_dir).get("policy")}
        stage.complete({"scores": SCORES_FILE}, summary)
    if dep.layout_name != layout.name:
        raise ConfigError(
            f"the deployment ran in layout {dep.layout_name!r}, but its repertoire recorded {layout.name!r}; "
            "re-run the deploy stage from that repertoire's run"
        )
    session = ScoringSession(
        items, folder / SCORES_FILE, layout=layout, shuffle_seed=config.shuffle_seed, scale=config.scale
    )
    return serve_scoring(session, host=host, port=port)


def scored_deployment(scores_file: str | os.PathLike[str]) -> Path:
    """The ``deploy`` directory whose rollouts the scores file of a ``score`` directory rates.

    ConfigError when the file does not sit in a ``score`` directory (written by
    ``langqd score`` / :func:`open_scoring`).
    """
    path = Path(scores_file)
    if not path.is_file():
        raise ConfigError(f"no human scores file at {path}; `langqd score --out DIR` writes DIR/{SCORES_FILE}")
    try:
        manifest = read_manifest(path.parent)
    except (ConfigError, FormatError) as exc:
        raise ConfigError(
            f"{path} is not in a `langqd score` directory ({exc}); pass the {SCORES_FILE} that `langqd score "
            "--deployment DIR --out DIR` wrote (its manifest names the deployment scored)"
        ) from None
    if manifest.stage != "score":
        raise ConfigError(f"{path.parent} is a {manifest.stage!r} directory, not a `langqd score` one")
    return manifest.input_dir("deployment")
