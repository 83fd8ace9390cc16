"""Repertoires: the elites of one or more QD runs with their full trajectories, stored column-wise.

A :class:`Repertoire` is what a QD search hands to the rest of the pipeline (annotation,
descriptions, training): one row per elite, with its genome, its observation-action
trajectory, its (x, y, theta) path, the generation it was found in and its novelty, plus the
provenance needed to reproduce it. Rows are stored column-wise as read-only arrays, so a
repertoire of 16 000 trajectories is a handful of arrays rather than 16 000 objects, and
``save``/``load`` are one ``.npz`` plus a JSON sidecar (``docs/formats.md``; its checks are in
``_repertoire_files.py``). The columns' dtypes and shapes are declared once, in ``_columns.py``
(``REPERTOIRE_COLUMNS``), which the search algorithms' column store shares. Combining and
cutting repertoires is ``_merge.py`` (:func:`merge`) and ``_split.py`` (:func:`split_rows`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from langqd import __version__
from langqd._core._io import atomic_write_json, atomic_write_npz, read_npz
from langqd._core._types import FloatArray, IntArray
from langqd._core._validate import frozen, is_int
from langqd.envs import Rollouts, Trajectory
from langqd.errors import FormatError, InputError
from langqd.qd._columns import REPERTOIRE_COLUMNS, elite_arrays
from langqd.qd._mlp_policy import genome_size
from langqd.qd._repertoire_files import (
    ARRAYS_FILE,
    FORMAT_NAME,
    FORMAT_VERSION,
    SIDECAR_FILE,
    check_arrays,
    read_sidecar,
    sha256_of,
)

__all__ = ["MERGED_KEY", "Elite", "Repertoire", "RunProvenance", "provenance_json", "provenance_kwargs"]

#: The key of a merged repertoire's ``config_json`` that lists its runs (:func:`langqd.qd.merge` writes it).
MERGED_KEY = "merged_runs"


def _column(value: Any, name: str) -> np.ndarray:
    """``value`` as a read-only array of column ``name``'s dtype and rank (copied unless already frozen)."""
    spec = REPERTOIRE_COLUMNS[name]
    dtype, ndim = spec.dtype, spec.ndim
    if (
        isinstance(value, np.ndarray)
        and value.dtype == dtype
        and not value.flags.writeable
        and value.flags.owndata
        and value.ndim == ndim
    ):
        arr = value  # already a frozen array of the right dtype that owns its memory: share it
    else:
        src = np.asarray(value)
        if src.dtype == object or not (np.issubdtype(src.dtype, np.number) or src.dtype == np.bool_):
            raise InputError(f"{name} must be a numeric array, got dtype {src.dtype}")
        if np.issubdtype(dtype, np.integer) and src.size and not np.issubdtype(src.dtype, np.integer):
            raise InputError(f"{name} must hold integers, got dtype {src.dtype}; pass e.g. numpy.int64 values")
        if src.ndim != ndim:
            raise InputError(f"{name} must be a {ndim}-d array, got shape {src.shape}")
        arr = src.astype(dtype, copy=True)
        arr.setflags(write=False)
    if np.issubdtype(dtype, np.floating) and not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values; repertoires hold finite numbers only")
    return arr


def _check_layer_sizes(layer_sizes: Sequence[int]) -> tuple[int, ...]:
    sizes = tuple(layer_sizes)
    if len(sizes) < 2 or any(not is_int(s, numpy=True) or s < 1 for s in sizes):
        raise InputError(f"layer_sizes must be at least two positive ints (input ... output), got {layer_sizes!r}")
    return tuple(int(s) for s in sizes)


def _check_seed(seed: Any) -> int | None:
    if seed is None:
        return None
    if not is_int(seed, numpy=True) or seed < 0:
        raise InputError(f"seed provenance must be a non-negative int or None, got {seed!r}")
    return int(seed)


def provenance_json(repertoire: Repertoire) -> dict[str, Any]:
    """The repertoire's provenance as a JSON-ready dict (the sidecar's and the Minari export's)."""
    return {
        "layer_sizes": list(repertoire.layer_sizes),
        "algorithm": repertoire.algorithm,
        "config_json": repertoire.config_json,
        "seed": repertoire.seed,
        "layout_name": repertoire.layout_name,
    }


def provenance_kwargs(prov: dict[str, Any]) -> dict[str, Any]:
    """:class:`Repertoire`'s provenance arguments from a :func:`provenance_json` dict (KeyError if one lacks)."""
    return {
        "layer_sizes": tuple(prov["layer_sizes"]),
        "algorithm": prov["algorithm"],
        "config_json": prov["config_json"],
        "seed": prov["seed"],
        "layout_name": prov["layout_name"],
    }


@dataclass(frozen=True, slots=True)
class RunProvenance:
    """How one QD run was made: the algorithm, its configuration as JSON, and its seed.

    A repertoire from one run has one of these; a merged repertoire has one per merged run,
    and its ``source`` column indexes them.
    """

    algorithm: str
    config_json: str
    seed: int | None

    def to_json_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the three fields."""
        return {"algorithm": self.algorithm, "config_json": self.config_json, "seed": self.seed}


@dataclass(frozen=True, slots=True, eq=False)
class Elite:
    """One elite of a repertoire: a genome, the trajectory it produced, when it was found and its novelty.

    ``source`` is the index of the run it came from in a merged repertoire (0 otherwise).
    """

    genome: FloatArray  # (G,) float64
    trajectory: Trajectory
    generation: int
    novelty: float
    source: int = 0

    def __post_init__(self) -> None:
        genome = np.array(self.genome, dtype=np.float64, copy=True)
        if genome.ndim != 1 or genome.size == 0 or not np.all(np.isfinite(genome)):
            raise InputError(f"an Elite's genome must be a non-empty finite 1-d array, got shape {genome.shape}")
        genome.setflags(write=False)
        if not isinstance(self.trajectory, Trajectory):
            raise InputError(f"an Elite's trajectory must be a langqd.envs.Trajectory, got {type(self.trajectory)}")
        if int(self.generation) < 0 or int(self.source) < 0:
            raise InputError(f"generation and source must be >= 0, got {self.generation} and {self.source}")
        object.__setattr__(self, "genome", genome)
        object.__setattr__(self, "generation", int(self.generation))
        object.__setattr__(self, "novelty", float(self.novelty))
        object.__setattr__(self, "source", int(self.source))

    @property
    def bd(self) -> FloatArray:
        """Behaviour descriptor: the final (x, y) of the trajectory, world frame."""
        return self.trajectory.bd

    def __repr__(self) -> str:
        x, y = self.bd
        return (
            f"Elite(genome_size={self.genome.size}, steps={len(self.trajectory)}, bd=({x:.1f}, {y:.1f}), "
            f"generation={self.generation}, novelty={self.novelty:.3g})"
        )


@dataclass(frozen=True, slots=True, eq=False)
class Repertoire:
    """All the elites of a QD search (or of several merged searches), column-wise and read-only.

    Columns (N elites, T steps, D observation size, G genome size):

    * ``genomes`` (N, G) float64: the MLP weights of each elite;
    * ``observations`` (N, T, D) float32, ``actions`` (N, T, 2) float32 and ``poses``
      (N, T, 3) float64: its rollout, as in :class:`langqd.envs.Rollouts`;
    * ``generation`` (N,) int64: the generation it was found in; ``novelty`` (N,) float64;
    * ``source`` (N,) int64: the index of its run in :attr:`runs` (all 0 for a single run).

    Provenance: ``layer_sizes`` of the MLP, ``algorithm`` name, its configuration as
    ``config_json``, the ``seed`` (None for merged repertoires) and the ``layout_name``.
    Build one with :meth:`from_rollouts`; combine runs with :func:`merge`; cut it into
    train/validation/test with :func:`split`.
    """

    genomes: FloatArray
    observations: FloatArray
    actions: FloatArray
    poses: FloatArray
    generation: IntArray
    novelty: FloatArray
    layer_sizes: tuple[int, ...]
    algorithm: str
    config_json: str
    seed: int | None
    layout_name: str
    source: IntArray = None  # type: ignore[assignment]  # None (the default): all zeros, i.e. one run

    def __post_init__(self) -> None:
        genomes = _column(self.genomes, "genomes")
        n = genomes.shape[0]
        source = _column(np.zeros(n, dtype=np.int64) if self.source is None else self.source, "source")
        columns = {"genomes": genomes, "source": source}
        columns.update({name: _column(getattr(self, name), name) for name in REPERTOIRE_COLUMNS if name not in columns})
        obs = columns["observations"]
        t, d = obs.shape[1], obs.shape[2]
        dims = {"G": genomes.shape[1], "T": t, "D": d}
        for name, spec in REPERTOIRE_COLUMNS.items():
            shape = spec.shape(n, dims)
            if columns[name].shape != shape:
                raise InputError(
                    f"Repertoire column {name} has shape {columns[name].shape}, expected {shape} "
                    f"(N={n} elites from genomes, T={t} steps and D={d} from observations)"
                )
        if t < 1:
            raise InputError("a Repertoire needs trajectories of at least one step")
        sizes = _check_layer_sizes(self.layer_sizes)
        if sizes[0] != d or sizes[-1] != 2:
            raise InputError(
                f"layer_sizes {sizes} do not fit the trajectories: the first must be the observation size {d} "
                "and the last must be 2 (wheel commands)"
            )
        g = genome_size(sizes)
        if genomes.shape[1] != g:
            raise InputError(f"genomes have {genomes.shape[1]} genes but layer_sizes {sizes} need {g}")
        if n and (columns["generation"].min() < 0 or source.min() < 0):
            raise InputError("generation and source must be >= 0")
        for name in ("algorithm", "config_json", "layout_name"):
            if not isinstance(getattr(self, name), str):
                raise InputError(f"{name} must be a str, got {type(getattr(self, name)).__name__}")
        if not self.layout_name:
            raise InputError("layout_name must not be empty; use the MazeLayout's name")
        try:
            json.loads(self.config_json)
        except json.JSONDecodeError as exc:
            raise InputError(f"config_json must be a JSON document (e.g. config.model_dump_json()): {exc}") from exc
        object.__setattr__(self, "layer_sizes", sizes)
        object.__setattr__(self, "seed", _check_seed(self.seed))
        for name, arr in columns.items():
            object.__setattr__(self, name, arr)
        n_runs = len(self.runs)
        if n and int(source.max()) >= n_runs:
            raise InputError(
                f"source index {int(source.max())} but the provenance records {n_runs} run(s); "
                "build merged repertoires with langqd.qd.merge"
            )

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_rollouts(
        cls,
        genomes: FloatArray,
        rollouts: Rollouts,
        *,
        generation: int | IntArray,
        novelty: float | FloatArray,
        layer_sizes: Sequence[int] = (5, 10, 10, 10, 2),
        algorithm: str,
        config_json: str = "{}",
        seed: int | None = None,
        layout_name: str | None = None,
    ) -> Repertoire:
        """Build a repertoire from the genomes and their rollouts (``evaluate_genomes``' output).

        ``generation`` and ``novelty`` may be scalars (broadcast) or (N,) arrays.
        ``layout_name`` defaults to the rollouts' layout name.
        """
        if not isinstance(rollouts, Rollouts):
            raise InputError(f"rollouts must be a langqd.envs.Rollouts, got {type(rollouts).__name__}")
        name = rollouts.layout_name if layout_name is None else layout_name
        if name != rollouts.layout_name:
            raise InputError(f"layout_name {name!r} differs from the rollouts' layout {rollouts.layout_name!r}")
        n = len(rollouts)
        gen = np.asarray(generation)
        nov = np.asarray(novelty, dtype=np.float64)
        columns = elite_arrays(
            genomes,
            rollouts,
            generation=np.broadcast_to(gen, (n,)) if gen.ndim == 0 else gen,
            novelty=np.broadcast_to(nov, (n,)) if nov.ndim == 0 else nov,
        )
        return cls(
            **columns,
            layer_sizes=tuple(layer_sizes),
            algorithm=algorithm,
            config_json=config_json,
            seed=seed,
            layout_name=name,
        )

    @classmethod
    def from_elites(
        cls,
        elites: Sequence[Elite],
        *,
        layer_sizes: Sequence[int] = (5, 10, 10, 10, 2),
        algorithm: str,
        config_json: str = "{}",
        seed: int | None = None,
    ) -> Repertoire:
        """Stack :class:`Elite` rows (all of one layout and trajectory length) into a repertoire."""
        if not elites:
            raise InputError("from_elites needs at least one Elite (shapes come from the first)")
        names = {e.trajectory.layout_name for e in elites}
        if len(names) != 1:
            raise InputError(f"elites come from several layouts {sorted(names)}; build one repertoire per layout")
        try:
            stacked = {
                "genomes": np.stack([e.genome for e in elites]),
                "observations": np.stack([e.trajectory.observations for e in elites]),
                "actions": np.stack([e.trajectory.actions for e in elites]),
                "poses": np.stack([e.trajectory.poses for e in elites]),
            }
        except ValueError as exc:
            raise InputError(f"elites have different genome sizes or trajectory shapes: {exc}") from exc
        return cls(
            **{k: frozen(v, copy=False) for k, v in stacked.items()},
            generation=np.array([e.generation for e in elites], dtype=np.int64),
            novelty=np.array([e.novelty for e in elites], dtype=np.float64),
            source=np.array([e.source for e in elites], dtype=np.int64),
            layer_sizes=tuple(layer_sizes),
            algorithm=algorithm,
            config_json=config_json,
            seed=seed,
            layout_name=names.pop(),
        )

    # -- access -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.genomes.shape[0])

    def __getitem__(self, index: int) -> Elite:
        n = len(self)
        i = int(index)
        if not -n <= i < n:
            raise IndexError(f"elite index {index} out of range for a repertoire of {n}")
        traj = Trajectory(self.observations[i], self.actions[i], self.poses[i], self.layout_name)
        return Elite(self.genomes[i], traj, int(self.generation[i]), float(self.novelty[i]), int(self.source[i]))

    def __iter__(self) -> Iterator[Elite]:
        for i in range(len(self)):
            yield self[i]

    @property
    def bds(self) -> FloatArray:
        """(N, 2) behaviour descriptors: the final (x, y) of every trajectory, world frame."""
        return self.poses[:, -1, :2]

    @property
    def steps(self) -> int:
        """Trajectory length T."""
        return int(self.observations.shape[1])

    @property
    def obs_dim(self) -> int:
        """Observation size D."""
        return int(self.observations.shape[2])

    @property
    def genome_size(self) -> int:
        """Genes per genome G."""
        return int(self.genomes.shape[1])

    @property
    def runs(self) -> tuple[RunProvenance, ...]:
        """The provenance of each run, indexed by :attr:`source` (one entry unless merged)."""
        parsed = json.loads(self.config_json)
        if isinstance(parsed, dict) and MERGED_KEY in parsed:
            return tuple(
                RunProvenance(str(r["algorithm"]), str(r["config_json"]), _check_seed(r["seed"]))
                for r in parsed[MERGED_KEY]
            )
        return (RunProvenance(self.algorithm, self.config_json, self.seed),)

    def select(self, indices: IntArray | Sequence[int] | np.ndarray) -> Repertoire:
        """A new repertoire of the rows ``indices`` (ints, in the given order, or an (N,) boolean mask)."""
        idx = np.asarray(indices)
        n = len(self)
        if idx.dtype == np.bool_:
            if idx.shape != (n,):
                raise InputError(f"a boolean mask must have shape ({n},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        elif idx.size == 0:
            idx = np.zeros(0, dtype=np.int64)
        elif idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise InputError(f"indices must be a 1-d array of ints or a boolean mask, got {idx.dtype} {idx.shape}")
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise InputError(f"indices must lie in [-{n}, {n}) for a repertoire of {n} elites")
        return self._with_columns({name: frozen(getattr(self, name)[idx], copy=False) for name in REPERTOIRE_COLUMNS})

    def _with_columns(self, columns: dict[str, Any], **provenance: Any) -> Repertoire:
        fields: dict[str, Any] = {
            "layer_sizes": self.layer_sizes,
            "algorithm": self.algorithm,
            "config_json": self.config_json,
            "seed": self.seed,
            "layout_name": self.layout_name,
        }
        fields.update(provenance)
        return Repertoire(**columns, **fields)

    def trajectories(self) -> Rollouts:
        """The trajectories as :class:`langqd.envs.Rollouts` (what annotators and trainers read)."""
        return Rollouts(self.observations, self.actions, self.poses, self.layout_name)

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the repertoire into directory ``path``: ``repertoire.npz`` plus a ``repertoire.json`` sidecar.

        Both files are written atomically, arrays first; the sidecar records the arrays'
        shapes, dtypes and the npz's size and SHA-256, so :meth:`load` detects truncation and
        tampering. Returns the directory.
        """
        directory = Path(path)
        if directory.exists() and not directory.is_dir():
            raise InputError(f"save() takes a directory, but {directory} is a file; pass a folder path")
        arrays = {name: getattr(self, name) for name in REPERTOIRE_COLUMNS}
        npz = atomic_write_npz(directory / ARRAYS_FILE, arrays)
        digest, size = sha256_of(npz)
        sidecar = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "langqd_version": __version__,
            "arrays_file": ARRAYS_FILE,
            "arrays_sha256": digest,
            "arrays_bytes": size,
            "n_elites": len(self),
            "arrays": {name: {"shape": list(a.shape), "dtype": a.dtype.name} for name, a in arrays.items()},
            "provenance": provenance_json(self),
        }
        atomic_write_json(directory / SIDECAR_FILE, sidecar)
        return directory

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Repertoire:
        """Read a repertoire written by :meth:`save` from directory ``path``, validating everything.

        Raises :class:`langqd.errors.FormatError` if the sidecar is missing, not JSON, of another
        format or version, if the npz's size or checksum differ from the sidecar (truncated or
        modified), or if an array is missing, extra, of the wrong dtype or shape, or an object array.
        """
        directory = Path(path)
        specs, prov, npz_path = read_sidecar(directory)
        arrays = read_npz(npz_path, what="repertoire arrays")
        check_arrays(arrays, specs, npz_path)
        try:
            columns: dict[str, Any] = {name: frozen(arrays[name], copy=False) for name in REPERTOIRE_COLUMNS}
            return cls(**columns, **provenance_kwargs(prov))
        except (InputError, KeyError, TypeError) as exc:
            raise FormatError(f"{directory} holds an inconsistent repertoire: {exc}") from exc

    def __repr__(self) -> str:
        return (
            f"Repertoire(elites={len(self)}, steps={self.steps}, obs_dim={self.obs_dim}, "
            f"genome_size={self.genome_size}, algorithm={self.algorithm!r}, layout={self.layout_name!r}, "
            f"runs={len(self.runs)})"
        )
