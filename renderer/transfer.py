"""Transfer functions: classification of windowed values into colour and opacity.

A transfer function is a list of piecewise-linear RGBA control points over the windowed value
in [0, 1]. Colours are not premultiplied. Opacity is given *per reference step* ``d0`` (VTK's
"scalar opacity unit distance"); at any other step ``d`` it is corrected to
``1 - (1 - a) ** (d / d0)`` so that changing the step does not change the picture.

The GPU reads classification from tables sampled at texel centres ``(i + 0.5) / size``, so a
windowed value is its own texture coordinate. A post-classification table (``POST_TABLE_SIZE``
entries by default) is read at the nearest entry: one texel fetch per sample, where llvmpipe's
linear filter costs a fifth of the whole march; its error against the exact piecewise-linear
function is at most ``max |slope| / (2 * size)``, below that of a 256-entry table read linearly
near a control point. A pre-integrated table (``PRE_TABLE_SIZE`` squared) is read bilinearly.
The tables built here are exactly what is uploaded; the reference renderer reads the same
tables the same way in float64.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from thaumatrope.errors import InputError

#: Default entries of a post-classification table (nearest entry) and per axis of a pre-integrated one (bilinear).
POST_TABLE_SIZE = 4096
PRE_TABLE_SIZE = 256

@dataclass(frozen=True)
class TransferFunction:
    """Piecewise-linear RGBA control points ``(value, r, g, b, alpha)``, values ascending.

    >>> tf = TransferFunction.from_points([[0.0, 0, 0, 0, 0], [1.0, 1, 0.5, 0, 0.2]])
    >>> tf.evaluate(np.array([0.5])).round(3).tolist()
    [[0.5, 0.25, 0.0, 0.1]]
    """

    points: np.ndarray

    @classmethod
    def from_points(cls, points, where: str = "transfer_function.points") -> TransferFunction:
        """Validate and build; ``where`` names the source in error messages."""
        array = np.asarray(points, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != 5 or array.shape[0] < 1:
            raise InputError(f"{where}: needs rows of [value, r, g, b, alpha], got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise InputError(f"{where}: holds a non-finite number")
        if np.any(np.diff(array[:, 0]) < 0):
            raise InputError(f"{where}: values must be ascending")
        if np.any(array[:, 1:] < 0) or np.any(array[:, 1:] > 1):
            raise InputError(f"{where}: colour and opacity must lie in [0, 1]")
        return cls(array)

    def evaluate(self, values: np.ndarray) -> np.ndarray:
        """RGBA (float64, shape ``values.shape + (4,)``) at the given windowed values."""
        values = np.asarray(values, dtype=np.float64)
        x = self.points[:, 0]
        return np.stack([np.interp(values, x, self.points[:, c]) for c in range(1, 5)], axis=-1)

    def opacity(self, values: np.ndarray) -> np.ndarray:
        """Opacity alone (float64, ``values.shape``): one interpolation instead of four."""
        return np.interp(np.asarray(values, dtype=np.float64), self.points[:, 0], self.points[:, 4])

    def scaled_opacity(self, factor: float) -> TransferFunction:
        """The function ``min(1, factor * alpha(v))``, colours unchanged.

        Clamping the scaled control points alone would cut the corner wherever the scaled
        opacity crosses 1 between two of them (a ramp from 0 to 0.5 scaled by 20 would reach
        1 only at its end, not a tenth of the way along): a control point is added at each
        crossing.
        """
        if not factor >= 0:
            raise InputError(f"opacity scale must be >= 0, got {factor}")
        points = self.points.copy()
        points[:, 4] *= factor
        left, right = points[:-1], points[1:]
        crossing = ((left[:, 4] - 1.0) * (right[:, 4] - 1.0) < 0) & (right[:, 0] > left[:, 0])
        if np.any(crossing):
            a, b = left[crossing], right[crossing]
            fraction = (1.0 - a[:, 4]) / (b[:, 4] - a[:, 4])
            knots = a + fraction[:, None] * (b - a)  # where factor * alpha is 1, colour interpolated
            knots[:, 4] = 1.0
            # A crossing between values a float cannot tell apart has no knot: it would land on an end.
            between = (knots[:, 0] > a[:, 0]) & (knots[:, 0] < b[:, 0])
            knots, after = knots[between], np.flatnonzero(crossing)[between]
            order = np.argsort(np.concatenate([np.arange(len(points)), after + 0.5]), kind="stable")
            points = np.concatenate([points, knots])[order]
        points[:, 4] = np.clip(points[:, 4], 0.0, 1.0)
        return TransferFunction(points)


def correct_opacity(alpha: np.ndarray, step_ratio: float) -> np.ndarray:
    """Opacity for a step of ``step_ratio`` reference steps: ``1 - (1 - a) ** step_ratio``.

    >>> float(correct_opacity(np.array(0.5), 2.0))
    0.75
    """
    return 1.0 - np.power(1.0 - np.clip(alpha, 0.0, 1.0), step_ratio)


def lookup_table(tf: TransferFunction, size: int) -> np.ndarray:
    """The transfer function at ``size`` texel centres, shape ``(size, 4)``, float64."""
    return tf.evaluate((np.arange(size) + 0.5) / size)


def nearest_entry(values: np.ndarray, size: int) -> np.ndarray:
    """The table entry a nearest-filtered, clamped texture read gives for values in [0, 1]."""
    return np.clip(np.floor(np.asarray(values) * size), 0, size - 1).astype(np.int64)


def classification_table(tf: TransferFunction, step_ratio: float, size: int = POST_TABLE_SIZE) -> np.ndarray:
    """Post-classification table, read at the nearest entry: colour as given, opacity corrected for the step."""
    table = lookup_table(tf, size)
    table[:, 3] = correct_opacity(table[:, 3], step_ratio)
    return table


def preintegration_table(
    tf: TransferFunction, step_ratio: float, size: int = PRE_TABLE_SIZE, substeps: int = 64
) -> np.ndarray:
    """Pre-integrated table (Engel, Kraus, Ertl 2001), shape ``(size, size, 4)``, read-only.

    Built once per transfer function, step and size and kept (a few recent ones): it is
    rebuilt only when the step or the transfer function changes, and every condition,
    figure and eye of a scene uses the same tables.

    Entry ``[b, f]`` (row = back value, column = front value, so that texture coordinates are
    ``(front, back)``) holds the associated colour and opacity of a ray segment of
    ``step_ratio`` reference steps whose value runs linearly from ``f`` to ``b``.

    The segment is integrated by compositing ``substeps`` equal sub-segments front to back in
    float64 (midpoint rule), which keeps the order of emission and absorption inside the
    segment. The usual closed form (``C = d / (s_b - s_f) * (K(s_b) - K(s_f))``) drops
    that order and errs by up to 0.05 in colour for a segment of opacity 0.77; the opacity
    agrees with its ``1 - exp(-d * mean(tau))`` to the midpoint rule's accuracy.
    """
    return _preintegration_table(tf.points.tobytes(), tf.points.shape, float(step_ratio), size, substeps)


@lru_cache(maxsize=8)
def _preintegration_table(
    points: bytes, shape: tuple[int, int], step_ratio: float, size: int, substeps: int
) -> np.ndarray:
    tf = TransferFunction(np.frombuffer(points, dtype=np.float64).reshape(shape))
    table = lookup_table(tf, size)
    entry = np.arange(size)
    front = (entry[None, :] + 0.5) / size
    back = (entry[:, None] + 0.5) / size
    sub_opacity = correct_opacity(table[:, 3], step_ratio / substeps)
    colour = np.zeros((size, size, 3))
    opacity = np.zeros((size, size))
    for k in range(substeps):
        value = front + (back - front) * ((k + 0.5) / substeps)
        position = np.clip(value * size - 0.5, 0, size - 1)
        a = np.interp(position, entry, sub_opacity)
        weight = (1.0 - opacity) * a
        for c in range(3):
            colour[..., c] += weight * np.interp(position, entry, table[:, c])
        opacity += weight
    out = np.concatenate([colour, opacity[..., None]], axis=-1)
    out.setflags(write=False)  # shared between callers
    return out


def visible_value_ranges(table_opacity: np.ndarray, lows: np.ndarray, highs: np.ndarray) -> np.ndarray:
    """Whether any value in ``[low, high]`` can get non-zero opacity from the table.

    Read with linear filtering at texel centres, a value ``v`` touches the entries
    ``floor(v * size - 0.5)`` and the one after; read at the nearest entry, ``floor(v * size)``,
    which is one of those two. The test counts both, so it holds for either read.
    """
    size = table_opacity.shape[0]
    nonzero = np.concatenate([[0], np.cumsum(table_opacity > 0)])
    first = np.clip(np.floor(lows * size - 0.5).astype(np.int64), 0, size - 1)
    last = np.clip(np.floor(highs * size - 0.5).astype(np.int64) + 1, 0, size - 1)
    return nonzero[last + 1] - nonzero[first] > 0
