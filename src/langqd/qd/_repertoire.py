"""Repertoires: the elites of one or more QD runs with their full trajectories, stored column-wise.

A :class:`Repertoire` is what a QD search hands to the rest of the pipeline (annotation,
descriptions, training): one row per elite, with its genome, its observation-action
trajectory, its (x, y, theta) path, the generation it was found in and its novelty, plus the
provenance needed to reproduce it. Rows are stored column-wise as read-only arrays, so a
repertoire of 16 000 trajectories is a handful of arrays rather than 16 000 objects, and
``save``/``load`` are one ``.npz`` plus a JSON sidecar (``docs/formats.md``). The columns'
dtypes and shapes are declared once, in ``_columns.py`` (``REPERTOIRE_COLUMNS``), which the
search algorithms' column store shares.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from langqd import __version__
from langqd._core._io import atomic_write_json, atomic_write_npz, check_header, read_json, read_npz
from langqd._core._rng import as_generator
from langqd._core._types import FloatArray, IntArray
from langqd._core._validate import check_int, frozen, is_int
from langqd.envs import Rollouts, Trajectory
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd._columns import ELITE_COLUMNS, REPERTOIRE_COLUMNS, elite_arrays
from langqd.qd._mlp_policy import genome_size

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Elite",
    "Repertoire",
    "RunProvenance",
    "merge",
    "split",
    "split_rows",
]

FORMAT_NAME = "langqd.repertoire"
FORMAT_VERSION = 1
_ARRAYS_FILE = "repertoire.npz"
_SIDECAR_FILE = "repertoire.json"
_MERGED_KEY = "merged_runs"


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
        if isinstance(parsed, dict) and _MERGED_KEY in parsed:
            return tuple(
                RunProvenance(str(r["algorithm"]), str(r["config_json"]), _check_seed(r["seed"]))
                for r in parsed[_MERGED_KEY]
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
        npz = atomic_write_npz(directory / _ARRAYS_FILE, arrays)
        digest, size = _sha256(npz)
        sidecar = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "langqd_version": __version__,
            "arrays_file": _ARRAYS_FILE,
            "arrays_sha256": digest,
            "arrays_bytes": size,
            "n_elites": len(self),
            "arrays": {name: {"shape": list(a.shape), "dtype": a.dtype.name} for name, a in arrays.items()},
            "provenance": provenance_json(self),
        }
        atomic_write_json(directory / _SIDECAR_FILE, sidecar)
        return directory

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Repertoire:
        """Read a repertoire written by :meth:`save` from directory ``path``, validating everything.

        Raises :class:`langqd.errors.FormatError` if the sidecar is missing, not JSON, of another
        format or version, if the npz's size or checksum differ from the sidecar (truncated or
        modified), or if an array is missing, extra, of the wrong dtype or shape, or an object array.
        """
        directory = Path(path)
        specs, prov, npz_path = _read_sidecar(directory)
        arrays = read_npz(npz_path, what="repertoire arrays")
        _check_arrays(arrays, specs, npz_path)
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


def _read_sidecar(directory: Path) -> tuple[dict[str, Any], dict[str, Any], Path]:
    """The sidecar's array specs and provenance, and the path of the npz it vouches for (size and SHA-256 checked)."""
    sidecar_path = directory / _SIDECAR_FILE
    header = read_json(sidecar_path, what="repertoire sidecar")
    if not isinstance(header, dict):
        raise FormatError(f"{sidecar_path} is not a langqd repertoire sidecar (expected a JSON object)")
    check_header(header, kind=FORMAT_NAME, versions=(FORMAT_VERSION,), source=sidecar_path)
    missing = [k for k in ("arrays_file", "arrays_sha256", "arrays_bytes", "arrays", "provenance") if k not in header]
    if missing:
        raise FormatError(f"{sidecar_path} lacks the fields {missing}; re-save the repertoire")
    specs, prov = header["arrays"], header["provenance"]
    if not isinstance(specs, dict) or not isinstance(prov, dict):
        raise FormatError(f"{sidecar_path}: 'arrays' and 'provenance' must be JSON objects")
    npz_path = directory / str(header["arrays_file"])
    if not npz_path.is_file():
        raise FormatError(f"repertoire arrays not found: {npz_path} (copy the whole directory)")
    digest, size = _sha256(npz_path)
    if size != header["arrays_bytes"]:
        raise FormatError(
            f"{npz_path} is {size} bytes but its sidecar says {header['arrays_bytes']}: the file is truncated "
            "or was replaced; copy it again or re-save the repertoire"
        )
    if digest != header["arrays_sha256"]:
        raise FormatError(
            f"{npz_path} does not match the SHA-256 in {sidecar_path}: it was modified or corrupted; "
            "copy it again or re-save the repertoire"
        )
    return specs, prov, npz_path


def _check_arrays(arrays: dict[str, np.ndarray], specs: dict[str, Any], npz_path: Path) -> None:
    """Raise FormatError unless the npz holds exactly the repertoire's columns, of the sidecar's dtypes and shapes."""
    names = set(REPERTOIRE_COLUMNS)
    if set(arrays) != names or set(specs) != names:
        raise FormatError(
            f"{npz_path} must hold exactly the arrays {sorted(names)}; missing "
            f"{sorted(names - set(arrays))}, unexpected {sorted(set(arrays) - names)}, "
            f"sidecar lists {sorted(specs)}"
        )
    for name, column in REPERTOIRE_COLUMNS.items():
        dtype = column.dtype
        arr, spec = arrays[name], specs[name]
        if not isinstance(spec, dict) or arr.dtype != dtype or spec.get("dtype") != np.dtype(dtype).name:
            raise FormatError(f"array {name!r} of {npz_path} has dtype {arr.dtype}, expected {np.dtype(dtype).name}")
        if list(arr.shape) != spec.get("shape"):
            raise FormatError(
                f"array {name!r} of {npz_path} has shape {list(arr.shape)} but the sidecar says {spec.get('shape')}"
            )


def _sha256(path: Path) -> tuple[str, int]:
    """SHA-256 hex digest and size of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    size = 0
    with path.open("rb") as handle:
        while block := handle.read(1 << 20):
            h.update(block)
            size += len(block)
    return h.hexdigest(), size


def _dedupe_mask(genomes: np.ndarray, bds: np.ndarray, dedupe: str, bd_tolerance: float) -> np.ndarray:
    """Which rows to keep: the first of each group of duplicates, in row order."""
    n = genomes.shape[0]
    keep = np.ones(n, dtype=bool)
    if n == 0 or dedupe == "none":
        return keep
    if dedupe == "genome":
        _, first = np.unique(genomes, axis=0, return_index=True)
        keep[:] = False
        keep[first] = True
        return keep
    from scipy.spatial import cKDTree

    neighbours = cKDTree(bds).query_ball_point(bds, r=bd_tolerance)
    for i in range(n):
        if keep[i]:
            nb = np.asarray(neighbours[i], dtype=np.int64)
            keep[nb[nb > i]] = False
    return keep


def _check_mergeable(reps: list[Repertoire], dedupe: str, bd_tolerance: float) -> None:
    """Raise ConfigError unless ``reps`` are repertoires of one architecture, layout and episode length."""
    if not reps or not all(isinstance(r, Repertoire) for r in reps):
        raise ConfigError("merge needs a non-empty sequence of Repertoire objects")
    if dedupe not in ("genome", "behaviour", "none"):
        raise ConfigError(f"dedupe must be 'genome', 'behaviour' or 'none', got {dedupe!r}")
    if not (math.isfinite(bd_tolerance) and bd_tolerance >= 0):
        raise ConfigError(f"bd_tolerance must be a finite number >= 0 (world units), got {bd_tolerance!r}")
    first = reps[0]
    for j, r in enumerate(reps[1:], start=1):
        for what, a, b in (
            ("layer_sizes", first.layer_sizes, r.layer_sizes),
            ("layout_name", first.layout_name, r.layout_name),
            ("trajectory length", first.steps, r.steps),
            ("observation size", first.obs_dim, r.obs_dim),
        ):
            if a != b:
                raise ConfigError(
                    f"cannot merge repertoire {j} with repertoire 0: {what} {b!r} differs from {a!r}; "
                    "merge only runs of the same policy architecture, layout and episode length"
                )


def merge(
    repertoires: Sequence[Repertoire],
    *,
    dedupe: Literal["genome", "behaviour", "none"] = "genome",
    bd_tolerance: float = 0.0,
) -> Repertoire:
    """Concatenate repertoires (e.g. five Novelty Search runs) into one, dropping duplicates.

    ``dedupe="genome"`` drops rows whose genome equals an earlier row's exactly;
    ``"behaviour"`` drops rows whose BD lies within ``bd_tolerance`` (Euclidean, world
    units, inclusive) of an earlier *kept* row's (a greedy pass in row order; since the maze
    is deterministic this also removes duplicate genomes); ``"none"`` keeps everything.
    The first occurrence always wins, so the result is deterministic.

    Every row's ``source`` becomes the index of its run in the result's :attr:`Repertoire.runs`
    (runs of already merged inputs are carried over, flattened). The repertoires must share
    ``layer_sizes``, layout, trajectory length and observation size (ConfigError otherwise).
    """
    reps = list(repertoires)
    _check_mergeable(reps, dedupe, bd_tolerance)
    first = reps[0]
    runs: list[RunProvenance] = []
    sources: list[np.ndarray] = []
    for r in reps:
        sources.append(r.source + len(runs))
        runs.extend(r.runs)
    columns = {name: np.concatenate([getattr(r, name) for r in reps]) for name in ELITE_COLUMNS}
    columns["source"] = np.concatenate(sources)
    keep = _dedupe_mask(columns["genomes"], columns["poses"][:, -1, :2], dedupe, float(bd_tolerance))
    algorithms = {run.algorithm for run in runs}
    config = {
        _MERGED_KEY: [run.to_json_dict() for run in runs],
        "dedupe": dedupe,
        "bd_tolerance": float(bd_tolerance),
    }
    return Repertoire(
        **{name: frozen(col[keep], copy=False) for name, col in columns.items()},
        layer_sizes=first.layer_sizes,
        algorithm=algorithms.pop() if len(algorithms) == 1 else "mixed",
        config_json=json.dumps(config, sort_keys=True),
        seed=runs[0].seed if len(runs) == 1 else None,
        layout_name=first.layout_name,
    )


def _split_counts(n: int, fractions: Sequence[float] | Sequence[int]) -> list[int]:
    """Part sizes from counts (ints summing to n) or fractions (floats summing to 1, largest remainder)."""
    values = list(fractions)
    if len(values) != 3:
        raise ConfigError(f"split needs three sizes (train, val, test), got {len(values)}: {fractions!r}")
    if all(is_int(v, numpy=True) for v in values):
        counts = [int(v) for v in values]
        if any(c < 0 for c in counts) or sum(counts) != n:
            raise ConfigError(f"split counts must be >= 0 and sum to the repertoire size {n}, got {counts}")
        return counts
    fr = [float(v) for v in values]
    if any(not math.isfinite(f) or f < 0 for f in fr) or not math.isclose(sum(fr), 1.0, abs_tol=1e-9):
        raise ConfigError(f"split fractions must be >= 0 and sum to 1 (or pass three int counts), got {fr}")
    exact = [f * n for f in fr]
    counts = [math.floor(e) for e in exact]
    order = sorted(range(3), key=lambda k: (-(exact[k] - counts[k]), k))
    for k in order[: n - sum(counts)]:
        counts[k] += 1
    return counts


def split_rows(
    n_rows: int,
    fractions: Sequence[float] | Sequence[int] = (0.9, 0.05, 0.05),
    *,
    seed: int | np.random.Generator | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sorted, disjoint train / validation / test row indices covering ``range(n_rows)``.

    ``fractions`` are three floats summing to 1 (sizes rounded by the largest-remainder
    rule) or three ints summing to ``n_rows``; the same ``seed`` gives the same rows.
    ``repertoire.select(rows)`` cuts one part; keep the rows themselves when other records
    (descriptions) are indexed by the repertoire's rows. The one split function of
    :mod:`langqd.qd` (the pipeline's ``split.json`` holds these rows).
    """
    n = check_int(n_rows, "n_rows", minimum=0, numpy=True)
    a, b, _ = _split_counts(n, fractions)
    perm = as_generator(seed).permutation(n)
    return np.sort(perm[:a]), np.sort(perm[a : a + b]), np.sort(perm[a + b :])


def split(
    repertoire: Repertoire,
    fractions: Sequence[float] | Sequence[int] = (0.9, 0.05, 0.05),
    *,
    seed: int | np.random.Generator | None,
) -> tuple[Repertoire, Repertoire, Repertoire]:
    """Shuffle-split a repertoire into disjoint train, validation and test repertoires covering it.

    ``fractions`` are three floats summing to 1 (sizes rounded by the largest-remainder
    rule) or three ints summing to ``len(repertoire)``. The same ``seed`` gives the same
    split; within each part rows keep their original order (see :func:`split_rows`).

    Deprecated as ``langqd.qd.split`` (one release): use :func:`split_rows` and
    :meth:`Repertoire.select`.
    """
    train, val, test = (repertoire.select(rows) for rows in split_rows(len(repertoire), fractions, seed=seed))
    return train, val, test
