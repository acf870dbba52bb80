"""Float64 NumPy reference of the ray march, for small images.

An independent implementation of what ``raycast.frag.glsl`` computes from the same
:class:`~renderer.march.MarchInputs`: the same rays (from ``StereoCamera.pixel_rays``), the same
sample grid, trilinear sampling with clamp-to-edge (``scipy.ndimage.map_coordinates``), the same
classification tables read the same way (nearest entry; bilinear when pre-integrated),
front-to-back compositing (Eq. 1), cuts, probes and early termination. It does no empty-space
skipping, so comparing the two also checks that skipping never drops a visible sample.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

from renderer.camera import StereoCamera
from renderer.jitter import pixel_jitter
from renderer.march import END_TOLERANCE, PROBE_COLOURS, MarchInputs, check_inputs
from renderer.transfer import nearest_entry

#: The least transmittance of a whole pre-integrated segment when a part of it is taken
#: (``raycast_classify_preintegrated.glsl``: classify_part).
PART_TRANSMITTANCE = 1e-6


def trilinear(volume: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Sample a (nz, ny, nx) volume at texture coordinates ``p`` (k, 3), clamp to edge."""
    nz, ny, nx = volume.shape
    index = p * np.array([nx, ny, nz]) - 0.5
    coords = np.stack([index[:, 2], index[:, 1], index[:, 0]])
    return map_coordinates(volume, coords, order=1, mode="nearest", output=np.float64)


def _nearest_1d(table: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The entry of an (N, 4) table nearest to texture coordinate ``s``, clamp to edge."""
    return table[nearest_entry(s, table.shape[0])]


def _interp_2d(table: np.ndarray, front: np.ndarray, back: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of an (N, N, 4) table at ``(front, back)``, clamp to edge."""
    n = table.shape[0]
    fx = np.clip(front * n - 0.5, 0, n - 1)
    by = np.clip(back * n - 0.5, 0, n - 1)
    f0, b0 = np.floor(fx).astype(int), np.floor(by).astype(int)
    f1, b1 = np.minimum(f0 + 1, n - 1), np.minimum(b0 + 1, n - 1)
    wf, wb = (fx - f0)[:, None], (by - b0)[:, None]
    return (
        table[b0, f0] * (1 - wf) * (1 - wb)
        + table[b0, f1] * wf * (1 - wb)
        + table[b1, f0] * (1 - wf) * wb
        + table[b1, f1] * wf * wb
    )


def ray_intervals(inputs: MarchInputs, origin: np.ndarray, directions: np.ndarray):
    """Per ray: box entry ``t_box``, first and last admissible ``t``, probe hit and index."""
    w2t = inputs.world_to_texture
    o_t = w2t[:3, :3] @ origin + w2t[:3, 3]
    d_t = directions @ w2t[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d_t
        t0 = (0.0 - o_t) * inv
        t1 = (1.0 - o_t) * inv
    t_near = np.nanmax(np.minimum(t0, t1), axis=1)
    t_far = np.nanmin(np.maximum(t0, t1), axis=1)
    t_box = np.maximum(t_near, 0.0)
    t_enter = t_box.copy()
    t_exit = t_far.copy()
    for normal_w in inputs.cut_planes:
        normal, w = normal_w[:3], normal_w[3]
        start = normal @ origin + w
        denom = directions @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t_cross = -start / denom
        t_exit = np.where(denom > 0, np.minimum(t_exit, t_cross), t_exit)
        t_enter = np.where(denom < 0, np.maximum(t_enter, t_cross), t_enter)
        t_exit = np.where((denom == 0) & (start > 0), -np.inf, t_exit)
    t_probe = np.full(len(directions), np.inf)
    probe_index = np.full(len(directions), -1)
    for index, sphere in enumerate(inputs.probes):
        oc = origin - sphere[:3]
        b = directions @ oc
        disc = b * b - (oc @ oc - sphere[3] ** 2)
        root = np.sqrt(np.maximum(disc, 0.0))
        t_hit = np.where(-b - root >= 0, -b - root, -b + root)
        hit = (disc >= 0) & (t_hit >= 0) & (t_hit < t_probe)
        t_probe = np.where(hit, t_hit, t_probe)
        probe_index = np.where(hit, index, probe_index)
    return o_t, d_t, t_box, t_enter, np.minimum(t_exit, t_probe), t_probe, probe_index


def render_reference(
    inputs: MarchInputs, camera: StereoCamera, eye: str, counts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """RGBA (H, W, 4) associated colour and opacity, and probe mask (H, W, 2): probe id, visibility.

    ``counts`` (H, W), if given, receives per pixel the samples composited with non-zero
    opacity before the ray terminated: the samples that matter to the image (benchmarks).
    """
    shape = (camera.height_px, camera.width_px)
    visible = np.zeros(shape[0] * shape[1], dtype=np.int64)
    rgba, probe = render_reference_pixels(inputs, camera, eye, None, visible)
    if counts is not None:
        counts[...] = visible.reshape(shape)
    return rgba.reshape(shape + (4,)), probe.reshape(shape + (2,))


def render_reference_pixels(
    inputs: MarchInputs, camera: StereoCamera, eye: str, pixels: np.ndarray | None, counts: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_reference` for the rays of some pixels only: RGBA (k, 4) and probe mask (k, 2).

    ``pixels``: flat indices ``row * width + column`` (None: every pixel, in that order), so a
    sample of rays costs what its size does, not what the image's does.
    """
    check_inputs(inputs)
    origin, directions = camera.pixel_rays(eye)
    directions = directions.reshape(-1, 3)
    if inputs.jitter_seed is None:
        jitter = np.full(len(directions), inputs.grid_offset)
    else:
        jitter = pixel_jitter(camera.width_px, camera.height_px, inputs.jitter_seed).ravel()
    if pixels is not None:
        directions, jitter = directions[pixels], jitter[pixels]
    o_t, d_t, t_box, t_enter, t_end, _, probe_index = ray_intervals(inputs, origin, directions)
    n_rays = len(directions)
    dt = inputs.step_mm
    t_stop = t_end + END_TOLERANCE * dt
    k = np.maximum(np.ceil((t_enter - t_box) / dt - jitter), 0.0)
    k_first = k.copy()
    first = t_box + (k + jitter) * dt
    colour = np.zeros((n_rays, 3))
    alpha = np.zeros(n_rays)
    visible = np.zeros(n_rays, dtype=np.int64)
    active = np.isfinite(t_box) & (first <= t_stop)

    def composite_part(rays: np.ndarray, t_from: np.ndarray, t_to: np.ndarray) -> None:
        """Pre-integrated: the part of a segment from ``t_from`` to ``t_to`` (the ray's ends),
        its table entry's opacity corrected to that length (the whole segment's transmittance
        taken as at least ``PART_TRANSMITTANCE``, as the shader does) and its colour in proportion."""
        rays = rays[(t_to[rays] > t_from[rays]) & (alpha[rays] < inputs.termination_opacity)]
        if rays.size == 0:
            return
        t_from, t_to = t_from[rays], t_to[rays]
        p_to = o_t + t_to[:, None] * d_t[rays]
        sample = _interp_2d(inputs.classification, trilinear(inputs.values, o_t + t_from[:, None] * d_t[rays]),
                            trilinear(inputs.values, p_to))
        fraction = (t_to - t_from) / dt
        a = 1.0 - np.power(np.maximum(1.0 - sample[:, 3], PART_TRANSMITTANCE), fraction)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(sample[:, 3] > 0, a / sample[:, 3], fraction)
        rgb = sample[:, :3] * scale[:, None]
        if inputs.light_occlusion is not None:
            middle = o_t + (0.5 * (t_from + t_to))[:, None] * d_t[rays]  # the part's light: at its midpoint
            occlusion = trilinear(inputs.light_occlusion, middle + inputs.light_offset)
            rgb = rgb * (inputs.ambient + inputs.diffuse * (1.0 - occlusion))[:, None]
        transmittance = 1.0 - alpha[rays]
        colour[rays] += transmittance[:, None] * rgb
        alpha[rays] += transmittance * a

    if inputs.preintegrated:  # the piece before the first sample
        entering = np.flatnonzero(np.isfinite(t_box) & (t_end > t_enter))
        composite_part(entering, t_enter, np.minimum(first, t_end))
        active &= alpha < inputs.termination_opacity  # the march tests before its first segment too
    front = None
    if inputs.preintegrated and np.any(active):
        front = np.zeros(n_rays)
        idx = np.flatnonzero(active)
        front[idx] = trilinear(inputs.values, o_t + (t_box[idx] + (k[idx] + jitter[idx]) * dt)[:, None] * d_t[idx])
    for _ in range(inputs.max_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        t = t_box[idx] + (k[idx] + jitter[idx]) * dt
        if inputs.preintegrated:
            t_back = t + dt
            inside = t_back <= t_stop[idx]
            active[idx[~inside]] = False
            idx, t = idx[inside], t_back[inside]
            p = o_t + t[:, None] * d_t[idx]
            lit_at = o_t + (t - 0.5 * dt)[:, None] * d_t[idx]  # the segment's light: at its midpoint
            back = trilinear(inputs.values, p)
            sample = _interp_2d(inputs.classification, front[idx], back)
            front[idx] = back
            rgb, a = sample[:, :3], sample[:, 3]
        else:
            p = lit_at = o_t + t[:, None] * d_t[idx]
            sample = _nearest_1d(inputs.classification, trilinear(inputs.values, p))
            a = sample[:, 3]
            rgb = sample[:, :3] * a[:, None]
        if inputs.light_occlusion is not None:
            occlusion = trilinear(inputs.light_occlusion, lit_at + inputs.light_offset)
            light = inputs.ambient + inputs.diffuse * (1.0 - occlusion)
            rgb = rgb * light[:, None]
        transmittance = 1.0 - alpha[idx]
        visible[idx] += a > 0
        colour[idx] += transmittance[:, None] * rgb
        alpha[idx] += transmittance * a
        k[idx] += 1
        still = (alpha[idx] < inputs.termination_opacity) & (t_box[idx] + (k[idx] + jitter[idx]) * dt <= t_stop[idx])
        active[idx[~still]] = False
    if inputs.preintegrated:  # the piece after the last whole segment (the march's own test decides which)
        with np.errstate(invalid="ignore"):
            m = np.floor((t_stop - t_box) / dt - jitter) - 1.0
            m = np.where(t_box + (m + 1.0 + jitter) * dt + dt <= t_stop, m + 1.0, m)
            m = np.where(t_box + (m + jitter) * dt + dt > t_stop, m - 1.0, m)
        leaving = np.flatnonzero(np.isfinite(t_box) & np.isfinite(t_stop))
        composite_part(leaving, np.where(m >= k_first, t_box + (m + jitter) * dt + dt, first), t_end)
    probe = np.zeros((n_rays, 2))
    hit = probe_index >= 0
    visibility = 1.0 - alpha[hit]
    colour[hit] += visibility[:, None] * PROBE_COLOURS[probe_index[hit]]
    alpha[hit] = 1.0
    probe[hit, 0] = probe_index[hit] + 1
    probe[hit, 1] = visibility
    if counts is not None:
        counts[...] = visible
    return np.concatenate([colour, alpha[:, None]], axis=1), probe
