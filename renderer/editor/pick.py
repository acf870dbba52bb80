"""Picking a probe centre by clicking the render: the point along the clicked eye ray where the
opacity accumulated from the eye first passes ``PICK_OPACITY``, marched in float64 with the
scene's own classification and step (as the renderer composites), cut planes respected.

A probe placed there sits in the material the viewer sees at that pixel, not on the surface
of the volume's box nor in the air in front of it.
"""

from __future__ import annotations

import numpy as np

from renderer.camera import StereoCamera
from renderer.march import MarchInputs
from renderer.probes import step_opacity
from renderer.reference import trilinear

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


def pick(inputs: MarchInputs, origin: np.ndarray, direction: np.ndarray, threshold: float = PICK_OPACITY):
    """Volume coordinates of the first point on the ray where the accumulated opacity reaches
    ``threshold``; ``None`` when the ray misses the volume or never gets that opaque."""
    w2t = inputs.world_to_texture
    o = w2t[:3, :3] @ origin + w2t[:3, 3]
    d = w2t[:3, :3] @ direction  # texture units per world mm
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (0.0 - o) / d, (1.0 - o) / d
    near = np.nanmax(np.minimum(t0, t1))
    far = np.nanmin(np.maximum(t0, t1))
    near = max(near, 0.0)
    if not far > near:
        return None
    steps = np.arange(near + 0.5 * inputs.step_mm, far, inputs.step_mm)
    points = origin + steps[:, None] * direction
    texture = points @ w2t[:3, :3].T + w2t[:3, 3]
    alpha = step_opacity(inputs, trilinear(inputs.values, np.clip(texture, 0, 1)))
    for plane in inputs.cut_planes:  # the removed side holds no material
        alpha = np.where(points @ plane[:3] + plane[3] <= 0, alpha, 0.0)
    accumulated = 1.0 - np.cumprod(1.0 - alpha)
    reached = np.flatnonzero(accumulated >= threshold)
    if reached.size == 0:
        return None
    return np.clip(texture[reached[0]], 0.0, 1.0)
