"""The thaumatrope pipeline's stages (paper Sec. 3), each a pure function on arrays.

Images are float arrays ``(H, W, 3)`` of display values in [0, 1] (the renderer's associated
colour over black); masks are ``(H, W)``. Nothing here renders or keeps state:
``renderer.stimulus`` drives the renderer and these stages.

Choices the paper leaves open, with the reading taken here:

- Eq. 2: ``w`` is the volume's largest physical extent; ``Delta d`` is the reference step
  ``d0`` at which the transfer function's opacities are defined (with opacity correction the
  rendering step does not change the picture, so it must not change ``beta`` either);
  ``alpha_bar`` averages the opacity of the voxels the transfer function makes visible
  (non-zero opacity) by default, since air would otherwise decide the cue's opacity.
- Feature masking: the gradient is taken of the cue's luminance (Rec. 709 weights) by central
  differences; "dimmed to match the intensity of the actual content" means the selected
  feature is scaled (never brightened) so that its mask-weighted mean luminance equals the
  content's over the same pixels.
- Luminance mapping: Eq. 3, and Eq. 4 read as :func:`reinhard_extended` states it, on luminance with RGB rescaled
  by the same factor (hue kept), clamped to [0, 1]. The log-average is the content's, taken
  over foreground pixels (background would pull the key down), and the same key scales the
  content and the selected feature, so the two stay consistent (Sec. 3.2.2).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from renderer.march import PROBE_COLOURS
from thaumatrope.errors import InputError

REC709 = np.array([0.2126, 0.7152, 0.0722])


def luminance(image: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of an RGB image (same units and float type as the image)."""
    image = np.asarray(image)
    if not np.issubdtype(image.dtype, np.floating):
        image = image.astype(np.float64)
    return image[..., :3] @ REC709.astype(image.dtype)


@dataclass(frozen=True)
class OpacityScale:
    """Eq. 2's result: the factor ``beta`` and what it came from."""

    beta: float
    samples: int  # n = floor(eta w / d0)
    target_opacity: float  # alpha_hat
    mean_opacity: float  # alpha_bar
    unclamped_beta: float
    notes: list[str] = field(default_factory=list)


def opacity_scale(
    voxel_opacity: np.ndarray,
    penetration: float,
    width: float,
    reference_step: float,
    epsilon: float = 1e-6,
    average_over: str = "visible",
    allow_below_one: bool = False,
    counts: np.ndarray | None = None,
) -> OpacityScale:
    """Eq. 2: ``n = floor(eta w / d0)``, ``alpha_hat = 1 - eps^(1/n)``, ``beta = alpha_hat / alpha_bar``.

    ``voxel_opacity`` is the transfer function's opacity (per reference step) at each voxel,
    or at each distinct value with ``counts`` voxels holding it; ``width`` and
    ``reference_step`` share a unit. ``beta < 1`` (the scene is already more
    opaque than asked) is raised to 1 with a note unless ``allow_below_one``.

    >>> r = opacity_scale(np.full(10, 0.01), penetration=0.02, width=256, reference_step=1.0)
    >>> r.samples, round(r.beta, 2)
    (5, 93.69)
    """
    if not 0 < penetration <= 1:
        raise InputError(f"penetration must lie in (0, 1], got {penetration}")
    if not 0 < epsilon < 1:
        raise InputError(f"epsilon must lie in (0, 1), got {epsilon}")
    samples = int(np.floor(penetration * width / reference_step))
    if samples < 1:
        raise InputError(
            f"penetration {penetration:g} of width {width:g} is shorter than one reference step "
            f"({reference_step:g}): Eq. 2 has n = 0; raise the penetration or lower opacity_unit_distance"
        )
    opacity = np.asarray(voxel_opacity, dtype=np.float64).ravel()
    weights = np.ones(opacity.size) if counts is None else np.asarray(counts, dtype=np.float64).ravel()
    if average_over == "visible":
        opacity, weights = opacity[opacity > 0], weights[opacity > 0]
    elif average_over != "all":
        raise InputError(f"alpha_bar must average over 'visible' or 'all' voxels, got {average_over!r}")
    mean = float(np.average(opacity, weights=weights)) if weights.sum() > 0 else 0.0
    if mean <= 0:
        raise InputError(
            "the transfer function makes every voxel transparent (alpha_bar = 0): there is nothing to scale"
        )
    target = 1.0 - epsilon ** (1.0 / samples)
    raw = target / mean
    notes = []
    beta = raw
    if raw < 1 and not allow_below_one:
        beta = 1.0
        notes.append(
            f"beta = {raw:.3g} < 1: "
            f"the scene is already more opaque than penetration {penetration:g} asks; the cue uses beta = 1"
        )
    return OpacityScale(beta, samples, target, mean, raw, notes)


def gradient_magnitude(image: np.ndarray, image_luminance: np.ndarray | None = None) -> np.ndarray:
    """Central-difference gradient magnitude of the luminance, per pixel (one-sided at edges);
    ``image_luminance``, when given, is ``luminance(image)`` already computed."""
    lum = luminance(image) if image_luminance is None else image_luminance
    if min(lum.shape) < 2:
        return np.zeros_like(lum)
    gy, gx = np.gradient(lum)
    gx *= gx
    gy *= gy
    gx += gy
    return np.sqrt(gx, out=gx)


def feature_mask(
    cue: np.ndarray,
    enhancement: float = 10.0,
    sigma: float = 1.5,
    kernel_size: int = 7,
    cue_luminance: np.ndarray | None = None,
) -> np.ndarray:
    """Fig. 4(c): ``clip(S_en * gauss(|grad|), 0, 1)`` with a ``kernel_size`` Gaussian of ``sigma``
    (``cue_luminance``: ``luminance(cue)``, when the caller has it).

    >>> cue = np.zeros((9, 9, 3)); cue[:, 5:] = 1.0
    >>> mask = feature_mask(cue)
    >>> bool(mask[4, 4] == 1.0), bool(mask[4, 0] == 0.0)
    (True, True)
    """
    if kernel_size < 1 or kernel_size % 2 == 0:
        raise InputError(f"the Gaussian kernel size must be odd and positive, got {kernel_size}")
    smoothed = gaussian_blur(gradient_magnitude(cue, cue_luminance), sigma, kernel_size // 2)
    smoothed *= enhancement
    return np.clip(smoothed, 0.0, 1.0, out=smoothed)


def gaussian_blur(image: np.ndarray, sigma: float, radius: int) -> np.ndarray:
    """Separable Gaussian of ``sigma`` truncated at ``radius`` pixels (weights normalised),
    edges extended (``mode="nearest"``); a new array of the image's float type.

    OpenCV's ``sepFilter2D`` (``BORDER_REPLICATE``) with these weights: equal to
    ``scipy.ndimage.gaussian_filter`` within float rounding, and 7-10x faster than it or the
    shifted NumPy multiply-adds this replaced, on the paper's 7x7 kernel and a float32 image
    of 642x707 (0.85 ms against 8.4 and 6.3 ms).
    """
    cv2 = _opencv()
    if sigma <= 0 or radius == 0:
        return np.array(image, copy=True)
    kept = image.dtype if np.issubdtype(image.dtype, np.floating) else np.dtype(np.float64)
    work = np.float32 if kept == np.float32 else np.float64  # the float types OpenCV filters
    offsets = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 * (offsets / sigma) ** 2)
    weights = (weights / weights.sum()).astype(work)
    source = np.ascontiguousarray(image, dtype=work)
    return cv2.sepFilter2D(source, -1, weights, weights, borderType=cv2.BORDER_REPLICATE).astype(kept, copy=False)


def select_feature(cue: np.ndarray, mask: np.ndarray, content: np.ndarray) -> tuple[np.ndarray, float]:
    """Fig. 4(d): the masked cue, dimmed to the content's intensity; returns it and the factor.

    The factor is ``min(1, sum(m L_content) / sum(m L_masked))`` with ``m`` the mask: the
    feature's mask-weighted mean luminance becomes the content's over the same pixels. Images
    stacked along a first axis (both eyes) share one factor, their sums pooled: a factor per
    eye would dim the eyes differently, the interocular mismatch Sec. 3.2.2 warns of.
    """
    cue = np.asarray(cue)[..., :3]
    factor = dimming_factor(*dimming_sums(mask, luminance(cue), luminance(content)))
    return scale_channels(cue, mask * np.asarray(factor, dtype=np.asarray(mask).dtype)), factor


def dimming_sums(mask: np.ndarray, cue_luminance: np.ndarray, content_luminance: np.ndarray) -> tuple[float, float]:
    """What :func:`select_feature`'s factor compares, from the two images' luminances:
    ``sum(m L_content)`` and ``sum(m L_masked)``. Images pool by adding their sums."""
    feature_light = float(np.vdot(mask * mask, cue_luminance))  # luminance is linear: L(m c) = m L(c)
    return float(np.vdot(mask, content_luminance)), feature_light


def dimming_factor(content_light: float, feature_light: float) -> float:
    """``min(1, content_light / feature_light)`` (:func:`dimming_sums`); 1 for a black feature."""
    return 1.0 if feature_light <= 0 else min(1.0, content_light / feature_light)


def log_average(image: np.ndarray, region: np.ndarray | None = None, delta: float = 1e-4) -> float:
    """Eq. 3's ``I_log = exp(mean(log(delta + I)))`` over ``region`` (all pixels if None or empty)."""
    if region is not None and not np.any(region):
        region = None
    total, count = log_sum(image, region, delta)
    return float(np.exp(total / count))


def log_sum(
    image: np.ndarray, region: np.ndarray | None = None, delta: float = 1e-4, image_luminance: np.ndarray | None = None
) -> tuple[float, int]:
    """``sum(log(delta + I))`` over ``region`` (every pixel if None) and the pixels summed.

    The parts of a log-average: images (both eyes) combine by adding sums and counts. Only the
    region's pixels are taken, in the image's float type, summed in float64.
    ``image_luminance``: ``luminance(image)``, when the caller has it.
    """
    lum = luminance(image) if image_luminance is None else image_luminance
    if region is not None:
        lum = lum[np.asarray(region, dtype=bool)]
    with np.errstate(divide="ignore"):  # delta = 0 and a black pixel: -inf, as the formula says
        return float(np.log(lum + delta).sum(dtype=np.float64)), int(lum.size)


def reinhard_extended(scaled: np.ndarray, white: float = 2.0, gain: float = 1.5) -> np.ndarray:
    """Eq. 4, as read here (the printed equation is garbled): ``C_B I' (1 + I' / C_white^2) / (1 + I')``.

    >>> reinhard_extended(np.array([0.0, 1.0])).round(4).tolist()
    [0.0, 0.9375]
    """
    scaled = np.maximum(scaled, 0.0)
    return gain * scaled * (1.0 + scaled * (1.0 / white**2)) / (1.0 + scaled)


def tone_map(
    image: np.ndarray, key_log_average: float, key: float = 0.25, white: float = 2.0, gain: float = 1.5
) -> np.ndarray:
    """Eq. 3 then Eq. 4 on luminance, RGB rescaled by the same factor, clamped to [0, 1]."""
    rgb = np.asarray(image)[..., :3]
    out = scale_channels(rgb, mapping_factor(luminance(rgb), key_log_average, key, white, gain))
    return np.clip(out, 0.0, 1.0, out=out)


def mapping_factor(
    lum: np.ndarray, key_log_average: float, key: float = 0.25, white: float = 2.0, gain: float = 1.5
) -> np.ndarray:
    """Eq. 3 then Eq. 4 divided by the luminance ``I``: the factor :func:`tone_map` multiplies
    each channel with, per pixel (finite at ``I = 0``), in ``lum``'s float type."""
    if key_log_average <= 0:
        raise InputError(f"log-average luminance must be > 0, got {key_log_average}")
    scale = key / key_log_average
    scaled = np.maximum(scale * lum, 0.0)
    ratio = scaled * (1.0 / white**2)
    ratio += 1.0
    ratio *= scale * gain
    scaled += 1.0
    ratio /= scaled
    return ratio


def scale_channels(rgb: np.ndarray, factor: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``rgb * factor[..., None]``, into ``out`` when given.

    Images of three channels whose pixels are contiguous (rows may be strided, as every third
    row of a crop) go through OpenCV's ``multiply``, 1.8x NumPy's channel by channel (and that
    twice as fast as broadcasting over 3); anything else through NumPy, channel by channel.
    """
    cv2 = _opencv()
    dtype = np.result_type(rgb, factor)
    if out is None:
        out = np.empty(rgb.shape, dtype)
    if (
        _opencv_image(rgb, dtype)
        and _opencv_image(out, dtype)
        and np.asarray(factor).dtype == dtype
        and np.shape(factor) == rgb.shape[:2]
    ):
        factor = np.ascontiguousarray(factor)
        result = cv2.multiply(rgb, cv2.merge((factor, factor, factor)), dst=out)
        if result is not out:  # OpenCV could not write into out as it lies
            np.copyto(out, result)
        return out
    for channel in range(rgb.shape[-1]):
        np.multiply(rgb[..., channel], factor, out=out[..., channel])
    return out


@functools.cache
def _opencv():
    """OpenCV, imported on first use (its thread count is set where the eyes' threads are made:
    ``renderer.stimulus.per_eye``)."""
    import cv2

    return cv2


def _opencv_image(array: np.ndarray, dtype: np.dtype) -> bool:
    """Whether OpenCV can take ``array`` as a 3-channel image in place: (rows, columns, 3) of
    ``dtype``, each row's pixels contiguous (the rows themselves may lie apart)."""
    size = np.dtype(dtype).itemsize
    return (
        array.ndim == 3
        and array.shape[-1] == 3
        and array.dtype == dtype
        and dtype in (np.float32, np.float64)
        and array.strides[2] == size
        and array.strides[1] == 3 * size
        and array.strides[0] > 0
        and array.shape[0] > 0
    )


def interleave(
    content: np.ndarray, feature: np.ndarray, period: int = 3, feature_rows: int = 1, row_phase: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Fig. 6: frame 1 takes ``feature_rows`` of every ``period`` rows from the feature, the rest
    from the content; frame 2 is its complement. The rows depend only on their index, so both
    eyes get the same rows.

    >>> a, b = interleave(np.zeros((6, 1, 3)), np.ones((6, 1, 3)))
    >>> a[:, 0, 0].tolist(), b[:, 0, 0].tolist()
    ([0.0, 0.0, 1.0, 0.0, 0.0, 1.0], [1.0, 1.0, 0.0, 1.0, 1.0, 0.0])
    """
    if content.shape != feature.shape:
        raise ValueError(f"content {content.shape} and feature {feature.shape} differ in size")
    pattern = feature_row_pattern(period, period, feature_rows, row_phase)  # rows 0..period-1; repeats
    first, second = np.empty_like(content), np.empty_like(feature)
    for residue, shows_feature in enumerate(pattern):  # rows residue, residue + period, ...: each written once
        one, other = (feature, content) if shows_feature else (content, feature)
        first[residue::period], second[residue::period] = one[residue::period], other[residue::period]
    return first, second


def feature_row_pattern(height: int, period: int = 3, feature_rows: int = 1, row_phase: int = 0) -> np.ndarray:
    """Boolean per row: True where frame 1 shows the feature."""
    if period < 2 or not 0 < feature_rows < period:
        raise InputError(
            f"scanline pattern needs period >= 2 and 0 < feature rows < period, got {period}, {feature_rows}"
        )
    return ((np.arange(height) + row_phase) % period) >= period - feature_rows


def static_combination(
    content: np.ndarray, feature: np.ndarray, gain: float = 1.0, feature_weight: float = 1.0
) -> np.ndarray:
    """Sec. 4.2's static condition: content and ``feature_weight`` times the selected feature
    added, times ``gain`` (both 1 in the paper; the brightness match's levels otherwise),
    clamped to [0, 1]."""
    feature = np.asarray(feature)
    combined = np.asarray(content) + (
        feature if feature_weight == 1.0 else np.asarray(feature_weight, dtype=feature.dtype) * feature
    )
    if gain != 1.0:
        combined *= np.asarray(gain, dtype=combined.dtype)
    return np.clip(combined, 0.0, 1.0, out=combined)


def paint_probes(image: np.ndarray, probe_ids: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Probe pixels in pure red (id 1) and pure green (id 2), as the paper shows them.

    Into a copy, or into ``out`` (which may be ``image`` itself, for a caller that owns it).
    """
    if out is None:
        out = np.array(image, copy=True)
    elif out is not image:
        out[...] = image
    ids = np.asarray(probe_ids)
    where = np.flatnonzero(ids)  # probes cover few pixels: find them once, by position
    rows, cols = np.unravel_index(where, ids.shape)
    out[rows, cols] = PROBE_COLOURS[ids.reshape(-1)[where] - 1]  # id 1 red, id 2 green
    return out


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """Display values (sRGB-encoded) to linear light, for time-averaged luminance."""
    values = np.clip(values, 0.0, 1.0)
    return np.where(values <= 0.04045, values / 12.92, ((values + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(values: np.ndarray) -> np.ndarray:
    """Linear light to display values (sRGB-encoded): the inverse of :func:`srgb_to_linear`."""
    values = np.clip(values, 0.0, 1.0)
    return np.where(values <= 0.0031308, values * 12.92, 1.055 * values ** (1 / 2.4) - 0.055)


def time_averaged(frames: list[np.ndarray]) -> np.ndarray:
    """The one image frames shown in alternation fuse into (Talbot-Plateau): their mean in
    linear light, as display values."""
    return linear_to_srgb(np.mean([srgb_to_linear(frame) for frame in frames], axis=0))


def displayed_luminance(frames: list[np.ndarray], regions: list[tuple[slice, slice]] | None = None) -> float:
    """Mean linear-light luminance of frames shown in alternation (Talbot-Plateau: the time average).

    ``regions``: per frame, the rows and columns outside which it is black, so that only they
    are decoded (black is 0 in linear light too); the mean is still over the whole frame.
    """
    means = []
    for index, frame in enumerate(frames):
        part = frame if regions is None else frame[regions[index]]
        total = float(luminance(srgb_to_linear(part)).sum(dtype=np.float64)) if part.size else 0.0
        means.append(total / (frame.shape[0] * frame.shape[1]))
    return float(np.mean(means))


#: A display value at or above this shows as full white in 8 bits (it rounds to 255): clipped.
CLIPPED_VALUE = 254.5 / 255


@functools.cache
def _decode_table() -> np.ndarray:
    """:func:`srgb_to_linear` at 4097 evenly spaced display values, float32."""
    return srgb_to_linear(np.linspace(0.0, 1.0, 4097)).astype(np.float32)


def srgb_decode_table(values: np.ndarray) -> np.ndarray:
    """:func:`srgb_to_linear` by lookup at the nearest of 4097 display values (clamped to [0, 1]),
    float32: for a search that decodes the same pixels many times (off by under 4e-4 in linear
    light; recorded statistics decode exactly)."""
    index = np.clip(values, 0.0, 1.0) * 4096.0
    index += 0.5
    return _decode_table()[index.astype(np.intp)]


def lightness(linear_luminance: np.ndarray) -> np.ndarray:
    """CIE 1976 lightness ``L*`` of a linear-light luminance, display white ``Y_n = 1``.

    >>> lightness(np.array([0.0, 0.18, 1.0])).round(1).tolist()
    [0.0, 49.5, 100.0]
    """
    y = np.maximum(np.asarray(linear_luminance, dtype=np.float64), 0.0)
    cube = np.cbrt(y)
    return np.where(y > (6 / 29) ** 3, 116.0 * cube - 16.0, y * (116.0 * 841 / 108))
