"""The repertoire's files: format name and version, the sidecar's checks of the arrays it vouches for."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from langqd._core._io import check_header, read_json
from langqd.errors import FormatError
from langqd.qd._columns import REPERTOIRE_COLUMNS

__all__ = ["ARRAYS_FILE", "FORMAT_NAME", "FORMAT_VERSION", "SIDECAR_FILE", "check_arrays", "read_sidecar", "sha256_of"]

FORMAT_NAME = "langqd.repertoire"
FORMAT_VERSION = 1
ARRAYS_FILE = "repertoire.npz"
SIDECAR_FILE = "repertoire.json"


def read_sidecar(directory: Path) -> tuple[dict[str, Any], dict[str, Any], Path]:
    """The sidecar's array specs and provenance, and the path of the npz it vouches for (size and SHA-256 checked)."""
    sidecar_path = directory / SIDECAR_FILE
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
    digest, size = sha256_of(npz_path)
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


def check_arrays(arrays: dict[str, np.ndarray], specs: dict[str, Any], npz_path: Path) -> None:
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


def sha256_of(path: Path) -> tuple[str, int]:
    """SHA-256 hex digest and size of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    size = 0
    with path.open("rb") as handle:
        while block := handle.read(1 << 20):
            h.update(block)
            size += len(block)
    return h.hexdigest(), size
