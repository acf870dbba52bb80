"""Gradient-free shading after Desgranges, Engel and Paladini 2005 (paper ref. [44]).

No gradients: a light-space occlusion volume is swept slice by slice away from the light,
blurring ("bleeding") what the previous slices absorbed, so surfaces that face away from the
light darken smoothly and noisy MRI data stays stable. The sweep runs along the voxel axis
closest to the light direction; the other two components shift each slice laterally (at most
one voxel per slice, linear interpolation). With ``O`` the occlusion arriving at slice ``k``:

    O_0 = 0,   O_k = blur(shift(O_{k-1} + (1 - O_{k-1}) * alpha_{k-1}))

so a homogeneous medium gives ``O_k = 1 - (1 - alpha)^k`` exactly. A sample is then shaded as
``c * (ambient + diffuse * (1 - O(x + b)))`` (``renderer.raycast``), read a little towards
the light (``b``: the receiver bias of ``renderer.render.light_receiver_offset``), so that a
dense surface facing the light does not shadow itself.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter, shift


def light_occlusion(opacity: np.ndarray, light_direction_index: np.ndarray, blur_sigma: float = 1.0) -> np.ndarray:
    """Occlusion in [0, 1] for each voxel of a ``(nz, ny, nx)`` per-voxel opacity volume.

    ``light_direction_index`` is the direction the light travels, in voxel index space
    ``(x, y, z)``; ``blur_sigma`` is the Gaussian bleed per slice, in voxels (0: none).

    >>> occ = light_occlusion(np.full((3, 2, 2), 0.5), np.array([0.0, 0.0, 1.0]), 0.0)
    >>> occ[:, 0, 0].tolist()
    [0.0, 0.5, 0.75]
    """
    direction = np.asarray(light_direction_index, dtype=np.float64)
    if direction.shape != (3,) or not np.all(np.isfinite(direction)) or not np.any(direction):
        raise ValueError(f"light direction must be a non-zero 3-vector, got {light_direction_index}")
    major_xyz = int(np.argmax(np.abs(direction)))
    axis = 2 - major_xyz  # array axis of (nz, ny, nx)
    lateral_xyz = [i for i in range(3) if i != major_xyz]
    per_slice = direction[lateral_xyz] / abs(direction[major_xyz])
    # Move the sweep axis first and make the light travel towards increasing index.
    alpha = np.moveaxis(np.clip(opacity, 0.0, 1.0).astype(np.float64), axis, 0)
    if direction[major_xyz] < 0:
        alpha = alpha[::-1]
    # Remaining array axes after moveaxis, in order, correspond to the lateral xyz axes reversed.
    lateral_shift = per_slice[::-1]
    out = np.empty_like(alpha)
    carried = np.zeros(alpha.shape[1:])
    for k in range(alpha.shape[0]):
        out[k] = carried
        carried = carried + (1.0 - carried) * alpha[k]
        if np.any(lateral_shift):
            carried = shift(carried, lateral_shift, order=1, mode="nearest")
        if blur_sigma > 0:
            carried = gaussian_filter(carried, blur_sigma, mode="nearest", truncate=3.0)
    if direction[major_xyz] < 0:
        out = out[::-1]
    return np.ascontiguousarray(np.moveaxis(out, 0, axis), dtype=np.float32)
