"""Robot and episode configuration of the semantic maze (ENV.md sections 1-3)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from langqd._core._validate import check_memory

__all__ = ["MazeConfig", "Perturbation"]


class Perturbation(BaseModel):
    """A push: after ``step`` moves, every robot is displaced by ``distance`` world units, heading kept.

    Each robot's direction is drawn uniformly from ``seed`` (robot i of a simulator always gets
    the same one); if the robot would land against a wall there, the next of 16 evenly spaced
    directions is tried, then the same at half the distance; a robot with no free landing place
    is left where it is. Sensors are read at the new place, so the next observation shows it,
    but nothing tells the robot it moved: a policy that dead-reckons keeps its old belief, a
    replayed controller simply continues from the new place. Tests how a policy recovers
    (``bench/reproduce.py``'s T4).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    step: int = Field(100, ge=1, description="moves before the push (the push happens between step and step + 1)")
    distance: float = Field(30.0, gt=0, description="how far each robot is pushed (world units)")
    seed: int = Field(0, ge=0, description="seeds the push directions")


class MazeConfig(BaseModel):
    """Robot, sensor and episode settings; the defaults are the paper's (original code's) values.

    The paper's text says lasers at 0 and +-90 degrees, its released code uses +45, 0 and -45
    (in that order): the code's values are the default, ``laser_angles_deg`` changes them.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    robot_radius: float = Field(10.0, gt=0, description="robot disc radius (world units)")
    wheel_base: float | None = Field(None, gt=0, description="distance between the wheels; None means 2 x robot_radius")
    max_wheel_speed: float = Field(4.0, gt=0, description="wheel displacements are clipped to +-this per step")
    laser_angles_deg: tuple[float, ...] = Field(
        (45.0, 0.0, -45.0), min_length=1, description="laser directions relative to the heading"
    )
    laser_range: float = Field(100.0, gt=0, description="laser range; no hit reads as the range")
    episode_steps: int = Field(400, ge=1, description="steps per episode (truncation)")
    collision: Literal["pixel", "disc"] = Field(
        "pixel",
        description=(
            "'pixel' reproduces the original's bitmap collision exactly (the 29 pixels of a "
            "3-pixel disc around the rounded centre, tested against the walls); 'disc' tests the "
            "robot's true disc analytically against the wall rectangles"
        ),
    )
    pixel_size: float | None = Field(
        None,
        gt=0,
        description="bitmap pixel size for collision='pixel'; None means world/annotation size (3)",
    )
    backend: Literal["auto", "numpy", "numba"] = Field(
        "auto",
        description=(
            "'numpy' (the reference, always available), 'numba' (one compiled loop over the robots, 2-4x "
            "faster, needs the 'fast' extra and collision='pixel'), or 'auto': numba when it is installed "
            "and the model allows it, else numpy (both give the same trajectories)"
        ),
    )
    first_observation: Literal["fresh", "stale"] = Field(
        "fresh",
        description=(
            "'fresh' computes the sensors at the start pose; 'stale' returns what a freshly built "
            "original env returns: all lasers at range, bumpers off"
        ),
    )

    perturbation: Perturbation | None = Field(
        None, description="a push of every robot during the episode (None: the paper's undisturbed maze)"
    )

    @field_validator("laser_angles_deg")
    @classmethod
    def _finite_angles(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if not all(math.isfinite(a) and -360.0 <= a <= 360.0 for a in value):
            raise ValueError(f"laser angles must be finite degrees in [-360, 360], got {value}")
        return value

    @model_validator(mode="after")
    def _episode_fits(self) -> MazeConfig:
        """Refuse an episode whose buffers alone would exhaust the memory (a clear error, before any allocation)."""
        per_step = (self.obs_dim + 5) * 8  # one robot's observations, actions (2) and poses (3), float64
        check_memory(
            self.episode_steps * per_step,
            f"one robot's episode of episode_steps = {self.episode_steps}",
            "use fewer steps per episode",
        )
        return self

    @property
    def effective_wheel_base(self) -> float:
        """The wheel base actually used (``2 * robot_radius`` unless set)."""
        return self.wheel_base if self.wheel_base is not None else 2.0 * self.robot_radius

    @property
    def n_lasers(self) -> int:
        """Number of laser range finders."""
        return len(self.laser_angles_deg)

    @property
    def obs_dim(self) -> int:
        """Observation size: the lasers then the left and right bumpers."""
        return self.n_lasers + 2
