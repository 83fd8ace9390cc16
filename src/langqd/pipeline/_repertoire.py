"""Stage ``repertoire``: one or several Novelty Search runs, checkpointed, merged into one repertoire."""

from __future__ import annotations

import functools
import os
import time
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from langqd._core._io import atomic_write_json, read_json
from langqd.envs import MazeConfig, paper_layout
from langqd.pipeline._config import StageConfig
from langqd.pipeline._manifest import StageRun
from langqd.qd import NoveltySearch, NoveltySearchConfig, Repertoire, coverage, evaluate_genomes, merge, run

__all__ = ["RepertoireStageConfig", "run_repertoire"]


class RepertoireStageConfig(StageConfig, NoveltySearchConfig):
    """Settings of the ``repertoire`` stage: the Novelty Search fields and how runs are merged.

    Every :class:`~langqd.qd.NoveltySearchConfig` field (the SPEC section 3 defaults), plus:

    * ``runs``: independent Novelty Search runs (seeds drawn from the stage seed), merged
      with :func:`~langqd.qd.merge` (the paper merged five archives: ``paper()``; ``cpu()``: one);
    * ``episode_steps``: steps per episode (400 in the paper);
    * ``checkpoint_every``: generations between checkpoints (a killed run resumes from the last);
    * ``dedupe``: how the merge drops duplicates (``"genome"``, ``"behaviour"`` or ``"none"``).
    """

    stage: ClassVar[str] = "repertoire"
    CPU_PRESET: ClassVar[dict[str, Any]] = {"runs": 1}

    runs: int = Field(5, ge=1, description="independent Novelty Search runs merged into the repertoire")
    episode_steps: int = Field(400, ge=1, description="steps per episode")
    checkpoint_every: int = Field(10, ge=1, description="generations between checkpoints")
    dedupe: Literal["genome", "behaviour", "none"] = Field("genome", description="duplicates dropped by the merge")

    def novelty_search(self) -> NoveltySearchConfig:
        """The :class:`~langqd.qd.NoveltySearchConfig` of each run."""
        return NoveltySearchConfig(**{name: getattr(self, name) for name in NoveltySearchConfig.model_fields})

    def maze(self) -> MazeConfig:
        """The maze settings of the episodes."""
        return MazeConfig(episode_steps=self.episode_steps)


def run_seeds(seed: int, runs: int) -> list[int]:
    """The seed of each Novelty Search run, derived from the stage seed (independent streams)."""
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(runs, dtype=np.uint32)]


def run_repertoire(
    config: RepertoireStageConfig,
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Run ``config.runs`` Novelty Searches into ``out`` and merge them; return ``out``.

    Writes ``runs/run-<i>/`` (each run's checkpoint: ``run.json`` and ``algorithm/``),
    ``history.json`` (per run: seed, archive fill per generation, seconds), ``repertoire/``
    (the merged :class:`~langqd.qd.Repertoire`) and ``manifest.json``. With ``resume``, an
    interrupted stage continues from the last checkpoint of each run and gives exactly the
    repertoire of an uninterrupted one.
    """
    stage = StageRun.prepare("repertoire", config, out=out, seed=seed, resume=resume)
    folder = stage.out
    if stage.done:
        return folder
    stage.start()
    ns = config.novelty_search()
    evaluate = functools.partial(
        evaluate_genomes, layer_sizes=ns.layer_sizes, round_actions=ns.round_actions, config=config.maze()
    )
    history_path = folder / "history.json"
    done: dict[str, Any] = {}
    if history_path.exists():
        done = {str(r["run"]): r for r in read_json(history_path, what="repertoire history")["runs"]}
    repertoires: list[Repertoire] = []
    records: list[dict[str, Any]] = []
    for index, run_seed in enumerate(run_seeds(seed, config.runs)):
        started = time.perf_counter()
        result = run(
            NoveltySearch(ns, seed=run_seed),
            generations=config.generations,
            evaluate=evaluate,
            checkpoint_dir=folder / "runs" / f"run-{index}",
            checkpoint_every=config.checkpoint_every,
            progress=progress,
        )
        repertoires.append(result.repertoire)
        previous = done.get(str(index))
        seconds = time.perf_counter() - started
        if previous is not None and result.resumed_from == config.generations:
            seconds = float(previous["seconds"])
        records.append(
            {"run": index, "seed": run_seed, "fill": [float(s.fill) for s in result.history], "seconds": seconds}
        )
        atomic_write_json(history_path, {"runs": records})
    merged: Repertoire = repertoires[0] if len(repertoires) == 1 else merge(repertoires, dedupe=config.dedupe)
    merged.save(folder / "repertoire")
    robot_steps_per_run = (config.pop_size + (config.generations - 1) * config.offspring) * config.episode_steps
    summary = {
        "elites": len(merged),
        "coverage": float(coverage(merged, paper_layout())),
        "runs": config.runs,
        "run_seeds": [r["seed"] for r in records],
        "run_elites": [len(r) for r in repertoires],
        "generations": config.generations,
        "episode_steps": config.episode_steps,
        "robot_steps": config.runs * robot_steps_per_run,
        "search_seconds": round(sum(float(r["seconds"]) for r in records), 3),
    }
    stage.complete({"repertoire": "repertoire", "history": "history.json", "runs": "runs"}, summary)
    return folder
