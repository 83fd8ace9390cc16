"""Quality-Diversity search and repertoires (stage 2).

* :class:`Repertoire`, :class:`Elite`, :class:`RunProvenance`: the elites of QD runs with their
  trajectories, column-wise; ``save``/``load`` (``docs/formats.md``), :func:`merge`; :func:`split_rows` gives seeded
  train / validation / test rows (``repertoire.select(rows)`` cuts one part).
* :func:`evaluate_genomes`: roll out MLP genomes in one batch, or over any executor's workers
  (a Dask ``Client`` too: :func:`as_executor`).
* :func:`coverage`, :func:`coverage_grid`, :class:`CoverageGrid`: how much of the reachable maze
  a set of behaviour descriptors covers; :func:`qd_score`: the QD score of the same grid.
* :class:`NoveltySearch`, :class:`MapElites` (configs :class:`NoveltySearchConfig`,
  :class:`MapElitesConfig`): ask/tell QD algorithms; :func:`run` drives one with checkpoints
  and exact resume and returns a :class:`RunResult`; :class:`GenerationStats` per generation.
  Each composes a descriptor function (what of a rollout is compared; ``descriptor_fn=`` takes
  your own), an archive and an emitter.
* :class:`QDAlgorithm` and :func:`check_qd_algorithm`: the extension point for new algorithms.
* :class:`MLPPolicy`, :func:`genome_size`: the paper's controller; :func:`novelty`,
  :func:`polynomial_bounded_mutation`, :func:`uniform_genomes`: the building blocks.
* :mod:`langqd.qd.plots` (extra ``plot``) and :func:`to_minari` / :func:`from_minari` /
  :func:`minari_dataset_exists` (extra ``minari``) and :func:`to_ribs_archive` /
  :func:`repertoire_from_ribs` / :func:`ribs_evaluate` / :func:`ribs_search` (extra ``ribs``: pyribs archives and
  schedulers) load their optional dependencies only when called.

``langqd.qd.split`` (the three parts as repertoires) still resolves for one release, with a
:class:`DeprecationWarning`: use :func:`split_rows` and ``Repertoire.select``.
"""

from langqd._core._deps import require as _require

# a clear error, before an import can fail on an untested major
_require("numpy", "scipy")

import typing as _typing

from langqd._core._deprecation import moved_attribute as _moved_attribute
from langqd.qd._algorithm_config import MapElitesConfig, NoveltySearchConfig
from langqd.qd._checks import check_qd_algorithm
from langqd.qd._coverage import CoverageGrid, coverage, coverage_grid, qd_score
from langqd.qd._descriptors import route_descriptors, route_timesteps
from langqd.qd._evaluate import as_executor, evaluate_genomes
from langqd.qd._loop import RunResult, run
from langqd.qd._map_elites import MapElites
from langqd.qd._merge import merge
from langqd.qd._minari import from_minari, minari_descriptions, to_minari
from langqd.qd._minari_storage import minari_dataset_exists
from langqd.qd._mlp_policy import DEFAULT_LAYER_SIZES, MLPPolicy, genome_size
from langqd.qd._novelty import novelty
from langqd.qd._novelty_search import NoveltySearch
from langqd.qd._operators import polynomial_bounded_mutation, uniform_genomes
from langqd.qd._protocols import GenerationStats, QDAlgorithm
from langqd.qd._repertoire import Elite, Repertoire, RunProvenance
from langqd.qd._ribs import repertoire_from_ribs, ribs_evaluate, ribs_search, to_ribs_archive
from langqd.qd._split import split_rows

__all__ = [
    "DEFAULT_LAYER_SIZES",
    "CoverageGrid",
    "Elite",
    "GenerationStats",
    "MLPPolicy",
    "MapElites",
    "MapElitesConfig",
    "NoveltySearch",
    "NoveltySearchConfig",
    "QDAlgorithm",
    "Repertoire",
    "RunProvenance",
    "RunResult",
    "as_executor",
    "check_qd_algorithm",
    "coverage",
    "coverage_grid",
    "evaluate_genomes",
    "from_minari",
    "genome_size",
    "merge",
    "minari_dataset_exists",
    "minari_descriptions",
    "novelty",
    "polynomial_bounded_mutation",
    "qd_score",
    "repertoire_from_ribs",
    "ribs_evaluate",
    "ribs_search",
    "route_descriptors",
    "route_timesteps",
    "run",
    "split_rows",
    "to_minari",
    "to_ribs_archive",
    "uniform_genomes",
]

#: Names deprecated in 0.1, by where they still live (until the next release), and what to use instead.
_MOVED: dict[str, str] = {"split": "langqd.qd._split"}
_ADVICE: dict[str, str] = {
    "split": "use split_rows(len(repertoire), fractions, seed=...) and repertoire.select(rows) for each part"
}

if not _typing.TYPE_CHECKING:  # type checkers see only the current names

    def __getattr__(name: str) -> object:
        """Resolve a deprecated name, with a :class:`DeprecationWarning` (one release)."""
        return _moved_attribute(__name__, name, _MOVED, _ADVICE)
