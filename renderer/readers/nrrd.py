"""NRRD, ``.nrrd`` / ``.nhdr`` (pynrrd; attached or detached header, raw or gzip).

The geometry comes from ``space directions`` and ``space origin``, else from ``spacings``, in
whatever patient space the ``space`` field names.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult
from thaumatrope.errors import InputError


def read_nrrd(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """NRRD via pynrrd in C index order, so the array is already (z, y, x); a zero or non-finite
    spacing is refused unless the caller gives its own (``options.spacing``)."""
    import nrrd  # here: pynrrd is 6 ms of every command's start; each reader imports its format's library

    try:
        data, header = nrrd.read(str(path), index_order="C")
    except (nrrd.NRRDError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{label}: unreadable NRRD header or data: {exc}") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise InputError(f"{label}: cannot read NRRD data: {exc}") from None
    if data.ndim != 3:
        sizes = list(header.get("sizes", []))
        raise InputError(f"{label}: a volume needs 3 axes, the NRRD has {data.ndim} (sizes {sizes})")
    affine = np.eye(4)
    affine[:3, :3] = _axes(header, label, options.spacing is not None)
    origin = header.get("space origin")
    if origin is not None:
        origin = np.asarray(origin, dtype=np.float64)
        if origin.shape != (3,):
            raise InputError(f"{label}: NRRD space origin must have 3 values, got {origin.tolist()}")
        affine[:3, 3] = np.where(np.isfinite(origin), origin, 0.0)
    return ReadResult(data, affine)


READER = Reader("nrrd", (".nrrd", ".nhdr"), read_nrrd)


def _axes(header: dict, label: str, spacing_given: bool) -> np.ndarray:
    """The 3x3 whose column i is the step along file axis i (x, y, z), in mm."""
    directions = header.get("space directions")
    directions = None if directions is None else np.asarray(directions, dtype=np.float64)
    if directions is not None and directions.shape == (3, 3) and np.all(np.isfinite(directions)):
        return directions.T  # row i of 'space directions' is the step along file axis i
    if directions is not None and directions.shape[-1] != 3:
        raise InputError(f"{label}: NRRD space directions have {directions.shape[-1]} components; a volume needs 3")
    spacings = np.asarray(header.get("spacings", [1.0, 1.0, 1.0]), dtype=np.float64)
    if spacings.shape != (3,):
        raise InputError(f"{label}: NRRD spacings must have 3 values, got {spacings.tolist()}")
    if not spacing_given and not np.all(np.isfinite(spacings) & (spacings > 0)):
        raise InputError(
            f"{label}: NRRD spacings must be positive, finite mm, got {spacings.tolist()} (give [volume] spacing)"
        )
    return np.diag(np.where(np.isfinite(spacings) & (spacings > 0), spacings, 1.0))  # replaced by the caller's
