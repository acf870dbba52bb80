"""Off-axis stereo camera (asymmetric frusta, parallel axes) in display millimetres.

World units are millimetres of the physical display. The screen is the rectangle
``[-W/2, W/2] x [-H/2, H/2]`` in the plane ``z = screen_z``; the eyes sit at
``(-+ interocular / 2, 0, screen_z + viewing_distance)`` and look along ``-z``. A pixel's ray
runs from the eye through the pixel's centre on the screen, which is exactly the off-axis
(asymmetric) frustum of each eye. Image row 0 is the top row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from thaumatrope.errors import InputError
from thaumatrope.gl import MAX_IMAGE_SIDE

EYES = ("left", "right")


@dataclass(frozen=True)
class StereoCamera:
    """Viewer geometry; the volume is centred at the world origin."""

    width_px: int = 1024
    height_px: int = 768
    interocular_mm: float = 63.0
    viewing_distance_mm: float = 600.0
    screen_width_mm: float = 345.0
    screen_z_mm: float = 0.0

    def __post_init__(self) -> None:
        if not (1 <= self.width_px <= MAX_IMAGE_SIDE and 1 <= self.height_px <= MAX_IMAGE_SIDE):
            raise InputError(
                f"image size must be 1 to {MAX_IMAGE_SIDE} pixels a side, got {self.width_px}x{self.height_px}"
            )
        if not (self.viewing_distance_mm > 0 and self.screen_width_mm > 0 and self.interocular_mm >= 0):
            raise InputError("viewing distance and screen width must be > 0, interocular distance >= 0")

    @property
    def screen_height_mm(self) -> float:
        """Screen height with square pixels."""
        return self.screen_width_mm * self.height_px / self.width_px

    def eye_position(self, eye: str) -> np.ndarray:
        """World position of ``"left"``, ``"right"`` or ``"cyclopean"`` eye."""
        offsets = {"left": -0.5, "right": 0.5, "cyclopean": 0.0}
        if eye not in offsets:
            raise InputError(f"unknown eye {eye!r}")
        return np.array([offsets[eye] * self.interocular_mm, 0.0, self.screen_z_mm + self.viewing_distance_mm])

    def pixel_rays(self, eye: str) -> tuple[np.ndarray, np.ndarray]:
        """Ray origin ``(3,)`` and unit directions ``(H, W, 3)`` through pixel centres (float64)."""
        xs = ((np.arange(self.width_px) + 0.5) / self.width_px - 0.5) * self.screen_width_mm
        ys = (0.5 - (np.arange(self.height_px) + 0.5) / self.height_px) * self.screen_height_mm
        gx, gy = np.meshgrid(xs, ys)
        origin = self.eye_position(eye)
        directions = np.stack([gx - origin[0], gy - origin[1], np.full_like(gx, self.screen_z_mm - origin[2])], -1)
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        return origin, directions

    def world_to_clip(self, eye: str, near_mm: float = 1e-3) -> np.ndarray:
        """OpenGL clip-space matrix ``(4, 4)`` of this eye's off-axis frustum.

        Normalised device ``(x, y)`` is the point's place on the screen, ``2 s / (W, H)`` (x
        right, y up), which is where the fragment shader's ray through it starts; ``w`` is the
        depth in front of the eye, and a point nearer than ``near_mm`` is clipped. There is no
        far plane: ``z / w`` stays below 1 at any depth.
        """
        origin = self.eye_position(eye)
        distance = self.viewing_distance_mm
        # Screen place of X: origin + (X - origin) * distance / depth, with depth = origin_z - X_z.
        clip = np.zeros((4, 4))
        for row, (axis, size) in enumerate(((0, self.screen_width_mm), (1, self.screen_height_mm))):
            clip[row, axis] = distance
            clip[row, 2] = -origin[axis]
            clip[row, 3] = origin[axis] * (origin[2] - distance)
            clip[row] *= 2.0 / size
        clip[3] = [0.0, 0.0, -1.0, origin[2]]
        clip[2] = clip[3] - [0.0, 0.0, 0.0, 2.0 * near_mm]
        return clip

    def project(self, point: np.ndarray, eye: str) -> np.ndarray:
        """Pixel coordinates ``(column, row)`` (continuous, centre of pixel 0 at 0.5) of a world point."""
        origin = self.eye_position(eye)
        s = (self.screen_z_mm - origin[2]) / (point[2] - origin[2])
        hit = origin + s * (np.asarray(point, dtype=np.float64) - origin)
        column = (hit[0] / self.screen_width_mm + 0.5) * self.width_px
        row = (0.5 - hit[1] / self.screen_height_mm) * self.height_px
        return np.array([column, row])


def probe_depth_truth(camera: StereoCamera, red_centre: np.ndarray, green_centre: np.ndarray) -> dict:
    """Which probe is nearer to the viewer, from the geometry alone.

    Depth is measured from the cyclopean eye along the viewing axis (``-z``), not as a
    Euclidean distance: a probe off to the side is not nearer for being closer to one eye.
    """
    eye = camera.eye_position("cyclopean")
    red_depth = float(eye[2] - red_centre[2])
    green_depth = float(eye[2] - green_centre[2])
    return {
        "nearer": "red" if red_depth < green_depth else "green" if green_depth < red_depth else "tie",
        "red_depth_mm": red_depth,
        "green_depth_mm": green_depth,
        "depth_difference_mm": abs(red_depth - green_depth),
    }
