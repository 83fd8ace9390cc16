"""Actions as k-means cluster ids plus continuous offsets (SPEC section 6).

The wheel commands of a repertoire are multimodal (many elites drive at full speed, others
turn on the spot), so the policy predicts a *cluster* with a classifier and a small
*offset* from its centre with a regression head: ``action = centre(ids) + offset``.
:class:`KMeansActionCodec` learns the centres and converts between the two views:

* ``mode="per_dim"`` (the paper): one 1-D k-means per action dimension, ``clusters=(4, 4)``;
  one classification head per dimension (H = 2), head ``h`` picks the value of dimension
  ``h``, so the 4 x 4 centre grid has 16 combinations;
* ``mode="joint"`` (Behaviour Transformer style): one k-means over the whole action vector,
  ``clusters=K``; one head (H = 1) picks one of K centres in the plane, which follows
  correlated modes (both wheels fast, both slow) with fewer clusters.

Only the centres and the settings are stored (JSON), never the sklearn object.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from langqd import __version__
from langqd._core._io import atomic_write_json, read_versioned_json
from langqd._core._options import CODEC_MODES, CodecMode
from langqd._core._rng import as_generator
from langqd._core._validate import is_int
from langqd.errors import ConfigError, FormatError, InputError

__all__ = ["CODEC_FORMAT", "CODEC_VERSION", "KMeansActionCodec"]

#: Format name and version of the JSON file :meth:`KMeansActionCodec.save` writes.
CODEC_FORMAT = "langqd.action_codec"
CODEC_VERSION = 1

_CHUNK = 65_536  # rows per distance block in joint encoding

Float64Array = npt.NDArray[np.float64]


def _positive_int(name: str, value: Any) -> int:
    if not is_int(value, numpy=True) or value < 1:
        raise ConfigError(f"{name} must be a positive int, got {value!r}")
    return int(value)


class KMeansActionCodec:
    """Learn action cluster centres with k-means; encode actions as (cluster ids, offsets) and back.

    Settings (stored by the constructor, used by :meth:`fit`):

    * ``mode``: ``"per_dim"`` (one 1-D k-means per action dimension) or ``"joint"`` (one
      k-means over the action vectors), see the module docstring;
    * ``clusters``: per_dim: clusters per dimension, an int (the same for every dimension)
      or one int per dimension; joint: the number of clusters, an int (or a 1-tuple);
    * ``seed``: k-means initialisation and row subsampling (int, Generator or None);
    * ``n_init``: k-means restarts, the best inertia kept;
    * ``max_samples``: :meth:`fit` clusters a random subsample of at most this many rows.

    Learned (after :meth:`fit` or :meth:`load`): ``centres_`` (one float64 array per head:
    per_dim ``(K_h,)`` sorted ascending, joint ``(K, D)`` sorted by first then second
    coordinate) and ``action_dim_`` (D). :attr:`n_heads` and :attr:`n_bins` size the
    model's classification heads.
    """

    def __init__(
        self,
        mode: CodecMode = "per_dim",
        clusters: int | tuple[int, ...] = (4, 4),
        seed: int | np.random.Generator | None = 0,
        n_init: int = 4,
        max_samples: int = 200_000,
    ) -> None:
        if mode not in CODEC_MODES:
            raise ConfigError(f"mode must be 'per_dim' or 'joint', got {mode!r}")
        self.mode: CodecMode = mode
        if is_int(clusters, numpy=True):
            self.clusters: int | tuple[int, ...] = _positive_int("clusters", clusters)
        elif isinstance(clusters, (tuple, list)) and clusters:
            self.clusters = tuple(_positive_int("clusters", c) for c in clusters)
            if mode == "joint" and len(self.clusters) != 1:
                raise ConfigError(f"joint mode takes one number of clusters (an int), got {clusters!r}")
        else:
            raise ConfigError(f"clusters must be a positive int or a non-empty tuple of them, got {clusters!r}")
        self.seed = seed
        self.n_init = _positive_int("n_init", n_init)
        self.max_samples = _positive_int("max_samples", max_samples)
        self.centres_: tuple[Float64Array, ...] | None = None
        self.action_dim_: int | None = None

    # -- fitting ------------------------------------------------------------------------------
    def _bins_for(self, dim: int) -> tuple[int, ...]:
        if self.mode == "joint":
            return (self.clusters if isinstance(self.clusters, int) else self.clusters[0],)
        if isinstance(self.clusters, int):
            return (self.clusters,) * dim
        if len(self.clusters) != dim:
            raise InputError(
                f"clusters {self.clusters} give {len(self.clusters)} dimensions but the actions have {dim}; "
                "pass one number of clusters per action dimension (or one int)"
            )
        return self.clusters

    def fit(self, actions: npt.ArrayLike) -> KMeansActionCodec:
        """Learn the centres from (N, D) actions (e.g. ``repertoire.actions.reshape(-1, 2)``); return self.

        Rows are subsampled to ``max_samples`` with the seed. Raises :class:`InputError` for
        non-finite values or fewer distinct values (rows in joint mode) than clusters.
        """
        arr = np.asarray(actions, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
            raise InputError(f"fit takes an (N, D) array of actions with N >= 1, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InputError("fit: actions contain NaN or infinite values; clean them first")
        from sklearn.cluster import KMeans  # here, not at import: scikit-learn takes about 1 s to load

        dim = arr.shape[1]
        bins = self._bins_for(dim)
        rng = as_generator(self.seed)
        if arr.shape[0] > self.max_samples:
            arr = arr[np.sort(rng.choice(arr.shape[0], size=self.max_samples, replace=False))]
        if self.mode == "joint":
            columns = [arr]
        else:
            columns = [arr[:, d : d + 1] for d in range(dim)]
        centres: list[Float64Array] = []
        for h, (data, k) in enumerate(zip(columns, bins, strict=True)):
            distinct = np.unique(data, axis=0).shape[0]
            if distinct < k:
                what = "distinct action rows" if self.mode == "joint" else f"distinct values in dimension {h}"
                raise InputError(f"fit: {distinct} {what} for {k} clusters; use fewer clusters or more actions")
            km = KMeans(n_clusters=k, n_init=self.n_init, random_state=int(rng.integers(0, 2**31 - 1)))
            km.fit(data)
            found = np.asarray(km.cluster_centers_, dtype=np.float64)
            if self.mode == "joint":
                order = np.lexsort(found.T[::-1])
                centres.append(np.ascontiguousarray(found[order]))
            else:
                centres.append(np.sort(found[:, 0]))
        self._set(tuple(centres), dim)
        return self

    def _set(self, centres: tuple[Float64Array, ...], dim: int) -> None:
        for c in centres:
            c.setflags(write=False)
        self.centres_ = centres
        self.action_dim_ = dim

    def _centres(self) -> tuple[Float64Array, ...]:
        if self.centres_ is None:
            raise InputError("this KMeansActionCodec is not fitted: call fit(actions) or KMeansActionCodec.load first")
        return self.centres_

    @property
    def fitted(self) -> bool:
        """Whether centres exist (after :meth:`fit` or :meth:`load`)."""
        return self.centres_ is not None

    @property
    def n_heads(self) -> int:
        """H: classification heads, one per action dimension (per_dim) or 1 (joint)."""
        return len(self._centres())

    @property
    def n_bins(self) -> tuple[int, ...]:
        """Clusters per head (``(4, 4)`` for the paper): the size of each head's softmax."""
        return tuple(int(c.shape[0]) for c in self._centres())

    @property
    def dim(self) -> int:
        """D: the action dimension learned by :meth:`fit`."""
        self._centres()
        assert self.action_dim_ is not None
        return self.action_dim_

    def centre_table(self) -> npt.NDArray[np.float32]:
        """(H, max K, D) float32 table whose rows, one per head, add up to a centre.

        ``centres_of(ids) == sum_h table[h, ids[..., h]]``: per_dim head ``h`` contributes
        its centre value in dimension ``h`` and 0 elsewhere; the joint head contributes the
        whole centre. Rows beyond a head's ``n_bins`` are 0. Meant for models that look
        centres up on tensors (e.g. ``torch.from_numpy(codec.centre_table())``).
        """
        centres = self._centres()
        dim = self.dim
        table = np.zeros((len(centres), max(self.n_bins), dim), dtype=np.float32)
        for h, c in enumerate(centres):
            if self.mode == "joint":
                table[h, : c.shape[0]] = c
            else:
                table[h, : c.shape[0], h] = c
        return table

    # -- conversion ---------------------------------------------------------------------------
    def _check_actions(self, actions: npt.ArrayLike) -> Float64Array:
        arr = np.asarray(actions, dtype=np.float64)
        if arr.ndim < 1 or arr.shape[-1] != self.dim:
            raise InputError(f"actions must have shape (..., {self.dim}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise InputError("actions contain NaN or infinite values")
        return arr

    def encode(self, actions: npt.ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
        """(..., D) actions -> (ids (..., H) int64 of the nearest centres, offsets (..., D) float32).

        ``offsets = actions - centres_of(ids)``, so :meth:`decode` gives the actions back
        (to float32 precision).
        """
        arr = self._check_actions(actions)
        centres = self._centres()
        if self.mode == "joint":
            c = centres[0]
            flat = arr.reshape(-1, arr.shape[-1])
            nearest = np.empty(flat.shape[0], dtype=np.int64)
            for start in range(0, flat.shape[0], _CHUNK):  # bounded memory: (chunk, K, D) at a time
                part = flat[start : start + _CHUNK]
                nearest[start : start + _CHUNK] = np.argmin(((part[:, None, :] - c) ** 2).sum(axis=-1), axis=-1)
            ids = nearest.reshape(arr.shape[:-1] + (1,))
        else:
            cols = []
            for d, c in enumerate(centres):
                # nearest centre of sorted 1-D centres: count the midpoints below the value
                mids = (c[1:] + c[:-1]) / 2.0
                cols.append(np.searchsorted(mids, arr[..., d], side="left"))
            ids = np.stack(cols, axis=-1).astype(np.int64)
        offsets = (arr - self._centres_of(ids)).astype(np.float32)
        return ids, offsets

    def _centres_of(self, ids: np.ndarray) -> Float64Array:
        centres = self._centres()
        if self.mode == "joint":
            picked: Float64Array = centres[0][ids[..., 0]]
            return picked
        return np.stack([c[ids[..., h]] for h, c in enumerate(centres)], axis=-1)

    def centres_of(self, ids: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """(..., H) cluster ids -> (..., D) float32 centres; raises :class:`InputError` for ids out of range."""
        arr = np.asarray(ids)
        heads = self.n_heads
        if arr.ndim < 1 or arr.shape[-1] != heads or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
            raise InputError(f"ids must be ints of shape (..., {heads}), got {arr.dtype} {arr.shape}")
        bins = np.asarray(self.n_bins)
        if arr.size and (np.any(arr < 0) or np.any(arr >= bins)):
            raise InputError(f"ids out of range: head h takes ids in [0, n_bins[h]) with n_bins={self.n_bins}")
        return self._centres_of(arr.astype(np.int64)).astype(np.float32)

    def decode(self, ids: npt.ArrayLike, offsets: npt.ArrayLike) -> npt.NDArray[np.float32]:
        """(..., H) ids and (..., D) offsets -> (..., D) float32 actions ``centres_of(ids) + offsets``."""
        centres = self.centres_of(ids).astype(np.float64)
        off = np.asarray(offsets, dtype=np.float64)
        if off.shape != centres.shape:
            raise InputError(f"offsets must have shape {centres.shape} to match the ids, got {off.shape}")
        return (centres + off).astype(np.float32)

    # -- files --------------------------------------------------------------------------------
    def _settings(self) -> dict[str, Any]:
        clusters = self.clusters if isinstance(self.clusters, int) else list(self.clusters)
        return {"mode": self.mode, "clusters": clusters, "n_init": self.n_init, "max_samples": self.max_samples}

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write settings and centres as one JSON file (atomically; floats round-trip exactly)."""
        centres = self._centres()
        document = {
            "format": CODEC_FORMAT,
            "version": CODEC_VERSION,
            "langqd_version": __version__,
            "settings": self._settings(),
            "seed": self.seed if isinstance(self.seed, int) else None,
            "action_dim": self.dim,
            "centres": [c.tolist() for c in centres],
        }
        return atomic_write_json(path, document)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> KMeansActionCodec:
        """Read a codec written by :meth:`save`; a foreign or inconsistent file raises :class:`FormatError`."""
        source = Path(path)
        document = read_versioned_json(source, kind=CODEC_FORMAT, versions=(CODEC_VERSION,), what="action codec file")
        try:
            settings = dict(document["settings"])
            clusters = settings.pop("clusters")
            out = cls(
                clusters=clusters if isinstance(clusters, int) else tuple(clusters), seed=document["seed"], **settings
            )
            dim = int(document["action_dim"])
            centres = tuple(np.asarray(c, dtype=np.float64) for c in document["centres"])
            bins = out._bins_for(dim)
        except (KeyError, TypeError, ValueError, ConfigError, InputError) as exc:
            raise FormatError(f"{source} holds an invalid action codec: {exc}; re-save it") from exc
        expected = [(k, dim) for k in bins] if out.mode == "joint" else [(k,) for k in bins]
        if [c.shape for c in centres] != expected or not all(np.all(np.isfinite(c)) for c in centres):
            raise FormatError(f"{source}: centres have shapes {[c.shape for c in centres]}, expected {expected}")
        out._set(centres, dim)
        return out

    def __repr__(self) -> str:
        learned = f", n_bins={self.n_bins}" if self.fitted else ", unfitted"
        return f"KMeansActionCodec(mode={self.mode!r}, clusters={self.clusters!r}{learned})"
