"""Configurations of the built-in QD algorithms (SPEC section 3 defaults)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from langqd._core._validate import check_memory
from langqd.qd._descriptors import Descriptor
from langqd.qd._mlp_policy import DEFAULT_LAYER_SIZES, genome_size

__all__ = ["MapElitesConfig", "NoveltySearchConfig"]


def _check_layers(value: tuple[int, ...]) -> tuple[int, ...]:
    if len(value) < 2 or any(s < 1 for s in value):
        raise ValueError(f"layer_sizes must list >= 2 positive sizes (inputs, ..., outputs), got {value}")
    if value[-1] != 2:
        raise ValueError(f"the last layer must have 2 units (left and right wheel), got layer_sizes={value}")
    return value


def _check_genome_bounds(value: tuple[float, float]) -> tuple[float, float]:
    low, high = value
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f"genome_bounds must be finite (low, high) with low < high, got {value}")
    return value


BDBounds = tuple[tuple[float, ...], tuple[float, ...]]


def _check_bd_bounds(value: BDBounds | None, cells: tuple[int, ...], name: str) -> None:
    """``bd_bounds`` (when set) is a finite box ``(low, high)`` with one side per grid dimension of ``name``."""
    if value is None:
        return
    low, high = value
    if (
        len(low) != len(cells)
        or len(high) != len(cells)
        or not all(math.isfinite(a) and math.isfinite(b) and a < b for a, b in zip(low, high, strict=True))
    ):
        raise ValueError(
            f"bd_bounds must be finite (low, high) with one value per dimension of {name} = {cells} and "
            f"low < high, got {value}"
        )


def _check_generation_memory(individuals: int, layer_sizes: tuple[int, ...], what: str) -> None:
    """Refuse a generation whose genomes alone (float64, several copies while mutating) would exhaust the memory."""
    check_memory(
        4 * 8 * individuals * genome_size(layer_sizes),
        what,
        "the genomes of one generation must fit in memory; use a smaller population",
    )


class _EvolutionSettings(BaseModel):
    """Settings shared by the built-in algorithms: the MLP controllers and their mutation."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    eta: float = Field(5.0, ge=0.0, description="distribution index of the polynomial bounded mutation")
    mutation_prob: float = Field(0.1, ge=0.0, le=1.0, description="per-gene mutation probability")
    genome_bounds: tuple[float, float] = Field((-1.0, 1.0), description="every gene stays in [low, high]")
    generations: int = Field(1000, ge=1, description="default number of generations for qd.run")
    layer_sizes: tuple[int, ...] = Field(DEFAULT_LAYER_SIZES, description="MLP layer sizes (inputs, hidden..., 2)")
    round_actions: bool = Field(True, description="round the MLP's wheel commands to one decimal (as the original)")
    descriptor: Descriptor = Field(
        "final",
        description=(
            "what the search compares: 'final' (the paper's BD, the final position) or 'route' (positions "
            "at route_points evenly spaced times, so routes to one end place count as different behaviours)"
        ),
    )
    route_points: int = Field(
        4, ge=2, le=16, description="positions a 'route' descriptor reads (the last is the final position)"
    )

    @field_validator("layer_sizes")
    @classmethod
    def _layers(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        return _check_layers(value)

    @field_validator("genome_bounds")
    @classmethod
    def _bounds(cls, value: tuple[float, float]) -> tuple[float, float]:
        return _check_genome_bounds(value)


class NoveltySearchConfig(_EvolutionSettings):
    """Novelty Search settings; the defaults are the original run's (SPEC section 3).

    One generation: ``offspring`` children are made by mutating parents drawn uniformly (with
    replacement) from the population; parents + children are scored by novelty against
    archive + parents + children; the ``pop_size`` most novel survive; ``archive_add`` of the
    parents + children join the archive if their novelty is above ``novelty_threshold``.
    The very first generation is ``pop_size`` uniform random genomes.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    pop_size: int = Field(50, ge=1, description="population size mu (the survivors of each generation)")
    offspring: int = Field(50, ge=1, description="children per generation lambda")
    k: int = Field(15, ge=1, description="nearest neighbours in the novelty estimate")
    exclude_self: bool = Field(
        True,
        description=(
            "drop each individual's zero distance to itself (it is in the reference set), so novelty "
            "averages k other individuals; the original averages k - 1 (set k=14 to match it)"
        ),
    )
    archive_add: int = Field(6, ge=0, description="candidates considered for the archive per generation")
    archive_add_mode: Literal["random", "most_novel"] = Field(
        "random", description="'random' (original): a uniform sample of parents + children; 'most_novel': the top ones"
    )
    novelty_threshold: float = Field(
        0.0,
        ge=0.0,
        description=(
            "a candidate joins the archive only if its novelty is strictly above this; the default 0 "
            "keeps everything except individuals whose k neighbours all sit exactly on its BD"
        ),
    )
    archive_max: int = Field(10_000, ge=1, description="archive capacity")
    archive_removal: Literal["random", "oldest"] = Field(
        "random", description="how an over-full archive is cut back to archive_max (the original: random)"
    )
    stats_cells: tuple[int, ...] = Field(
        (50, 50), description="grid used only to report the archive's fill (fraction of cells holding a BD)"
    )
    bd_bounds: BDBounds | None = Field(
        None,
        description=(
            "(low, high) of the behaviour space the stats grid covers; None: the layout's bd_bounds "
            "(the paper maze's [0, 600]^2 when no layout is given)"
        ),
    )

    @field_validator("stats_cells")
    @classmethod
    def _cells(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(value) < 1 or any(c < 1 for c in value):
            raise ValueError(f"stats_cells must be >= 1 cells per dimension, got {value}")
        return value

    @model_validator(mode="after")
    def _sizes(self) -> NoveltySearchConfig:
        if self.archive_add > self.pop_size + self.offspring:
            raise ValueError(
                f"archive_add={self.archive_add} exceeds pop_size + offspring = {self.pop_size + self.offspring}: "
                "the archive candidates are drawn from the parents and children"
            )
        _check_bd_bounds(self.bd_bounds, self.stats_cells, "stats_cells")
        _check_generation_memory(
            self.pop_size + self.offspring,
            self.layer_sizes,
            f"pop_size = {self.pop_size} and offspring = {self.offspring}",
        )
        return self


class MapElitesConfig(_EvolutionSettings):
    """MAP-Elites settings: a grid over the behaviour space holding one elite per cell.

    The first generation is ``initial_size`` uniform random genomes; later ones are
    ``batch_size`` mutants of elites drawn uniformly (with replacement) from the occupied cells.
    With ``fitness=None`` (the default: the maze task has no fitness) a cell keeps its first
    occupant; with ``fitness="novelty"`` a newcomer replaces the occupant when its novelty
    (against the elites and the batch) is higher.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    cells: tuple[int, ...] = Field(
        (50, 50), description="grid cells per behaviour dimension (of the final position when descriptor='route')"
    )
    route_cells: int = Field(
        4,
        ge=1,
        description=(
            "descriptor='route': cells per axis of each earlier route point (the grid is route_cells^2 per "
            "earlier point times cells for the final position)"
        ),
    )
    batch_size: int = Field(50, ge=1, description="children per generation")
    initial_size: int = Field(50, ge=1, description="uniform random genomes in the first generation")
    fitness: Literal["novelty"] | None = Field(
        None, description="None: keep a cell's first occupant; 'novelty': keep the most novel"
    )
    k: int = Field(15, ge=1, description="nearest neighbours in the novelty estimate (stats and fitness)")
    exclude_self: bool = Field(True, description="novelty ignores the individual's zero distance to itself")
    bd_bounds: BDBounds | None = Field(
        None,
        description=(
            "(low, high) of the behaviour space the grid covers; None: the layout's bd_bounds "
            "(the paper maze's [0, 600]^2 when no layout is given)"
        ),
    )

    @field_validator("cells")
    @classmethod
    def _cells(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(value) < 1 or any(c < 1 for c in value):
            raise ValueError(f"cells must be >= 1 per behaviour dimension, got {value}")
        return value

    @property
    def grid_shape(self) -> tuple[int, ...]:
        """Cells per dimension of the whole grid: ``cells``, preceded by the earlier route points' cells."""
        if self.descriptor == "final":
            return self.cells
        return (self.route_cells,) * (2 * (self.route_points - 1)) + self.cells

    @model_validator(mode="after")
    def _sizes(self) -> MapElitesConfig:
        if self.descriptor == "route" and len(self.cells) != 2:
            raise ValueError(f"descriptor='route' grids the final position with cells=(nx, ny); got cells={self.cells}")
        _check_bd_bounds(self.bd_bounds, self.cells, "cells")
        _check_generation_memory(
            max(self.initial_size, self.batch_size),
            self.layer_sizes,
            f"initial_size = {self.initial_size} and batch_size = {self.batch_size}",
        )
        check_memory(
            2 * 8 * math.prod(self.grid_shape),
            f"a grid of cells = {self.grid_shape}",
            "the grid's cell table must fit in memory; use fewer cells",
        )
        return self
