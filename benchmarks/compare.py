"""Images as the benchmarks compare them: 8-bit as displayed, errors in 8-bit units."""

from __future__ import annotations

import numpy as np

from renderer.render import to_display_rgb


def displayed_uint8(rgba: np.ndarray) -> np.ndarray:
    """Associated colour over black as displayed, rounded to 8 bits (non-finite values as 0),
    like the peers' RGBA8 read-back."""
    rgb = np.nan_to_num(to_display_rgb(rgba), nan=0.0, posinf=1.0, neginf=0.0)
    return np.round(rgb * 255.0).astype(np.uint8)


def error_8bit(image: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """RMSE and maximum absolute difference of an image against a reference, in 8-bit units."""
    difference = image.astype(np.float64) - np.asarray(reference, dtype=np.float64)
    return float(np.sqrt(np.mean(difference**2))), float(np.abs(difference).max())
