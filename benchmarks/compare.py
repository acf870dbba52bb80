"""Images as the benchmarks compare them: 8-bit as displayed, errors in 8-bit units."""

from __future__ import annotations

import numpy as np


def displayed_uint8(rgba: np.ndarray) -> np.ndarray:
    """Associated colour over black as displayed, rounded to 8 bits (NaN and -inf as 0, +inf as
    255), like the peers' RGBA8 read-back; a view of the RGBA result's first three channels."""
    # On all four (contiguous) channels, in one new array; fmax first sends NaN to 0, fmin +inf
    # to 1; the colour is a view of the result (a strided 3-channel copy costs more than the rest).
    values = np.fmax(rgba, 0.0)
    np.fmin(values, 1.0, out=values)
    values *= 255.0
    return np.rint(values, out=values).astype(np.uint8)[..., :3]


def error_8bit(image: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """RMSE and maximum absolute difference of an image against a reference, in 8-bit units."""
    difference = image.astype(np.float64) - np.asarray(reference, dtype=np.float64)
    return float(np.sqrt(np.mean(difference**2))), float(np.abs(difference).max())
