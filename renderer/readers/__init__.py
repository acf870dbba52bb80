"""Load scalar volumes from the file formats users bring, into a :class:`Volume`.

One module per format, each exposing a :class:`~renderer.readers.common.Reader` (its
``format=`` value, the name endings that select it, its read function); :data:`READERS` lists
them and :func:`load_volume` picks one, by ``format=`` or else by the name's ending (a directory
is a DICOM series), as nibabel's image classes are tried by their valid extensions.

Formats (``format=`` value; how the name is recognised when ``format`` is None):

- ``"raw"`` (:mod:`.raw`): headerless ``NAME_XxYxZ_TYPE.raw`` or ``.raw.gz`` (Open SciVis
  convention; TYPE one of uint8 int8 uint16 int16 uint32 int32 float32 float64; little-endian
  unless ``byte_order``; x fastest). Other names need ``slice_shape`` and ``dtype``; nz then
  follows from the size.
- ``"nrrd"`` (:mod:`.nrrd`): ``.nrrd`` / ``.nhdr`` (pynrrd; attached or detached header, raw or
  gzip). ``space directions`` and ``space origin``, else ``spacings``.
- ``"nifti"`` (:mod:`.nifti`): ``.nii`` / ``.nii.gz`` (nibabel; ``img.affine``, i.e. sform, else
  qform, else nibabel's fallback). scl_slope/scl_inter are applied when set.
- ``"metaimage"`` (:mod:`.metaimage`): ``.mha`` / ``.mhd`` (SimpleITK; origin, spacing and direction).
- ``"dicom"`` (:mod:`.dicom`): a directory holding one DICOM series (pydicom), or one ``.dcm``
  file of it; slices sorted along the slice normal, RescaleSlope/RescaleIntercept applied.
- ``"slices"`` (:mod:`.slices`, never detected): a directory or glob pattern of headerless slice
  files, each ``slice_shape`` = (ny, nx) of ``dtype`` in ``byte_order``, ordered by the trailing
  number in the file name (``CThead.2`` before ``CThead.10``); the numbers must step evenly
  (1, 2, 3 or 0, 2, 4).
- ``"numpy"`` (:mod:`.npy`): ``.npy``, or ``.npz`` with the array ``data`` (or its only array)
  and an optional ``spacing`` (x, y, z); arrays are taken as (nz, ny, nx).

Axis convention: ``Volume.data`` is always (nz, ny, nx), C-contiguous, native byte order, x
fastest, in the file's own dtype (a value rescaling gives the smallest integer type that holds
the result when slope and intercept are integers, else float32). ``Volume.affine`` maps voxel
(x, y, z, 1) to mm in the file's own patient space, with no conversion: LPS for DICOM and
MetaImage (ITK), RAS for NIfTI, whatever the NRRD ``space`` field says, and axis-aligned from
origin 0 for raw, slices and numpy (default spacing 1 mm). ``spacing`` overrides the file's
spacing and keeps its directions and origin. Every bad input raises a one-line
:class:`InputError` that names the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from renderer.readers import dicom, metaimage, nifti, npy, nrrd, raw, slices
from renderer.readers.common import RAW_TYPES, Reader, ReadOptions, check_spacing
from renderer.volume import Volume
from thaumatrope.errors import InputError, one_line

__all__ = ["FORMATS", "RAW_TYPES", "READERS", "load_volume"]

#: Every reader, in the order of :data:`FORMATS`.
READERS: tuple[Reader, ...] = (
    raw.READER,
    nrrd.READER,
    nifti.READER,
    metaimage.READER,
    dicom.READER,
    slices.READER,
    npy.READER,
)

FORMATS = tuple(reader.format for reader in READERS)

_BY_FORMAT = {reader.format: reader for reader in READERS}

# Longest first, so ".raw.gz" wins over a bare ".gz".
_SUFFIXES = sorted(
    ((suffix, reader) for reader in READERS for suffix in reader.suffixes), key=lambda item: -len(item[0])
)


def load_volume(
    path: str | Path,
    *,
    format: str | None = None,
    slice_shape: tuple[int, int] | None = None,
    dtype: str | None = None,
    byte_order: str | None = None,
    spacing: tuple[float, float, float] | None = None,
) -> Volume:
    """Read a volume file (or DICOM directory, or slice stack) into a :class:`Volume`.

    ``format`` is one of :data:`FORMATS`, or None to detect it from the name (a directory is a
    DICOM series). ``slice_shape`` (ny, nx), ``dtype`` and ``byte_order`` ("little"/"big")
    describe headerless data; ``spacing`` (x, y, z mm) overrides the file's spacing.
    """
    label = str(path)
    try:
        return _load(label, format, slice_shape, dtype, byte_order, spacing)
    except InputError as exc:
        raise InputError(_one_line(str(exc))) from None
    except MemoryError:
        raise InputError(f"{label}: not enough memory to load the volume") from None
    except Exception as exc:  # a library failure on a bad file: keep it to one line
        raise InputError(_one_line(f"{label}: cannot read ({type(exc).__name__}: {exc})")) from None


def _load(label, format, slice_shape, dtype, byte_order, spacing) -> Volume:
    options = ReadOptions(slice_shape, dtype, byte_order, check_spacing(label, spacing))
    if byte_order is not None and byte_order not in ("little", "big"):
        raise InputError(f"{label}: byte_order must be 'little' or 'big', got {byte_order!r}")
    if format is not None and format not in FORMATS:
        raise InputError(f"{label}: unknown format {format!r} (use one of {', '.join(FORMATS)})")
    path = Path(label)
    reader = _BY_FORMAT.get(format)
    name = None
    if reader is None or not reader.takes_pattern:
        _check_exists(path, label)
        reader = reader or _detect(path, label)
        name = _stem(path)
    result = reader.read(path, label, options)
    affine = result.affine
    spacing_xyz = options.spacing if options.spacing is not None else result.spacing
    if spacing_xyz is not None:
        affine = _with_spacing(affine, spacing_xyz)
    return _volume(result.data, affine, result.name or name, label)


def _check_exists(path: Path, label: str) -> None:
    """An existing file or directory: never a pipe, which would block the reader, or a device."""
    if not path.exists():
        hint = " (a glob pattern needs format='slices')" if slices.GLOB_CHARS.search(path.name) else ""
        raise InputError(f"{label}: file not found{hint}")
    if not path.is_dir() and not path.is_file():
        raise InputError(f"{label}: is not a regular file (a pipe or a device); give a volume file")


def _detect(path: Path, label: str) -> Reader:
    if path.is_dir():
        return dicom.READER
    lower = path.name.lower()
    for suffix, reader in _SUFFIXES:
        if lower.endswith(suffix):
            return reader
    raise InputError(
        f"{label}: cannot tell the format from the name (expected .raw, .raw.gz, .nrrd, .nhdr, .nii, "
        f".nii.gz, .mha, .mhd, .npy, .npz, .dcm or a DICOM directory); pass format="
    )


def _stem(path: Path) -> str:
    """File name without its format extensions ("engine_256x256x128_uint8.raw.gz" -> "engine_256x256x128_uint8")."""
    if path.is_dir():
        return path.resolve().name or "volume"
    name = path.name
    lower = name.lower()
    for suffix, _ in _SUFFIXES:
        if lower.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    if lower.endswith(".gz"):
        name = name[:-3]
    return Path(name).stem or name


def _one_line(text: str, limit: int = 400) -> str:
    """:func:`one_line`, cut at ``limit`` characters (a reader's message may quote a whole header)."""
    text = one_line(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _with_spacing(affine: np.ndarray, spacing: tuple[float, float, float]) -> np.ndarray:
    """Replace the column lengths of the affine by ``spacing``, keeping directions and origin."""
    out = np.array(affine, dtype=np.float64)
    norms = np.linalg.norm(out[:3, :3], axis=0)
    norms[norms == 0] = 1.0
    out[:3, :3] = out[:3, :3] / norms * np.asarray(spacing, dtype=np.float64)
    return out


def _native_c(data: np.ndarray, label: str) -> np.ndarray:
    """Native byte order, C-contiguous, numeric (bool becomes uint8)."""
    data = np.asarray(data)
    if data.dtype.kind == "b":
        data = data.astype(np.uint8)
    if data.dtype.kind not in "iuf":
        raise InputError(f"{label}: voxel type {data.dtype} is not a scalar number type")
    if not data.dtype.isnative:
        data = data.astype(data.dtype.newbyteorder("="))
    return np.ascontiguousarray(data)


def _volume(data: np.ndarray, affine: np.ndarray, name: str, label: str) -> Volume:
    data = _native_c(data, label)
    if data.ndim != 3:
        raise InputError(f"{label}: a volume needs 3 axes, got shape {data.shape}")
    if data.size == 0:
        raise InputError(f"{label}: volume is empty (shape {data.shape})")
    affine = np.asarray(affine, dtype=np.float64)
    if not np.all(np.isfinite(affine)) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError(f"{label}: the file's geometry is unusable (zero or non-finite spacing or directions)")
    return Volume(data=data, affine=affine, name=name)
