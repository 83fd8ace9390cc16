"""The maze of a run: chosen by the repertoire stage (``[env]``), recorded whole, read back by every later stage.

The repertoire stage's ``[env]`` table (:class:`EnvSettings`) holds the robot and sensor
settings (:class:`~langqd.envs.MazeConfig`) and the layout: ``layout = "paper"`` (the paper's
maze, the default), the path of a layout file (``docs/formats.md``, "Layout files") or
``"generated"`` (:func:`~langqd.envs.generate_maze` with the ``[env.generator]`` settings,
:class:`GeneratorSettings`). The stage writes the layout it used as ``layout.json`` beside
its repertoire (manifest output ``layout``, its name and SHA-256 in the summary); later
stages find it through their inputs (:func:`run_world`) and never assume a default. A stage
directory made before layouts were recorded (no ``layout`` output) is the paper's maze:
:func:`run_world` says so in one place, :data:`LEGACY_LAYOUT`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from langqd.envs import MazeConfig, MazeLayout, generate_maze, layout_to_json, load_layout, paper_layout
from langqd.errors import ConfigError, LangQDError
from langqd.pipeline._manifest import find_upstream, read_manifest

__all__ = [
    "LAYOUT_FILE",
    "LEGACY_LAYOUT",
    "EnvSettings",
    "GeneratorSettings",
    "RunWorld",
    "repertoire_files",
    "run_world",
    "same_world",
]

#: The file the repertoire stage writes the layout of its episodes to (and its manifest output key ``layout``).
LAYOUT_FILE = "layout.json"
#: What a repertoire directory without a recorded layout (written by langqd before layouts were recorded) used.
LEGACY_LAYOUT = "paper"


class GeneratorSettings(BaseModel):
    """The ``[env.generator]`` table: the :func:`~langqd.envs.generate_maze` arguments of ``layout = "generated"``.

    ``rows`` x ``cols`` cells, ``loops`` extra openings, ``seed``, the geometry (``world_size``,
    ``border``, ``wall_thickness``), ``objects`` (a count taken from the built-in household list,
    or a list of names), ``tile_colors`` (rows of colour names; None: the paper's 3 x 3),
    ``start_cell`` (``[row, col]``; None: the bottom-left cell) and ``name`` (None: derived from
    the settings). The robot radius is ``[env] robot_radius``.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    rows: int = Field(5, ge=2, description="cell rows")
    cols: int = Field(5, ge=2, description="cell columns")
    loops: int = Field(0, ge=0, description="walls removed after carving (cycles)")
    seed: int = Field(0, ge=0, description="seed of the maze")
    world_size: float = Field(600.0, gt=0, allow_inf_nan=False, description="side of the world square")
    border: float = Field(30.0, gt=0, allow_inf_nan=False, description="outer wall thickness")
    wall_thickness: float = Field(18.0, gt=0, allow_inf_nan=False, description="interior wall thickness")
    objects: int | tuple[str, ...] = Field(12, description="object count (household list) or object names")
    tile_colors: tuple[tuple[str, ...], ...] | None = Field(None, description="tile colour rows (None: the paper's)")
    start_cell: tuple[int, int] | None = Field(None, description="[row, col] of the start (None: bottom-left)")
    name: str | None = Field(None, min_length=1, description="the layout's name (None: derived)")

    def build(self, robot_radius: float) -> MazeLayout:
        """The generated layout (a :class:`ConfigError` names the bad setting)."""
        colors: dict[str, Any] = {} if self.tile_colors is None else {"tile_colors": self.tile_colors}
        try:
            return generate_maze(
                self.rows,
                self.cols,
                loops=self.loops,
                seed=self.seed,
                world_size=self.world_size,
                border=self.border,
                wall_thickness=self.wall_thickness,
                objects=self.objects if isinstance(self.objects, int) else list(self.objects),
                robot_radius=robot_radius,
                start_cell=self.start_cell,
                name=self.name,
                **colors,
            )
        except LangQDError as exc:
            raise ConfigError(f"invalid [env.generator] settings: {exc}") from None


class EnvSettings(MazeConfig):
    """The repertoire stage's ``[env]`` table: robot and sensors (:class:`~langqd.envs.MazeConfig`) and the layout.

    * every :class:`~langqd.envs.MazeConfig` field (``laser_angles_deg``, ``laser_range``,
      ``robot_radius``, ...): what :meth:`maze` returns;
    * ``layout``: ``"paper"`` (the paper's maze), ``"generated"`` (``generator``) or the path of
      a layout file (relative paths: from the working directory);
    * ``generator`` (TOML ``[env.generator]``): :class:`GeneratorSettings`, read only with
      ``layout = "generated"`` (setting it with another layout is refused; written back only then).
    """

    layout: str = Field("paper", min_length=1, description="'paper', 'generated' or the path of a layout file")
    generator: GeneratorSettings = Field(
        default_factory=GeneratorSettings, description="[env.generator]: settings of layout='generated'"
    )

    @field_validator("layout")
    @classmethod
    def _check_layout(cls, value: str) -> str:
        if value not in ("paper", "generated") and not Path(value).is_file():
            raise ValueError(
                f"neither 'paper', 'generated' nor an existing layout file (looked for {Path(value).resolve()}); "
                "write one with `langqd layout generate --out FILE`"
            )
        return value

    @field_validator("generator")
    @classmethod
    def _check_generator(cls, value: GeneratorSettings, info: ValidationInfo) -> GeneratorSettings:
        layout = info.data.get("layout")
        if layout is not None and layout != "generated":  # only runs when [env.generator] is given
            raise ValueError(
                f"[env.generator] is only read with layout = 'generated', but layout = {layout!r}; "
                "set layout = 'generated' or remove the [env.generator] table"
            )
        return value

    def maze(self) -> MazeConfig:
        """The robot, sensor and episode settings alone (a plain :class:`~langqd.envs.MazeConfig`)."""
        return MazeConfig(**{name: getattr(self, name) for name in MazeConfig.model_fields})

    def build_layout(self) -> MazeLayout:
        """The layout these settings choose (a bad layout file raises :class:`~langqd.errors.LayoutError`)."""
        if self.layout == "paper":
            return paper_layout()
        if self.layout == "generated":
            return self.generator.build(self.robot_radius)
        return load_layout(self.layout)


def _maze_of(config: dict[str, Any], steps: int, where: Path) -> MazeConfig:
    env = {k: v for k, v in dict(config.get("env") or {}).items() if k in MazeConfig.model_fields}
    try:
        return MazeConfig.model_validate({**env, "episode_steps": steps})
    except ValueError as exc:
        raise ConfigError(f"{where}: its recorded [env] settings are not valid ({exc}); re-run the stage") from None


@dataclass(frozen=True, slots=True)
class RunWorld:
    """The maze a run's episodes were made in: its layout, robot and sensor settings, and where they were read."""

    layout: MazeLayout
    maze: MazeConfig
    repertoire: Path
    recorded: bool  # False: an old repertoire directory without a layout file, taken as the paper's maze

    def same_as(self, other: RunWorld) -> bool:
        """Whether both have the very same layout (whole, not just the name) and robot and sensor settings."""
        return layout_to_json(self.layout) == layout_to_json(other.layout) and self.maze == other.maze

    def describe(self) -> str:
        """``layout 'name' (N objects), L lasers`` for messages."""
        lasers = ", ".join(f"{a:g}" for a in self.maze.laser_angles_deg)
        return (
            f"layout {self.layout.name!r} ({len(self.layout.objects)} objects), lasers [{lasers}] deg, "
            f"range {self.maze.laser_range:g}, from {self.repertoire}"
        )


def run_world(directory: str | os.PathLike[str]) -> RunWorld:
    """The maze of the run ``directory`` belongs to: what its ``repertoire`` stage (up its inputs) recorded.

    ``directory`` is any stage directory (or the repertoire one itself). A repertoire directory
    without a recorded layout (made before layouts were recorded) is taken as the paper's maze
    (:data:`LEGACY_LAYOUT`); its ``[env]`` robot and sensor settings are read from its manifest.
    """
    rep_dir = find_upstream(directory, "repertoire")
    manifest = read_manifest(rep_dir)
    steps = int(manifest.config.get("episode_steps", manifest.summary.get("episode_steps", 400)))
    maze = _maze_of(manifest.config, steps, rep_dir)
    if "layout" in manifest.outputs:
        return RunWorld(load_layout(manifest.output("layout")), maze, rep_dir, True)
    return RunWorld(paper_layout(), maze, rep_dir, False)


def same_world(directories: Sequence[str | os.PathLike[str]], *, what: str) -> RunWorld:
    """The one maze all ``directories`` were made in; a :class:`ConfigError` when two differ.

    ``what`` names the inputs in the message (``"the evaluations"``).
    """
    worlds = [run_world(d) for d in directories]
    for directory, world in zip(directories, worlds, strict=True):
        if not world.same_as(worlds[0]):
            raise ConfigError(
                f"{what} were made on two different mazes: {directories[0]} on {worlds[0].describe()}, "
                f"{directory} on {world.describe()}; give inputs of one maze (one repertoire's layout and "
                "[env] settings)"
            )
    return worlds[0]


def repertoire_files(directory: str | os.PathLike[str]) -> tuple[str, ...]:
    """The files of a repertoire stage directory a later stage reads (hashed into its manifest).

    The repertoire itself and, when recorded, its layout file.
    """
    files = ("repertoire/repertoire.json", "repertoire/repertoire.npz")
    return (*files, LAYOUT_FILE) if (Path(directory) / LAYOUT_FILE).is_file() else files
