"""NumPy files: ``.npy``, or ``.npz`` with the array ``data`` (or its only array) and an optional
``spacing`` (x, y, z mm); arrays are taken as (nz, ny, nx)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult, check_spacing
from renderer.volume import affine_from_spacing
from thaumatrope.errors import InputError


def read_numpy(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """``.npy`` or ``.npz`` (array ``data`` or the only array; optional ``spacing`` x, y, z)."""
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic != b"\x93NUMPY" and not magic.startswith(b"PK\x03\x04"):
        raise InputError(f"{label}: not a numpy .npy or .npz file")
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{label}: unreadable numpy file: {exc}") from None
    if isinstance(loaded, np.ndarray):
        data, spacing = loaded, None
    else:
        with loaded:
            data, spacing = _from_npz(loaded, label)
    if data.ndim != 3:
        raise InputError(f"{label}: a volume needs 3 axes (nz, ny, nx), the array has shape {data.shape}")
    return ReadResult(data, affine_from_spacing((1.0, 1.0, 1.0)), spacing=spacing)


READER = Reader("numpy", (".npy", ".npz"), read_numpy)


def _from_npz(loaded, label: str) -> tuple[np.ndarray, tuple[float, float, float] | None]:
    """The volume array of an open npz and its ``spacing`` array, if it holds one."""
    names = list(loaded.files)
    arrays = [n for n in names if n != "spacing"]
    if "data" in names:
        key = "data"
    elif len(arrays) == 1:
        key = arrays[0]
    else:
        raise InputError(f"{label}: npz holds arrays {names}; name the volume 'data' or store only one array")
    data = loaded[key]
    spacing = None
    if "spacing" in names and key != "spacing":
        spacing = check_spacing(label, np.asarray(loaded["spacing"]).ravel().tolist())
    return data, spacing
