"""The extension point for QD algorithms: the ask/tell Protocol and its per-generation record.

Also the machinery the built-in algorithms share: alternation, validation, stats, exact save/load.
"""

from __future__ import annotations

import math
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, Protocol, TypeVar, runtime_checkable

import numpy as np
from pydantic import BaseModel

from langqd._core._io import atomic_write_json, atomic_write_npz, check_header, read_json, read_npz
from langqd._core._rng import as_generator
from langqd._core._types import Float64Array, FloatArray
from langqd.envs import Rollouts
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd._mlp_policy import genome_size
from langqd.qd._novelty import novelty
from langqd.qd._operators import polynomial_bounded_mutation, uniform_genomes

if TYPE_CHECKING:
    from typing import Self

    from langqd.qd._repertoire import Repertoire

__all__ = ["GenerationStats", "QDAlgorithm", "grid_cells", "grid_fill", "rng_from_json", "rng_state_to_json"]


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


# -- shared machinery of the built-in algorithms (NoveltySearch, MapElites) -----------------------

_CHECKPOINT_VERSION = 1
_STATE_FILE = "state.json"
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def rng_state_to_json(rng: np.random.Generator) -> dict[str, Any]:
    """The bit generator's state as JSON-ready data (``rng.bit_generator.state``, arrays as lists)."""

    def plain(value: Any) -> Any:
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, np.integer):
            return int(value)
        return value

    state = plain(rng.bit_generator.state)
    if state.get("bit_generator") not in _BIT_GENERATORS:
        raise ConfigError(f"cannot save a {state.get('bit_generator')!r} generator; use one of {_BIT_GENERATORS}")
    return dict(state)


def rng_from_json(state: Any, *, source: Path) -> np.random.Generator:
    """Rebuild a Generator from :func:`rng_state_to_json` output (exactly the same future draws)."""
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise FormatError(f"{source}: unknown or missing random generator state ({name!r})")
    bit_generator = getattr(np.random, str(name))()
    restored = dict(state)
    if name == "MT19937":
        inner = dict(restored["state"])
        inner["key"] = np.asarray(inner["key"], dtype=np.uint32)
        restored["state"] = inner
    try:
        bit_generator.state = restored
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"{source}: invalid random generator state: {exc}") from exc
    return np.random.Generator(bit_generator)


class _Columns:
    """Growable column store of evaluated individuals (amortised O(1) append, cheap removal).

    Rows ``[start, start + n)`` of the buffers are valid; dropping the oldest rows moves
    ``start``, appending past the capacity compacts or doubles the buffers.
    """

    NAMES = ("genomes", "observations", "actions", "poses", "generation", "novelty")

    def __init__(self, genome_size: int, steps: int, obs_dim: int, capacity: int = 0) -> None:
        self.shape = (int(genome_size), int(steps), int(obs_dim))
        self._start = 0
        self._n = 0
        self._buffers = self._allocate(max(int(capacity), 0))

    def _allocate(self, capacity: int) -> dict[str, np.ndarray]:
        g, t, d = self.shape
        return {
            "genomes": np.empty((capacity, g), dtype=np.float64),
            "observations": np.empty((capacity, t, d), dtype=np.float32),
            "actions": np.empty((capacity, t, 2), dtype=np.float32),
            "poses": np.empty((capacity, t, 3), dtype=np.float64),
            "generation": np.empty(capacity, dtype=np.int64),
            "novelty": np.empty(capacity, dtype=np.float64),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> _Columns:
        """A store holding copies of ``arrays`` (one per name in :attr:`NAMES`, equal lengths)."""
        g = arrays["genomes"].shape[1]
        _, t, d = arrays["observations"].shape
        out = cls(g, t, d, capacity=len(arrays["genomes"]))
        out.append(arrays)
        return out

    @classmethod
    def from_rollouts(cls, genomes: np.ndarray, rollouts: Rollouts, generation: int) -> _Columns:
        """A store of freshly evaluated individuals (novelty 0 until scored)."""
        n = len(genomes)
        return cls.from_arrays(
            {
                "genomes": genomes,
                "observations": rollouts.observations,
                "actions": rollouts.actions,
                "poses": rollouts.poses,
                "generation": np.full(n, generation, dtype=np.int64),
                "novelty": np.zeros(n, dtype=np.float64),
            }
        )

    def __len__(self) -> int:
        return self._n

    def column(self, name: str) -> np.ndarray:
        """A view of the valid rows of column ``name``."""
        return self._buffers[name][self._start : self._start + self._n]

    @property
    def bds(self) -> np.ndarray:
        """(n, 2) final positions."""
        return self._buffers["poses"][self._start : self._start + self._n, -1, :2]

    def arrays(self) -> dict[str, np.ndarray]:
        """Views of every valid column."""
        return {name: self.column(name) for name in self.NAMES}

    def append(self, arrays: dict[str, np.ndarray]) -> None:
        """Append rows (a dict of columns, e.g. another store's :meth:`arrays`)."""
        k = len(arrays["genomes"])
        if k == 0:
            return
        capacity = len(self._buffers["genomes"])
        if self._start + self._n + k > capacity:
            if self._n + k <= capacity and self._start > 0:
                for buf in self._buffers.values():  # compact to the front
                    buf[: self._n] = buf[self._start : self._start + self._n]
            else:
                new = self._allocate(max(2 * capacity, self._n + k, 16))
                for name, buf in self._buffers.items():
                    new[name][: self._n] = buf[self._start : self._start + self._n]
                self._buffers = new
            self._start = 0
        end = self._start + self._n
        for name in self.NAMES:
            self._buffers[name][end : end + k] = arrays[name]
        self._n += k

    def take(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Copies of the valid rows ``rows`` (indices relative to the valid range)."""
        idx = np.asarray(rows, dtype=np.int64) + self._start
        return {name: self._buffers[name][idx] for name in self.NAMES}

    def drop_oldest(self, count: int) -> None:
        """Remove the first ``count`` valid rows (insertion order is kept)."""
        count = min(max(int(count), 0), self._n)
        self._start += count
        self._n -= count

    def drop_rows(self, rows: np.ndarray) -> None:
        """Remove the valid rows ``rows``; the last rows move into the holes (order is not kept)."""
        drop = np.unique(np.asarray(rows, dtype=np.int64))
        if drop.size == 0:
            return
        n_left = self._n - drop.size
        holes = drop[drop < n_left]
        tail = np.arange(n_left, self._n)
        movers = tail[~np.isin(tail, drop)]
        for buf in self._buffers.values():
            buf[self._start + holes] = buf[self._start + movers]
        self._n = n_left

    def assign(self, rows: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
        """Overwrite the valid rows ``rows`` with ``arrays`` (same number of rows)."""
        idx = np.asarray(rows, dtype=np.int64) + self._start
        for name in self.NAMES:
            self._buffers[name][idx] = arrays[name]


C = TypeVar("C", bound=BaseModel)


class _AskTellBase(Generic[C]):
    """What the built-in algorithms share: ask/tell alternation, validation, stats, save/load.

    A subclass sets ``_KIND`` (checkpoint format name), ``_ALGORITHM`` (provenance name) and
    ``_CONFIG`` (its config class) and implements the ``_propose`` / ``_integrate`` /
    ``_elites`` / ``_fill`` / ``_state_*`` hooks.
    """

    _KIND: ClassVar[str]
    _ALGORITHM: ClassVar[str]
    _CONFIG: ClassVar[type[BaseModel]]

    def __init__(self, config: C, seed: int | np.random.Generator | None) -> None:
        if not isinstance(config, self._CONFIG):
            raise ConfigError(
                f"{type(self).__name__} needs a {self._CONFIG.__name__}, got {type(config).__name__}; "
                f"build one with {self._CONFIG.__name__}(...)"
            )
        self._config: C = config
        self._rng = as_generator(seed)
        self._seed: int | None = int(seed) if isinstance(seed, (int, np.integer)) else None
        layer_sizes: tuple[int, ...] = getattr(config, "layer_sizes")  # noqa: B009 - typed by each config
        self._layer_sizes = layer_sizes
        self._genome_size = genome_size(layer_sizes)
        self._generation = 0
        self._evaluations = 0
        self._pending: np.ndarray | None = None
        self._episode: tuple[int, int] | None = None  # (steps, obs_dim) fixed by the first tell
        self._layout_name: str | None = None
        self._stats = GenerationStats(0, 0, 0.0, math.nan, math.nan, 0)

    # -- public API ---------------------------------------------------------------------------
    @property
    def config(self) -> C:
        """The (frozen) configuration."""
        return self._config

    @property
    def generation(self) -> int:
        """Completed ask/tell rounds (0 before the first ``tell``)."""
        return self._generation

    @property
    def genome_size(self) -> int:
        """Genes per genome."""
        return self._genome_size

    @property
    def awaiting_tell(self) -> bool:
        """True between an ``ask`` and its ``tell``."""
        return self._pending is not None

    def ask(self) -> Float64Array:
        """Genomes (n, G) to evaluate next: random ones in the first generation, mutants afterwards.

        Raises :class:`InputError` if the previous ``ask`` has not been answered by ``tell``.
        """
        if self._pending is not None:
            raise InputError(
                f"ask() was called twice without tell(): evaluate the {len(self._pending)} genomes of the last "
                "ask() and pass them with their rollouts to tell(genomes, rollouts) first"
            )
        genomes = np.ascontiguousarray(self._propose(), dtype=np.float64)
        genomes.setflags(write=False)
        self._pending = genomes
        return genomes.copy()

    def tell(self, genomes: FloatArray, rollouts: Rollouts) -> None:
        """Integrate the rollouts of the genomes returned by the last ``ask`` (same order)."""
        if self._pending is None:
            raise InputError(
                "tell() was called without a pending ask(): call ask(), evaluate the genomes it returns "
                "(e.g. with langqd.qd.evaluate_genomes) and tell() them"
            )
        arr = np.asarray(genomes, dtype=np.float64)
        if arr.shape != self._pending.shape or not np.array_equal(arr, self._pending):
            raise InputError(
                f"tell() must receive the genomes returned by the last ask() (shape {self._pending.shape}), "
                f"unchanged and in the same order; got shape {arr.shape}"
                + (" with different values" if arr.shape == self._pending.shape else "")
            )
        self._check_rollouts(rollouts, len(arr))
        scored = self._integrate(self._pending, rollouts)
        self._pending = None
        self._generation += 1
        self._evaluations += len(arr)
        finite = scored[np.isfinite(scored)]
        self._stats = GenerationStats(
            generation=self._generation,
            archive_size=self._archive_size(),
            fill=self._fill(),
            mean_novelty=float(finite.mean()) if finite.size else math.nan,
            max_novelty=float(finite.max()) if finite.size else math.nan,
            evaluations=self._evaluations,
        )

    def stats(self) -> GenerationStats:
        """Statistics of the last completed generation (all zero / NaN before the first ``tell``)."""
        return self._stats

    def repertoire(self) -> Repertoire:
        """A frozen snapshot of the current elites as a :class:`langqd.qd.Repertoire`."""
        from langqd.qd._repertoire import Repertoire

        if self._episode is None or self._layout_name is None:
            raise InputError(
                "the repertoire is undefined before the first tell(): run at least one ask()/tell() generation"
            )
        elites = self._elites()
        columns = {name: np.array(col, copy=True) for name, col in elites.arrays().items()}
        for col in columns.values():
            col.setflags(write=False)
        return Repertoire(
            genomes=columns["genomes"],
            observations=columns["observations"],
            actions=columns["actions"],
            poses=columns["poses"],
            generation=columns["generation"],
            novelty=columns["novelty"],
            layer_sizes=self._layer_sizes,
            algorithm=self._ALGORITHM,
            config_json=self._config.model_dump_json(),
            seed=self._seed,
            layout_name=self._layout_name,
        )

    def save(self, directory: str | Path) -> None:
        """Write the whole state (config, RNG state, counters, archive, pending ask) into ``directory``.

        ``state.json`` (versioned header, config, RNG ``bit_generator.state``, counters) plus one
        ``arrays-*.npz``; no pickle. The arrays are written first under a fresh name and the JSON
        that points at them last, both atomically, so a crash at any moment leaves the previous
        checkpoint or the new one, never a mix. Older array files are removed afterwards.
        """
        target = Path(directory)
        if target.exists() and not target.is_dir():
            raise InputError(f"save() takes a directory, but {target} is a file; pass a folder path")
        arrays = dict(self._state_arrays())
        if self._pending is not None:
            arrays["pending"] = self._pending
        name = f"arrays-{self._generation:06d}-{uuid.uuid4().hex[:8]}.npz"
        atomic_write_npz(target / name, arrays)
        header = {
            "format": self._KIND,
            "version": _CHECKPOINT_VERSION,
            "config": self._config.model_dump(mode="json"),
            "rng": rng_state_to_json(self._rng),
            "seed": self._seed,
            "generation": self._generation,
            "evaluations": self._evaluations,
            "episode": None if self._episode is None else list(self._episode),
            "layout_name": self._layout_name,
            "stats": self._stats.to_json(),
            "arrays": name,
            "extra": self._state_extra(),
        }
        atomic_write_json(target / _STATE_FILE, header)
        for old in target.glob("arrays-*.npz"):
            if old.name != name:
                old.unlink(missing_ok=True)

    @classmethod
    def load(cls, directory: str | Path) -> Self:
        """Restore an algorithm written by :meth:`save`; continuing it equals an uninterrupted run."""
        source = Path(directory) / _STATE_FILE
        meta = read_json(source, what=f"{cls.__name__} checkpoint")
        if not isinstance(meta, dict):
            raise FormatError(f"{source} is not a langqd checkpoint (expected a JSON object)")
        check_header(meta, kind=cls._KIND, versions=(_CHECKPOINT_VERSION,), source=source)
        try:
            config = cls._CONFIG.model_validate(meta["config"])
            arrays = read_npz(Path(directory) / str(meta["arrays"]), what=f"{cls.__name__} checkpoint arrays")
            obj = cls._from_state(config, meta["extra"])
            obj._rng = rng_from_json(meta["rng"], source=source)
            obj._seed = None if meta["seed"] is None else int(meta["seed"])
            obj._generation = int(meta["generation"])
            obj._evaluations = int(meta["evaluations"])
            episode = meta["episode"]
            obj._episode = None if episode is None else (int(episode[0]), int(episode[1]))
            obj._layout_name = None if meta["layout_name"] is None else str(meta["layout_name"])
            obj._stats = GenerationStats.from_json(meta["stats"])
            pending = arrays.pop("pending", None)
            if pending is not None:
                pending.setflags(write=False)
            obj._pending = pending
            obj._restore(arrays, meta["extra"])
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise FormatError(f"{source} holds an inconsistent {cls.__name__} checkpoint: {exc}") from exc
        return obj

    # -- helpers ------------------------------------------------------------------------------
    def _check_rollouts(self, rollouts: Rollouts, n: int) -> None:
        if not isinstance(rollouts, Rollouts):
            raise InputError(f"rollouts must be a langqd.envs.Rollouts, got {type(rollouts).__name__}")
        if len(rollouts) != n:
            raise InputError(f"got {len(rollouts)} rollouts for {n} genomes; evaluate every asked genome once")
        _, steps, obs_dim = rollouts.observations.shape
        if not np.all(np.isfinite(rollouts.bds)):
            raise InputError(
                "some rollouts end at a NaN or infinite position; check the simulator or evaluate function"
            )
        if obs_dim != self._layer_sizes[0]:
            raise InputError(
                f"the rollouts' observations have {obs_dim} values but the MLP's layer_sizes start with "
                f"{self._layer_sizes[0]}; make layer_sizes[0] equal to the maze's observation size"
            )
        if self._episode is not None and (steps, obs_dim) != self._episode:
            raise InputError(
                f"rollouts have {steps} steps of {obs_dim} observations, but earlier generations had "
                f"{self._episode[0]} of {self._episode[1]}; evaluate every generation with the same maze settings"
            )
        if self._layout_name is not None and rollouts.layout_name != self._layout_name:
            raise InputError(
                f"rollouts come from layout {rollouts.layout_name!r} but earlier ones from {self._layout_name!r}; "
                "use one layout per run"
            )
        self._episode = (steps, obs_dim)
        self._layout_name = rollouts.layout_name

    def _novelty_of(self, bds: np.ndarray, reference: np.ndarray) -> Float64Array:
        """Novelty with the config's ``k`` and ``exclude_self``; 0 where there is nobody to compare with."""
        exclude_self: bool = getattr(self._config, "exclude_self")  # noqa: B009
        k: int = getattr(self._config, "k")  # noqa: B009
        if len(reference) - int(exclude_self) < 1:
            return np.zeros(len(bds), dtype=np.float64)
        return novelty(bds, reference, k, exclude_self=exclude_self)

    def _mutate(self, parents: np.ndarray) -> Float64Array:
        cfg: Any = self._config
        low, high = cfg.genome_bounds
        return polynomial_bounded_mutation(
            parents, eta=cfg.eta, prob=cfg.mutation_prob, low=low, high=high, rng=self._rng
        )

    def _random_genomes(self, n: int) -> Float64Array:
        low, high = getattr(self._config, "genome_bounds")  # noqa: B009
        return uniform_genomes(n, self._genome_size, low=low, high=high, rng=self._rng)

    def _new_columns(self) -> _Columns:
        steps, obs_dim = self._episode if self._episode is not None else (1, self._layer_sizes[0])
        return _Columns(self._genome_size, steps, obs_dim)

    # -- hooks ----------------------------------------------------------------------------------
    def _propose(self) -> np.ndarray:
        raise NotImplementedError

    def _integrate(self, genomes: np.ndarray, rollouts: Rollouts) -> np.ndarray:
        """Use the evaluated genomes; return the novelties scored this generation (for stats)."""
        raise NotImplementedError

    def _elites(self) -> _Columns:
        raise NotImplementedError

    def _archive_size(self) -> int:
        return len(self._elites())

    def _fill(self) -> float:
        raise NotImplementedError

    def _state_arrays(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _state_extra(self) -> dict[str, Any]:
        return {}

    @classmethod
    def _from_state(cls, config: BaseModel, extra: Any) -> Self:
        raise NotImplementedError

    def _restore(self, arrays: dict[str, np.ndarray], extra: Any) -> None:
        raise NotImplementedError


def grid_fill(bds: np.ndarray, low: np.ndarray, high: np.ndarray, cells: tuple[int, ...]) -> float:
    """Fraction of the cells of a regular grid over ``[low, high]`` holding at least one of ``bds``."""
    total = int(np.prod(cells))
    if len(bds) == 0:
        return 0.0
    return float(np.unique(grid_cells(bds, low, high, cells)).size) / total


def grid_cells(bds: np.ndarray, low: np.ndarray, high: np.ndarray, cells: tuple[int, ...]) -> np.ndarray:
    """Flat (row-major) cell index of each BD in a regular grid of ``cells`` over ``[low, high]``.

    Cell ``i`` of a dimension covers ``[low + i w, low + (i + 1) w)`` with ``w = (high - low) / cells``;
    a BD on an inner border belongs to the upper cell, ``high`` itself to the last cell, and BDs
    outside the bounds are clipped into the border cells.
    """
    arr = np.asarray(bds, dtype=np.float64)
    c = np.asarray(cells, dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] != c.size:
        raise InputError(f"bds must have shape (n, {c.size}) for a {c.size}-d grid, got {arr.shape}")
    # multiply before dividing: a BD exactly on a border lands exactly on an integer
    scaled = np.floor((arr - low) * c / (high - low))
    idx = np.clip(scaled, 0, c - 1).astype(np.int64)
    flat: np.ndarray = np.asarray(np.ravel_multi_index(tuple(idx.T), tuple(int(x) for x in c)), dtype=np.int64)
    return flat
