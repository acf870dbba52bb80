"""Placing the two depth probes as the paper did, and checking a placement.

Sec. 4.1: the probes sit inside the volume, not on a feature, less than 5% of the volume's
width apart, and both are visible. "Inside" is read as embedded in the object: along the
cyclopean ray some material lies in front of the probe and some behind it. :func:`suggest_probes` searches seeded random candidates
for a pair that meets all four conditions with the requested depth order; the visibility
test marches the transfer function from the cyclopean eye to the probe (float64, the same
classification as the renderer) and asks for a transmittance of at least ``min_visibility``.
"""

from __future__ import annotations

import numpy as np

from renderer.camera import StereoCamera
from renderer.errors import InputError
from renderer.march import MarchInputs
from renderer.reference import trilinear

#: The paper's bound on the probe distance, as a fraction of the volume width.
MAX_SEPARATION = 0.05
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
    separation: tuple[float, float] = (0.025, 0.045),
    min_visibility: float = 0.5,
    region: tuple[float, float] = (0.25, 0.75),
    attempts: int = 4000,
) -> tuple[np.ndarray, np.ndarray]:
    """Red and green centres (volume coordinates) meeting the paper's conditions."""
    rng = np.random.default_rng(seed)
    t2w = inputs.texture_to_world
    eye = camera.eye_position("cyclopean")
    width_world = _volume_width_world(t2w)
    candidates = rng.uniform(region[0], region[1], size=(attempts, 3))
    direction = rng.normal(size=(attempts, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    distance = rng.uniform(*separation, size=(attempts, 1)) * width_world
    first_world = candidates @ t2w[:3, :3].T + t2w[:3, 3]
    second_world = first_world + direction * distance
    w2t = inputs.world_to_texture
    second = second_world @ w2t[:3, :3].T + w2t[:3, 3]
    ok = np.all((second > 0.05) & (second < 0.95), axis=1)
    ok &= np.abs(first_world[:, 2] - second_world[:, 2]) > 0.3 * distance[:, 0]  # a clear depth order
    for points in (candidates, second):
        ok &= step_opacity(inputs, trilinear(inputs.values, points)) < 1e-3  # in empty or near-empty space, not on a feature
    idx = np.flatnonzero(ok)
    for points in (first_world, second_world):
        if idx.size:
            idx = idx[_visible_and_embedded(inputs, eye, points[idx], width_world, min_visibility)]
    if idx.size == 0:
        raise InputError("no probe placement meets the conditions; lower min_visibility or widen the region")
    i = idx[0]
    first_nearer = first_world[i, 2] > second_world[i, 2]
    red, green = (candidates[i], second[i]) if first_nearer == red_nearer else (second[i], candidates[i])
    return red, green


def _visible_and_embedded(inputs: MarchInputs, eye: np.ndarray, points: np.ndarray, width: float, min_visibility: float) -> np.ndarray:
    """Visible from the eye, yet inside the object: material both in front of and behind it."""
    in_front = transmittance_to(inputs, eye, points)
    direction = (points - eye) / np.linalg.norm(points - eye, axis=1, keepdims=True)
    through = transmittance_to(inputs, eye, points + 2 * width * direction, samples=800)
    behind = 1 - through / np.maximum(in_front, 1e-12)
    return (in_front >= min_visibility) & (in_front <= 1 - EMBEDDED_OPACITY) & (behind >= EMBEDDED_OPACITY)


def _volume_width_world(texture_to_world: np.ndarray) -> float:
    """Largest edge of the volume box in world units."""
    return float(np.linalg.norm(texture_to_world[:3, :3], axis=0).max())
