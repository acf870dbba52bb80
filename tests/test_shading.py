"""Gradient-free shading: the light volume against its closed form, and its effect on images."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import build

from renderer.shading import light_occlusion


@pytest.mark.parametrize(
    "direction, axis, reverse",
    [((0, 0, 1), 0, False), ((0, 0, -1), 0, True), ((1, 0, 0), 2, False), ((0, -1, 0.2), 1, True)],
)
@pytest.mark.parametrize("sigma", [0.0, 1.5])
def test_homogeneous_medium_closed_form(direction, axis, reverse, sigma):
    """In a homogeneous medium O_k = 1 - (1 - a)^k along the light, blur or not."""
    alpha = 0.1
    occlusion = light_occlusion(np.full((6, 7, 8), alpha), np.array(direction, float), sigma)
    profile = np.moveaxis(occlusion, axis, 0)[:, 3, 3]
    if reverse:
        profile = profile[::-1]
    np.testing.assert_allclose(profile, 1 - (1 - alpha) ** np.arange(len(profile)), atol=1e-6)


def test_shadow_falls_behind_an_occluder_and_bleeds_smoothly():
    opacity = np.zeros((10, 21, 21))
    opacity[2, 8:13, 8:13] = 0.9  # a small opaque plate, light travelling along +z
    occlusion = light_occlusion(opacity, np.array([0.0, 0.0, 1.0]), 1.0)
    assert occlusion[:3].max() == 0.0  # nothing in front of or at the plate is shadowed
    behind = occlusion[6]
    assert behind[10, 10] > 0.5 and behind[0, 0] < 1e-3
    profile = behind[10, 10:]
    assert np.all(np.diff(profile) <= 1e-12)  # falls off monotonically away from the axis


def test_shading_darkens_the_far_side_only(caster):
    document = {
        "volume": {"phantom": "shells", "resolution": 40},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0, 1, 1, 1, 0], [0.3, 1, 1, 1, 0], [1, 1, 1, 1, 0.4]]},
        "render": {"width": 40, "height": 30},
    }
    plain_scene, _, plain = build(document)
    shaded_scene, _, shaded = build({**document, "shading": {"enabled": True, "ambient": 0.3, "diffuse": 0.7}})
    a = caster.render(plain, plain_scene.camera, "left")[0]
    b = caster.render(shaded, shaded_scene.camera, "left")[0]
    assert np.all(b[..., :3] <= a[..., :3] + 1e-6)
    np.testing.assert_allclose(b[..., 3], a[..., 3], atol=1e-6)  # shading changes colour, not opacity
    assert (a[..., :3] - b[..., :3]).max() > 0.05


@pytest.mark.parametrize("factor", [2, 3])
def test_block_sums_equal_a_float64_reshape_sum(factor):
    from renderer.render import block_sums

    values = np.random.default_rng(factor).random((2 * factor, 3 * factor, 4 * factor)).astype(np.float32)
    expected = values.astype(np.float64).reshape(2, factor, 3, factor, 4, factor).sum(axis=(1, 3, 5))
    np.testing.assert_allclose(block_sums(values, factor), expected, rtol=1e-6)


@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.float32])
def test_voxel_opacity_reads_the_table_as_the_gpu_does(dtype):
    """Per-voxel opacity for the light volume: the table's nearest entry at each windowed value."""
    from renderer.render import PreparedVolume, voxel_opacity
    from renderer.volume import Volume, apply_window

    data = (np.random.default_rng(2).random((5, 6, 7)) * 200 + 20).astype(dtype)
    window = (10.0, 230.0)
    values = apply_window(data, *window).astype(np.float32)
    prepared = PreparedVolume(Volume(data, np.eye(4), "test"), values, None, None, window, 0.0)
    table = np.random.default_rng(3).random(4096)
    expected = table[np.clip(np.floor(values.astype(np.float64) * 4096), 0, 4095).astype(int)]
    np.testing.assert_allclose(voxel_opacity(prepared, table), expected, rtol=1e-6)


@pytest.mark.parametrize("light, step", [((0.0, 0.0, -1.0), 1.0), ((0.4, -0.4, -1.0), 1.0), ((1.0, 0.2, 0.0), 6.0)])
def test_receiver_offset_points_at_the_light(light, step):
    """The offset is ``light_bias_slices`` light slices long, towards where the light comes from."""
    from renderer.render import LIGHT_DOWNSAMPLE, light_bias_slices

    document = {
        "volume": {"phantom": "shells", "resolution": [40, 30, 20]},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "render": {"width": 16, "height": 12, "step": step},
        "shading": {"enabled": True, "light_direction": list(light)},
    }
    _, _, inputs = build(document)
    offset_world = inputs.texture_to_world[:3, :3] @ inputs.light_offset
    travel = np.array(light) / np.linalg.norm(light)
    length = float(np.linalg.norm(offset_world))
    np.testing.assert_allclose(offset_world / length, -travel, atol=1e-9)
    # a slice of the light grid along the axis nearest the light, measured along the light
    block_world = inputs.texture_to_world[:3, :3] @ np.diag(LIGHT_DOWNSAMPLE / np.array([40, 30, 20]))
    slices_per_mm = np.abs(np.linalg.solve(block_world, travel)).max()  # along the sweep axis, per mm of light path
    slice_mm = 1.0 / slices_per_mm
    np.testing.assert_allclose(length, light_bias_slices(inputs.step_mm, slice_mm) * slice_mm, rtol=1e-9)


def test_dense_cue_has_no_contour_bands(caster, tmp_path):
    """The shaded cue of a smooth dense tilted ellipsoid against a converged float64 light.

    Without the receiver bias the cue shows contour bands (several luminance extrema per 100
    pixels of line); with it, as few as the converged light, and it agrees with it.
    """
    from benchmarks.shading_bands import (
        BAND_LIMIT,
        band_density,
        cue_interior,
        cue_renderings,
        ellipsoid_scene,
        mean_difference,
        tilted_ellipsoid,
    )

    path = tmp_path / "ellipsoid.npz"
    np.savez(path, data=tilted_ellipsoid(), spacing=np.ones(3))
    images = cue_renderings(ellipsoid_scene(path), lambda inputs, camera, eye: caster.render(inputs, camera, eye)[0])
    interior = cue_interior(images["converged"])
    assert interior.sum() > 3000  # the object fills a good part of the image
    density = {name: band_density(image, interior) for name, image in images.items()}
    assert density["converged"] < BAND_LIMIT
    assert density["unbiased"] > 3 * BAND_LIMIT  # the metric sees the bands
    assert density["biased"] < BAND_LIMIT
    assert mean_difference(images["biased"], images["converged"], interior) < 0.02
    assert mean_difference(images["unbiased"], images["converged"], interior) > 0.1
