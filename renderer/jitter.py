"""Seeded per-pixel jitter of the first sample, the same in GLSL and NumPy.

The hash is PCG's output permutation on 32-bit unsigned integers (O'Neill 2014), as used by
Jarzynski and Olano 2020 ("Hash Functions for GPU Rendering"); the GLSL twin is
``pcg_hash`` in ``raycast.frag.glsl``.
"""

from __future__ import annotations

import numpy as np


def pcg_hash(v: np.ndarray) -> np.ndarray:
    """PCG hash of uint32 values (wrapping arithmetic)."""
    v = np.asarray(v, dtype=np.uint32)
    with np.errstate(over="ignore"):
        state = v * np.uint32(747796405) + np.uint32(2891336453)
        word = ((state >> ((state >> np.uint32(28)) + np.uint32(4))) ^ state) * np.uint32(277803737)
        return (word >> np.uint32(22)) ^ word


def pixel_jitter(width: int, height: int, seed: int) -> np.ndarray:
    """Jitter in [0, 1) for each pixel, shape ``(height, width)``, row 0 at the top.

    The GPU hashes its framebuffer coordinates, whose row 0 is the bottom; this function
    returns the same values in image order.
    """
    x = np.arange(width, dtype=np.uint32)[None, :]
    y_gl = (height - 1 - np.arange(height, dtype=np.uint32))[:, None]
    seed_hash = pcg_hash(np.uint32(seed))
    h = pcg_hash(x ^ pcg_hash(y_gl ^ seed_hash))
    return (h >> np.uint32(8)).astype(np.float64) / float(1 << 24)
