"""The elite columns are declared once (``qd/_columns.py``); the records that hold them agree with it."""

from __future__ import annotations

import dataclasses

import numpy as np

from langqd.envs import Rollouts
from langqd.qd import Repertoire, genome_size
from langqd.qd._columns import ELITE_COLUMNS, REPERTOIRE_COLUMNS
from langqd.qd._store import ColumnStore


def _rollouts(b: int = 3, t: int = 4, d: int = 5) -> Rollouts:
    rng = np.random.default_rng(0)
    return Rollouts(rng.random((b, t, d)), rng.random((b, t, 2)), rng.random((b, t, 3)) * 600)


def test_rollouts_match_the_declared_trajectory_columns() -> None:
    # envs may not import qd, so Rollouts keeps its own declaration; this keeps the two equal.
    b, t, d = 3, 4, 5
    rollouts = _rollouts(b, t, d)
    for name in ("observations", "actions", "poses"):
        spec = ELITE_COLUMNS[name]
        arr = getattr(rollouts, name)
        assert arr.dtype == spec.dtype, name
        assert arr.shape == spec.shape(b, {"T": t, "D": d}), name


def test_repertoire_fields_are_the_declared_columns_in_storage_order() -> None:
    names = [f.name for f in dataclasses.fields(Repertoire)]
    assert [n for n in names if n in REPERTOIRE_COLUMNS] == list(REPERTOIRE_COLUMNS)
    assert list(REPERTOIRE_COLUMNS) == [*ELITE_COLUMNS, "source"]


def test_a_repertoire_and_a_store_hold_the_declared_dtypes_and_shapes() -> None:
    rollouts = _rollouts()
    g = genome_size((5, 1, 2))
    genomes = np.random.default_rng(1).uniform(-1, 1, (3, g))
    store = ColumnStore.from_rollouts(genomes, rollouts, generation=2)
    rep = Repertoire.from_rollouts(genomes, rollouts, generation=2, novelty=0.0, layer_sizes=(5, 1, 2), algorithm="x")
    sizes = {"G": g, "T": 4, "D": 5}
    for name, spec in REPERTOIRE_COLUMNS.items():
        arr = getattr(rep, name)
        assert (arr.dtype, arr.shape) == (spec.dtype, spec.shape(3, sizes)), name
    for name, arr in store.arrays().items():
        spec = ELITE_COLUMNS[name]
        assert (arr.dtype, arr.shape) == (spec.dtype, spec.shape(3, sizes)), name


def test_store_round_trips_through_prefixed_arrays() -> None:
    store = ColumnStore.from_rollouts(np.zeros((3, 7)), _rollouts(), generation=1)
    back = ColumnStore.from_prefixed(store.prefixed("archive"), "archive")
    assert set(store.prefixed("archive")) == {f"archive.{name}" for name in ELITE_COLUMNS}
    for name in ELITE_COLUMNS:
        np.testing.assert_array_equal(back.column(name), store.column(name))
