"""The emitter part of the built-in algorithms: parent selection and mutation, producing the next genomes."""

from __future__ import annotations

import numpy as np

from langqd._core._types import Float64Array
from langqd.qd._operators import polynomial_bounded_mutation, uniform_genomes
from langqd.qd._store import ColumnStore

__all__ = ["MutationEmitter"]


class MutationEmitter:
    """Proposes genomes: uniform random ones to start, then polynomial bounded mutants of uniformly drawn parents.

    ``ask(parents, rng)`` returns ``initial_size`` genomes drawn uniformly in ``genome_bounds``
    when there are no parents yet (``None`` or an empty store), else ``batch_size`` children, each
    a :func:`~langqd.qd.polynomial_bounded_mutation` (``eta``, ``mutation_prob``) of a parent
    drawn uniformly, with replacement, from the rows of ``parents``. Novelty Search asks it with
    its population, MAP-Elites with its elites. It keeps no state: every draw comes from the
    ``rng`` passed in (the algorithm's, saved in its checkpoints), so the same generator state
    gives the same genomes.
    """

    def __init__(
        self,
        genome_size: int,
        *,
        genome_bounds: tuple[float, float],
        eta: float,
        mutation_prob: float,
        initial_size: int,
        batch_size: int,
    ) -> None:
        self.genome_size = int(genome_size)
        self.genome_bounds = (float(genome_bounds[0]), float(genome_bounds[1]))
        self.eta = float(eta)
        self.mutation_prob = float(mutation_prob)
        self.initial_size = int(initial_size)
        self.batch_size = int(batch_size)

    def ask(self, parents: ColumnStore | None, rng: np.random.Generator) -> Float64Array:
        """The next genomes: random ones without parents, else mutants of parents drawn from ``parents``."""
        if parents is None or len(parents) == 0:
            return self.random(self.initial_size, rng)
        chosen = rng.integers(0, len(parents), size=self.batch_size)
        return self.mutate(parents.take(chosen)["genomes"], rng)

    def random(self, n: int, rng: np.random.Generator) -> Float64Array:
        """``n`` genomes drawn uniformly within the genome bounds."""
        low, high = self.genome_bounds
        return uniform_genomes(n, self.genome_size, low=low, high=high, rng=rng)

    def mutate(self, parents: np.ndarray, rng: np.random.Generator) -> Float64Array:
        """One polynomial bounded mutant of each genome of ``parents`` (n, G)."""
        low, high = self.genome_bounds
        return polynomial_bounded_mutation(parents, eta=self.eta, prob=self.mutation_prob, low=low, high=high, rng=rng)

    def __repr__(self) -> str:
        return (
            f"MutationEmitter(genome_size={self.genome_size}, initial_size={self.initial_size}, "
            f"batch_size={self.batch_size}, eta={self.eta}, mutation_prob={self.mutation_prob})"
        )
