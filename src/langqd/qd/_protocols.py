"""The extension point for QD algorithms: the ask/tell Protocol and its per-generation record.

:class:`QDAlgorithm` is all that :func:`langqd.qd.run` needs from an algorithm and all that
:func:`langqd.qd.check_qd_algorithm` checks; the built-in algorithms implement it through the
shared base in ``_base.py`` (their column store is ``_store.py``, the elite columns ``_columns.py``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from langqd._core._types import FloatArray
from langqd.envs import Rollouts
from langqd.errors import FormatError
from langqd.qd._repertoire import Repertoire

if TYPE_CHECKING:
    from typing import Self

__all__ = ["GenerationStats", "QDAlgorithm"]


@dataclass(frozen=True, slots=True)
class GenerationStats:
    """What one generation of a QD algorithm did; ``qd.run`` keeps one per generation.

    ``generation`` counts completed ask/tell rounds (1 after the first ``tell``; 0 before any).
    ``archive_size`` is the repertoire's size, ``fill`` the fraction of the algorithm's grid
    cells that hold at least one repertoire BD (MAP-Elites: its own grid; Novelty Search: a
    reporting grid over the BD bounds). ``mean_novelty`` / ``max_novelty`` are over the
    individuals scored in this generation (NaN before the first ``tell``), ``evaluations`` is
    the cumulative number of genomes told.
    """

    generation: int
    archive_size: int
    fill: float
    mean_novelty: float
    max_novelty: float
    evaluations: int

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN novelties become ``None``)."""
        out = asdict(self)
        for key in ("mean_novelty", "max_novelty", "fill"):
            if not math.isfinite(out[key]):
                out[key] = None
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GenerationStats:
        """Inverse of :meth:`to_json`."""
        try:
            return cls(
                generation=int(data["generation"]),
                archive_size=int(data["archive_size"]),
                fill=float("nan") if data["fill"] is None else float(data["fill"]),
                mean_novelty=float("nan") if data["mean_novelty"] is None else float(data["mean_novelty"]),
                max_novelty=float("nan") if data["max_novelty"] is None else float(data["max_novelty"]),
                evaluations=int(data["evaluations"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"malformed generation stats {data!r}: {exc}") from exc


@runtime_checkable
class QDAlgorithm(Protocol):
    """A QD algorithm that :func:`langqd.qd.run` can drive; the caller owns evaluation (pyribs style).

    The contract (checked by :func:`langqd.qd.check_qd_algorithm`):

    * ``ask()`` returns (n, G) float genomes to evaluate; calling it twice without ``tell``
      raises (ask and tell alternate).
    * ``tell(genomes, rollouts)`` receives exactly the genomes of the last ``ask`` and their
      :class:`langqd.envs.Rollouts` (one episode per genome, same order); ``tell`` without a
      pending ``ask`` raises.
    * ``repertoire()`` returns the current :class:`langqd.qd.Repertoire` (a frozen snapshot).
    * ``stats()`` returns the :class:`GenerationStats` of the last completed generation.
    * ``save(directory)`` writes the full state atomically (no pickle) and ``load(directory)``
      restores it so that continuing gives exactly what an uninterrupted run gives.
    * The same seed gives the same sequence of asks and the same repertoire.
    """

    def ask(self) -> FloatArray:
        """Genomes (n, G) to evaluate next."""
        ...

    def tell(self, genomes: FloatArray, rollouts: Rollouts) -> None:
        """Hand back the genomes of the last ``ask`` with their rollouts."""
        ...

    def repertoire(self) -> Repertoire:
        """The current repertoire."""
        ...

    def stats(self) -> GenerationStats:
        """Statistics of the last completed generation."""
        ...

    def save(self, directory: str | Path) -> None:
        """Write the whole state into ``directory`` atomically."""
        ...

    @classmethod
    def load(cls, directory: str | Path) -> Self:
        """Restore an algorithm saved by :meth:`save`."""
        ...
