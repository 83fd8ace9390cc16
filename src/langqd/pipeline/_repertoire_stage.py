"""Stage ``repertoire``: Novelty Search (or MAP-Elites) runs, checkpointed, merged into one repertoire."""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import Executor
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, field_serializer, field_validator, model_validator

from langqd._core._io import atomic_write_json, read_json
from langqd._core._plugins import build, check_spec, resolve
from langqd._core._validate import check_memory
from langqd.envs import MazeConfig, MazeLayout, layout_to_json, load_layout, save_layout
from langqd.errors import ConfigError, InputError
from langqd.pipeline._executor import EXECUTOR_FIELDS, ExecutorKind, check_executor, stage_executor
from langqd.pipeline._manifest import sha256_file
from langqd.pipeline._stage_config import StageConfig
from langqd.pipeline._stage_run import StageRun
from langqd.pipeline._world import LAYOUT_FILE, EnvSettings
from langqd.qd import (
    MapElites,
    MapElitesConfig,
    NoveltySearch,
    NoveltySearchConfig,
    QDAlgorithm,
    Repertoire,
    check_qd_algorithm,
    coverage,
    evaluate_genomes,
    genome_size,
    merge,
    run,
)

__all__ = ["RepertoireStageConfig", "run_repertoire"]

#: The built-in QD algorithms of ``[repertoire] algorithm`` (it also takes plugins: see :func:`plugin_algorithm`).
BUILTIN_ALGORITHMS: tuple[str, ...] = ("novelty-search", "map-elites")


#: The :class:`~langqd.qd.MapElitesConfig` fields MAP-Elites takes from ``[repertoire]`` (shared with Novelty Search).
SHARED_FIELDS: tuple[str, ...] = tuple(
    name for name in MapElitesConfig.model_fields if name in NoveltySearchConfig.model_fields
)


def _given(value: Any) -> tuple[dict[str, Any], set[str]] | None:
    """A sub-table's values and the names set explicitly in it (None: not a table or a model: pydantic says why)."""
    if isinstance(value, MazeConfig | MapElitesConfig):  # the fields set explicitly (the rest: defaults)
        return {name: getattr(value, name) for name in value.model_fields_set}, set(value.model_fields_set)
    if isinstance(value, dict):
        return dict(value), set(value)
    return None


class RepertoireStageConfig(StageConfig, NoveltySearchConfig):
    """Settings of the ``repertoire`` stage: the QD algorithm, the maze of its episodes, how runs are merged.

    Every :class:`~langqd.qd.NoveltySearchConfig` field (the SPEC section 3 defaults), plus:

    * ``algorithm``: ``"novelty-search"`` (the paper's) or ``"map-elites"``
      (:class:`~langqd.qd.MapElites`, with the ``map_elites`` settings), or a plugin:
      ``"package.module:Factory"`` or the name of an entry point of the group
      ``langqd.qd_algorithms``, called as ``Factory(seed=..., layout=..., **algorithm_options)``
      (``layout`` only when its signature takes one) for each run; it must return a
      :class:`~langqd.qd.QDAlgorithm` whose genomes fit ``layer_sizes`` (the stage evaluates
      them with ``layer_sizes`` and ``round_actions``, for ``generations``); the other
      Novelty Search fields are not read;
    * ``algorithm_options`` (TOML table ``[repertoire.algorithm_options]``): a plugin's keyword
      arguments;
    * ``runs``: independent runs (seeds drawn from the stage seed), merged with
      :func:`~langqd.qd.merge` (the paper merged five archives: ``paper()``; ``cpu()``: one);
    * ``episode_steps``: steps per episode (400 in the paper);
    * ``checkpoint_every``: generations between checkpoints (a killed run resumes from the last);
    * ``dedupe``: how the merge drops duplicates (``"genome"``, ``"behaviour"`` or ``"none"``);
    * ``env`` (TOML table ``[env]``): :class:`~langqd.pipeline.EnvSettings`, the
      :class:`~langqd.envs.MazeConfig` of the episodes (robot, sensors) and their layout
      (``layout = "paper"``, a layout file's path, or ``"generated"`` with ``[env.generator]``).
      Its ``episode_steps`` is the stage's ``episode_steps``: set it in either table (both: they
      must agree). The stage records the layout whole (``layout.json``) for every later stage;
    * ``map_elites`` (TOML table ``[map-elites]``): the :class:`~langqd.qd.MapElitesConfig` of
      ``algorithm = "map-elites"``. Its fields shared with Novelty Search (:data:`SHARED_FIELDS`:
      ``generations``, ``layer_sizes``, ``eta``, ``k``, ...) are the ``[repertoire]`` table's: set
      them there (a different value in ``[map-elites]`` is refused).
    """

    stage: ClassVar[str] = "repertoire"
    CPU_PRESET: ClassVar[dict[str, Any]] = {"runs": 1}
    EXTRA_TABLES: ClassVar[dict[str, str]] = {"env": "env", "map-elites": "map_elites"}

    algorithm: str = Field(
        "novelty-search",
        description="the QD algorithm of each run: 'novelty-search' (the paper's), 'map-elites' or a plugin",
    )
    algorithm_options: dict[str, Any] = Field(
        default_factory=dict, description="keyword arguments of a plugin algorithm's factory"
    )
    runs: int = Field(5, ge=1, description="independent runs merged into the repertoire")
    episode_steps: int = Field(400, ge=1, description="steps per episode")
    checkpoint_every: int = Field(10, ge=1, description="generations between checkpoints")
    dedupe: Literal["genome", "behaviour", "none"] = Field("genome", description="duplicates dropped by the merge")
    env: EnvSettings = Field(default_factory=EnvSettings, description="the maze of the episodes ([env])")
    map_elites: MapElitesConfig = Field(
        default_factory=MapElitesConfig, description="MAP-Elites settings ([map-elites]) of algorithm='map-elites'"
    )
    executor: ExecutorKind = Field(
        "local", description="where genomes are evaluated: 'local' (this process) or 'dask' (a cluster)"
    )
    scheduler: str | None = Field(None, description="executor = 'dask': an existing cluster, e.g. 'tcp://host:8786'")
    workers: int | None = Field(None, ge=1, description="executor = 'dask': a local cluster of N worker processes")

    #: How the stage runs, not what it computes: a resume may change them (same repertoire either way).
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = EXECUTOR_FIELDS

    @field_validator("algorithm")
    @classmethod
    def _check_algorithm(cls, value: str) -> str:
        return check_spec("qd_algorithms", value, BUILTIN_ALGORITHMS)

    @model_validator(mode="after")
    def _check_algorithm_options(self) -> RepertoireStageConfig:
        if self.algorithm_options and self.algorithm in BUILTIN_ALGORITHMS:
            raise ValueError(
                f"algorithm_options are the keyword arguments of a plugin algorithm's factory; algorithm = "
                f"{self.algorithm!r} reads [repertoire] (and [map-elites]) instead: remove algorithm_options"
            )
        return self

    @property
    def plugin_algorithm(self) -> bool:
        """Whether ``algorithm`` names a plugin (not one of :data:`BUILTIN_ALGORITHMS`)."""
        return self.algorithm not in BUILTIN_ALGORITHMS

    @model_validator(mode="after")
    def _check_executor(self) -> RepertoireStageConfig:
        check_executor(self.executor, self.scheduler, self.workers)
        return self

    @model_validator(mode="after")
    def _check_memory(self) -> RepertoireStageConfig:
        """Refuse, before the stage starts, a run whose population and archive would not fit in memory.

        A plugin algorithm's sizes are its own: it is not estimated.
        """
        if self.plugin_algorithm:
            return self
        check_memory(self.memory_estimate(), self._size_names(), "use a smaller population, archive or grid")
        return self

    def _size_names(self) -> str:
        """The settings that size a run's arrays, as ``name = value`` (for the memory error)."""
        if self.algorithm == "map-elites":
            me = self.map_elites
            names = {"grid_shape": me.grid_shape, "initial_size": me.initial_size, "batch_size": me.batch_size}
        else:
            names = {"pop_size": self.pop_size, "offspring": self.offspring, "archive_max": self.archive_max}
        given = ", ".join(f"{name} = {value}" for name, value in names.items())
        return f"a {self.algorithm} run with {given} and episode_steps = {self.episode_steps}"

    def memory_estimate(self) -> int:
        """Bytes one run holds at its largest: one generation's rollouts plus the stored individuals.

        A stored individual keeps its genome (float64), its observations and actions (float32)
        and poses (float64) at every step; the stores double their buffers as they grow (factor 2).
        Novelty Search stores its population, children and archive (at most ``archive_max``, or
        ``archive_add`` per generation); MAP-Elites one elite per cell it can reach.
        """
        steps, obs_dim = self.episode_steps, self.layer_sizes[0]
        genes = genome_size(self.layer_sizes)
        row = 8 * genes + steps * (4 * obs_dim + 4 * 2 + 8 * 3) + 16
        rollout = steps * (obs_dim + 2 + 3) * 8
        if self.algorithm == "map-elites":
            me = self.map_elites
            batch = max(me.initial_size, me.batch_size)
            held = min(math.prod(me.grid_shape), me.initial_size + (self.generations - 1) * me.batch_size)
        else:
            batch = self.pop_size + self.offspring
            held = batch + min(self.archive_max, self.archive_add * self.generations)
        return batch * (rollout + 2 * row) + 2 * held * row

    @model_validator(mode="before")
    @classmethod
    def _reconcile(cls, data: Any) -> Any:
        """Give ``env`` the stage's ``episode_steps`` and ``map_elites`` the shared ``[repertoire]`` fields."""
        if not isinstance(data, dict):
            return data
        values = dict(data)
        fields = cls.model_fields
        env = _given(values.get("env", {}))
        if env is not None:
            env_values, env_set = env
            if "episode_steps" in env_set:
                steps = env_values["episode_steps"]
                if "episode_steps" in values and values["episode_steps"] != steps:
                    raise ValueError(
                        f"episode_steps is set twice and differs: {values['episode_steps']!r} in [repertoire], "
                        f"{steps!r} in [env]; set it once (either table)"
                    )
                values["episode_steps"] = steps
            env_values["episode_steps"] = values.get("episode_steps", fields["episode_steps"].default)
            values["env"] = env_values
        me = _given(values.get("map_elites", {}))
        if me is not None:
            me_values, me_set = me
            for name in SHARED_FIELDS:
                mine = values.get(name, fields[name].default)
                if name in me_set and _plain(me_values[name]) != _plain(mine):
                    raise ValueError(
                        f"[map-elites] {name} = {me_values[name]!r} differs from the [repertoire] table's {name} = "
                        f"{mine!r}: MAP-Elites uses the [repertoire] value of {', '.join(SHARED_FIELDS)}; set it there"
                    )
                me_values[name] = mine
            values["map_elites"] = me_values
        return values

    @field_serializer("env")
    def _env_json(self, env: EnvSettings) -> dict[str, Any]:
        unset = {"generator"} if env.layout != "generated" else set()  # read only with layout = "generated"
        return env.model_dump(mode="json", exclude={"episode_steps", *unset})  # the stage's episode_steps

    @field_serializer("map_elites")
    def _map_elites_json(self, config: MapElitesConfig) -> dict[str, Any]:
        return config.model_dump(mode="json", exclude=set(SHARED_FIELDS))  # the [repertoire] values

    def novelty_search(self) -> NoveltySearchConfig:
        """The :class:`~langqd.qd.NoveltySearchConfig` of each run."""
        return NoveltySearchConfig(**{name: getattr(self, name) for name in NoveltySearchConfig.model_fields})

    def maze(self) -> MazeConfig:
        """The robot, sensor and episode settings of the episodes (``env``, with the stage's ``episode_steps``)."""
        return self.env.maze()

    def layout(self) -> MazeLayout:
        """The layout of the episodes (``env.layout``: the paper's, a layout file's or a generated one)."""
        return self.env.build_layout()

    def qd_algorithm(self, seed: int, layout: MazeLayout | None = None) -> QDAlgorithm:
        """A fresh algorithm of one run: :class:`~langqd.qd.NoveltySearch`, :class:`~langqd.qd.MapElites` or a plugin's.

        Its BD grid covers ``bd_bounds`` when set, else the bounds of ``layout`` (default: :meth:`layout`,
        the layout of the episodes), so that every cell can be reached and the fill is of that grid.
        A plugin is built by :func:`plugin_algorithm` (a one-line ConfigError when it cannot be).
        """
        maze_layout = layout if layout is not None else self.layout()
        chosen = resolve("qd_algorithms", self.algorithm, _BUILTIN_FACTORIES, setting="[repertoire] algorithm")
        if self.algorithm in _BUILTIN_FACTORIES:
            algorithm: QDAlgorithm = chosen(self, seed, maze_layout)
            return algorithm
        return plugin_algorithm(chosen, self, seed, maze_layout)

    def evaluations_per_run(self) -> int | None:
        """Episodes one run simulates (the first generation plus ``generations - 1`` batches); None for a plugin."""
        if self.plugin_algorithm:
            return None
        if self.algorithm == "map-elites":
            return self.map_elites.initial_size + (self.generations - 1) * self.map_elites.batch_size
        return self.pop_size + (self.generations - 1) * self.offspring


def _novelty_search(config: RepertoireStageConfig, seed: int, layout: MazeLayout) -> QDAlgorithm:
    return NoveltySearch(config.novelty_search(), seed=seed, layout=layout)


def _map_elites(config: RepertoireStageConfig, seed: int, layout: MazeLayout) -> QDAlgorithm:
    return MapElites(config.map_elites, seed=seed, layout=layout)


#: The built-in algorithms by name: ``(config, seed, layout) -> QDAlgorithm``.
_BUILTIN_FACTORIES: dict[str, Callable[[RepertoireStageConfig, int, MazeLayout], QDAlgorithm]] = {
    "novelty-search": _novelty_search,
    "map-elites": _map_elites,
}


def plugin_algorithm(
    factory: Callable[..., object], config: RepertoireStageConfig, seed: int, layout: MazeLayout
) -> QDAlgorithm:
    """The algorithm a plugin ``factory`` builds: ``factory(seed=seed, layout=layout, **config.algorithm_options)``.

    ``layout`` is passed only when the factory's signature takes it. The result must be a
    :class:`~langqd.qd.QDAlgorithm`; anything else is a one-line ConfigError.
    """
    algorithm: QDAlgorithm = build(
        factory,
        spec=config.algorithm,
        setting="[repertoire] algorithm",
        protocol=QDAlgorithm,
        what="langqd.qd.QDAlgorithm (it needs ask, tell, repertoire, stats, save and a classmethod load)",
        offered={"seed": seed, "layout": layout},
        required=("seed",),
        options=config.algorithm_options,
    )
    return algorithm


def check_plugin_algorithm(config: RepertoireStageConfig, layout: MazeLayout) -> None:
    """Run :func:`~langqd.qd.check_qd_algorithm` on the plugin of ``config`` (a no-op for a built-in).

    Cheap: one generation per check on 5-step episodes of ``layout``, evaluated as the stage
    evaluates (``layer_sizes``, ``round_actions``). A failure is a one-line ConfigError naming
    ``[repertoire] algorithm``.
    """
    if not config.plugin_algorithm:
        return
    evaluate = functools.partial(
        evaluate_genomes,
        layer_sizes=config.layer_sizes,
        round_actions=config.round_actions,
        layout=layout,
        config=config.maze().model_copy(update={"episode_steps": min(5, config.episode_steps)}),
    )
    try:
        check_qd_algorithm(lambda seed: config.qd_algorithm(seed, layout), evaluate=evaluate, generations=1)
    except InputError as exc:
        raise ConfigError(f"[repertoire] algorithm = {config.algorithm!r}: {' '.join(str(exc).split())}") from exc


def _plain(value: Any) -> Any:
    """Lists and tuples compare alike (TOML gives lists, the models hold tuples)."""
    return tuple(_plain(v) for v in value) if isinstance(value, list | tuple) else value


def run_seeds(seed: int, runs: int) -> list[int]:
    """The seed of each QD run, derived from the stage seed (independent streams)."""
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(runs, dtype=np.uint32)]


def run_repertoire(
    config: RepertoireStageConfig,
    *,
    out: str | os.PathLike[str],
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
) -> Path:
    """Run ``config.runs`` Novelty Searches (or MAP-Elites runs) into ``out`` and merge them; return ``out``.

    Evaluates on ``config.executor`` (``"dask"``: the ``scheduler``'s cluster, or a local one of
    ``workers`` processes, started only if there is work left); see :func:`_run_repertoire`.
    """
    if not isinstance(config, RepertoireStageConfig):  # before reading its executor settings
        raise ConfigError(f"the repertoire stage needs its own configuration class, got {type(config).__name__}")
    with stage_executor(config.executor, config.scheduler, config.workers) as executor:
        return _run_repertoire(config, out=out, seed=seed, resume=resume, progress=progress, executor=executor)


def _run_repertoire(
    config: RepertoireStageConfig,
    *,
    out: str | os.PathLike[str],
    seed: int,
    resume: bool,
    progress: bool,
    executor: Callable[[], Executor | None],
) -> Path:
    """Run ``config.runs`` Novelty Searches (or MAP-Elites runs) into ``out`` and merge them; return ``out``.

    Writes ``layout.json`` (the layout of the episodes, :func:`~langqd.envs.save_layout`: every
    later stage reads it), ``runs/run-<i>/`` (each run's checkpoint: ``run.json`` and ``algorithm/``),
    ``history.json`` (per run: seed, archive fill per generation, seconds), ``repertoire/``
    (the merged :class:`~langqd.qd.Repertoire`) and ``manifest.json``. With ``resume``, an
    interrupted stage continues from the last checkpoint of each run and gives exactly the
    repertoire of an uninterrupted one.
    """
    stage = StageRun.prepare("repertoire", config, out=out, seed=seed, resume=resume)
    folder = stage.out
    if stage.done:
        return folder
    layout = config.layout()
    layout_path = folder / LAYOUT_FILE
    _check_resumed_layout(config, folder, layout_path, layout)
    check_plugin_algorithm(config, layout)  # a plugin's ConfigError comes before the stage starts
    stage.start()
    save_layout(layout, layout_path)
    evaluate = functools.partial(
        evaluate_genomes,
        layer_sizes=config.layer_sizes,
        round_actions=config.round_actions,
        layout=layout,
        config=config.maze(),
        executor=executor(),
    )
    repertoires, records = _run_all(config, folder, seed, evaluate, progress, layout)
    merged: Repertoire = repertoires[0] if len(repertoires) == 1 else merge(repertoires, dedupe=config.dedupe)
    merged.save(folder / "repertoire")
    summary = _repertoire_summary(config, merged, layout, layout_path, repertoires, records)
    outputs = {"repertoire": "repertoire", "history": "history.json", "runs": "runs", "layout": LAYOUT_FILE}
    stage.complete(outputs, summary)
    return folder


def _check_resumed_layout(config: RepertoireStageConfig, folder: Path, layout_path: Path, layout: MazeLayout) -> None:
    """:class:`ConfigError` when a resumed stage's episodes were made on another layout than ``[env]`` gives now."""
    if layout_path.is_file() and layout_to_json(load_layout(layout_path)) != layout_to_json(layout):
        raise ConfigError(
            f"cannot resume {folder}: its episodes were made on the layout in {layout_path} "
            f"({load_layout(layout_path).name!r}), but [env] layout = {config.env.layout!r} now gives another "
            f"({layout.name!r}); resume with the same layout or use a new output directory"
        )


def _run_all(
    config: RepertoireStageConfig,
    folder: Path,
    seed: int,
    evaluate: Callable[..., Any],
    progress: bool,
    layout: MazeLayout,
) -> tuple[list[Repertoire], list[dict[str, Any]]]:
    """Run (or resume) every QD run in turn, recording each in ``history.json``; their repertoires and records."""
    history_path = folder / "history.json"
    done: dict[str, Any] = {}
    if history_path.exists():
        done = {str(r["run"]): r for r in read_json(history_path, what="repertoire history")["runs"]}
    repertoires: list[Repertoire] = []
    records: list[dict[str, Any]] = []
    for index, run_seed in enumerate(run_seeds(seed, config.runs)):
        started = time.perf_counter()
        result = run(
            config.qd_algorithm(run_seed, layout),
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
        record: dict[str, Any] = {
            "run": index,
            "seed": run_seed,
            "fill": [float(s.fill) for s in result.history],
            "seconds": seconds,
        }
        if config.plugin_algorithm:  # the built-ins' count follows from their settings
            record["evaluations"] = result.history[-1].evaluations if result.history else 0
        records.append(record)
        atomic_write_json(history_path, {"runs": records})
    return repertoires, records


def _repertoire_summary(
    config: RepertoireStageConfig,
    merged: Repertoire,
    layout: MazeLayout,
    layout_path: Path,
    repertoires: list[Repertoire],
    records: list[dict[str, Any]],
) -> dict[str, Any]:
    """The repertoire stage's manifest summary: the merged archive, the layout, the runs and their cost."""
    per_run = config.evaluations_per_run()
    if per_run is None:  # a plugin: the episodes its runs told (the last generation's count)
        robot_steps = sum(int(r.get("evaluations", 0)) for r in records) * config.episode_steps
    else:
        robot_steps = config.runs * per_run * config.episode_steps
    return {
        "algorithm": config.algorithm,
        "elites": len(merged),
        "coverage": float(coverage(merged, layout)),
        "layout": layout.name,
        "layout_sha256": sha256_file(layout_path),
        "objects": [o.name for o in layout.objects],
        "runs": config.runs,
        "run_seeds": [r["seed"] for r in records],
        "run_elites": [len(r) for r in repertoires],
        "generations": config.generations,
        "episode_steps": config.episode_steps,
        "robot_steps": robot_steps,
        "search_seconds": round(sum(float(r["seconds"]) for r in records), 3),
    }
