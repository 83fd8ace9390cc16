"""(description, trajectory) pairs as a torch dataset.

:meth:`DescribedDataset.build` joins a :class:`~langqd.qd.Repertoire` with the descriptions
of its trajectories, tokenizes the texts, normalises observations and behaviour descriptors
(:data:`~langqd.model.NORMALISATION`, :mod:`langqd.model._normalisation`) and encodes the actions with a fitted
:class:`~langqd.model.KMeansActionCodec`, once, into column arrays; ``__getitem__`` only
slices them. Trajectories without a description are skipped and counted
(:attr:`DescribedDataset.n_missing`); a trajectory with several descriptions (paraphrases)
gives one example per description, sharing its trajectory arrays.

Splitting: descriptions refer to the rows of the repertoire they were written for, and a
repertoire cut with ``select`` renumbers its rows, so split the *rows* instead:
:func:`langqd.qd.split_rows` gives the train / validation / test rows, and
``build(..., rows=...)`` keeps one part. Fit the tokenizer and the codec on the training
part only.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset

from langqd._core._rng import as_generator
from langqd._core._validate import check_int, frozen, is_int
from langqd.envs import MazeConfig, MazeLayout
from langqd.errors import ConfigError, InputError
from langqd.llm import Description
from langqd.model._action_codec import KMeansActionCodec
from langqd.model._normalisation import Normalisation, normalise_bd, normalise_obs
from langqd.model._tokenizer import TextTokenizer
from langqd.qd import Repertoire

__all__ = ["DescribedDataset", "TrainingExample", "collate"]

logger = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
I64 = npt.NDArray[np.int64]


# -- records ------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True, eq=False)
class TrainingExample:
    """One (description, trajectory) pair, ready for the model; arrays read-only.

    ``text_ids`` (L,) int64 ``[CLS] ... [SEP]``; ``bd`` (2,) float32 normalised final
    position; ``observations`` (T, D) float32 normalised; ``actions`` (T, 2) float32 raw;
    ``action_ids`` (T, H) int64 and ``offsets`` (T, 2) float32 from the codec;
    ``trajectory_index``: its repertoire row; ``style``: the description's style ("" when
    the descriptions were a plain mapping).
    """

    text_ids: I64
    bd: F32
    observations: F32
    actions: F32
    action_ids: I64
    offsets: F32
    trajectory_index: int
    style: str

    def __post_init__(self) -> None:
        t = np.asarray(self.observations).shape[0] if np.asarray(self.observations).ndim == 2 else -1
        checks = {
            "text_ids": (np.int64, 1, None),
            "bd": (np.float32, 1, (2,)),
            "observations": (np.float32, 2, None),
            "actions": (np.float32, 2, (t, 2)),
            "action_ids": (np.int64, 2, None),
            "offsets": (np.float32, 2, (t, 2)),
        }
        for name, (dtype, ndim, shape) in checks.items():
            arr = np.asarray(getattr(self, name))
            if arr.dtype != dtype or arr.ndim != ndim or (shape is not None and arr.shape != shape):
                raise InputError(
                    f"TrainingExample.{name} must be {np.dtype(dtype).name} of rank {ndim}"
                    + (f" and shape {shape}" if shape is not None else "")
                    + f", got {arr.dtype} {arr.shape}"
                )
            object.__setattr__(self, name, frozen(arr))
        if self.action_ids.shape[0] != t:
            raise InputError(f"action_ids has {self.action_ids.shape[0]} steps, observations {t}")
        object.__setattr__(self, "trajectory_index", int(self.trajectory_index))

    def __repr__(self) -> str:
        return (
            f"TrainingExample(trajectory_index={self.trajectory_index}, style={self.style!r}, "
            f"text_tokens={self.text_ids.size}, steps={self.observations.shape[0]}, heads={self.action_ids.shape[1]})"
        )


# -- dataset ------------------------------------------------------------------------------------
def _pairs(descriptions: Sequence[Description] | Mapping[int, str]) -> list[tuple[int, str, str]]:
    """(trajectory_index, text, style) of every description, in the given order."""
    if isinstance(descriptions, Mapping):
        out = []
        for key, text in descriptions.items():
            if not is_int(key, numpy=True) or not isinstance(text, str):
                raise InputError(f"a descriptions mapping must map int rows to str texts, got {key!r}: {text!r}")
            out.append((int(key), text, ""))
        return out
    out = []
    for i, d in enumerate(descriptions):
        if not isinstance(d, Description):
            raise InputError(f"descriptions[{i}] is a {type(d).__name__}, expected langqd.llm.Description")
        out.append((int(d.trajectory_index), d.text, str(d.style)))
    return out


def described_rows(
    descriptions: Sequence[Description] | Mapping[int, str], rows: Sequence[int] | np.ndarray | None, n: int
) -> tuple[list[tuple[int, str, str]], list[int], int]:
    """The descriptions of ``rows`` (default: all ``n``) as sorted (row, text, style) triples.

    Also returns the described rows and how many rows asked for have no description (logged).
    Refuses malformed or duplicate rows and descriptions of rows the repertoire lacks.
    """
    if rows is None:
        wanted = np.arange(n, dtype=np.int64)
    else:
        wanted = np.asarray(rows)
        if wanted.size == 0:
            wanted = np.zeros(0, dtype=np.int64)
        if wanted.ndim != 1 or not np.issubdtype(wanted.dtype, np.integer):
            raise InputError(f"rows must be a 1-d sequence of ints, got {wanted.dtype} {wanted.shape}")
        if wanted.size and (wanted.min() < 0 or wanted.max() >= n):
            raise InputError(f"rows must lie in [0, {n}) for a repertoire of {n}")
        if np.unique(wanted).size != wanted.size:
            raise InputError("rows contains duplicates; pass each repertoire row once")
    wanted_set = set(wanted.tolist())
    pairs = []
    for index, text, style in _pairs(descriptions):
        if not 0 <= index < n:
            raise InputError(
                f"a description refers to trajectory {index} but the repertoire has {n} rows; descriptions "
                "must index the repertoire they were written for (split with split_rows, not qd.split)"
            )
        if index in wanted_set:
            pairs.append((index, text, style))
    pairs.sort(key=lambda p: p[0])  # stable: descriptions of one trajectory keep their order
    described = sorted({p[0] for p in pairs})
    n_missing = len(wanted_set) - len(described)
    if n_missing:
        logger.info("%d of %d trajectories have no description and were skipped", n_missing, len(wanted_set))
    return pairs, described, n_missing


def check_repertoire_and_tokenizer(repertoire: object, tokenizer: object) -> None:
    """Refuse a ``repertoire`` that is no :class:`~langqd.qd.Repertoire` or a ``tokenizer`` not fitted."""
    if not isinstance(repertoire, Repertoire):
        raise InputError(f"repertoire must be a langqd.qd.Repertoire, got {type(repertoire).__name__}")
    if not isinstance(tokenizer, TextTokenizer) or not tokenizer.fitted:
        raise InputError("tokenizer must be a fitted TextTokenizer: call TextTokenizer().fit(texts) first")


@dataclass(frozen=True, slots=True, eq=False)
class DescribedTexts:
    """The tokenized descriptions of :func:`described_rows`' pairs, one row per description.

    ``text_ids`` (N, L) and ``text_lengths`` (N,): the tokens; ``example_rows`` (N,): each
    description's trajectory among the ``used`` ones; ``trajectory_index`` (N,): its repertoire row.
    """

    text_ids: I64
    text_lengths: I64
    example_rows: I64
    trajectory_index: I64


def encode_described(pairs: Sequence[tuple[int, str, str]], used: I64, tokenizer: TextTokenizer) -> DescribedTexts:
    """Tokenize the (row, text, style) ``pairs`` and index each into ``used``, the described rows."""
    row_of = {int(r): k for k, r in enumerate(used)}
    text_ids, mask = tokenizer.encode_batch([p[1] for p in pairs])
    return DescribedTexts(
        text_ids=text_ids,
        text_lengths=mask.sum(axis=1).astype(np.int64),
        example_rows=np.asarray([row_of[p[0]] for p in pairs], dtype=np.int64),
        trajectory_index=np.asarray([p[0] for p in pairs], dtype=np.int64),
    )


def _check_window(window: int | None, steps: int) -> int | None:
    if window is None:
        return None
    if not is_int(window, numpy=True) or not 1 <= window <= steps:
        raise ConfigError(f"window must be None or an int in [1, {steps}] (the trajectory length), got {window!r}")
    return int(window)


class DescribedDataset(Dataset[dict[str, torch.Tensor]]):
    """Text-conditioned trajectories for the transformer: one item per (description, trajectory) pair.

    Build it with :meth:`build`. Arrays are stored column-wise: per-trajectory arrays
    (``observations``, ``actions``, ``action_ids``, ``offsets``, ``bd``) once per used
    repertoire row, per-example arrays (padded ``text_ids`` and ``text_lengths``, the
    trajectory each example uses) once per description.

    ``dataset[i]`` is a dict of tensors: ``text_ids`` (L_i,) int64 (unpadded),
    ``bd`` (2,) float32, ``observations`` (W, D) float32, ``actions`` (W, 2) float32,
    ``action_ids`` (W, H) int64, ``offsets`` (W, 2) float32, ``t0`` () int64 (first step
    of the window, so timestep embeddings use ``t0 + arange(W)``) and
    ``trajectory_index`` () int64. W is the trajectory length T, or ``window``: then a
    random W-step crop, drawn from ``(seed, epoch, i)`` so it is the same in every
    DataLoader worker and changes with :meth:`set_epoch`; with ``start_fraction`` p > 0 a
    crop starts at step 0 with probability p (else uniformly), so the episode's start, where
    every robot sees the same observation and only the text and the BD can tell the policy
    what to do, is trained often enough. Batch with :meth:`collate`.
    """

    def __init__(
        self,
        *,
        text_ids: I64,
        text_lengths: I64,
        example_rows: I64,
        trajectory_index: I64,
        styles: tuple[str, ...],
        bd: F32,
        observations: F32,
        actions: F32,
        action_ids: I64,
        offsets: F32,
        pad_id: int,
        normalisation: Normalisation,
        window: int | None,
        seed: int,
        n_missing: int,
        n_truncated: int,
        start_fraction: float = 0.0,
    ) -> None:
        """Store prepared columns; use :meth:`build` rather than calling this directly."""
        self.text_ids = text_ids
        self.text_lengths = text_lengths
        self.example_rows = example_rows
        self.trajectory_index = trajectory_index
        self.styles = styles
        self.bd = bd
        self.observations = observations
        self.actions = actions
        self.action_ids = action_ids
        self.offsets = offsets
        self.pad_id = pad_id
        self.normalisation = normalisation
        self.window = window
        self.seed = seed
        self.start_fraction = float(start_fraction)
        self.epoch = 0
        #: Repertoire rows (among those asked for) that had no description and were skipped.
        self.n_missing = n_missing
        #: Descriptions whose text was truncated to the tokenizer's ``max_length``.
        self.n_truncated = n_truncated

    @classmethod
    def build(
        cls,
        repertoire: Repertoire,
        descriptions: Sequence[Description] | Mapping[int, str],
        tokenizer: TextTokenizer,
        codec: KMeansActionCodec,
        *,
        rows: Sequence[int] | np.ndarray | None = None,
        layout: MazeLayout | None = None,
        config: MazeConfig | None = None,
        window: int | None = None,
        seed: int | np.random.Generator | None = 0,
        start_fraction: float = 0.0,
    ) -> DescribedDataset:
        """Pair the repertoire's trajectories with their descriptions and precompute every array.

        ``descriptions``: :class:`~langqd.llm.Description` records (e.g. from
        :func:`~langqd.llm.read_descriptions`) or a mapping row -> text; their index is the
        repertoire row. ``rows`` restricts the dataset to those rows (e.g. a part of
        :func:`langqd.qd.split_rows`; default all); descriptions of other rows are ignored, rows
        without a description are skipped and counted in :attr:`n_missing` (and logged).
        ``tokenizer`` and ``codec`` must be fitted. ``layout`` / ``config`` give the
        normalisation (default: the paper maze and :class:`~langqd.envs.MazeConfig`).
        ``window`` / ``seed`` / ``start_fraction``: random W-step crops, see the class docstring.
        """
        # Long only with its docstring and keyword signature: the code itself is 50 lines.
        check_repertoire_and_tokenizer(repertoire, tokenizer)
        if not isinstance(codec, KMeansActionCodec) or not codec.fitted:
            raise InputError("codec must be a fitted KMeansActionCodec: call KMeansActionCodec().fit(actions) first")
        n = len(repertoire)
        if codec.dim != repertoire.actions.shape[2]:
            raise InputError(
                f"the codec was fitted on {codec.dim}-d actions but the repertoire's are "
                f"{repertoire.actions.shape[2]}-d; fit it on this repertoire's actions"
            )
        norm = Normalisation.from_env(layout, config)
        if norm.obs_dim != repertoire.obs_dim:
            raise InputError(
                f"the maze config gives {norm.obs_dim} observation channels but the repertoire has "
                f"{repertoire.obs_dim}; pass the MazeConfig the repertoire was made with"
            )
        window = _check_window(window, repertoire.steps)
        if (
            isinstance(start_fraction, bool)
            or not isinstance(start_fraction, (int, float))
            or not (0.0 <= start_fraction <= 1.0)
        ):
            raise ConfigError(f"start_fraction must be a number in [0, 1], got {start_fraction!r}")
        base_seed = int(as_generator(seed).integers(0, 2**63 - 1))
        pairs, described, n_missing = described_rows(descriptions, rows, n)
        used = np.asarray(described, dtype=np.int64)

        before = tokenizer.n_truncated_
        texts = encode_described(pairs, used, tokenizer)
        n_truncated = tokenizer.n_truncated_ - before
        actions = np.array(repertoire.actions[used], dtype=np.float32)
        action_ids, offsets = codec.encode(actions)
        return cls(
            text_ids=texts.text_ids,
            text_lengths=texts.text_lengths,
            example_rows=texts.example_rows,
            trajectory_index=texts.trajectory_index,
            styles=tuple(p[2] for p in pairs),
            bd=normalise_bd(repertoire.bds[used], norm),
            observations=normalise_obs(repertoire.observations[used], norm),
            actions=actions,
            action_ids=action_ids,
            offsets=offsets,
            pad_id=tokenizer.pad_id,
            normalisation=norm,
            window=window,
            seed=base_seed,
            n_missing=n_missing,
            n_truncated=n_truncated,
            start_fraction=start_fraction,
        )

    # -- access -------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.example_rows.shape[0])

    @property
    def steps(self) -> int:
        """T: steps per stored trajectory."""
        return int(self.observations.shape[1])

    @property
    def n_trajectories(self) -> int:
        """Distinct trajectories used (fewer than ``len(self)`` when some have several descriptions)."""
        return int(self.observations.shape[0])

    def set_epoch(self, epoch: int) -> None:
        """Draw new random windows: item ``i``'s crop depends on ``(seed, epoch, i)``."""
        self.epoch = check_int(epoch, "epoch", minimum=0, numpy=True)

    def window_start(self, index: int) -> int:
        """First step t0 of item ``index``'s window (0 without ``window``)."""
        if self.window is None or self.window == self.steps:
            return 0
        rng = np.random.default_rng([self.seed, self.epoch, int(index)])
        if self.start_fraction > 0.0 and rng.random() < self.start_fraction:
            return 0
        return int(rng.integers(0, self.steps - self.window + 1))

    def _index(self, index: int) -> int:
        n = len(self)
        i = int(index)
        if not -n <= i < n:
            raise IndexError(f"example index {index} out of range for a dataset of {n}")
        return i % n if n else i

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        i = self._index(index)
        row = int(self.example_rows[i])
        t0 = self.window_start(i)
        t1 = self.steps if self.window is None else t0 + self.window
        return {
            "text_ids": torch.from_numpy(self.text_ids[i, : self.text_lengths[i]].copy()),
            "bd": torch.from_numpy(self.bd[row].copy()),
            "observations": torch.from_numpy(self.observations[row, t0:t1].copy()),
            "actions": torch.from_numpy(self.actions[row, t0:t1].copy()),
            "action_ids": torch.from_numpy(self.action_ids[row, t0:t1].copy()),
            "offsets": torch.from_numpy(self.offsets[row, t0:t1].copy()),
            "t0": torch.tensor(t0, dtype=torch.int64),
            "trajectory_index": torch.tensor(int(self.trajectory_index[i]), dtype=torch.int64),
        }

    def example(self, index: int) -> TrainingExample:
        """Item ``index`` as a :class:`TrainingExample` (whole trajectory, no window)."""
        i = self._index(index)
        row = int(self.example_rows[i])
        return TrainingExample(
            text_ids=self.text_ids[i, : self.text_lengths[i]],
            bd=self.bd[row],
            observations=self.observations[row],
            actions=self.actions[row],
            action_ids=self.action_ids[row],
            offsets=self.offsets[row],
            trajectory_index=int(self.trajectory_index[i]),
            style=self.styles[i],
        )

    def collate(
        self, items: Sequence[Mapping[str, torch.Tensor]], *, pad_to: int | None = None
    ) -> dict[str, torch.Tensor]:
        """:func:`collate` with this dataset's pad id: pass it as a DataLoader's ``collate_fn``."""
        return collate(items, pad_id=self.pad_id, pad_to=pad_to)

    def __repr__(self) -> str:
        return (
            f"DescribedDataset(examples={len(self)}, trajectories={self.n_trajectories}, steps={self.steps}, "
            f"window={self.window}, max_text={self.text_ids.shape[1]}, missing={self.n_missing}, "
            f"truncated={self.n_truncated})"
        )


def collate(
    items: Sequence[Mapping[str, torch.Tensor]], *, pad_id: int = 0, pad_to: int | None = None
) -> dict[str, torch.Tensor]:
    """Stack dataset items into a batch, right-padding ``text_ids`` to the longest (or to ``pad_to``).

    Adds ``text_mask`` (B, L) bool, True on real tokens. Every other entry is stacked, so
    all items need the same number of steps (the same ``window``).
    """
    if not items:
        raise InputError("collate needs at least one item")
    texts = [item["text_ids"] for item in items]
    longest = max(int(t.shape[0]) for t in texts)
    width = longest if pad_to is None else int(pad_to)
    if width < longest:
        raise InputError(f"pad_to={width} is shorter than the longest text in the batch ({longest}); raise it")
    ids = torch.full((len(items), width), pad_id, dtype=torch.int64)
    mask = torch.zeros((len(items), width), dtype=torch.bool)
    for b, t in enumerate(texts):
        ids[b, : t.shape[0]] = t
        mask[b, : t.shape[0]] = True
    batch: dict[str, torch.Tensor] = {"text_ids": ids, "text_mask": mask}
    for key in items[0]:
        if key == "text_ids":
            continue
        try:
            batch[key] = torch.stack([item[key] for item in items])
        except (RuntimeError, KeyError) as exc:
            raise InputError(f"cannot stack {key!r} across the batch (different windows?): {exc}") from exc
    return batch
