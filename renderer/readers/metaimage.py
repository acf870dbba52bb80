"""MetaImage, ``.mha`` / ``.mhd`` (SimpleITK; origin, spacing and direction, in LPS)."""

from __future__ import annotations

import contextlib
import os
import re
import sys
from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult, squeeze_to_3d
from thaumatrope.errors import InputError


def read_metaimage(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """MetaImage via SimpleITK; GetArrayFromImage already gives (z, y, x)."""
    import SimpleITK as sitk  # here: SimpleITK is 75 ms of every command's start, --help's too

    try:
        with _native_stderr_silenced():  # MetaIO prints its own lines; the error below says what is wrong
            image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        reason = next((ln for ln in lines if "ITK ERROR" in ln), lines[-1] if lines else "unknown error")
        reason = re.sub(r"^.*ITK ERROR: [^:]*:\s*", "", reason)
        raise InputError(f"{label}: cannot read MetaImage: {_diagnosis(path) or reason}") from None
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(
            f"{label}: MetaImage has {image.GetNumberOfComponentsPerPixel()} components per voxel; "
            "a scalar volume needs 1"
        )
    dim = image.GetDimension()
    if dim < 3:
        raise InputError(f"{label}: MetaImage is {dim}D; a volume needs 3 axes")
    data = squeeze_to_3d(sitk.GetArrayFromImage(image), label, "C")
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(dim, dim)[:3, :3]
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)[:3]
    affine = np.eye(4)
    affine[:3, :3] = direction * spacing  # column i = direction of axis i times its spacing
    affine[:3, 3] = np.asarray(image.GetOrigin(), dtype=np.float64)[:3]
    return ReadResult(data, affine)


READER = Reader("metaimage", (".mha", ".mhd"), read_metaimage)


@contextlib.contextmanager
def _native_stderr_silenced():
    """Send what native code writes to file descriptor 2 to /dev/null for the block."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _diagnosis(path: Path) -> str | None:
    """A clearer reason than ITK's for the usual MetaImage faults: a missing or short data file."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError:
        return None
    fields = {}
    for line in head.split(b"\n"):
        key, sep, val = line.decode("latin-1").partition("=")
        if not sep:
            if fields:
                break
            return "not a MetaImage header (no 'Key = Value' lines)"
        fields[key.strip().lower()] = val.strip()
        if key.strip().lower() == "elementdatafile":
            break
    data_file = fields.get("elementdatafile")
    if data_file is None:
        return "header has no ElementDataFile line"
    if data_file.upper() == "LOCAL":
        return "header unreadable or voxel data cut short"
    target = path.parent / data_file
    if " " not in data_file and "%" not in data_file and not target.exists():
        return f"data file {data_file} not found next to the header"
    return "header unreadable or data file cut short"
