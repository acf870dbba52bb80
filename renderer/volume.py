"""The volume every later stage sees, and the value window that maps it to [0, 1].

Array layout: ``data`` has shape ``(nz, ny, nx)`` in C order, so x is the fastest axis in
memory, as in the files users bring and as OpenGL expects for a 3D texture upload.
``affine`` maps a voxel index ``(x, y, z, 1)`` to physical millimetres; its linear part
carries spacing and orientation (direction cosines).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from thaumatrope.errors import InputError


@dataclass(frozen=True)
class Volume:
    """A scalar volume with its voxel-to-physical geometry."""

    data: np.ndarray
    affine: np.ndarray
    name: str = "volume"

    def __post_init__(self) -> None:
        if self.data.ndim != 3:
            raise InputError(f"{self.name}: volume must be 3D, got shape {self.data.shape}")
        if min(self.data.shape) < 1:
            raise InputError(f"{self.name}: volume is empty (shape {self.data.shape})")
        affine = np.asarray(self.affine, dtype=np.float64)
        if affine.shape != (4, 4) or not np.all(np.isfinite(affine)):
            raise InputError(f"{self.name}: affine must be a finite 4x4 matrix")
        if abs(np.linalg.det(affine[:3, :3])) < 1e-12:
            raise InputError(f"{self.name}: affine is singular (a spacing of zero?)")
        object.__setattr__(self, "affine", affine)

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        """Number of voxels along x, y, z."""
        nz, ny, nx = self.data.shape
        return nx, ny, nz

    @property
    def spacing(self) -> np.ndarray:
        """Voxel spacing in mm along x, y, z (column norms of the affine)."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def direction(self) -> np.ndarray:
        """Direction cosines: column i is the unit vector, in the file's patient space, of voxel
        axis i (x, y, z); the identity for an axis-aligned volume. The renderer keeps them, so a
        negative determinant shows the volume mirrored against an axis-aligned reading."""
        return self.affine[:3, :3] / self.spacing

    @property
    def extent_mm(self) -> np.ndarray:
        """Physical size of the voxel grid along x, y, z in mm (voxel count times spacing)."""
        return self.spacing * np.asarray(self.shape_xyz, dtype=np.float64)


def affine_from_spacing(spacing: tuple[float, float, float], origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Axis-aligned affine for the given spacing (mm) and origin."""
    affine = np.eye(4)
    affine[:3, :3] = np.diag(np.asarray(spacing, dtype=np.float64))
    affine[:3, 3] = origin
    return affine


def window_values(
    data: np.ndarray,
    mode: str = "percentile",
    low: float = 0.5,
    high: float = 99.5,
    name: str = "volume",
) -> np.ndarray:
    """Map raw values to float32 in [0, 1] through a value window.

    ``mode="fixed"``: ``low`` and ``high`` are data values. ``mode="percentile"``: they are
    percentiles of the data (0..100). Values outside the window are clamped.

    >>> window_values(np.array([[[0, 50, 100]]]), mode="fixed", low=0, high=100).ravel()
    array([0. , 0.5, 1. ], dtype=float32)
    """
    values = np.asarray(data)
    check_values(values, name)
    return apply_window(values, *window_bounds(values, mode, low, high, name))


def apply_window(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``clip((values - lo) / (hi - lo), 0, 1)`` in float32, the mapping of :func:`window_values`."""
    out = (np.asarray(values).astype(np.float32) - np.float32(lo)) / np.float32(hi - lo)
    return np.clip(out, 0.0, 1.0, out=out)


def check_values(values: np.ndarray, name: str = "volume") -> None:
    """Refuse data a value window cannot map: no voxels, or NaN or infinite values."""
    if values.size == 0:
        raise InputError(f"{name}: volume is empty")
    if np.issubdtype(values.dtype, np.floating) and not np.all(np.isfinite(values)):
        bad = int(np.count_nonzero(~np.isfinite(values)))
        raise InputError(f"{name}: data holds {bad} NaN or infinite values")


def window_bounds(values: np.ndarray, mode: str, low: float, high: float, name: str = "volume") -> tuple[float, float]:
    """The data values that map to 0 and 1 (see :func:`window_values`), of data that passed
    :func:`check_values`; a window the data cannot fill is refused."""
    if mode == "percentile":
        if not 0.0 <= low < high <= 100.0:
            raise InputError(f"{name}: percentile window needs 0 <= low < high <= 100, got {low}, {high}")
        lo, hi = (float(v) for v in np.percentile(values, [low, high]))
    elif mode == "fixed":
        lo, hi = float(low), float(high)
    else:
        raise InputError(f"{name}: unknown window mode {mode!r} (use 'fixed' or 'percentile')")
    if not hi > lo:
        raise InputError(f"{name}: value window is empty (low {lo:g} >= high {hi:g}); the data may be constant")
    return lo, hi


def value_histogram(data: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Distinct windowed values and how many voxels hold each, exactly as :func:`window_values` maps them.

    Integer data of at most 16 bits is counted with ``bincount`` (fast, exact); other data
    yields every voxel's windowed value with a count of one.
    """
    if np.issubdtype(data.dtype, np.integer) and data.dtype.itemsize <= 2:
        smallest = int(data.min())
        counts = np.bincount(data.ravel().astype(np.int64) - smallest)
        present = np.flatnonzero(counts)
        return apply_window(present + smallest, lo, hi), counts[present]
    return apply_window(data.ravel(), lo, hi), np.ones(data.size, dtype=np.int64)
