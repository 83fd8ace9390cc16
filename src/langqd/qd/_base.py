"""What the built-in QD algorithms share: ask/tell alternation, validation, stats and exact save/load.

:class:`AskTellBase` implements the whole :class:`langqd.qd.QDAlgorithm` contract once, so that
:class:`langqd.qd.NoveltySearch` and :class:`langqd.qd.MapElites` only say how they propose
genomes and how they integrate evaluated ones (the abstract methods), which they do by
composing three parts: a descriptor function (``_descriptors.py``: what of a rollout is compared),
an archive (``_archives.py``) and an emitter (``_emitters.py``: parent selection and mutation).
A new algorithm outside langqd needs none of this: it implements the Protocol directly
(``docs/extending/qd_algorithm.md``).
"""

from __future__ import annotations

import math
import uuid
from abc import ABC, abstractmethod
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

import numpy as np
from pydantic import BaseModel

from langqd._core._grid import grid_fill
from langqd._core._io import atomic_write_json, atomic_write_npz, read_npz, read_versioned_json
from langqd._core._rng import as_generator
from langqd._core._types import Float64Array, FloatArray
from langqd.envs import MazeLayout, Rollouts
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd._descriptors import DescriptorFn, descriptor_function, validated_descriptors
from langqd.qd._emitters import MutationEmitter
from langqd.qd._mlp_policy import genome_size
from langqd.qd._protocols import GenerationStats
from langqd.qd._repertoire import Repertoire
from langqd.qd._rng_state import rng_from_json, rng_state_to_json
from langqd.qd._settings import PAPER_BD_BOUNDS, AskTellSettings
from langqd.qd._store import ColumnStore

if TYPE_CHECKING:
    from typing import Self

__all__ = ["AskTellBase"]

_CHECKPOINT_VERSION = 1
_STATE_FILE = "state.json"
_ARRAYS_PREFIX = "arrays-"


C = TypeVar("C", bound=AskTellSettings)


class AskTellBase(ABC, Generic[C]):
    """What the built-in algorithms share: ask/tell alternation, validation, stats, save/load.

    A subclass sets ``_KIND`` (checkpoint format name), ``_ALGORITHM`` (provenance name),
    ``_CONFIG`` (its config class) and ``_BD_CELLS_HINT`` (where the BD grid's cells come from,
    for error messages) and implements the abstract methods. Both built-ins search a box
    ``[bd_low, bd_high]`` of the behaviour space divided into the grid of :meth:`_bd_cells`;
    the base checks the box and records it in checkpoints. The descriptor function is the one
    part the base holds (``descriptor_fn``, default: the config's ``descriptor``); a subclass
    builds its archive and its emitter (:meth:`_mutation_emitter`) and composes them.
    """

    _KIND: ClassVar[str]
    _ALGORITHM: ClassVar[str]
    _CONFIG: ClassVar[type[BaseModel]]
    _BD_CELLS_HINT: ClassVar[str]

    def __init__(
        self,
        config: C,
        seed: int | np.random.Generator | None,
        *,
        bd_low: Sequence[float] | None,
        bd_high: Sequence[float] | None,
        layout: MazeLayout | None = None,
        descriptor_fn: DescriptorFn | None = None,
    ) -> None:
        given: object = config  # checked as an object: a caller may pass any config, typed or not
        if not isinstance(given, self._CONFIG):
            raise ConfigError(
                f"{type(self).__name__} needs a {self._CONFIG.__name__}, got {type(config).__name__}; "
                f"build one with {self._CONFIG.__name__}(...)"
            )
        self._config: C = config
        self._rng = as_generator(seed)
        self._seed: int | None = int(seed) if isinstance(seed, (int, np.integer)) else None
        self._layer_sizes = config.layer_sizes
        self._genome_size = genome_size(config.layer_sizes)
        self._generation = 0
        self._evaluations = 0
        self._pending: np.ndarray | None = None
        self._episode: tuple[int, int] | None = None  # (steps, obs_dim) fixed by the first tell
        self._layout_name: str | None = None
        self._stats = GenerationStats(0, 0, 0.0, math.nan, math.nan, 0)
        self._bd_low, self._bd_high = self._check_bd_bounds(*self._chosen_bd_bounds(bd_low, bd_high, layout))
        if descriptor_fn is not None and not callable(descriptor_fn):
            raise InputError(
                "descriptor_fn must be a callable (n, T, 3) poses -> (n, d) descriptors, "
                f"got {type(descriptor_fn).__name__}"
            )
        self._custom_descriptor = descriptor_fn is not None
        self._descriptor_fn: DescriptorFn = (
            descriptor_fn if descriptor_fn is not None else descriptor_function(config.descriptor, config.route_points)
        )

    def _chosen_bd_bounds(
        self, bd_low: Sequence[float] | None, bd_high: Sequence[float] | None, layout: MazeLayout | None
    ) -> tuple[Sequence[float], Sequence[float]]:
        """The BD box: ``bd_low``/``bd_high`` if given, else ``config.bd_bounds``, the layout's, the paper maze's.

        Explicit bounds that differ from a set ``config.bd_bounds`` are refused (two answers to one question).
        """
        configured = self._config.bd_bounds
        if (bd_low is None) != (bd_high is None):
            raise InputError("give both bd_low and bd_high, or neither (then the config's or the layout's bounds)")
        if bd_low is not None and bd_high is not None:
            given = (tuple(float(v) for v in bd_low), tuple(float(v) for v in bd_high))
            if configured is not None and given != (tuple(configured[0]), tuple(configured[1])):
                raise InputError(
                    f"bd_low={given[0]} and bd_high={given[1]} differ from the config's bd_bounds={configured}; "
                    "set the bounds in one place"
                )
            return bd_low, bd_high
        if configured is not None:
            return configured
        if layout is not None:
            low, high = layout.bd_bounds
            return tuple(float(v) for v in low), tuple(float(v) for v in high)
        return PAPER_BD_BOUNDS

    def _check_bd_bounds(self, bd_low: Sequence[float], bd_high: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """``bd_low`` and ``bd_high`` as arrays, checked to be a finite box with one side per grid dimension."""
        cells = self._bd_cells()
        low = np.asarray(bd_low, dtype=np.float64)
        high = np.asarray(bd_high, dtype=np.float64)
        if (
            low.shape != (len(cells),)
            or high.shape != (len(cells),)
            or not np.all(np.isfinite(low) & np.isfinite(high))
            or not np.all(low < high)
        ):
            raise InputError(
                f"bd_low and bd_high must be finite, of length {len(cells)} ({self._BD_CELLS_HINT}) with "
                f"bd_low < bd_high; got {tuple(bd_low)} and {tuple(bd_high)}"
            )
        return low, high

    # -- public API ---------------------------------------------------------------------------
    @property
    def bd_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the lower and upper BD bounds of the grid (MAP-Elites' cells, Novelty Search's fill)."""
        return self._bd_low.copy(), self._bd_high.copy()

    @property
    def descriptor_fn(self) -> DescriptorFn:
        """The descriptor function: what of each rollout (its (T, 3) poses) the search compares."""
        return self._descriptor_fn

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
        if self._episode is None or self._layout_name is None:
            raise InputError(
                "the repertoire is undefined before the first tell(): run at least one ask()/tell() generation"
            )
        columns = {name: np.array(col, copy=True) for name, col in self._elites().arrays().items()}
        for col in columns.values():
            col.setflags(write=False)
        return Repertoire(
            **columns,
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
        stores = self._stores()
        arrays = dict(self._extra_arrays())
        for prefix, store in stores.items():
            if store is not None:
                arrays.update(store.prefixed(prefix))
        if self._pending is not None:
            arrays["pending"] = self._pending
        name = f"{_ARRAYS_PREFIX}{self._generation:06d}-{uuid.uuid4().hex[:8]}.npz"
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
            "extra": {
                "bd_low": self._bd_low.tolist(),
                "bd_high": self._bd_high.tolist(),
                **{f"has_{prefix}": store is not None for prefix, store in stores.items()},
                # only for a custom descriptor function, so that a default checkpoint stays as it was
                **({"descriptor_fn": _callable_name(self._descriptor_fn)} if self._custom_descriptor else {}),
            },
        }
        atomic_write_json(target / _STATE_FILE, header)
        for old in target.glob(f"{_ARRAYS_PREFIX}*.npz"):
            if old.name != name:
                old.unlink(missing_ok=True)

    @classmethod
    def is_saved(cls, directory: str | Path) -> bool:
        """Whether ``directory`` holds a finished :meth:`save` (``state.json`` is written last)."""
        return (Path(directory) / _STATE_FILE).is_file()

    @classmethod
    def load(cls, directory: str | Path, *, descriptor_fn: DescriptorFn | None = None) -> Self:
        """Restore an algorithm written by :meth:`save`; continuing it equals an uninterrupted run.

        An algorithm made with a custom ``descriptor_fn`` is loaded with the same function again
        (a function is not saved); :class:`InputError` if one is missing, or given for a
        checkpoint made with the config's descriptor.
        """
        source = Path(directory) / _STATE_FILE
        meta = read_versioned_json(
            source,
            kind=cls._KIND,
            versions=(_CHECKPOINT_VERSION,),
            what=f"{cls.__name__} checkpoint",
            name="checkpoint",
        )
        saved_extra = meta.get("extra")
        saved_fn = saved_extra.get("descriptor_fn") if isinstance(saved_extra, dict) else None
        _check_descriptor_fn(source, saved_fn, descriptor_fn)
        try:
            config: Any = cls._CONFIG.model_validate(meta["config"])  # Any: __init__ checks its class
            arrays = read_npz(Path(directory) / str(meta["arrays"]), what=f"{cls.__name__} checkpoint arrays")
            extra = meta["extra"]
            parts: dict[str, Any] = {} if descriptor_fn is None else {"descriptor_fn": descriptor_fn}
            obj = cls(config, seed=0, bd_low=extra["bd_low"], bd_high=extra["bd_high"], **parts)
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
            stores = {
                prefix: ColumnStore.from_prefixed(arrays, prefix) if extra[f"has_{prefix}"] else None
                for prefix in obj._stores()
            }
            obj._restore(stores, arrays)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise FormatError(f"{source} holds an inconsistent {cls.__name__} checkpoint: {exc}") from exc
        return obj

    def _load_like(self, directory: str | Path) -> Self:
        """:meth:`load` with this algorithm's parts that a checkpoint cannot hold (a custom descriptor function)."""
        if self._custom_descriptor:
            return type(self).load(directory, descriptor_fn=self._descriptor_fn)
        return type(self).load(directory)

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

    def _descriptors(self, store: ColumnStore) -> Float64Array:
        """What the search compares for each row of ``store``: the descriptor function of its poses."""
        out = self._descriptor_fn(store.column("poses"))
        return validated_descriptors(out, len(store), self._descriptor_fn) if self._custom_descriptor else out

    def _mutation_emitter(self, *, initial_size: int, batch_size: int) -> MutationEmitter:
        """The emitter of the config's genome bounds and mutation (``eta``, ``mutation_prob``)."""
        cfg = self._config
        return MutationEmitter(
            self._genome_size,
            genome_bounds=cfg.genome_bounds,
            eta=cfg.eta,
            mutation_prob=cfg.mutation_prob,
            initial_size=initial_size,
            batch_size=batch_size,
        )

    def _new_columns(self) -> ColumnStore:
        steps, obs_dim = self._episode if self._episode is not None else (1, self._layer_sizes[0])
        return ColumnStore(self._genome_size, steps, obs_dim)

    # -- what a subclass says -------------------------------------------------------------------
    @abstractmethod
    def _bd_cells(self) -> tuple[int, ...]:
        """Cells per dimension of the grid over ``[bd_low, bd_high]`` (called once the config is checked)."""

    @abstractmethod
    def _propose(self) -> np.ndarray:
        """The genomes of the next ``ask`` (before they are frozen and recorded as pending)."""

    @abstractmethod
    def _integrate(self, genomes: np.ndarray, rollouts: Rollouts) -> np.ndarray:
        """Use the evaluated genomes; return the novelties scored this generation (for stats)."""

    @abstractmethod
    def _elites(self) -> ColumnStore:
        """The store whose rows are the repertoire (an empty one before the first ``tell``)."""

    @abstractmethod
    def _stores(self) -> dict[str, ColumnStore | None]:
        """The stores a checkpoint holds, by name (None for one not made yet); the names must not change."""

    @abstractmethod
    def _restore(self, stores: dict[str, ColumnStore | None], arrays: dict[str, np.ndarray]) -> None:
        """Take back the :meth:`_stores` of a checkpoint and its :meth:`_extra_arrays` (in ``arrays``)."""

    def _extra_arrays(self) -> dict[str, np.ndarray]:
        """Arrays besides the stores that a checkpoint must keep (none by default)."""
        return {}

    def _archive_size(self) -> int:
        """``GenerationStats.archive_size``: the number of elites."""
        return len(self._elites())

    def _fill(self) -> float:
        """``GenerationStats.fill``: the fraction of the BD grid's cells holding an elite."""
        return grid_fill(self._elites().bds, self._bd_low, self._bd_high, self._bd_cells())


def _check_descriptor_fn(source: Path, saved: object, given: DescriptorFn | None) -> None:
    """InputError unless a custom descriptor function is given exactly when the checkpoint was made with one."""
    if saved is not None and given is None:
        raise InputError(
            f"{source} was made with a custom descriptor function ({saved}); pass it again: "
            "load(directory, descriptor_fn=...), or give qd.run an algorithm built with it"
        )
    if saved is None and given is not None:
        raise InputError(
            f"{source} was made with the config's descriptor, not a custom descriptor_fn; load it without one"
        )


def _callable_name(fn: object) -> str:
    """``module.qualname`` of a function or of a callable's class (no memory address: checkpoints stay stable)."""
    named = fn if hasattr(fn, "__qualname__") else type(fn)
    return f"{getattr(named, '__module__', '?')}.{getattr(named, '__qualname__', '?')}"
