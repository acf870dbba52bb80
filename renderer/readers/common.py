"""What every reader shares: the reader record, its options and result, and the checks on voxel
types, shapes and value rescaling."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from thaumatrope.errors import InputError

RAW_TYPES = {
    "uint8": np.uint8,
    "int8": np.int8,
    "uint16": np.uint16,
    "int16": np.int16,
    "uint32": np.uint32,
    "int32": np.int32,
    "float32": np.float32,
    "float64": np.float64,
}


@dataclass(frozen=True)
class ReadOptions:
    """What the caller says about the file: the layout of headerless data and its own spacing."""

    slice_shape: tuple[int, int] | None = None  # (ny, nx)
    dtype: str | None = None
    byte_order: str | None = None  # "little", "big" or None
    spacing: tuple[float, float, float] | None = None  # (x, y, z) mm, checked; replaces the file's


@dataclass(frozen=True)
class ReadResult:
    """A reader's answer: data (nz, ny, nx), the voxel-to-mm affine and what the name and the file's
    spacing add to it."""

    data: np.ndarray
    affine: np.ndarray
    name: str | None = None  # replaces the name taken from the path
    spacing: tuple[float, float, float] | None = None  # the file's own spacing, unless the caller gives one


@dataclass(frozen=True)
class Reader:
    """One format: its ``format=`` value, the name endings that select it and its read function.

    ``takes_pattern`` readers get the path as given (a directory or a glob pattern) and check it
    themselves; the others are only called on an existing file or directory."""

    format: str
    suffixes: tuple[str, ...]
    read: Callable[[Path, str, ReadOptions], ReadResult]
    takes_pattern: bool = False


def check_spacing(label: str, spacing) -> tuple[float, float, float] | None:
    """Three positive finite mm (x, y, z), or None."""
    if spacing is None:
        return None
    try:
        values = tuple(float(s) for s in spacing)
    except (TypeError, ValueError):
        raise InputError(f"{label}: spacing must be three numbers (x, y, z mm), got {spacing!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)) or min(values) <= 0:
        raise InputError(f"{label}: spacing must be three positive numbers (x, y, z mm), got {spacing!r}")
    return values  # type: ignore[return-value]


def check_dtype(label: str, dtype, byte_order: str | None) -> np.dtype:
    """An integer or float dtype in ``byte_order`` (the dtype's own where None)."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise InputError(f"{label}: unknown dtype {dtype!r}") from None
    if dt.kind not in "iuf":
        raise InputError(f"{label}: dtype {dtype!r} is not an integer or float type")
    if dt.itemsize > 1:
        dt = dt.newbyteorder("<" if byte_order == "little" else ">" if byte_order == "big" else dt.byteorder)
    return dt


def check_slice_shape(label: str, slice_shape) -> tuple[int, int]:
    """Two positive integers (ny, nx)."""
    try:
        ny, nx = (int(s) for s in slice_shape)
    except (TypeError, ValueError):
        raise InputError(f"{label}: slice_shape must be two integers (ny, nx), got {slice_shape!r}") from None
    if ny < 1 or nx < 1:
        raise InputError(f"{label}: slice_shape must be positive, got {slice_shape!r}")
    return ny, nx


def squeeze_to_3d(data: np.ndarray, label: str, order: str) -> np.ndarray:
    """Drop size-1 axes beyond the third ('F': trailing axes; 'C': leading axes)."""
    while data.ndim > 3 and data.shape[-1 if order == "F" else 0] == 1:
        data = data[..., 0] if order == "F" else data[0]
    if data.ndim != 3:
        raise InputError(f"{label}: a volume needs 3 axes, got shape {data.shape}")
    return data


def rescale(raw: np.ndarray, slope, inter) -> np.ndarray:
    """Apply ``raw * slope + inter``; integer result type where it stays integral, else float32."""
    slope = np.asarray(slope, dtype=np.float64)
    inter = np.asarray(inter, dtype=np.float64)
    if np.all(slope == 1) and np.all(inter == 0):
        return raw
    values = raw.astype(np.float64) * slope + inter
    if raw.dtype.kind in "iu" and np.all(slope == np.round(slope)) and np.all(inter == np.round(inter)):
        lo, hi = float(values.min()), float(values.max())
        for candidate in (raw.dtype.newbyteorder("="), np.dtype(np.int16), np.dtype(np.int32), np.dtype(np.int64)):
            info = np.iinfo(candidate)
            if info.min <= lo and hi <= info.max:
                return values.astype(candidate)
    if raw.dtype == np.float64:
        return values
    return values.astype(np.float32)
