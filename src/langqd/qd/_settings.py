"""The settings the built-in algorithms' shared base reads (a Protocol both configs meet), and the default BD box."""

from __future__ import annotations

from typing import Any, Protocol

from langqd.qd._descriptors import Descriptor

__all__ = ["PAPER_BD_BOUNDS", "AskTellSettings"]

#: The behaviour space of the paper's maze, the bounds of an algorithm given neither bounds nor a layout.
PAPER_BD_BOUNDS: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (600.0, 600.0))


class AskTellSettings(Protocol):
    """The settings :class:`AskTellBase` reads, so that it reads them typed.

    Both built-in configs have them: the MLP and mutation settings of their shared base
    (``_EvolutionSettings``) and the novelty estimate's ``k`` and ``exclude_self`` (for their archives), which each
    declares itself (they come at different places in the two configs' saved JSON). Read-only
    properties, because the configs are frozen pydantic models.
    """

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        """MLP layer sizes (inputs, hidden..., 2)."""
        ...

    @property
    def genome_bounds(self) -> tuple[float, float]:
        """Every gene stays in [low, high]."""
        ...

    @property
    def eta(self) -> float:
        """Distribution index of the polynomial bounded mutation."""
        ...

    @property
    def mutation_prob(self) -> float:
        """Per-gene mutation probability."""
        ...

    @property
    def k(self) -> int:
        """Nearest neighbours in the novelty estimate."""
        ...

    @property
    def exclude_self(self) -> bool:
        """Whether novelty ignores an individual's zero distance to itself."""
        ...

    @property
    def descriptor(self) -> Descriptor:
        """What the search compares: ``"final"`` (the final position) or ``"route"``."""
        ...

    @property
    def route_points(self) -> int:
        """Positions a ``"route"`` descriptor reads."""
        ...

    @property
    def bd_bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """``(low, high)`` of the behaviour space the grid covers (None: the layout's)."""
        ...

    def model_dump(self, *, mode: str = ...) -> dict[str, Any]:
        """The settings as a dict (pydantic's ``model_dump``; ``mode="json"`` for checkpoints)."""
        ...

    def model_dump_json(self) -> str:
        """The settings as JSON (the repertoire's ``config_json`` provenance)."""
        ...
