from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from langqd._core._io import (
    atomic_write_bytes,
    atomic_write_json,
    atomic_write_npz,
    check_header,
    read_json,
    read_npz,
)
from langqd.errors import FormatError


def test_atomic_write_replaces_whole_file_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "f.bin"
    atomic_write_bytes(target, b"old")
    atomic_write_bytes(target, b"new content")
    assert target.read_bytes() == b"new content"
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.bin"]


def test_a_failing_write_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "f.json"
    atomic_write_json(target, {"a": 1})

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_json(target, {"a": 2})
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["f.json"]


def test_npz_round_trip_without_pickle(tmp_path: Path) -> None:
    arrays = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array([1, 2], dtype=np.int64)}
    atomic_write_npz(tmp_path / "x.npz", arrays)
    back = read_npz(tmp_path / "x.npz")
    assert back.keys() == arrays.keys()
    for key, value in arrays.items():
        np.testing.assert_array_equal(back[key], value)
        assert back[key].dtype == value.dtype


def test_object_arrays_are_refused(tmp_path: Path) -> None:
    with pytest.raises(TypeError, match="pickle"):
        atomic_write_npz(tmp_path / "x.npz", {"a": np.array([{"x": 1}], dtype=object)})


def test_truncated_or_foreign_files_give_format_errors(tmp_path: Path) -> None:
    atomic_write_npz(tmp_path / "x.npz", {"a": np.arange(1000)})
    data = (tmp_path / "x.npz").read_bytes()
    (tmp_path / "x.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match="truncated or foreign"):
        read_npz(tmp_path / "x.npz")
    (tmp_path / "y.json").write_text('{"a": ')
    with pytest.raises(FormatError, match="not valid JSON"):
        read_json(tmp_path / "y.json")
    with pytest.raises(FormatError, match="not found"):
        read_json(tmp_path / "missing.json")


def test_check_header() -> None:
    src = Path("f.json")
    assert check_header({"format": "k", "version": 1}, kind="k", versions=(1,), source=src) == 1
    with pytest.raises(FormatError, match="not a langqd k file"):
        check_header({"format": "other", "version": 1}, kind="k", versions=(1,), source=src)
    with pytest.raises(FormatError, match="version 9"):
        check_header({"format": "k", "version": 9}, kind="k", versions=(1,), source=src)


def test_json_artefacts_are_strict_json(tmp_path: Path) -> None:
    """NaN is not JSON: refused (nothing written), None writes null."""
    target = tmp_path / "out.json"
    with pytest.raises(ValueError, match="standard JSON"):
        atomic_write_json(target, {"event_score": float("nan")})
    assert not target.exists()
    atomic_write_json(target, {"event_score": None})
    assert json.loads(target.read_text()) == {"event_score": None}


def test_an_endless_text_file_is_refused_after_a_bounded_read(tmp_path: Path) -> None:
    from langqd._core._io import read_text_limited
    from langqd.errors import ConfigError

    with pytest.raises(ConfigError, match=r"/dev/zero is larger than 1024 KiB \(or never ends\)"):
        read_text_limited("/dev/zero", what="config file")
    small = tmp_path / "c.toml"
    small.write_text("[x]\na = 1\n")
    assert read_text_limited(small) == "[x]\na = 1\n"


def test_check_memory_states_the_estimate_and_what_is_available(monkeypatch: pytest.MonkeyPatch) -> None:
    from langqd._core import _validate
    from langqd.errors import ConfigError, InputError

    monkeypatch.setattr(_validate, "available_memory", lambda: 8 * 2**30)
    _validate.check_memory(2**30, "one GiB")  # fits
    with pytest.raises(ConfigError, match=r"^pop_size = 1 would need about 220.0 TiB of memory, more than the 8.0 GiB"):
        _validate.check_memory(220 * 2**40, "pop_size = 1", "use less")
    with pytest.raises(InputError, match=r"use less$"):
        _validate.check_memory(9 * 2**30, "x", "use less", error=InputError)
    assert _validate.format_bytes(512) == "512 B" and _validate.format_bytes(1536) == "1.5 KiB"
    assert _validate.available_memory() > 0
