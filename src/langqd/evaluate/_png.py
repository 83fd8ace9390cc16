"""A tiny PNG writer (``zlib`` + ``struct``): 8-bit grey, RGB or RGBA arrays to PNG bytes, no dependency.

The file is one ``IHDR`` chunk, one ``IDAT`` chunk (the rows, each prefixed with filter type 0,
deflated) and ``IEND``, each with its CRC-32, after the 8-byte PNG signature (RFC 2083).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
import numpy.typing as npt

from langqd._core._validate import is_int
from langqd.errors import ConfigError, InputError

__all__ = ["PNG_SIGNATURE", "encode_png"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
"""The eight bytes every PNG file starts with."""

_COLOR_TYPES = {1: 0, 3: 2, 4: 6}  # channels -> PNG colour type (grey, truecolour, truecolour + alpha)
_MAX_SIDE = 2**16


def _chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data and the CRC-32 of type + data."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(image: npt.NDArray[np.uint8], *, compression: int = 6) -> bytes:
    """Encode an (H, W, 3) RGB, (H, W, 4) RGBA or (H, W) grey ``uint8`` array as PNG bytes.

    Row 0 is the top of the picture (as :func:`langqd.envs.render_layout` draws it).
    ``compression`` is the zlib level, 0 (none, fastest) to 9 (smallest).
    """
    if not is_int(compression) or not 0 <= compression <= 9:
        raise ConfigError(f"compression must be an int zlib level in 0..9, got {compression!r}")
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise InputError(f"encode_png needs a uint8 array, got dtype {arr.dtype}; convert it with .astype(np.uint8)")
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in _COLOR_TYPES:
        raise InputError(f"encode_png needs an (H, W), (H, W, 3) or (H, W, 4) array, got shape {np.shape(image)}")
    height, width, channels = arr.shape
    if not (0 < height < _MAX_SIDE and 0 < width < _MAX_SIDE):
        raise InputError(f"encode_png needs 1 to {_MAX_SIDE - 1} rows and columns, got {height} x {width}")
    rows = np.zeros((height, 1 + width * channels), dtype=np.uint8)  # column 0: filter type 0 (None)
    rows[:, 1:] = arr.reshape(height, width * channels)
    header = struct.pack(">IIBBBBB", width, height, 8, _COLOR_TYPES[channels], 0, 0, 0)
    return b"".join(
        (
            PNG_SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"IDAT", zlib.compress(rows.tobytes(), compression)),
            _chunk(b"IEND", b""),
        )
    )
