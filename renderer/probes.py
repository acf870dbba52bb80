"""Placing the two depth probes as the paper did, and checking a placement.

Sec. 4.1: the probes sit inside the volume, not on a feature, less than 5% of the volume's
width apart, and both are visible. "Inside" is read as embedded in the object: along the ray
from each eye some material lies in front of the probe and some behind it.
:func:`suggest_probes` searches seeded random candidates for a pair that meets all of this
with the requested depth order; visibility is the transmittance from each eye to the probe,
marched in float64 with the renderer's classification, at least ``min_visibility``.
"""

from __future__ import annotations

import numpy as np

from renderer.camera import StereoCamera
from renderer.errors import InputError
from renderer.march import MarchInputs
from renderer.reference import trilinear

#: The paper's bound on the probe distance, as a fraction of the volume width.
MAX_SEPARATION = 0.05
#: Material at a probe centre must be more transparent than this per step ("not on a feature").
FEATURE_OPACITY = 0.02
#: A probe counts as embedded in the object when at least this opacity lies in front of it
#: and behind it along the cyclopean ray.
EMBEDDED_OPACITY = 0.03


def step_opacity(inputs: MarchInputs, values: np.ndarray) -> np.ndarray:
    """Opacity of one step (``inputs.step_mm``) of material with the given windowed values."""
    table = inputs.classification[:, 3] if not inputs.preintegrated else np.diagonal(inputs.classification[..., 3])
    size = table.shape[0]
    return np.interp(np.clip(values * size - 0.5, 0, size - 1), np.arange(size), table)


def transmittance_to(inputs: MarchInputs, eye: np.ndarray, targets: np.ndarray, samples: int = 400) -> np.ndarray:
    """Fraction of light from each world point ``targets`` (k, 3) that reaches ``eye``."""
    w2t = inputs.world_to_texture
    transmittance = np.ones(len(targets))
    lengths = np.linalg.norm(targets - eye, axis=1) / samples
    for k in range(samples):
        points = eye + ((k + 0.5) / samples) * (targets - eye)
        p = points @ w2t[:3, :3].T + w2t[:3, 3]
        inside = np.all((p >= 0) & (p <= 1), axis=1)
        for plane in inputs.cut_planes:  # material on the removed side does not attenuate
            inside &= points @ plane[:3] + plane[3] <= 0
        if np.any(inside):
            alpha = step_opacity(inputs, trilinear(inputs.values, p[inside]))
            transmittance[inside] *= np.power(1 - np.minimum(alpha, 1 - 1e-12), lengths[inside] / inputs.step_mm)
    return transmittance


def suggest_probes(
    inputs: MarchInputs,
    camera: StereoCamera,
    red_nearer: bool,
    seed: int = 0,
    separation: tuple[float, float] = (0.03, 0.048),
    min_visibility: float = 0.5,
    region: tuple[float, float] = (0.2, 0.8),
    probe_radius: float = 0.012,
    attempts: int = 40000,
    chunk: int = 2000,
) -> tuple[np.ndarray, np.ndarray]:
    """Red and green centres (volume coordinates) meeting the paper's conditions.

    Candidates are drawn in chunks (seeded) and the first pair that passes every test is
    returned; cheap tests (inside, depth order, off features, apart on screen) run first.
    """
    rng = np.random.default_rng(seed)
    t2w, w2t = inputs.texture_to_world, inputs.world_to_texture
    width_world = _volume_width_world(t2w)
    for _ in range(0, attempts, chunk):
        candidates = rng.uniform(region[0], region[1], size=(chunk, 3))
        direction = rng.normal(size=(chunk, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        distance = rng.uniform(*separation, size=(chunk, 1)) * width_world
        first_world = candidates @ t2w[:3, :3].T + t2w[:3, 3]
        second_world = first_world + direction * distance
        second = second_world @ w2t[:3, :3].T + w2t[:3, 3]
        ok = np.all((second > 0.05) & (second < 0.95), axis=1)
        ok &= np.abs(first_world[:, 2] - second_world[:, 2]) > 0.3 * distance[:, 0]  # a clear depth order
        for points in (candidates, second):  # in translucent space, not on a feature
            ok &= step_opacity(inputs, trilinear(inputs.values, points)) < FEATURE_OPACITY
        for eye_name in ("left", "right"):  # the probes must not cover each other on screen
            ok &= _screen_gap(camera, eye_name, first_world, second_world, probe_radius * width_world) > 1.5
        idx = np.flatnonzero(ok)
        for points in (first_world, second_world):
            if idx.size:
                idx = idx[_visible_and_embedded(inputs, camera, points[idx], width_world, min_visibility)]
        if idx.size:
            i = idx[0]
            first_nearer = first_world[i, 2] > second_world[i, 2]
            return (candidates[i], second[i]) if first_nearer == red_nearer else (second[i], candidates[i])
    raise InputError("no probe placement meets the conditions; lower --min-visibility or try another --seed")


def _visible_and_embedded(inputs: MarchInputs, camera: StereoCamera, points: np.ndarray, width: float, min_visibility: float) -> np.ndarray:
    """Visible from both eyes, yet inside the object: material in front of and behind it."""
    ok = np.ones(len(points), dtype=bool)
    for eye_name in ("left", "right"):
        eye = camera.eye_position(eye_name)
        in_front = transmittance_to(inputs, eye, points)
        direction = (points - eye) / np.linalg.norm(points - eye, axis=1, keepdims=True)
        through = transmittance_to(inputs, eye, points + 2 * width * direction, samples=800)
        behind = 1 - through / np.maximum(in_front, 1e-12)
        ok &= (in_front >= min_visibility) & (in_front <= 1 - EMBEDDED_OPACITY) & (behind >= EMBEDDED_OPACITY)
    return ok


def _screen_gap(camera: StereoCamera, eye: str, first: np.ndarray, second: np.ndarray, radius: float) -> np.ndarray:
    """Distance of the two probes' projected centres on the screen, in projected diameters."""
    origin = camera.eye_position(eye)
    depth_to_screen = origin[2] - camera.screen_z_mm

    def on_screen(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        scale = depth_to_screen / (origin[2] - points[:, 2])
        return origin[:2] + (points[:, :2] - origin[:2]) * scale[:, None], radius * scale

    (a, ra), (b, rb) = on_screen(first), on_screen(second)
    return np.linalg.norm(a - b, axis=1) / (ra + rb)


def _volume_width_world(texture_to_world: np.ndarray) -> float:
    """Largest edge of the volume box in world units."""
    return float(np.linalg.norm(texture_to_world[:3, :3], axis=0).max())
