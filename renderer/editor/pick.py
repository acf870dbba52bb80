"""Picking a probe centre by clicking the render: the point along the clicked eye ray where the
opacity accumulated from the eye first passes ``PICK_OPACITY``, marched in float64 through the
material as the probe rules see it (``renderer.probe_rules``: the transfer function at its
reference step, opacity-corrected for the sample spacing, cut planes respected).

A probe placed there sits in the material the viewer sees at that pixel, not on the surface of
the volume's box nor in the air in front of it, and (a pick depth at most the occlusion rule's
``OCCLUSION_OPACITY``) with no more in front of its centre than that rule allows.
"""

from __future__ import annotations

import numpy as np

from renderer.camera import StereoCamera
from renderer.probe_rules import MARCH_VOXELS, ProbeView, material_opacity

#: The accumulated opacity at which the clicked ray is taken to reach the material.
PICK_OPACITY = 0.3


def ray_through(camera: StereoCamera, eye: str, column: float, row: float) -> tuple[np.ndarray, np.ndarray]:
    """Origin and unit direction (world) of the ray from ``eye`` through pixel ``(column, row)``
    (continuous; the centre of pixel 0 is 0.5)."""
    origin = camera.eye_position(eye)
    x = (column / camera.width_px - 0.5) * camera.screen_width_mm
    y = (0.5 - row / camera.height_px) * camera.screen_height_mm
    direction = np.array([x, y, camera.screen_z_mm]) - origin
    return origin, direction / np.linalg.norm(direction)


def pick(view: ProbeView, origin: np.ndarray, direction: np.ndarray, threshold: float = PICK_OPACITY):
    """Volume coordinates of the first sample on the ray where the accumulated opacity reaches
    ``threshold``; ``None`` when the ray misses the volume or never gets that opaque. Samples are
    ``MARCH_VOXELS`` voxels apart from where the ray enters the volume's box, the first half a
    spacing in."""
    w2t = view.world_to_texture
    o = w2t[:3, :3] @ origin + w2t[:3, 3]
    d = w2t[:3, :3] @ direction  # texture units per world mm
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (0.0 - o) / d, (1.0 - o) / d
    near = max(float(np.nanmax(np.minimum(t0, t1))), 0.0)
    far = float(np.nanmin(np.maximum(t0, t1)))
    if not far > near:
        return None
    spacing = MARCH_VOXELS * view.voxel_mm
    along = np.arange(near + 0.5 * spacing, far, spacing)
    points = origin + along[:, None] * direction
    alpha = np.minimum(material_opacity(view, points), 1 - 1e-12)
    accumulated = 1.0 - np.exp(np.cumsum(np.log1p(-alpha)) * spacing / view.reference_step_mm)
    reached = np.flatnonzero(accumulated >= threshold)
    if reached.size == 0:
        return None
    return np.clip(points[reached[0]] @ w2t[:3, :3].T + w2t[:3, 3], 0.0, 1.0)
