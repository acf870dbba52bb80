"""Thaumatrope stages against closed forms and constructed images (paper Sec. 3)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import build, save_volume
from hypothesis import given, settings
from hypothesis import strategies as st

from renderer.thaumatrope import (
    displayed_luminance,
    feature_mask,
    feature_row_pattern,
    gaussian_blur,
    gradient_magnitude,
    interleave,
    linear_to_srgb,
    log_average,
    log_sum,
    luminance,
    opacity_scale,
    paint_probes,
    reinhard_extended,
    scale_channels,
    select_feature,
    srgb_to_linear,
    static_combination,
    time_averaged,
    tone_map,
)
from thaumatrope.errors import InputError

# --- Eq. 2 -------------------------------------------------------------------------------

@settings(max_examples=200)
@given(
    penetration=st.floats(0.005, 1.0),
    width=st.floats(10, 1000),
    step=st.floats(0.1, 5),
    epsilon=st.floats(1e-9, 0.5),
    alpha=st.floats(1e-4, 0.5),
)
def test_eq2_closed_form(penetration, width, step, epsilon, alpha):
    n = int(np.floor(penetration * width / step))
    if n < 1:
        with pytest.raises(InputError, match="n = 0"):
            opacity_scale(np.array([alpha]), penetration, width, step, epsilon)
        return
    result = opacity_scale(np.array([alpha, alpha, 0.0]), penetration, width, step, epsilon, allow_below_one=True)
    assert result.samples == n
    assert result.mean_opacity == pytest.approx(alpha)  # zero-opacity voxels are not averaged
    # The scaled opacity attenuates to epsilon after n samples.
    assert (1 - result.beta * alpha) ** n == pytest.approx(epsilon, rel=1e-6)


def test_eq2_averages_over_all_voxels_when_asked():
    visible = opacity_scale(np.array([0.1, 0.0, 0.0, 0.0]), 0.02, 256, 1.0)
    everything = opacity_scale(np.array([0.1, 0.0, 0.0, 0.0]), 0.02, 256, 1.0, average_over="all")
    assert everything.beta == pytest.approx(4 * visible.beta)


@pytest.mark.parametrize("opacity, message", [(np.zeros(5), "alpha_bar = 0"), (np.zeros(0), "alpha_bar = 0")])
def test_eq2_transparent_classification_is_refused(opacity, message):
    with pytest.raises(InputError, match=message):
        opacity_scale(opacity, 0.02, 256, 1.0)


def test_eq2_beta_below_one_says_so():
    result = opacity_scale(np.full(4, 0.99), 0.5, 256, 1.0)
    assert result.unclamped_beta < 1 and result.beta == 1.0
    assert "already more opaque" in result.notes[0]


def test_eq2_physical_meaning_in_a_rendered_homogeneous_volume(caster, tmp_path):
    """Classified with the scaled transfer function, light through eta * w of material falls to epsilon."""
    from renderer.stimulus import cue_opacity_scale

    width, depth = 250, 5  # eta = 2% of 250 voxels = 5 voxels: the slab's depth
    data = np.full((depth, 9, width), 0.5, np.float32)
    document = {
        "volume": {"path": str(save_volume(tmp_path / "slab.npz", data))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0, 1, 1, 1, 0.01], [1, 1, 1, 1, 0.01]]},
        "render": {"width": 301, "height": 3, "early_termination": 1.0, "step": 0.25},
        "stereo": {"interocular_mm": 0.0, "viewing_distance_mm": 1e5},
        "thaumatrope": {"penetration": 0.02, "epsilon": 1e-3},
    }
    scene, prepared, _ = build(document)
    scale = cue_opacity_scale(scene, prepared)
    assert scale.samples == 5
    from renderer.render import march_inputs

    cue = march_inputs(scene, prepared, scene.transfer.scaled_opacity(scale.beta))
    image = caster.render(cue, scene.camera, "left")[0]
    transmittance = 1 - image[1, 150, 3]
    assert transmittance == pytest.approx(1e-3, rel=0.02)


# --- Feature masking ---------------------------------------------------------------------

def gaussian_weights(sigma: float = 1.5, radius: int = 3) -> np.ndarray:
    x = np.arange(-radius, radius + 1)
    w = np.exp(-(x**2) / (2 * sigma**2))
    return w / w.sum()


def test_mask_of_a_vertical_edge_matches_an_explicit_convolution():
    cue = np.zeros((20, 30, 3))
    cue[:, 15:] = 0.04  # a small step, so the enhanced mask stays below 1 and can be compared
    grad = np.zeros(30)
    grad[14] = grad[15] = 0.02  # central differences of the step (Rec. 709 weights sum to 1)
    np.testing.assert_allclose(gradient_magnitude(cue)[10], grad, atol=1e-12)
    padded = np.pad(grad, 3, mode="edge")
    expected = 10 * np.convolve(padded, gaussian_weights(), mode="valid")
    mask = feature_mask(cue)
    np.testing.assert_allclose(mask[10], np.clip(expected, 0, 1), atol=1e-12)
    assert mask[10].max() < 1 and mask[10, 0] == 0 and mask[10, 29] == 0


@pytest.mark.parametrize("shape", [(40, 57), (5, 3), (1, 9), (2, 2)])
def test_gaussian_blur_equals_scipy_with_edges_extended(shape):
    """Against scipy.ndimage (an independent implementation), in float64, also on images
    smaller than the kernel."""
    from scipy.ndimage import gaussian_filter

    image = np.random.default_rng(3).random(shape)
    expected = gaussian_filter(image, 1.5, mode="nearest", truncate=3 / 1.5)
    np.testing.assert_allclose(gaussian_blur(image, 1.5, 3), expected, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(gaussian_blur(image, 0.0, 3), image)


def test_scale_channels_is_a_broadcast_product():
    rgb, factor = np.random.default_rng(4).random((6, 5, 3)), np.random.default_rng(5).random((6, 5))
    np.testing.assert_array_equal(scale_channels(rgb, factor), rgb * factor[..., None])
    for broadcast in (factor[:1], factor[:, :1], factor[0, 0]):  # any factor NumPy broadcasts
        np.testing.assert_array_equal(scale_channels(rgb, broadcast), rgb * np.asarray(broadcast)[..., None])


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.longdouble, np.uint8])
def test_gaussian_blur_keeps_every_float_type(dtype):
    """float32 and float64 are filtered as they are; other types in float64, returned in the
    image's float type (integers as float64), equal to the float64 blur to that type's precision."""
    image = (np.random.default_rng(8).random((9, 11)) * (200 if dtype == np.uint8 else 1)).astype(dtype)
    blurred = gaussian_blur(image, 1.5, 3)
    assert blurred.dtype == (np.float64 if dtype == np.uint8 else dtype)
    expected = gaussian_blur(image.astype(np.float64), 1.5, 3)
    np.testing.assert_allclose(blurred.astype(np.float64), expected, rtol=2e-3 if dtype == np.float16 else 1e-6)


def test_scale_channels_writes_into_strided_views_of_any_layout(monkeypatch):
    """Every third row of a crop, into every third row of a frame (OpenCV's path, which must
    write in place: no copy), and the colour of an RGBA image (NumPy's): the product lands
    where it was asked for, nowhere else."""
    monkeypatch.setattr(np, "copyto", lambda *args, **kwargs: pytest.fail("OpenCV did not write in place"))
    image = np.random.default_rng(6).random((20, 30, 4)).astype(np.float32)
    factor = np.random.default_rng(7).random((20, 30)).astype(np.float32)
    for rgb in (np.ascontiguousarray(image[..., :3]), image[..., :3]):
        frame = np.zeros((24, 40, 3), np.float32)
        crop, rows = (slice(2, 22), slice(5, 35)), slice(1, None, 3)
        out = frame[crop][rows]
        assert scale_channels(rgb[rows], factor[rows], out=out) is out
        expected = np.zeros_like(frame)
        expected[crop][rows] = rgb[rows] * factor[rows][..., None]
        np.testing.assert_array_equal(frame, expected)


def test_mask_is_clamped_and_needs_an_odd_kernel():
    cue = np.zeros((9, 9, 3))
    cue[:, 4:] = 1.0
    assert feature_mask(cue).max() == 1.0
    with pytest.raises(InputError, match="odd"):
        feature_mask(cue, kernel_size=6)


def test_select_feature_dims_to_the_content_and_never_brightens():
    cue = np.full((4, 4, 3), 0.8)
    mask = np.zeros((4, 4))
    mask[:, :2] = 1.0
    content = np.full((4, 4, 3), 0.2)
    feature, factor = select_feature(cue, mask, content)
    assert factor == pytest.approx(0.25)
    np.testing.assert_allclose(feature[:, :2], 0.2)
    np.testing.assert_array_equal(feature[:, 2:], 0.0)
    brighter = select_feature(cue, mask, np.full((4, 4, 3), 1.0))
    assert brighter[1] == 1.0


def test_select_feature_pools_stacked_images_into_one_factor():
    """Two images stacked (both eyes) are dimmed by the factor of their pooled sums, which
    lies between the factors each would get alone."""
    cue = np.full((2, 4, 4, 3), 0.8)
    mask = np.zeros((2, 4, 4))
    mask[0, :, :2] = 1.0
    mask[1, :, :1] = 1.0
    content = np.stack([np.full((4, 4, 3), 0.2), np.full((4, 4, 3), 0.4)])
    feature, factor = select_feature(cue, mask, content)
    alone = [select_feature(cue[i], mask[i], content[i])[1] for i in range(2)]
    assert alone == pytest.approx([0.25, 0.5])
    assert factor == pytest.approx((8 * 0.2 + 4 * 0.4) / (12 * 0.8))
    np.testing.assert_allclose(feature[mask > 0], 0.8 * factor)


def test_constant_and_tiny_images_give_an_empty_mask():
    for image in (np.full((10, 10, 3), 0.7), np.zeros((1, 1, 3)), np.zeros((1, 7, 3))):
        mask = feature_mask(image)
        assert mask.shape == image.shape[:2] and not mask.any()
        feature, factor = select_feature(image, mask, image)
        assert not feature.any() and factor == 1.0


# --- Luminance mapping -------------------------------------------------------------------

def test_eq4_reading_of_notes():
    x = np.array([0.0, 0.5, 1.0, 4.0])
    expected = 1.5 * x * (1 + x / 4.0) / (1 + x)
    np.testing.assert_allclose(reinhard_extended(x), expected)
    assert reinhard_extended(np.array([0.0]))[0] == 0.0


@settings(max_examples=100)
@given(st.lists(st.floats(0, 50), min_size=2, max_size=50), st.floats(0.01, 1.0), st.floats(0.01, 2.0))
def test_tone_map_maps_zero_to_zero_is_monotonic_and_bounded(values, key, log_avg):
    grey = np.sort(np.array(values))[:, None, None] * np.ones((1, 1, 3))
    mapped = tone_map(grey, log_avg, key)
    assert np.all((mapped >= 0) & (mapped <= 1))
    assert np.all(np.diff(mapped[:, 0, 0]) >= -1e-12)
    assert tone_map(np.zeros((1, 1, 3)), log_avg, key).max() == 0.0


def test_tone_map_keeps_hue_where_it_does_not_clamp():
    colour = np.array([[[0.2, 0.1, 0.05]]])
    mapped = tone_map(colour, 0.5, 0.25)
    np.testing.assert_allclose(mapped[0, 0] / mapped[0, 0, 0], colour[0, 0] / colour[0, 0, 0])


def test_log_average_of_black_and_constant_images():
    assert log_average(np.zeros((5, 5, 3)), delta=1e-4) == pytest.approx(1e-4)  # log of zero avoided
    assert log_average(np.full((5, 5, 3), 0.3), delta=1e-4) == pytest.approx(0.3 + 1e-4)
    region = np.zeros((5, 5), bool)
    region[0, 0] = True
    image = np.zeros((5, 5, 3))
    image[0, 0] = 0.5
    assert log_average(image, region, delta=0.0) == pytest.approx(0.5)


def test_log_sums_of_two_eyes_give_the_pair_s_log_average():
    """The stimulus key adds each eye's (sum, count): equal to a float64 mean over both at once."""
    rng = np.random.default_rng(5)
    eyes = [rng.random((7, 9, 3), dtype=np.float32) for _ in range(2)]
    regions = [rng.random((7, 9)) > 0.4 for _ in range(2)]
    (left_sum, left_count), (right_sum, right_count) = (log_sum(e, r, 1e-3) for e, r in zip(eyes, regions))
    lum = np.concatenate([(e.astype(np.float64) @ [0.2126, 0.7152, 0.0722])[r] for e, r in zip(eyes, regions)])
    assert left_count + right_count == lum.size
    assert np.exp((left_sum + right_sum) / lum.size) == pytest.approx(np.exp(np.mean(np.log(1e-3 + lum))), rel=1e-6)


# --- Fusion --------------------------------------------------------------------------------

@pytest.mark.parametrize("height", [1, 2, 3, 7, 10, 768])
def test_frames_show_every_row_of_content_and_feature_exactly_once(height):
    content = np.arange(height, dtype=float)[:, None, None] * np.ones((1, 2, 3))
    feature = -1 - content
    first, second = interleave(content, feature)
    for row in range(height):
        shown = {first[row, 0, 0], second[row, 0, 0]}
        assert shown == {content[row, 0, 0], feature[row, 0, 0]}
    from_feature = feature_row_pattern(height)
    assert np.count_nonzero(from_feature) == height // 3
    np.testing.assert_array_equal(first[from_feature], feature[from_feature])
    np.testing.assert_array_equal(first[~from_feature], content[~from_feature])


def test_left_and_right_use_the_same_rows():
    rng = np.random.default_rng(0)
    left = [rng.random((31, 5, 3)) for _ in range(2)]
    right = [rng.random((31, 5, 3)) for _ in range(2)]
    left_first, _ = interleave(*left)
    right_first, _ = interleave(*right)
    left_rows = np.all(left_first == left[1], axis=(1, 2))
    right_rows = np.all(right_first == right[1], axis=(1, 2))
    np.testing.assert_array_equal(left_rows, right_rows)


def test_static_combination_adds_and_clamps():
    out = static_combination(np.full((2, 2, 3), 0.7), np.full((2, 2, 3), 0.6))
    np.testing.assert_array_equal(out, 1.0)
    np.testing.assert_allclose(static_combination(np.full((1, 1, 3), 0.2), np.full((1, 1, 3), 0.3)), 0.5)


def test_paint_probes_and_displayed_luminance():
    ids = np.array([[0, 1], [2, 0]])
    painted = paint_probes(np.full((2, 2, 3), 0.5), ids)
    np.testing.assert_array_equal(painted[0, 1], [1, 0, 0])
    np.testing.assert_array_equal(painted[1, 0], [0, 1, 0])
    assert displayed_luminance([np.ones((2, 2, 3)), np.zeros((2, 2, 3))]) == pytest.approx(0.5)
    assert luminance(np.ones(3)) == pytest.approx(1.0)


def test_displayed_luminance_of_regions_is_the_whole_frames_mean():
    """Frames black outside a box each: decoding only the boxes gives the mean over the whole
    frames, as sRGB decoding and Rec. 709 weights in float64 give it."""
    rng = np.random.default_rng(11)
    frames, regions = [], []
    for rows, columns in ((slice(2, 9), slice(1, 5)), (slice(0, 0), slice(0, 0)), (slice(4, 12), slice(3, 16))):
        frame = np.zeros((12, 16, 3), np.float32)
        frame[rows, columns] = rng.random(frame[rows, columns].shape)
        frames.append(frame)
        regions.append((rows, columns))
    linear = [np.where(f <= 0.04045, f / 12.92, ((f.astype(np.float64) + 0.055) / 1.055) ** 2.4) for f in frames]
    expected = np.mean([(f @ [0.2126, 0.7152, 0.0722]).mean() for f in linear])
    assert displayed_luminance(frames, regions) == pytest.approx(expected, rel=1e-6)
    assert displayed_luminance(frames) == pytest.approx(expected, rel=1e-6)


def test_paint_probes_into_out_matches_the_copy_and_leaves_the_input():
    rng = np.random.default_rng(6)
    image = rng.random((5, 7, 3))
    ids = rng.integers(0, 3, (5, 7)).astype(np.int8)
    expected = image.copy()
    expected[ids == 1], expected[ids == 2] = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)
    np.testing.assert_array_equal(paint_probes(image, ids), expected)
    strided = np.zeros((5, 7, 6))[..., ::2]  # a non-contiguous target
    np.testing.assert_array_equal(paint_probes(image, ids, out=strided), expected)
    np.testing.assert_array_equal(strided, expected)
    original = image.copy()
    assert paint_probes(image, ids, out=image) is image
    np.testing.assert_array_equal(image, expected)
    assert not np.array_equal(original, image)


def test_value_histogram_matches_the_window_voxel_by_voxel():
    """Eq. 2's alpha_bar from counted levels equals the plain mean over windowed voxels."""
    from renderer.volume import value_histogram, window_values

    rng = np.random.default_rng(3)
    for data in (rng.integers(0, 4096, (6, 7, 8)).astype(np.uint16), rng.random((6, 7, 8)).astype(np.float32)):
        levels, counts = value_histogram(
            data, 100.0 if data.dtype == np.uint16 else 0.1, 3000.0 if data.dtype == np.uint16 else 0.8
        )
        windowed = window_values(
            data, "fixed", 100.0 if data.dtype == np.uint16 else 0.1, 3000.0 if data.dtype == np.uint16 else 0.8
        )
        opacity = lambda v: np.clip(v - 0.3, 0, None)
        expected = opacity(windowed.ravel().astype(np.float64))
        expected = expected[expected > 0].mean()
        got = opacity_scale(opacity(levels.astype(np.float64)), 0.02, 256, 1.0, counts=counts).mean_opacity
        assert got == pytest.approx(expected, rel=1e-12)
        assert counts.sum() == data.size


def test_time_averaged_frames_fuse_in_linear_light():
    """A row alternating white and black fuses to half the light: 0.5 linear, 0.7354 as a
    display value (IEC 61966-2-1: 1.055 * 0.5 ** (1 / 2.4) - 0.055), not the 0.5 of averaging
    display values; a constant image is its own average."""
    white, black = np.ones((1, 2, 3)), np.zeros((1, 2, 3))
    np.testing.assert_allclose(time_averaged([white, black]), 1.055 * 0.5 ** (1 / 2.4) - 0.055, atol=1e-12)
    grey = np.full((2, 2, 3), 0.3)
    np.testing.assert_allclose(time_averaged([grey, grey]), 0.3, atol=1e-12)
    values = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(values)), values, atol=1e-12)


def test_interleaving_images_of_different_sizes_is_a_programming_error_not_bad_input():
    """The content and the feature are rendered at one size: a mismatch is a broken contract (ValueError)."""
    with pytest.raises(ValueError, match="differ in size") as caught:
        interleave(np.zeros((6, 4, 3)), np.zeros((6, 5, 3)))
    assert not isinstance(caught.value, InputError)
