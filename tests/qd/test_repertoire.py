from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from langqd.envs import Rollouts, Trajectory
from langqd.errors import ConfigError, FormatError, InputError
from langqd.qd import Elite, Repertoire, RunProvenance, genome_size, merge
from langqd.qd._repertoire_files import FORMAT_NAME, FORMAT_VERSION
from langqd.qd._split import split  # deprecated as langqd.qd.split

COLUMNS = ("genomes", "observations", "actions", "poses", "generation", "novelty", "source")


def make_repertoire(
    n: int = 6,
    steps: int = 4,
    *,
    seed: int = 0,
    algorithm: str = "novelty_search",
    layout_name: str = "paper-maze",
    layer_sizes: tuple[int, ...] = (5, 10, 10, 10, 2),
) -> Repertoire:
    """A repertoire of ``n`` random elites (no simulation: the arrays only need the right shapes)."""
    rng = np.random.default_rng(seed)
    poses = np.zeros((n, steps, 3))
    poses[..., :2] = rng.uniform(40.0, 560.0, size=(n, steps, 2))
    poses[..., 2] = rng.uniform(-np.pi, np.pi, size=(n, steps))
    return Repertoire(
        genomes=rng.uniform(-1.0, 1.0, size=(n, genome_size(layer_sizes))),
        observations=rng.uniform(0.0, 100.0, size=(n, steps, layer_sizes[0])).astype(np.float32),
        actions=np.round(rng.uniform(-4.0, 4.0, size=(n, steps, 2)), 1).astype(np.float32),
        poses=poses,
        generation=np.arange(n, dtype=np.int64),
        novelty=rng.uniform(0.0, 50.0, size=n),
        layer_sizes=layer_sizes,
        algorithm=algorithm,
        config_json='{"population": 50}',
        seed=seed,
        layout_name=layout_name,
    )


def assert_same(a: Repertoire, b: Repertoire) -> None:
    for name in COLUMNS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    for name in ("layer_sizes", "algorithm", "config_json", "seed", "layout_name"):
        assert getattr(a, name) == getattr(b, name), name


# -- the record ------------------------------------------------------------------------------


def test_columns_are_typed_read_only_copies() -> None:
    genomes = np.zeros((2, genome_size()))
    rep = Repertoire(
        genomes=genomes,
        observations=np.zeros((2, 3, 5)),
        actions=np.zeros((2, 3, 2)),
        poses=np.zeros((2, 3, 3)),
        generation=[0, 1],
        novelty=[0.5, 1.5],
        layer_sizes=[5, 10, 10, 10, 2],  # type: ignore[arg-type]
        algorithm="ns",
        config_json="{}",
        seed=None,
        layout_name="paper-maze",
    )
    assert rep.genomes.dtype == np.float64 and rep.observations.dtype == np.float32
    assert rep.actions.dtype == np.float32 and rep.poses.dtype == np.float64
    assert rep.generation.dtype == np.int64 and rep.novelty.dtype == np.float64
    assert rep.source.dtype == np.int64
    np.testing.assert_array_equal(rep.source, [0, 0])
    assert rep.layer_sizes == (5, 10, 10, 10, 2)
    for name in COLUMNS:
        assert not getattr(rep, name).flags.writeable, name
    genomes[0, 0] = 9.0
    assert rep.genomes[0, 0] == 0.0  # a copy, not a view of the caller's array
    with pytest.raises(ValueError):
        rep.genomes[0, 0] = 1.0
    with pytest.raises(AttributeError):
        rep.algorithm = "other"  # type: ignore[misc]


def test_shapes_properties_and_repr() -> None:
    rep = make_repertoire(n=5, steps=7)
    assert len(rep) == 5 and rep.steps == 7 and rep.obs_dim == 5 and rep.genome_size == 302
    np.testing.assert_array_equal(rep.bds, rep.poses[:, -1, :2])
    assert rep.runs == (RunProvenance("novelty_search", '{"population": 50}', 0),)
    text = repr(rep)
    assert "elites=5" in text and "steps=7" in text and "novelty_search" in text
    assert len(text) < 200


@pytest.mark.parametrize(
    ("column", "bad", "match"),
    [
        ("observations", np.zeros((5, 4, 5)), "observations has shape"),
        ("actions", np.zeros((6, 4, 3)), "actions has shape"),
        ("poses", np.zeros((6, 3, 3)), "poses has shape"),
        ("generation", np.zeros(6), "integers"),
        ("generation", -np.ones(6, dtype=np.int64), ">= 0"),
        ("novelty", np.full(6, np.nan), "NaN"),
        ("genomes", np.zeros((6, 7)), "need 302"),
        ("source", np.ones(6, dtype=np.int64), "source index 1"),
        ("genomes", np.zeros(6, dtype=object), "numeric"),
    ],
)
def test_bad_columns_are_rejected(column: str, bad: np.ndarray, match: str) -> None:
    rep = make_repertoire()
    fields = {name: getattr(rep, name) for name in COLUMNS}
    fields[column] = bad
    with pytest.raises(InputError, match=match):
        rep._with_columns(fields)


def test_bad_provenance_is_rejected() -> None:
    rep = make_repertoire()
    cols = {name: getattr(rep, name) for name in COLUMNS}
    with pytest.raises(InputError, match="first must be the observation size"):
        rep._with_columns(cols, layer_sizes=(4, 10, 2))
    with pytest.raises(InputError, match="JSON"):
        rep._with_columns(cols, config_json="{not json")
    with pytest.raises(InputError, match="seed"):
        rep._with_columns(cols, seed=-1)
    with pytest.raises(InputError, match="layout_name"):
        rep._with_columns(cols, layout_name="")


def test_getitem_gives_elites() -> None:
    rep = make_repertoire(n=4)
    elite = rep[2]
    assert isinstance(elite, Elite) and isinstance(elite.trajectory, Trajectory)
    np.testing.assert_array_equal(elite.genome, rep.genomes[2])
    np.testing.assert_array_equal(elite.trajectory.poses, rep.poses[2])
    np.testing.assert_array_equal(elite.bd, rep.bds[2])
    assert elite.generation == 2 and elite.novelty == rep.novelty[2] and elite.source == 0
    assert not elite.genome.flags.writeable
    np.testing.assert_array_equal(rep[-1].genome, rep.genomes[3])
    with pytest.raises(IndexError):
        rep[4]
    assert [e.generation for e in rep] == [0, 1, 2, 3]
    assert "generation=2" in repr(elite)


def test_from_elites_round_trips_rows() -> None:
    rep = make_repertoire(n=4)
    again = Repertoire.from_elites(
        list(rep), algorithm=rep.algorithm, config_json=rep.config_json, seed=rep.seed, layer_sizes=rep.layer_sizes
    )
    assert_same(rep, again)
    with pytest.raises(InputError, match="at least one"):
        Repertoire.from_elites([], algorithm="ns")


def test_from_rollouts_broadcasts_and_trajectories_round_trip() -> None:
    rep = make_repertoire(n=3)
    rollouts = rep.trajectories()
    assert isinstance(rollouts, Rollouts) and len(rollouts) == 3
    again = Repertoire.from_rollouts(rep.genomes, rollouts, generation=7, novelty=1.5, algorithm="ns")
    np.testing.assert_array_equal(again.generation, [7, 7, 7])
    np.testing.assert_array_equal(again.novelty, [1.5, 1.5, 1.5])
    np.testing.assert_array_equal(again.poses, rep.poses)
    assert again.layout_name == "paper-maze" and again.seed is None
    with pytest.raises(InputError, match="differs"):
        Repertoire.from_rollouts(rep.genomes, rollouts, generation=0, novelty=0.0, algorithm="ns", layout_name="x")


def test_select_by_indices_and_mask() -> None:
    rep = make_repertoire(n=5)
    sub = rep.select([4, 0])
    np.testing.assert_array_equal(sub.genomes, rep.genomes[[4, 0]])
    np.testing.assert_array_equal(sub.generation, [4, 0])
    assert sub.algorithm == rep.algorithm and sub.seed == rep.seed
    mask = np.array([True, False, True, False, False])
    np.testing.assert_array_equal(rep.select(mask).generation, [0, 2])
    assert len(rep.select([])) == 0
    with pytest.raises(InputError, match="lie in"):
        rep.select([5])
    with pytest.raises(InputError, match="mask"):
        rep.select(np.ones(3, dtype=bool))
    with pytest.raises(InputError, match="ints"):
        rep.select(np.array([0.5]))


# -- files -----------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path: Path) -> None:
    rep = make_repertoire(n=5, steps=6)
    out = rep.save(tmp_path / "rep")
    assert sorted(p.name for p in out.iterdir()) == ["repertoire.json", "repertoire.npz"]
    sidecar = json.loads((out / "repertoire.json").read_text())
    assert sidecar["format"] == FORMAT_NAME and sidecar["version"] == FORMAT_VERSION
    assert sidecar["n_elites"] == 5
    assert sidecar["arrays"]["observations"] == {"shape": [5, 6, 5], "dtype": "float32"}
    assert sidecar["provenance"]["layer_sizes"] == [5, 10, 10, 10, 2]
    assert len(sidecar["arrays_sha256"]) == 64
    loaded = Repertoire.load(out)
    assert_same(rep, loaded)
    assert all(not getattr(loaded, name).flags.writeable for name in COLUMNS)
    rep.save(out)  # overwriting in place is fine
    assert_same(rep, Repertoire.load(out))


def test_merged_repertoire_round_trips(tmp_path: Path) -> None:
    merged = merge([make_repertoire(seed=1), make_repertoire(seed=2)])
    assert_same(merged, Repertoire.load(merged.save(tmp_path)))
    assert Repertoire.load(tmp_path).runs == merged.runs


def _fix_checksum(directory: Path) -> None:
    """Record the current npz's size and SHA-256 in the sidecar (to reach the checks after the checksum)."""
    sidecar = json.loads((directory / "repertoire.json").read_text())
    data = (directory / "repertoire.npz").read_bytes()
    sidecar["arrays_sha256"] = hashlib.sha256(data).hexdigest()
    sidecar["arrays_bytes"] = len(data)
    (directory / "repertoire.json").write_text(json.dumps(sidecar))


def _rewrite_npz(directory: Path, arrays: dict[str, np.ndarray], *, fix_checksum: bool = True) -> None:
    """Replace the npz (and, by default, its size and checksum in the sidecar)."""
    with (directory / "repertoire.npz").open("wb") as handle:
        np.savez(handle, **arrays)  # type: ignore[arg-type]
    if fix_checksum:
        _fix_checksum(directory)


def _saved(tmp_path: Path) -> tuple[Path, dict[str, np.ndarray]]:
    rep = make_repertoire()
    directory = rep.save(tmp_path / "rep")
    return directory, {name: np.array(getattr(rep, name)) for name in COLUMNS}


def test_load_rejects_truncated_npz(tmp_path: Path) -> None:
    directory, _ = _saved(tmp_path)
    npz = directory / "repertoire.npz"
    npz.write_bytes(npz.read_bytes()[:-100])
    with pytest.raises(FormatError, match="truncated"):
        Repertoire.load(directory)


def test_load_rejects_tampered_npz(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    arrays["novelty"] = arrays["novelty"] + 1.0
    _rewrite_npz(directory, arrays, fix_checksum=False)
    with pytest.raises(FormatError, match=r"truncated|SHA-256"):
        Repertoire.load(directory)


def test_load_rejects_flipped_byte(tmp_path: Path) -> None:
    directory, _ = _saved(tmp_path)
    npz = directory / "repertoire.npz"
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="SHA-256"):
        Repertoire.load(directory)


def test_load_rejects_truncated_sidecar(tmp_path: Path) -> None:
    directory, _ = _saved(tmp_path)
    sidecar = directory / "repertoire.json"
    sidecar.write_text(sidecar.read_text()[:40])
    with pytest.raises(FormatError, match="not valid JSON"):
        Repertoire.load(directory)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"format": "someone.else"}, "not a langqd langqd.repertoire file"),
        ({"version": 99}, "version 99"),
        ({"provenance": None}, "must be JSON objects"),
    ],
)
def test_load_rejects_foreign_sidecar(tmp_path: Path, change: dict[str, object], match: str) -> None:
    directory, _ = _saved(tmp_path)
    sidecar = json.loads((directory / "repertoire.json").read_text())
    sidecar.update(change)
    (directory / "repertoire.json").write_text(json.dumps(sidecar))
    with pytest.raises(FormatError, match=match):
        Repertoire.load(directory)


def test_load_rejects_sidecar_without_fields(tmp_path: Path) -> None:
    directory, _ = _saved(tmp_path)
    (directory / "repertoire.json").write_text(json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION}))
    with pytest.raises(FormatError, match="lacks the fields"):
        Repertoire.load(directory)


def test_load_rejects_missing_files(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not found"):
        Repertoire.load(tmp_path)
    directory, _ = _saved(tmp_path)
    (directory / "repertoire.npz").unlink()
    with pytest.raises(FormatError, match="arrays not found"):
        Repertoire.load(directory)


def test_load_rejects_missing_array(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    del arrays["poses"]
    _rewrite_npz(directory, arrays)
    with pytest.raises(FormatError, match=r"missing \['poses'\]"):
        Repertoire.load(directory)


def test_load_rejects_shape_mismatch(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    arrays["novelty"] = arrays["novelty"][:-1]
    _rewrite_npz(directory, arrays)
    with pytest.raises(FormatError, match=r"'novelty'.*shape"):
        Repertoire.load(directory)


def test_load_rejects_inconsistent_shapes_matching_the_sidecar(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    arrays["novelty"] = arrays["novelty"][:-1]
    _rewrite_npz(directory, arrays)
    sidecar = json.loads((directory / "repertoire.json").read_text())
    sidecar["arrays"]["novelty"]["shape"] = [5]
    (directory / "repertoire.json").write_text(json.dumps(sidecar))
    with pytest.raises(FormatError, match="inconsistent repertoire"):
        Repertoire.load(directory)


def test_load_rejects_wrong_dtype(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    arrays["actions"] = arrays["actions"].astype(np.float64)
    _rewrite_npz(directory, arrays)
    with pytest.raises(FormatError, match=r"'actions' .* dtype float64, expected float32"):
        Repertoire.load(directory)


def test_load_rejects_object_array_without_unpickling(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    arrays["novelty"] = np.array([{"x": 1}] * 6, dtype=object)  # would need pickle
    _rewrite_npz(directory, arrays)
    with pytest.raises(FormatError, match=r"not a readable .npz"):
        Repertoire.load(directory)


def test_load_rejects_a_foreign_npz(tmp_path: Path) -> None:
    directory, _ = _saved(tmp_path)
    npz = directory / "repertoire.npz"
    with zipfile.ZipFile(npz, "w") as archive:
        archive.writestr("hello.txt", "not numpy")
    _fix_checksum(directory)
    with pytest.raises(FormatError, match="exactly the arrays"):
        Repertoire.load(directory)


def test_save_into_a_file_path_is_an_error(tmp_path: Path) -> None:
    target = tmp_path / "file"
    target.write_text("x")
    with pytest.raises(InputError, match="directory"):
        make_repertoire().save(target)


# -- merge -----------------------------------------------------------------------------------


def test_merge_concatenates_and_records_sources() -> None:
    a, b = make_repertoire(n=3, seed=1), make_repertoire(n=4, seed=2)
    merged = merge([a, b], dedupe="none")
    assert len(merged) == 7
    np.testing.assert_array_equal(merged.source, [0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(merged.genomes, np.concatenate([a.genomes, b.genomes]))
    assert merged.runs == (a.runs[0], b.runs[0])
    assert merged.algorithm == "novelty_search" and merged.seed is None
    config = json.loads(merged.config_json)
    assert config["dedupe"] == "none" and len(config["merged_runs"]) == 2


def test_merge_flattens_already_merged_runs() -> None:
    a, b, c = (make_repertoire(n=2, seed=s) for s in (1, 2, 3))
    nested = merge([merge([a, b]), c])
    np.testing.assert_array_equal(nested.source, [0, 0, 1, 1, 2, 2])
    assert [r.seed for r in nested.runs] == [1, 2, 3]
    flat = merge([a, b, c])
    np.testing.assert_array_equal(nested.genomes, flat.genomes)


def test_merge_of_different_algorithms_is_mixed() -> None:
    merged = merge([make_repertoire(algorithm="ns"), make_repertoire(seed=5, algorithm="map_elites")])
    assert merged.algorithm == "mixed"
    assert [r.algorithm for r in merged.runs] == ["ns", "map_elites"]


def test_merge_drops_duplicate_genomes_keeping_the_first() -> None:
    a = make_repertoire(n=4, seed=1)
    b = a.select([2, 3])  # the same genomes again, as a second "run"
    merged = merge([a, b], dedupe="genome")
    assert len(merged) == 4
    np.testing.assert_array_equal(merged.source, [0, 0, 0, 0])
    assert len(merge([a, b], dedupe="none")) == 6


def test_merge_behaviour_dedupe_is_greedy_within_tolerance() -> None:
    rep = make_repertoire(n=4, steps=2)
    poses = np.array(rep.poses)
    poses[:, -1, :2] = [[100.0, 100.0], [100.0, 104.0], [100.0, 108.0], [300.0, 300.0]]
    rep = rep._with_columns({**{n: getattr(rep, n) for n in COLUMNS}, "poses": poses})
    # 1 is within 5 of 0 and dropped; 2 is 8 from 0 (kept), although it is within 5 of dropped 1
    kept = merge([rep], dedupe="behaviour", bd_tolerance=5.0)
    np.testing.assert_array_equal(kept.bds, [[100.0, 100.0], [100.0, 108.0], [300.0, 300.0]])
    assert len(merge([rep], dedupe="behaviour", bd_tolerance=4.0)) == 3  # inclusive tolerance
    assert len(merge([rep], dedupe="behaviour")) == 4  # tolerance 0: only identical BDs


def test_merge_rejects_incompatible_repertoires() -> None:
    base = make_repertoire()
    with pytest.raises(ConfigError, match="layer_sizes"):
        merge([base, make_repertoire(layer_sizes=(5, 4, 2))])
    with pytest.raises(ConfigError, match="layout_name"):
        merge([base, make_repertoire(layout_name="other-maze")])
    with pytest.raises(ConfigError, match="trajectory length"):
        merge([base, make_repertoire(steps=5)])
    with pytest.raises(ConfigError, match="non-empty"):
        merge([])
    with pytest.raises(ConfigError, match="dedupe"):
        merge([base], dedupe="exact")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="bd_tolerance"):
        merge([base], dedupe="behaviour", bd_tolerance=-1.0)


# -- split -----------------------------------------------------------------------------------


def test_split_is_disjoint_covering_and_deterministic() -> None:
    rep = make_repertoire(n=40)
    train, val, test = split(rep, seed=3)
    assert (len(train), len(val), len(test)) == (36, 2, 2)
    ids = np.concatenate([train.generation, val.generation, test.generation])  # generation = row index here
    np.testing.assert_array_equal(np.sort(ids), np.arange(40))
    for part in (train, val, test):
        assert np.all(np.diff(part.generation) > 0)  # original order kept within a part
    again = split(rep, seed=3)
    for x, y in zip((train, val, test), again, strict=True):
        np.testing.assert_array_equal(x.generation, y.generation)
    other = split(rep, seed=4)
    assert not np.array_equal(other[1].generation, val.generation) or not np.array_equal(
        other[2].generation, test.generation
    )


def test_split_counts_and_rounding() -> None:
    rep = make_repertoire(n=10)
    assert [len(p) for p in split(rep, (7, 2, 1), seed=0)] == [7, 2, 1]
    assert [len(p) for p in split(rep, (0.5, 0.25, 0.25), seed=0)] == [5, 3, 2]  # largest remainder, ties first
    assert [len(p) for p in split(rep, (1.0, 0.0, 0.0), seed=0)] == [10, 0, 0]
    with pytest.raises(ConfigError, match="sum to the repertoire size"):
        split(rep, (5, 2, 1), seed=0)
    with pytest.raises(ConfigError, match="sum to 1"):
        split(rep, (0.5, 0.2, 0.2), seed=0)
    with pytest.raises(ConfigError, match="three sizes"):
        split(rep, (0.5, 0.5), seed=0)


def test_split_accepts_a_generator() -> None:
    rep = make_repertoire(n=20)
    a = split(rep, seed=np.random.default_rng(9))
    b = split(rep, seed=np.random.default_rng(9))
    np.testing.assert_array_equal(a[0].generation, b[0].generation)


def test_load_rejects_non_finite_values(tmp_path: Path) -> None:
    directory, arrays = _saved(tmp_path)
    arrays["poses"][0, 0, 0] = np.nan
    _rewrite_npz(directory, arrays)
    with pytest.raises(FormatError, match="NaN"):
        Repertoire.load(directory)
