"""DICOM: a directory holding one series (pydicom), or one ``.dcm`` file of it.

Slices are sorted along the slice normal and RescaleSlope/RescaleIntercept applied; the affine
is in the patient space DICOM uses (LPS). A file given alone brings its siblings of the same
series, and the volume takes the directory's name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from renderer.readers.common import Reader, ReadOptions, ReadResult, rescale
from thaumatrope.errors import InputError


@dataclass(frozen=True)
class _Grid:
    """The in-plane geometry the first image states and every other image must share."""

    orient: np.ndarray  # ImageOrientationPatient: row direction, then column direction
    normal: np.ndarray  # unit slice normal, row x column
    rows: int
    cols: int
    pixel_spacing: list[float]  # (between rows, between columns) mm


def read_dicom(path: Path, label: str, options: ReadOptions) -> ReadResult:
    """One DICOM series: a directory of its files, or one of its files (its siblings are used)."""
    directory = path if path.is_dir() else path.parent
    want_series = _series_of(path, label) if path.is_file() else None
    files = sorted(p for p in directory.iterdir() if p.is_file() and not p.name.startswith("."))
    if not files:
        raise InputError(f"{label}: directory is empty")
    items = _one_series(_images_by_series(files, want_series), label, len(files))
    grid = _grid(items)
    placed = _placed(items, grid)
    step = _slice_step(placed, items[0][1], grid.normal, label)
    data = _voxels(placed, grid)
    affine = np.eye(4)
    # Along a row the column index (x) grows: PixelSpacing[1] is the column spacing; down a column
    # the row index (y) grows: PixelSpacing[0] is the row spacing.
    affine[:3, 0] = grid.orient[:3] * grid.pixel_spacing[1]
    affine[:3, 1] = grid.orient[3:] * grid.pixel_spacing[0]
    affine[:3, 2] = step
    affine[:3, 3] = placed[0][1]
    return ReadResult(data, affine, name=(path.parent.name or None) if path.is_file() else None)


READER = Reader("dicom", (".dcm",), read_dicom)


def _series_of(path: Path, label: str) -> str:
    """The SeriesInstanceUID of one DICOM file ("" where it has none)."""
    import pydicom  # here: pydicom is 80 ms of every command's start, --help's too
    from pydicom.errors import InvalidDicomError

    try:
        return str(getattr(pydicom.dcmread(path, stop_before_pixels=True), "SeriesInstanceUID", ""))
    except InvalidDicomError:
        raise InputError(f"{label}: is not a DICOM file") from None


def _images_by_series(files: list[Path], want_series: str | None) -> dict[str, list]:
    """(file, dataset) of every DICOM image among ``files`` by series (only ``want_series`` if given);
    files that are not DICOM, or hold no pixels, are passed over."""
    import pydicom  # here: pydicom is 80 ms of every command's start, --help's too
    from pydicom.errors import InvalidDicomError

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
    return series


def _one_series(series: dict[str, list], label: str, n_files: int) -> list:
    """The images of the one series found; none or several is refused."""
    if not series:
        raise InputError(
            f"{label}: no DICOM images among its {n_files} files (for headerless slices pass format='slices')"
        )
    if len(series) > 1:
        sizes = ", ".join(str(len(v)) for v in series.values())
        raise InputError(f"{label}: holds {len(series)} DICOM series ({sizes} images); put one series per directory")
    return next(iter(series.values()))


def _grid(items: list) -> _Grid:
    """The first image's orientation, size and pixel spacing, after every image is found placeable."""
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
    normal = np.cross(orient[:3], orient[3:])
    if np.linalg.norm(normal) < 1e-6:
        raise InputError(f"{f0}: ImageOrientationPatient row and column directions are parallel")
    normal /= np.linalg.norm(normal)
    rows, cols = int(ds0.Rows), int(ds0.Columns)
    pixel_spacing = [float(v) for v in getattr(ds0, "PixelSpacing", [1.0, 1.0])]
    return _Grid(orient, normal, rows, cols, pixel_spacing)


def _placed(items: list, grid: _Grid) -> list[tuple]:
    """(distance along the normal, position, file, dataset) per image, nearest first."""
    placed = []
    for f, ds in items:
        if not np.allclose([float(v) for v in ds.ImageOrientationPatient], grid.orient, atol=1e-4):
            raise InputError(f"{f}: ImageOrientationPatient differs from the rest of the series")
        if (int(ds.Rows), int(ds.Columns)) != (grid.rows, grid.cols):
            raise InputError(f"{f}: image is {ds.Rows}x{ds.Columns}, the series is {grid.rows}x{grid.cols}")
        position = np.asarray([float(v) for v in ds.ImagePositionPatient], dtype=np.float64)
        placed.append((float(position @ grid.normal), position, f, ds))
    placed.sort(key=lambda item: item[0])
    return placed


def _slice_step(placed: list[tuple], ds0, normal: np.ndarray, label: str) -> np.ndarray:
    """The step (mm) from one slice to the next: from the positions, which must be distinct and
    evenly spaced; for a single slice, the normal times the stated spacing or thickness."""
    if len(placed) == 1:
        thickness = float(getattr(ds0, "SpacingBetweenSlices", 0) or getattr(ds0, "SliceThickness", 0) or 1.0)
        return normal * thickness
    gaps = np.diff([p[0] for p in placed])
    if gaps.min() < 1e-4:
        i = int(np.argmin(gaps))
        raise InputError(
            f"{placed[i + 1][2]}: two DICOM images share one slice position (several time points or echoes?)"
        )
    if gaps.max() - gaps.min() > 0.1 * gaps.mean():
        raise InputError(
            f"{label}: uneven DICOM slice spacing ({gaps.min():.4g} to {gaps.max():.4g} mm); a slice may be missing"
        )
    return (placed[-1][1] - placed[0][1]) / (len(placed) - 1)


def _voxels(placed: list[tuple], grid: _Grid) -> np.ndarray:
    """The decoded slices stacked (z, y, x), each rescaled by its own slope and intercept."""
    slices, slopes, inters = [], [], []
    for _, _, f, ds in placed:
        try:
            pixels = ds.pixel_array
        except Exception as exc:
            raise InputError(f"{f}: cannot decode DICOM pixel data: {exc}") from None
        if pixels.shape != (grid.rows, grid.cols):
            raise InputError(f"{f}: pixel data has shape {pixels.shape}, expected ({grid.rows}, {grid.cols})")
        slices.append(pixels)
        slopes.append(float(getattr(ds, "RescaleSlope", 1.0) or 1.0))
        inters.append(float(getattr(ds, "RescaleIntercept", 0.0) or 0.0))
    return rescale(np.stack(slices), np.asarray(slopes)[:, None, None], np.asarray(inters)[:, None, None])
