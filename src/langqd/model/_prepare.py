"""From a described repertoire to what :class:`~langqd.model.Trainer` needs: split, tokenizer, codec, datasets.

:func:`prepare_training` is the preparation the ``train`` stage (:func:`langqd.pipeline.run_train`)
and ``examples/05_train.py`` share: split the repertoire rows, fit the tokenizer on the
training descriptions and the action codec on the training actions (unless they come fitted),
size the :class:`TransformerConfig` from them, and build the training and validation
:class:`DescribedDataset`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from langqd.envs import MazeConfig, MazeLayout
from langqd.errors import ConfigError
from langqd.llm import Description
from langqd.model._action_codec import KMeansActionCodec
from langqd.model._configs import TransformerConfig
from langqd.model._dataset import DescribedDataset
from langqd.model._tokenizer import TextTokenizer
from langqd.qd import Repertoire, split_rows

__all__ = ["TrainingData", "fit_tokenizer", "prepare_training"]


@dataclass(frozen=True, slots=True)
class TrainingData:
    """What :func:`prepare_training` returns.

    ``rows``: the (train, validation, test) repertoire rows; ``tokenizer`` and ``codec``:
    fitted (on the training rows, unless they came fitted); ``model_config``: the transformer
    sized for them and for the repertoire's observations; ``train`` / ``val``: the datasets
    (``val`` is None when no validation row has a description).
    """

    rows: tuple[np.ndarray, np.ndarray, np.ndarray]
    tokenizer: TextTokenizer
    codec: KMeansActionCodec
    model_config: TransformerConfig
    train: DescribedDataset
    val: DescribedDataset | None


def fit_tokenizer(tokenizer: TextTokenizer, descriptions: Sequence[Description], rows: np.ndarray) -> TextTokenizer:
    """``tokenizer`` fitted on the descriptions of ``rows`` (returned as is if it is fitted already)."""
    if tokenizer.fitted:
        return tokenizer
    chosen = {int(r) for r in rows}
    return tokenizer.fit(d.text for d in descriptions if d.trajectory_index in chosen)


def prepare_training(
    repertoire: Repertoire,
    descriptions: Sequence[Description],
    split: Sequence[float] = (0.9, 0.05, 0.05),
    *,
    seed: int = 0,
    split_seed: int | None = None,
    tokenizer: TextTokenizer | None = None,
    codec: KMeansActionCodec | None = None,
    preset: Literal["paper", "cpu"] = "cpu",
    transformer: Mapping[str, Any] | None = None,
    layout: MazeLayout | None = None,
    maze: MazeConfig | None = None,
    start_fraction: float = 0.0,
    max_val_rows: int | None = None,
) -> TrainingData:
    """Split ``repertoire``'s rows, fit tokenizer and codec on the training part, build the datasets.

    * ``split``: train / validation / test fractions for :func:`~langqd.qd.split_rows`, seeded
      with ``split_seed`` (None: ``seed``);
    * ``tokenizer`` / ``codec``: unfitted ones are fitted on the training rows' descriptions /
      actions, fitted ones are used as they are (e.g. loaded from a run being resumed); None:
      ``TextTokenizer()`` and ``KMeansActionCodec(seed=seed)``;
    * ``preset`` and ``transformer``: :meth:`TransformerConfig.cpu` or :meth:`~TransformerConfig.paper`
      with these field overrides; ``vocab_size``, ``head_bins`` and ``obs_dim`` come from the
      tokenizer, the codec and the repertoire;
    * ``layout`` / ``maze``: the maze of the data (the datasets' normalisation; default the paper's);
    * ``seed`` and ``start_fraction``: the training crops (with a ``window``, see
      :meth:`DescribedDataset.build`); ``max_val_rows``: validate on at most this many rows.

    Raises :class:`ConfigError` when no training row has a description.
    """
    # Long only with its docstring and keyword signature: the code itself is 31 lines.
    rows = split_rows(len(repertoire), split, seed=seed if split_seed is None else split_seed)
    train_rows, val_rows, _ = rows
    tokenizer = fit_tokenizer(tokenizer if tokenizer is not None else TextTokenizer(), descriptions, train_rows)
    codec = codec if codec is not None else KMeansActionCodec(seed=seed)
    if not codec.fitted:
        codec = codec.fit(repertoire.actions[train_rows].reshape(-1, repertoire.actions.shape[2]))
    preset_config = TransformerConfig.paper if preset == "paper" else TransformerConfig.cpu
    model_config = preset_config(
        tokenizer.vocab_size_, head_bins=codec.n_bins, obs_dim=repertoire.obs_dim, **dict(transformer or {})
    )
    common: dict[str, Any] = {"layout": layout, "config": maze}
    train = DescribedDataset.build(
        repertoire,
        descriptions,
        tokenizer,
        codec,
        rows=train_rows,
        window=model_config.window,
        seed=seed,
        start_fraction=start_fraction,
        **common,
    )
    if len(train) == 0:
        raise ConfigError("no training row has a description: describe the repertoire first")
    val_part = val_rows if max_val_rows is None else val_rows[:max_val_rows]
    val = (
        DescribedDataset.build(repertoire, descriptions, tokenizer, codec, rows=val_part, **common)
        if len(val_part)
        else None
    )
    return TrainingData(rows, tokenizer, codec, model_config, train, val if val is not None and len(val) else None)
