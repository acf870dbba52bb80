"""Headerless raw volumes, ``NAME_XxYxZ_TYPE.raw`` or ``.raw.gz`` (the Open SciVis convention).

TYPE is one of :data:`~renderer.readers.common.RAW_TYPES`; little-endian unless ``byte_order``;
x fastest. Other names need ``slice_shape`` and ``dtype``; nz then follows from the size.
"""

from __future__ import annotations

import gzip
import re
import zlib
from pathlib import Path

import numpy as np

from renderer.readers.common import (
    RAW_TYPES,
    Reader,
    ReadOptions,
    ReadResult,
    check_dtype,
    check_slice_shape,
)
from renderer.volume import affine_from_spacing
from thaumatrope.errors import InputError

_RAW_NAME = re.compile(
    r"^(?P<name>.+)_(?P<x>\d+)x(?P<y>\d+)x(?P<z>\d+)_(?P<type>[A-Za-z0-9]+)\.raw(\.gz)?$", re.IGNORECASE
)


def read_raw(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """Headerless raw (optionally gzip); dims and type from the name or from the options."""
    if not path.is_file():
        raise InputError(f"{label}: is not a file")
    dims, dt = _layout(path.name, label, options)
    gz = _is_gzip(path)
    if dims is None:
        data = _read_whole_slices(path, label, dt, options.slice_shape, gz)
    else:
        data = _read_dims(path, label, dt, dims, gz)
    return ReadResult(data, affine_from_spacing((1.0, 1.0, 1.0)))


READER = Reader("raw", (".raw.gz", ".raw"), read_raw)


def _layout(name: str, label: str, options: ReadOptions) -> tuple[tuple[int, int, int] | None, np.dtype]:
    """(nz, ny, nx) from the file name (None where the size decides) and the voxel dtype."""
    match = _RAW_NAME.match(name)
    if match:
        return _named_layout(match, label, options)
    if options.slice_shape is not None and options.dtype is not None:
        return None, check_dtype(label, options.dtype, options.byte_order or "little")
    raise InputError(
        f"{label}: name does not match the raw convention NAME_XxYxZ_TYPE.raw "
        f"(e.g. engine_256x256x128_uint8.raw); rename it or pass slice_shape and dtype"
    )


def _named_layout(match: re.Match, label: str, options: ReadOptions) -> tuple[tuple[int, int, int], np.dtype]:
    """Dims and type as the name states them; ``dtype`` and ``slice_shape``, where given, must agree."""
    type_name = match["type"].lower()
    if type_name not in RAW_TYPES:
        raise InputError(f"{label}: unknown type {match['type']!r} in the file name (use one of {' '.join(RAW_TYPES)})")
    nx, ny, nz = int(match["x"]), int(match["y"]), int(match["z"])
    if min(nx, ny, nz) < 1:
        raise InputError(f"{label}: dims {nx}x{ny}x{nz} in the file name must be at least 1")
    dtype, slice_shape = options.dtype, options.slice_shape
    if dtype is not None and check_dtype(label, dtype, None).newbyteorder("=") != np.dtype(RAW_TYPES[type_name]):
        raise InputError(f"{label}: dtype {dtype!r} conflicts with type {type_name} in the file name")
    if slice_shape is not None and tuple(int(s) for s in slice_shape) != (ny, nx):
        raise InputError(f"{label}: slice_shape {tuple(slice_shape)} conflicts with {nx}x{ny} in the file name")
    return (nz, ny, nx), check_dtype(label, RAW_TYPES[type_name], options.byte_order or "little")


def _read_whole_slices(path: Path, label: str, dt: np.dtype, slice_shape, gz: bool) -> np.ndarray:
    """As many (ny, nx) slices as the file holds; the size must be a whole number of them."""
    ny, nx = check_slice_shape(label, slice_shape)
    slice_bytes = ny * nx * dt.itemsize
    buf = _read_all_gz(path, label) if gz else None
    actual = len(buf) if buf is not None else path.stat().st_size
    if actual == 0 or actual % slice_bytes:
        raise InputError(
            f"{label}: size {actual} bytes is not a whole number of {ny}x{nx} {dt.name} slices "
            f"({slice_bytes} bytes each)"
        )
    dims = (actual // slice_bytes, ny, nx)
    data = np.frombuffer(buf, dtype=dt) if buf is not None else np.fromfile(path, dtype=dt)
    return data.reshape(dims)


def _read_dims(path: Path, label: str, dt: np.dtype, dims: tuple[int, int, int], gz: bool) -> np.ndarray:
    """Exactly ``dims`` voxels; a file that holds fewer or more bytes is refused."""
    expected = int(np.prod(dims)) * dt.itemsize
    what = f"dims {dims[2]}x{dims[1]}x{dims[0]} {dt.name}"
    if gz:
        buf, actual = _gunzip_expected(path, label, expected)
        data = np.frombuffer(buf, dtype=dt)
    else:
        actual = path.stat().st_size
        data = None
    if actual < expected:
        raise InputError(
            f"{label}: truncated (or wrong dims in the name): {what} need {expected} bytes, the file holds {actual}"
            + (" (uncompressed)" if gz else "")
        )
    if actual > expected:
        raise InputError(
            f"{label}: {what} do not match the size: expected {expected} bytes, the file holds {actual}"
            + (" (uncompressed)" if gz else "")
        )
    if data is None:
        data = np.fromfile(path, dtype=dt, count=int(np.prod(dims)))
    return data.reshape(dims)


def _gunzip_expected(path: Path, label: str, expected: int) -> tuple[bytearray, int]:
    """The first ``expected`` uncompressed bytes, and how many the stream holds in all."""
    buf = bytearray(expected)
    try:
        with gzip.open(path, "rb") as f:
            got = _readinto_full(f, buf)
            extra = 0
            if got == expected:
                while chunk := f.read(1 << 20):
                    extra += len(chunk)
    except (EOFError, OSError, zlib.error) as exc:
        raise InputError(f"{label}: corrupt or cut-short gzip data: {exc}") from None
    return buf, got + extra


def _is_gzip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == b"\x1f\x8b"


def _readinto_full(f, buf: bytearray) -> int:
    view = memoryview(buf)
    got = 0
    while got < len(buf):
        n = f.readinto(view[got:])
        if not n:
            break
        got += n
    return got


def _read_all_gz(path: Path, label: str) -> bytearray:
    try:
        with gzip.open(path, "rb") as f:
            return bytearray(f.read())
    except (EOFError, OSError, zlib.error) as exc:
        raise InputError(f"{label}: corrupt or cut-short gzip data: {exc}") from None
