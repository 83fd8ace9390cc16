"""Atomic file writes (temp file + ``os.replace``) so that a crash never leaves half a file."""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from langqd.errors import ConfigError, FormatError


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: readers see the old file or the new one, never half."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 text atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as pretty, key-sorted, standard JSON atomically.

    Strict: NaN and infinities are refused (``ValueError``, nothing written), since standard JSON
    has no such values and other readers reject them; write ``None`` (null) for a missing number.
    """
    try:
        text = json.dumps(obj, indent=2, sort_keys=True, allow_nan=False)
    except ValueError as exc:
        raise ValueError(f"cannot write {path} as standard JSON: {exc}; write None for a missing number") from exc
    return atomic_write_text(path, text + "\n")


#: The largest text file :func:`read_text_limited` reads (a config file is a few KiB).
MAX_TEXT_BYTES = 1 << 20


def read_text_limited(path: str | os.PathLike[str], *, limit: int = MAX_TEXT_BYTES, what: str = "file") -> str:
    """The UTF-8 text of ``path``, reading at most ``limit`` bytes: a longer (or endless) file raises ConfigError.

    ``/dev/zero`` or a huge file given as a config is refused with a clear message instead of
    exhausting the memory. ``OSError`` and ``UnicodeDecodeError`` propagate to the caller.
    """
    with open(path, "rb") as handle:
        data = handle.read(limit + 1)
    if len(data) > limit:
        raise ConfigError(
            f"{what} {path} is larger than {limit // 1024} KiB (or never ends); a langqd {what} is a few KiB: "
            "pass the right file"
        )
    return data.decode("utf-8")


def atomic_write_npz(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write arrays as an uncompressed ``.npz`` atomically (loadable with ``allow_pickle=False``)."""
    for name, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"array {name!r} has dtype object; it would need pickle to be stored")
    buffer = io.BytesIO()
    np.savez(buffer, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    return atomic_write_bytes(path, buffer.getvalue())


def read_json(path: str | os.PathLike[str], *, what: str = "file") -> Any:
    """Read a JSON file, turning a missing, truncated or non-JSON file into a clear FormatError."""
    source = Path(path)
    if not source.is_file():
        raise FormatError(f"{what} not found: {source}")
    try:
        return json.loads(source.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{what} {source} is not valid JSON (truncated or foreign?): {exc}") from exc


def read_versioned_json(
    path: str | os.PathLike[str], *, kind: str, versions: tuple[int, ...], what: str, name: str | None = None
) -> dict[str, Any]:
    """Read a JSON object file with a :func:`check_header` header; any other file raises FormatError.

    ``what`` names the file in the messages of :func:`read_json`, ``name`` (default ``what``) in
    the message for a file that is JSON but no object.
    """
    source = Path(path)
    document = read_json(source, what=what)
    if not isinstance(document, dict):
        raise FormatError(f"{source} is not a langqd {what if name is None else name} (expected a JSON object)")
    check_header(document, kind=kind, versions=versions, source=source)
    return document


def read_npz(path: str | os.PathLike[str], *, what: str = "file") -> dict[str, np.ndarray]:
    """Read every array of an ``.npz`` without pickle; a bad file gives a clear FormatError."""
    source = Path(path)
    if not source.is_file():
        raise FormatError(f"{what} not found: {source}")
    try:
        with open(source, "rb") as handle, np.load(handle, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise FormatError(f"{what} {source} is not a readable .npz (truncated or foreign?): {exc}") from exc


def check_header(header: Mapping[str, Any], *, kind: str, versions: tuple[int, ...], source: Path) -> int:
    """Check a versioned JSON header ``{"format": kind, "version": v}``; return the version."""
    found_kind = header.get("format")
    if found_kind != kind:
        raise FormatError(f"{source} is not a langqd {kind} file (format field is {found_kind!r})")
    version = header.get("version")
    if version not in versions:
        raise FormatError(
            f"{source} has {kind} format version {version!r}; this langqd reads {list(versions)}. "
            "Upgrade langqd or re-create the file."
        )
    return int(version)
