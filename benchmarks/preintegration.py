"""Pre-integration and post-classification against Engel's closed form on an analytic phantom.

``python -m benchmarks.preintegration``. The phantom is a linear ramp along x (value
``i / (nx - 1)`` at lattice column i, the same on every row and slice), so trilinear
interpolation is exact and the value along any ray is linear: the exact integral of a ray is
Engel, Kraus and Ertl's closed form over the whole chord, ``alpha = 1 - exp(-L / (s_b - s_f)
(T(s_b) - T(s_f)))`` with ``T(s) = int_0^s tau``. The transfer function has one colour (so the
associated colour is that colour times ``alpha``, exactly) and a piecewise-linear opacity
``a(s)`` per reference step ``d0``, so ``tau = -ln(1 - a) / d0`` and ``T`` is analytic on each
piece (:func:`extinction_integral`). Its opacity is zero near both ends of the ramp, so the
half voxel where the texture clamps adds nothing; rays that enter or leave through the faces
along y and z start or end inside the material.

Each sampling is marched by ``renderer.reference`` (the float64 twin of the shader) on one
image, no shading, and compared per pixel with the closed form. For pre-integration the
error is also given without the march's *ends* (the closed form over the whole segments the
march takes, from its first sample to its last, against the whole chord): what the march
would lose if it composited whole segments only. It composites the two parts of a segment at
the chord's ends too (``raycast.frag.glsl``: composite_ends), so its error is the table's.

Errors are RMSE over the pixels that hit the box, in 8-bit units of the associated colour
(no tone mapping), the largest channel.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
from pathlib import Path

import numpy as np

from renderer.jitter import pixel_jitter
from renderer.march import END_TOLERANCE
from renderer.reference import ray_intervals, render_reference_pixels
from renderer.render import march_inputs, prepare_volume
from renderer.scene import scene_from_dict

COLOUR = np.array([1.0, 0.8, 0.6])
#: Opacity per reference step at these values (piecewise linear): zero at both ends of the ramp.
OPACITY = ((0.0, 0.0), (0.15, 0.0), (0.35, 0.12), (0.6, 0.12), (0.62, 0.5), (0.7, 0.5), (0.85, 0.0), (1.0, 0.0))
STEPS = (0.25, 0.5, 1.0, 2.0, 4.0)
SHAPE = (32, 32, 48)  # nz, ny, nx


def ramp_scene(folder: Path, step: float, preintegrated: bool, table_size: int, width: int = 96, height: int = 72):
    """The ramp phantom's scene at one sampling (jittered rays, no shading, no early stop)."""
    nx = SHAPE[2]
    data = np.broadcast_to(np.arange(nx, dtype=np.float32) / (nx - 1), SHAPE).copy()
    path = folder / "ramp.npz"
    np.savez(path, data=data, spacing=np.ones(3))
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [[s, *COLOUR, a] for s, a in OPACITY],
            "preintegrated": preintegrated,
            "table_size": table_size,
        },
        "shading": {"enabled": False},
        "render": {"width": width, "height": height, "step": step, "early_termination": 1.0, "jitter_seed": 7},
        "view": {"azimuth": 30, "elevation": 25},
    }
    return scene_from_dict(document, source=folder / "ramp.toml")


def extinction_integral(s: np.ndarray, d0_mm: float) -> np.ndarray:
    """``T(s) = int_0^s tau(u) du`` with ``tau = -ln(1 - a(u)) / d0`` and ``a`` piecewise linear
    (:data:`OPACITY`): on a piece ``a = a0 + m (u - u0)``, ``int -ln(1 - a) du = (v ln v - v) / m``
    with ``v = 1 - a`` (``-ln(1 - a0) (u - u0)`` where ``m = 0``)."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    total = np.zeros_like(s)
    for (u0, a0), (u1, a1) in itertools.pairwise(OPACITY):
        upper = np.clip(s, u0, u1)
        slope = (a1 - a0) / (u1 - u0)
        if slope == 0:
            piece = -np.log1p(-a0) * (upper - u0)
        else:
            def antiderivative(v):
                return (v * np.log(v) - v) / slope  # d/du (v ln v - v) / m = -ln v
            piece = antiderivative(1 - (a0 + slope * (upper - u0))) - antiderivative(1 - a0)
        total += np.where(s > u0, piece, 0.0)
    return total / d0_mm


def closed_form_opacity(s_front, s_back, length_mm, d0_mm) -> np.ndarray:
    """Engel's ``alpha`` of a segment whose value runs linearly from ``s_front`` to ``s_back``."""
    ds = s_back - s_front
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(
            np.abs(ds) > 1e-9,
            length_mm / ds * (extinction_integral(s_back, d0_mm) - extinction_integral(s_front, d0_mm)),
            -np.log1p(-np.interp(s_front, *zip(*OPACITY))) / d0_mm * length_mm,
        )
    return 1.0 - np.exp(-depth)


def errors(folder: Path, step: float, preintegrated: bool, table_size: int, caster=None) -> dict[str, float]:
    """RMSE (8-bit, largest channel) of one sampling against the closed form; for
    pre-integration also ``whole_segments_only``: the closed form over the whole segments
    against the whole chord. ``caster``: a ``GpuRayCaster`` marches instead of the reference."""
    scene = ramp_scene(folder, step, preintegrated, table_size)
    prepared = prepare_volume(scene)
    inputs = march_inputs(scene, prepared)
    if caster is None:
        rgba, _ = render_reference_pixels(inputs, scene.camera, "left", None)
    else:
        rgba = caster.render(inputs, scene.camera, "left")[0].reshape(-1, 4).astype(np.float64)
    origin, directions = scene.camera.pixel_rays("left")
    directions = directions.reshape(-1, 3)
    o_t, d_t, t_box, t_enter, t_stop, _, _ = ray_intervals(inputs, origin, directions)
    hit = np.isfinite(t_box) & (t_stop > t_enter)
    nx = SHAPE[2]

    def value(t):
        return (o_t[0] + t * d_t[:, 0]) * nx / (nx - 1) - 0.5 / (nx - 1)  # the ramp, unclamped

    d0 = scene.opacity_unit_distance * inputs.step_mm / scene.step  # reference step, mm
    exact = closed_form_opacity(value(t_enter), value(t_stop), t_stop - t_enter, d0)

    def rmse(alpha):
        return float(np.sqrt(np.mean((255.0 * (alpha - rgba[:, 3]) * COLOUR.max())[hit] ** 2)))

    out = {"total": rmse(exact)}
    if preintegrated:
        jitter = pixel_jitter(scene.camera.width_px, scene.camera.height_px, inputs.jitter_seed).ravel()
        dt = inputs.step_mm
        k = np.maximum(np.ceil((t_enter - t_box) / dt - jitter), 0.0)
        first = t_box + (k + jitter) * dt
        segments = np.maximum(np.floor((t_stop + END_TOLERANCE * dt - first) / dt), 0.0)
        last = first + segments * dt
        covered = closed_form_opacity(value(first), value(last), last - first, d0)
        out["whole_segments_only"] = float(np.sqrt(np.mean((255.0 * COLOUR.max() * (covered - exact))[hit] ** 2)))
    # colour check: the associated colour is COLOUR * alpha for a one-colour function
    assert np.allclose(rgba[:, :3], rgba[:, 3:4] * COLOUR, atol=1e-9 if caster is None else 1e-5)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        print("step  post 4096  pre 256  pre 1024  whole segments only")
        for step in STEPS:
            post = errors(Path(folder), step, False, 4096)
            pre = errors(Path(folder), step, True, 256)
            fine = errors(Path(folder), step, True, 1024)
            print(
                f"{step:4g}  {post['total']:9.3f}  {pre['total']:7.3f}  {fine['total']:8.3f}  "
                f"{pre['whole_segments_only']:8.3f}"
            )

if __name__ == "__main__":
    main()
