"""Load scalar volumes from the file formats users bring, into a :class:`Volume`.

Formats (``format=`` value; how the name is recognised when ``format`` is None):

- ``"raw"``: headerless ``NAME_XxYxZ_TYPE.raw`` or ``.raw.gz`` (Open SciVis convention; TYPE one
  of uint8 int8 uint16 int16 uint32 int32 float32 float64; little-endian unless ``byte_order``;
  x fastest). Other names need ``slice_shape`` and ``dtype``; nz then follows from the size.
- ``"nrrd"``: ``.nrrd`` / ``.nhdr`` (pynrrd; attached or detached header, raw or gzip).
  ``space directions`` and ``space origin``, else ``spacings``.
- ``"nifti"``: ``.nii`` / ``.nii.gz`` (nibabel; ``img.affine``, i.e. sform, else qform, else
  nibabel's fallback). scl_slope/scl_inter are applied when set.
- ``"metaimage"``: ``.mha`` / ``.mhd`` (SimpleITK; origin, spacing and direction).
- ``"dicom"``: a directory holding one DICOM series (pydicom), or one ``.dcm`` file of it; slices
  sorted along the slice normal, RescaleSlope/RescaleIntercept applied.
- ``"slices"`` (never detected): a directory or glob pattern of headerless slice files, each
  ``slice_shape`` = (ny, nx) of ``dtype`` in ``byte_order``, ordered by the trailing number in the
  file name (``CThead.2`` before ``CThead.10``); the numbers must step evenly (1, 2, 3 or 0, 2, 4).
- ``"numpy"``: ``.npy``, or ``.npz`` with the array ``data`` (or its only array) and an optional
  ``spacing`` (x, y, z); arrays are taken as (nz, ny, nx).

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

import contextlib
import glob
import gzip
import itertools
import os
import re
import sys
import zlib
from pathlib import Path

import numpy as np

from renderer.volume import Volume, affine_from_spacing
from thaumatrope.errors import InputError, one_line

__all__ = ["FORMATS", "RAW_TYPES", "load_volume"]

FORMATS = ("raw", "nrrd", "nifti", "metaimage", "dicom", "slices", "numpy")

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

# Longest first, so ".raw.gz" wins over a bare ".gz".
_SUFFIXES = (
    (".raw.gz", "raw"),
    (".nii.gz", "nifti"),
    (".raw", "raw"),
    (".nrrd", "nrrd"),
    (".nhdr", "nrrd"),
    (".nii", "nifti"),
    (".mha", "metaimage"),
    (".mhd", "metaimage"),
    (".npy", "numpy"),
    (".npz", "numpy"),
    (".dcm", "dicom"),
)

_RAW_NAME = re.compile(r"^(?P<name>.+)_(?P<x>\d+)x(?P<y>\d+)x(?P<z>\d+)_(?P<type>[A-Za-z0-9]+)\.raw(\.gz)?$", re.IGNORECASE)
_GLOB_CHARS = re.compile(r"[*?\[]")
_DIGITS = re.compile(r"(\d+)")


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
    spacing_xyz = _check_spacing(label, spacing)
    if byte_order is not None and byte_order not in ("little", "big"):
        raise InputError(f"{label}: byte_order must be 'little' or 'big', got {byte_order!r}")
    if format is not None and format not in FORMATS:
        raise InputError(f"{label}: unknown format {format!r} (use one of {', '.join(FORMATS)})")
    if format == "slices":
        data, name = _load_slices(label, slice_shape, dtype, byte_order)
        return _volume(data, affine_from_spacing(spacing_xyz or (1.0, 1.0, 1.0)), name, label)

    path = Path(label)
    if not path.exists():
        hint = " (a glob pattern needs format='slices')" if _GLOB_CHARS.search(path.name) else ""
        raise InputError(f"{label}: file not found{hint}")
    if not path.is_dir() and not path.is_file():  # a pipe would block the reader forever, a device never end
        raise InputError(f"{label}: is not a regular file (a pipe or a device); give a volume file")
    fmt = format or _detect(path, label)
    name = _stem(path)
    if fmt == "raw":
        data, affine = _load_raw(path, label, slice_shape, dtype, byte_order)
    elif fmt == "nrrd":
        data, affine = _load_nrrd(path, label, spacing_xyz is not None)
    elif fmt == "nifti":
        data, affine = _load_nifti(path, label, spacing_xyz is not None)
    elif fmt == "metaimage":
        data, affine = _load_metaimage(path, label)
    elif fmt == "dicom":
        data, affine = _load_dicom(path, label)
        if path.is_file():
            name = path.parent.name or name
    else:
        data, affine, file_spacing = _load_numpy(path, label)
        if spacing_xyz is None and file_spacing is not None:
            spacing_xyz = file_spacing
    if spacing_xyz is not None:
        affine = _with_spacing(affine, spacing_xyz)
    return _volume(data, affine, name, label)


# ----------------------------------------------------------------------------- helpers


def _one_line(text: str, limit: int = 400) -> str:
    """:func:`one_line`, cut at ``limit`` characters (a reader's message may quote a whole header)."""
    text = one_line(text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _check_spacing(label: str, spacing) -> tuple[float, float, float] | None:
    if spacing is None:
        return None
    try:
        values = tuple(float(s) for s in spacing)
    except (TypeError, ValueError):
        raise InputError(f"{label}: spacing must be three numbers (x, y, z mm), got {spacing!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)) or min(values) <= 0:
        raise InputError(f"{label}: spacing must be three positive numbers (x, y, z mm), got {spacing!r}")
    return values  # type: ignore[return-value]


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


def _squeeze_to_3d(data: np.ndarray, label: str, order: str) -> np.ndarray:
    """Drop size-1 axes beyond the third ('F': trailing axes; 'C': leading axes)."""
    while data.ndim > 3 and data.shape[-1 if order == "F" else 0] == 1:
        data = data[..., 0] if order == "F" else data[0]
    if data.ndim != 3:
        raise InputError(f"{label}: a volume needs 3 axes, got shape {data.shape}")
    return data


def _detect(path: Path, label: str) -> str:
    if path.is_dir():
        return "dicom"
    lower = path.name.lower()
    for suffix, fmt in _SUFFIXES:
        if lower.endswith(suffix):
            return fmt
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


def _dtype(label: str, dtype, byte_order: str | None) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise InputError(f"{label}: unknown dtype {dtype!r}") from None
    if dt.kind not in "iuf":
        raise InputError(f"{label}: dtype {dtype!r} is not an integer or float type")
    if dt.itemsize > 1:
        dt = dt.newbyteorder("<" if byte_order == "little" else ">" if byte_order == "big" else dt.byteorder)
    return dt


def _is_gzip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == b"\x1f\x8b"


# ----------------------------------------------------------------------------- raw


def _load_raw(path: Path, label: str, slice_shape, dtype, byte_order) -> tuple[np.ndarray, np.ndarray]:
    """Headerless raw (optionally gzip); dims and type from the name or from the arguments."""
    if not path.is_file():
        raise InputError(f"{label}: is not a file")
    match = _RAW_NAME.match(path.name)
    dims: tuple[int, int, int] | None = None
    if match:
        type_name = match["type"].lower()
        if type_name not in RAW_TYPES:
            raise InputError(
                f"{label}: unknown type {match['type']!r} in the file name (use one of {' '.join(RAW_TYPES)})"
            )
        nx, ny, nz = int(match["x"]), int(match["y"]), int(match["z"])
        if min(nx, ny, nz) < 1:
            raise InputError(f"{label}: dims {nx}x{ny}x{nz} in the file name must be at least 1")
        dims = (nz, ny, nx)
        if dtype is not None and _dtype(label, dtype, None).newbyteorder("=") != np.dtype(RAW_TYPES[type_name]):
            raise InputError(f"{label}: dtype {dtype!r} conflicts with type {type_name} in the file name")
        if slice_shape is not None and tuple(int(s) for s in slice_shape) != (ny, nx):
            raise InputError(f"{label}: slice_shape {tuple(slice_shape)} conflicts with {nx}x{ny} in the file name")
        dt = _dtype(label, RAW_TYPES[type_name], byte_order or "little")
    elif slice_shape is not None and dtype is not None:
        dt = _dtype(label, dtype, byte_order or "little")
    else:
        raise InputError(
            f"{label}: name does not match the raw convention NAME_XxYxZ_TYPE.raw "
            f"(e.g. engine_256x256x128_uint8.raw); rename it or pass slice_shape and dtype"
        )

    gz = _is_gzip(path)
    if dims is None:
        ny, nx = _check_slice_shape(label, slice_shape)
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
        return data.reshape(dims), affine_from_spacing((1.0, 1.0, 1.0))

    expected = int(np.prod(dims)) * dt.itemsize
    what = f"dims {dims[2]}x{dims[1]}x{dims[0]} {dt.name}"
    if gz:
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
        actual = got + extra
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
    return data.reshape(dims), affine_from_spacing((1.0, 1.0, 1.0))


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


def _check_slice_shape(label: str, slice_shape) -> tuple[int, int]:
    try:
        ny, nx = (int(s) for s in slice_shape)
    except (TypeError, ValueError):
        raise InputError(f"{label}: slice_shape must be two integers (ny, nx), got {slice_shape!r}") from None
    if ny < 1 or nx < 1:
        raise InputError(f"{label}: slice_shape must be positive, got {slice_shape!r}")
    return ny, nx


# ----------------------------------------------------------------------------- slices


def _trailing_number(name: str) -> int | None:
    numbers = _DIGITS.findall(name)
    return int(numbers[-1]) if numbers else None


def _load_slices(label: str, slice_shape, dtype, byte_order) -> tuple[np.ndarray, str]:
    """Headerless slice files, one per z, ordered by the trailing number in their names."""
    missing = [n for n, v in (("slice_shape", slice_shape), ("dtype", dtype)) if v is None]
    if missing:
        raise InputError(f"{label}: a slice stack needs {' and '.join(missing)} (slice_shape=(ny, nx), dtype=...)")
    ny, nx = _check_slice_shape(label, slice_shape)
    dt = _dtype(label, dtype, byte_order)
    if dt.itemsize > 1 and byte_order is None:
        raise InputError(f"{label}: a slice stack of {dt.name} needs byte_order ('little' or 'big')")

    path = Path(label)
    if path.is_dir():
        files = [p for p in path.iterdir() if p.is_file() and not p.name.startswith(".")]
        name = path.resolve().name or "volume"
        if not files:
            raise InputError(f"{label}: directory is empty")
    elif _GLOB_CHARS.search(label):
        files = [Path(p) for p in glob.glob(label) if Path(p).is_file()]
        prefix = re.sub(r"[._\-]+$", "", _GLOB_CHARS.split(path.name)[0])
        name = prefix or path.parent.resolve().name or "volume"
        if not files:
            raise InputError(f"{label}: no files match the pattern")
    elif path.exists():
        raise InputError(f"{label}: a slice stack is a directory or a glob pattern, not one file")
    else:
        raise InputError(f"{label}: file not found")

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

    slice_bytes = ny * nx * dt.itemsize
    data = np.empty((len(numbered), ny, nx), dtype=dt.newbyteorder("="))
    for z, (_, p) in enumerate(numbered):
        size = p.stat().st_size
        if size != slice_bytes:
            raise InputError(
                f"{p}: slice is {size} bytes, a {ny}x{nx} {dt.name} slice needs {slice_bytes}"
            )
        data[z] = np.fromfile(p, dtype=dt, count=ny * nx).reshape(ny, nx)
    return data, name


# ----------------------------------------------------------------------------- nrrd


def _load_nrrd(path: Path, label: str, spacing_given: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """NRRD via pynrrd in C index order, so the array is already (z, y, x); a zero or non-finite
    spacing is refused unless the scene gives its own (``spacing_given``)."""
    import nrrd

    try:
        data, header = nrrd.read(str(path), index_order="C")
    except (nrrd.NRRDError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{label}: unreadable NRRD header or data: {exc}") from None
    except (OSError, EOFError, zlib.error) as exc:
        raise InputError(f"{label}: cannot read NRRD data: {exc}") from None
    if data.ndim != 3:
        raise InputError(f"{label}: a volume needs 3 axes, the NRRD has {data.ndim} (sizes {list(header.get('sizes', []))})")

    affine = np.eye(4)
    directions = header.get("space directions")
    directions = None if directions is None else np.asarray(directions, dtype=np.float64)
    if directions is not None and directions.shape == (3, 3) and np.all(np.isfinite(directions)):
        affine[:3, :3] = directions.T  # row i of 'space directions' is the step along file axis i
    else:
        if directions is not None and directions.shape[-1] != 3:
            raise InputError(f"{label}: NRRD space directions have {directions.shape[-1]} components; a volume needs 3")
        spacings = np.asarray(header.get("spacings", [1.0, 1.0, 1.0]), dtype=np.float64)
        if spacings.shape != (3,):
            raise InputError(f"{label}: NRRD spacings must have 3 values, got {spacings.tolist()}")
        if not spacing_given and not np.all(np.isfinite(spacings) & (spacings > 0)):
            raise InputError(f"{label}: NRRD spacings must be positive, finite mm, got {spacings.tolist()} (give [volume] spacing)")
        affine[:3, :3] = np.diag(np.where(np.isfinite(spacings) & (spacings > 0), spacings, 1.0))  # replaced by the scene's
    origin = header.get("space origin")
    if origin is not None:
        origin = np.asarray(origin, dtype=np.float64)
        if origin.shape != (3,):
            raise InputError(f"{label}: NRRD space origin must have 3 values, got {origin.tolist()}")
        affine[:3, 3] = np.where(np.isfinite(origin), origin, 0.0)
    return data, affine


# ----------------------------------------------------------------------------- nifti


def _rescale(raw: np.ndarray, slope, inter) -> np.ndarray:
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


def _load_nifti(path: Path, label: str, spacing_given: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """NIfTI via nibabel; its arrays index [x, y, z], so the data is transposed to (z, y, x); a
    zero or non-finite pixdim is refused unless the scene gives its own spacing (``spacing_given``)."""
    import nibabel as nib

    try:
        with _nibabel_log_held():
            img = nib.load(str(path))
            stored = _stored_header(path, img)
    except Exception as exc:
        raise InputError(f"{label}: unreadable NIfTI header: {exc}") from None
    proxy = img.dataobj
    try:
        if hasattr(proxy, "get_unscaled"):
            raw = np.asarray(proxy.get_unscaled())
            data = _rescale(raw, getattr(proxy, "slope", 1.0), getattr(proxy, "inter", 0.0))
        else:
            data = np.asanyarray(proxy)
    except Exception as exc:
        raise InputError(f"{label}: cannot read NIfTI data: {exc}") from None
    while data.ndim < 3:
        data = data[..., np.newaxis]
    data = _squeeze_to_3d(data, label, "F")
    zooms = np.asarray(stored["pixdim"][1:4], dtype=np.float64)
    if not spacing_given and not np.all(np.isfinite(zooms) & (zooms > 0)):  # nibabel would take 1 mm for a 0
        raise InputError(f"{label}: NIfTI pixdim must be positive, finite mm, got {zooms.tolist()} (give [volume] spacing)")
    affine = np.asarray(img.affine, dtype=np.float64)
    return data.transpose(2, 1, 0), affine


@contextlib.contextmanager
def _nibabel_log_held():
    """nibabel prints its header complaints ("sizeof_hdr should be 348") through a handler of its
    own; for the block they go to the root logger instead, where the command line holds them
    behind its one error line (or prints them after a success)."""
    import nibabel.imageglobals

    logger = nibabel.imageglobals.logger
    handlers = list(logger.handlers)
    for handler in handlers:
        logger.removeHandler(handler)
    try:
        yield
    finally:
        for handler in handlers:
            logger.addHandler(handler)


def _stored_header(path: Path, img):
    """The NIfTI header as the file stores it: nibabel's own is repaired on load (a zero pixdim
    becomes 1), which would hide a header that states no spacing."""
    from nibabel.openers import ImageOpener

    name = str(path)
    if not name.endswith((".nii", ".nii.gz")):
        return img.header
    with ImageOpener(name) as handle:
        return type(img.header).from_fileobj(handle, check=False)


# ----------------------------------------------------------------------------- metaimage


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


def _load_metaimage(path: Path, label: str) -> tuple[np.ndarray, np.ndarray]:
    """MetaImage via SimpleITK; GetArrayFromImage already gives (z, y, x)."""
    import SimpleITK as sitk

    try:
        with _native_stderr_silenced():  # MetaIO prints its own lines; the error below says what is wrong
            image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        reason = next((ln for ln in lines if "ITK ERROR" in ln), lines[-1] if lines else "unknown error")
        reason = re.sub(r"^.*ITK ERROR: [^:]*:\s*", "", reason)
        raise InputError(f"{label}: cannot read MetaImage: {_metaimage_diagnosis(path) or reason}") from None
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError(
            f"{label}: MetaImage has {image.GetNumberOfComponentsPerPixel()} components per voxel; a scalar volume needs 1"
        )
    dim = image.GetDimension()
    if dim < 3:
        raise InputError(f"{label}: MetaImage is {dim}D; a volume needs 3 axes")
    data = _squeeze_to_3d(sitk.GetArrayFromImage(image), label, "C")
    direction = np.asarray(image.GetDirection(), dtype=np.float64).reshape(dim, dim)[:3, :3]
    spacing = np.asarray(image.GetSpacing(), dtype=np.float64)[:3]
    affine = np.eye(4)
    affine[:3, :3] = direction * spacing  # column i = direction of axis i times its spacing
    affine[:3, 3] = np.asarray(image.GetOrigin(), dtype=np.float64)[:3]
    return data, affine


def _metaimage_diagnosis(path: Path) -> str | None:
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


# ----------------------------------------------------------------------------- dicom


def _load_dicom(path: Path, label: str) -> tuple[np.ndarray, np.ndarray]:
    """One DICOM series: a directory of its files, or one of its files (its siblings are used)."""
    import pydicom
    from pydicom.errors import InvalidDicomError

    directory = path if path.is_dir() else path.parent
    want_series = None
    if path.is_file():
        try:
            want_series = str(getattr(pydicom.dcmread(path, stop_before_pixels=True), "SeriesInstanceUID", ""))
        except InvalidDicomError:
            raise InputError(f"{label}: is not a DICOM file") from None
    files = sorted(p for p in directory.iterdir() if p.is_file() and not p.name.startswith("."))
    if not files:
        raise InputError(f"{label}: directory is empty")

    series: dict[str, list] = {}
    for f in files:
        try:
            ds = pydicom.dcmread(f)
        except InvalidDicomError:
            continue
        except Exception as exc:
            raise InputError(f"{f}: corrupt DICOM file: {exc}") from None
        if "PixelData" not in ds:
            continue
        uid = str(getattr(ds, "SeriesInstanceUID", ""))
        if want_series is None or uid == want_series:
            series.setdefault(uid, []).append((f, ds))
    if not series:
        raise InputError(
            f"{label}: no DICOM images among its {len(files)} files (for headerless slices pass format='slices')"
        )
    if len(series) > 1:
        sizes = ", ".join(str(len(v)) for v in series.values())
        raise InputError(f"{label}: holds {len(series)} DICOM series ({sizes} images); put one series per directory")
    items = next(iter(series.values()))

    f0, ds0 = items[0]
    for name in ("ImageOrientationPatient", "ImagePositionPatient"):
        for f, ds in items:
            if name not in ds:
                raise InputError(f"{f}: DICOM image lacks {name}; cannot place the slices")
    if int(getattr(ds0, "NumberOfFrames", 1) or 1) > 1:
        raise InputError(f"{f0}: multi-frame DICOM is not supported; export one file per slice")
    orient = np.asarray([float(v) for v in ds0.ImageOrientationPatient], dtype=np.float64)
    if orient.shape != (6,):
        raise InputError(f"{f0}: ImageOrientationPatient must have 6 values")
    row_cos, col_cos = orient[:3], orient[3:]
    normal = np.cross(row_cos, col_cos)
    if np.linalg.norm(normal) < 1e-6:
        raise InputError(f"{f0}: ImageOrientationPatient row and column directions are parallel")
    normal /= np.linalg.norm(normal)
    rows, cols = int(ds0.Rows), int(ds0.Columns)
    pixel_spacing = [float(v) for v in getattr(ds0, "PixelSpacing", [1.0, 1.0])]

    placed = []
    for f, ds in items:
        if not np.allclose([float(v) for v in ds.ImageOrientationPatient], orient, atol=1e-4):
            raise InputError(f"{f}: ImageOrientationPatient differs from the rest of the series")
        if (int(ds.Rows), int(ds.Columns)) != (rows, cols):
            raise InputError(f"{f}: image is {ds.Rows}x{ds.Columns}, the series is {rows}x{cols}")
        position = np.asarray([float(v) for v in ds.ImagePositionPatient], dtype=np.float64)
        placed.append((float(position @ normal), position, f, ds))
    placed.sort(key=lambda item: item[0])

    if len(placed) > 1:
        gaps = np.diff([p[0] for p in placed])
        if gaps.min() < 1e-4:
            i = int(np.argmin(gaps))
            raise InputError(f"{placed[i + 1][2]}: two DICOM images share one slice position (several time points or echoes?)")
        if gaps.max() - gaps.min() > 0.1 * gaps.mean():
            raise InputError(
                f"{label}: uneven DICOM slice spacing ({gaps.min():.4g} to {gaps.max():.4g} mm); a slice may be missing"
            )
        step = (placed[-1][1] - placed[0][1]) / (len(placed) - 1)
    else:
        thickness = float(getattr(ds0, "SpacingBetweenSlices", 0) or getattr(ds0, "SliceThickness", 0) or 1.0)
        step = normal * thickness

    slices, slopes, inters = [], [], []
    for _, _, f, ds in placed:
        try:
            pixels = ds.pixel_array
        except Exception as exc:
            raise InputError(f"{f}: cannot decode DICOM pixel data: {exc}") from None
        if pixels.shape != (rows, cols):
            raise InputError(f"{f}: pixel data has shape {pixels.shape}, expected ({rows}, {cols})")
        slices.append(pixels)
        slopes.append(float(getattr(ds, "RescaleSlope", 1.0) or 1.0))
        inters.append(float(getattr(ds, "RescaleIntercept", 0.0) or 0.0))
    raw = np.stack(slices)
    data = _rescale(raw, np.asarray(slopes)[:, None, None], np.asarray(inters)[:, None, None])

    affine = np.eye(4)
    affine[:3, 0] = row_cos * pixel_spacing[1]  # along a row: column index = x; PixelSpacing[1] = column spacing
    affine[:3, 1] = col_cos * pixel_spacing[0]  # down a column: row index = y; PixelSpacing[0] = row spacing
    affine[:3, 2] = step
    affine[:3, 3] = placed[0][1]
    return data, affine


# ----------------------------------------------------------------------------- numpy


def _load_numpy(path: Path, label: str) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float] | None]:
    """``.npy`` or ``.npz`` (array ``data`` or the only array; optional ``spacing`` x, y, z)."""
    with open(path, "rb") as f:
        magic = f.read(6)
    if magic != b"\x93NUMPY" and not magic.startswith(b"PK\x03\x04"):
        raise InputError(f"{label}: not a numpy .npy or .npz file")
    try:
        loaded = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{label}: unreadable numpy file: {exc}") from None
    spacing = None
    if isinstance(loaded, np.ndarray):
        data = loaded
    else:
        with loaded:
            names = list(loaded.files)
            arrays = [n for n in names if n != "spacing"]
            if "data" in names:
                key = "data"
            elif len(arrays) == 1:
                key = arrays[0]
            else:
                raise InputError(
                    f"{label}: npz holds arrays {names}; name the volume 'data' or store only one array"
                )
            data = loaded[key]
            if "spacing" in names and key != "spacing":
                spacing = _check_spacing(label, np.asarray(loaded["spacing"]).ravel().tolist())
    if data.ndim != 3:
        raise InputError(f"{label}: a volume needs 3 axes (nz, ny, nx), the array has shape {data.shape}")
    return data, affine_from_spacing((1.0, 1.0, 1.0)), spacing
