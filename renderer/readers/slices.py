"""A stack of headerless slice files (``format="slices"``, never detected from a name).

A directory or a glob pattern; each file one (ny, nx) slice of ``dtype`` in ``byte_order``,
ordered by the trailing number in its name (``CThead.2`` before ``CThead.10``); the numbers must
step evenly (1, 2, 3 or 0, 2, 4).
"""

from __future__ import annotations

import glob
import itertools
import re
from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult, check_dtype, check_slice_shape
from renderer.volume import affine_from_spacing
from thaumatrope.errors import InputError

#: Characters that make a path a glob pattern.
GLOB_CHARS = re.compile(r"[*?\[]")
_DIGITS = re.compile(r"(\d+)")


def read_slices(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """Headerless slice files, one per z, ordered by the trailing number in their names."""
    missing = [n for n, v in (("slice_shape", options.slice_shape), ("dtype", options.dtype)) if v is None]
    if missing:
        raise InputError(f"{label}: a slice stack needs {' and '.join(missing)} (slice_shape=(ny, nx), dtype=...)")
    ny, nx = check_slice_shape(label, options.slice_shape)
    dt = check_dtype(label, options.dtype, options.byte_order)
    if dt.itemsize > 1 and options.byte_order is None:
        raise InputError(f"{label}: a slice stack of {dt.name} needs byte_order ('little' or 'big')")
    files, name = _slice_files(path, label)
    numbered = _numbered(files, label)
    return ReadResult(_stack(numbered, ny, nx, dt), affine_from_spacing((1.0, 1.0, 1.0)), name=name)


READER = Reader("slices", (), read_slices, takes_pattern=True)


def _slice_files(path: Path, label: str) -> tuple[list[Path], str]:
    """The files of the directory or the pattern, and the volume's name."""
    if path.is_dir():
        files = [p for p in path.iterdir() if p.is_file() and not p.name.startswith(".")]
        name = path.resolve().name or "volume"
        if not files:
            raise InputError(f"{label}: directory is empty")
    elif GLOB_CHARS.search(label):
        files = [Path(p) for p in glob.glob(label) if Path(p).is_file()]
        prefix = re.sub(r"[._\-]+$", "", GLOB_CHARS.split(path.name)[0])
        name = prefix or path.parent.resolve().name or "volume"
        if not files:
            raise InputError(f"{label}: no files match the pattern")
    elif path.exists():
        raise InputError(f"{label}: a slice stack is a directory or a glob pattern, not one file")
    else:
        raise InputError(f"{label}: file not found")
    return files, name


def _trailing_number(name: str) -> int | None:
    numbers = _DIGITS.findall(name)
    return int(numbers[-1]) if numbers else None


def _numbered(files: list[Path], label: str) -> list[tuple[int, Path]]:
    """The files sorted by their trailing numbers, which must be distinct and evenly stepped."""
    numbered = []
    for p in files:
        number = _trailing_number(p.name)
        if number is None:
            raise InputError(f"{p}: slice file name has no number to order it by")
        numbered.append((number, p))
    numbered.sort(key=lambda item: (item[0], item[1].name))
    for (a, pa), (b, pb) in itertools.pairwise(numbered):
        if a == b:
            raise InputError(f"{pb}: slice number {b} is also taken by {pa.name}")
    stride = numbered[1][0] - numbered[0][0] if len(numbered) > 1 else 1
    for (a, pa), (b, pb) in itertools.pairwise(numbered):
        if b - a != stride:  # stacked evenly, every slice after the gap would sit at the wrong z
            raise InputError(
                f"{label}: slice numbers step by {stride} up to {pa.name} and by {b - a} to {pb.name}: "
                "a slice is missing (or misnamed)"
            )
    return numbered


def _stack(numbered: list[tuple[int, Path]], ny: int, nx: int, dt: np.dtype) -> np.ndarray:
    """The slices in order, in native byte order; each file must hold exactly one slice."""
    slice_bytes = ny * nx * dt.itemsize
    data = np.empty((len(numbered), ny, nx), dtype=dt.newbyteorder("="))
    for z, (_, p) in enumerate(numbered):
        size = p.stat().st_size
        if size != slice_bytes:
            raise InputError(f"{p}: slice is {size} bytes, a {ny}x{nx} {dt.name} slice needs {slice_bytes}")
        data[z] = np.fromfile(p, dtype=dt, count=ny * nx).reshape(ny, nx)
    return data
