"""The three stimulus conditions from one scene: traditional, static and thaumatrope.

``build_stimulus`` renders what a condition needs (the content; for static and thaumatrope
also the additional cue, the same scene with opacities scaled by Eq. 2's ``beta`` and without
probes, so that the probes leave no outline in the selected feature; content and cue come
from one march that shares every sample) and runs the stages of
``renderer.thaumatrope``. Probe pixels are painted pure red and green in every final frame.

Brightness is matched and compared in display-referred light (:data:`DISPLAY_MODEL`), over the
foreground of both eyes, each pixel time-averaged over a condition's frames, as the eye
integrates an alternation at 120 Hz (Talbot-Plateau). ``[thaumatrope] brightness`` says how
the static and thaumatrope stimuli are made as bright as the traditional one:

- ``linear`` (default): one level per stimulus (the thaumatrope's key ``S_key``; a gain on the
  static sum before its clamp) such that the mean time-averaged luminance equals the
  traditional's;
- ``perceptual``: the level such that the mean CIE ``L*`` of the time average equals the
  traditional's (the paper's Sec. 5 asks for a match in perceived brightness);
- ``paper``: the paper's fixed key and the unscaled static sum, for replication.

Both matching modes keep the clipped share within :data:`CLIPPING_SEARCH_BOUND` of the
pixels they search on; where the level alone cannot match so, the smallest departure from the
paper's stimulus that can is taken (:func:`brightness_level`). A stimulus whose luminance lies
more than :data:`LUMINANCE_TOLERANCE` from the traditional's, or that clips more than
:data:`CLIPPING_TOLERANCE` of the foreground, is out of tolerance: its record says so and
carries a warning.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from renderer import cache
from renderer.camera import EYES
from renderer.render import PreparedVolume, march_inputs, prepare_volume, render_stereo, to_display_rgb
from renderer.scene import PipelineSettings, Scene
from renderer.thaumatrope import (
    CLIPPED_VALUE,
    REC709,
    BrightnessStatistics,
    OpacityScale,
    brightness_statistics,
    dimming_factor,
    dimming_sums,
    feature_mask,
    feature_row_pattern,
    lightness,
    log_sum,
    luminance,
    mapping_factor,
    opacity_scale,
    paint_probes,
    scale_channels,
    srgb_decode_table,
    srgb_to_linear,
    static_combination,
    time_averaged,
)
from thaumatrope.errors import InputError, naming
from thaumatrope.output import ensure_folder, write_atomically, write_json, write_png

CONDITIONS = ("traditional", "static", "thaumatrope")
#: Content pixels more opaque than this are foreground for the log-average of Eq. 3.
FOREGROUND_OPACITY = 1e-3
#: How static and thaumatrope are made as bright as the traditional stimulus (see the module docstring).
BRIGHTNESS_MODES = ("paper", "linear", "perceptual")
#: In tolerance: time-averaged foreground luminance within this of the traditional's ...
LUMINANCE_TOLERANCE = 0.05
#: ... and at most this share of the foreground clipped to white.
CLIPPING_TOLERANCE = 0.05
#: What light means here. The display check measures no gamma, so the display is taken to be sRGB.
DISPLAY_MODEL = "sRGB decode (IEC 61966-2-1) of the display values, Rec. 709 luminance, display white 1"
#: The match searches on at most this many foreground pixels of both eyes (a fixed pseudo-random subset) ...
MATCH_SAMPLES = 4096
#: ... and holds their clipped share to this, so that the whole foreground's stays under CLIPPING_TOLERANCE.
CLIPPING_SEARCH_BOUND = 0.04
#: Levels the match searches: the thaumatrope's key and the static gain.
LEVEL_RANGE = {"thaumatrope": (1e-3, 8.0), "static": (1e-2, 8.0)}


@dataclass
class Stimulus:
    """Final frames per eye (one, or two that alternate) and everything that made them."""

    condition: str
    frames: dict[str, list[np.ndarray]]
    record: dict = field(default_factory=dict)


@dataclass
class Intermediates:
    """What the stages produce on the way, per eye: what the frames are made from, and what
    figures and tests look at."""

    content: dict[str, np.ndarray]
    probe_ids: dict[str, np.ndarray]
    #: Per eye, the content more opaque than FOREGROUND_OPACITY, probes excluded (Eq. 3's log-average).
    foreground: dict[str, np.ndarray]
    #: Per eye, where brightness is compared: the content or the cue more opaque than
    #: FOREGROUND_OPACITY, probes excluded (the foreground itself when no cue was rendered).
    object_foreground: dict[str, np.ndarray] = field(default_factory=dict)
    cue: dict[str, np.ndarray] | None = None
    mask: dict[str, np.ndarray] | None = None
    #: Per eye, on its support region: what the cue is multiplied with to give the selected
    #: feature (the mask times the dimming factor, one for both eyes: ``thaumatrope.select_feature``).
    feature_gain: dict[str, np.ndarray] | None = None
    #: Per eye, on its support region: the luminance of the content and of the cue.
    region_luminances: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    scale: OpacityScale | None = None
    probe_truth: dict | None = None
    #: Per eye, the rows and columns outside which content and cue are clear (see ``support_region``).
    region: dict[str, tuple[slice, slice]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    @functools.cached_property
    def feature(self) -> dict[str, np.ndarray] | None:
        """Fig. 4(d), the selected feature per eye (``thaumatrope.select_feature``: zero outside
        the support region), made once, when first asked for, from ``cue``, ``region`` and
        ``feature_gain`` (the thaumatrope's frames need only the gain; for the static
        condition it is made within ``mapping_and_fusion_s``)."""
        if self.feature_gain is None:
            return None
        features = {}
        for eye in EYES:
            features[eye] = np.zeros(self.cue[eye].shape, np.float32)
            if not is_empty(self.region[eye]):
                scale_channels(
                    self.cue[eye][self.region[eye]], self.feature_gain[eye], out=features[eye][self.region[eye]]
                )
        return features


@functools.cache
def _eye_workers() -> ThreadPoolExecutor:
    """The two threads the eyes' stages run on, made at the first stimulus (not at import).

    The eyes already run in parallel, so OpenCV's own pool (the mask's blur) is set here to one
    thread: a setting of OpenCV's for the whole process, made where the process's threads are.
    """
    import cv2

    cv2.setNumThreads(1)
    return ThreadPoolExecutor(max_workers=len(EYES), thread_name_prefix="eye")


def per_eye(stage: Callable[[str], object]) -> dict:
    """``{eye: stage(eye)}``, both eyes at once: the stages are pure and NumPy drops the GIL."""
    return dict(zip(EYES, _eye_workers().map(stage, EYES)))


def cue_opacity_scale(scene: Scene, prepared: PreparedVolume) -> OpacityScale:
    """Eq. 2 for this scene: voxel opacities at the reference step, width = largest extent."""
    levels, counts = prepared.histogram
    level_opacity = scene.transfer.opacity(levels)
    spacing = prepared.volume.spacing
    settings = scene.pipeline
    with naming(f"{scene.source or scene.name}: [thaumatrope]"):  # Eq. 2 cannot serve this scene
        return opacity_scale(
            level_opacity,
            settings.penetration,
            width=float(prepared.volume.extent_mm.max()),
            reference_step=scene.opacity_unit_distance * float(spacing.min()),
            epsilon=settings.epsilon,
            average_over=settings.alpha_bar_over,
            counts=counts,
        )


def support_region(opacities: list[np.ndarray], margin: int) -> tuple[slice, slice]:
    """Rows and columns holding every pixel of non-zero opacity, widened by ``margin`` (clipped).

    Outside it content and cue are exactly zero (an associated colour is zero where its
    opacity is), so the mask, the selected feature and the mapped frames are too: with a
    margin of the blur radius + 2 the stages give the same pixels on this crop as on the
    whole image, to float32 rounding (the gradient and the edge-extended blur see only zeros
    past its border; sums over a differently laid out array round differently).
    Empty slices when nothing is visible.
    """
    visible = np.zeros(opacities[0].shape, dtype=bool)
    for opacity in opacities:
        visible |= opacity > 0
    rows, columns = np.flatnonzero(visible.any(axis=1)), np.flatnonzero(visible.any(axis=0))
    if rows.size == 0:
        return slice(0, 0), slice(0, 0)
    height, width = visible.shape
    return (
        slice(max(int(rows[0]) - margin, 0), min(int(rows[-1]) + 1 + margin, height)),
        slice(max(int(columns[0]) - margin, 0), min(int(columns[-1]) + 1 + margin, width)),
    )


def is_empty(region: tuple[slice, slice]) -> bool:
    """Whether a region from ``support_region`` holds no pixel."""
    return region[0].stop <= region[0].start or region[1].stop <= region[1].start


def render_intermediates(
    scene: Scene, caster, prepared: PreparedVolume | None = None, with_feature: bool = True
) -> Intermediates:
    """Render the content (and, when asked, the cue, the mask, the feature's gain and the
    luminances the mapping reuses)."""
    timings = {}
    prepared = prepared or prepare_volume(scene)
    scale, cue_transfer = None, None
    if with_feature:
        start = time.perf_counter()
        scale = cue_opacity_scale(scene, prepared)
        cue_transfer = scene.transfer.scaled_opacity(scale.beta)
        timings["opacity_scale_s"] = time.perf_counter() - start
    start = time.perf_counter()  # tables, empty space, light volumes: part of rendering
    content = render_stereo(scene, march_inputs(scene, prepared, cue_transfer=cue_transfer), caster)
    timings["render_s"] = time.perf_counter() - start
    out = Intermediates(
        content={eye: to_display_rgb(content.images[eye]) for eye in EYES},
        probe_ids={eye: content.probe_masks[eye][..., 0].astype(np.int8) for eye in EYES},
        foreground={
            eye: (content.images[eye][..., 3] > FOREGROUND_OPACITY) & (content.probe_masks[eye][..., 0] == 0)
            for eye in EYES
        },
        scale=scale,
        probe_truth=content.probe_truth,
        warnings=list(content.warnings) + (scale.notes if scale else []),
        timings=timings,
    )
    settings = scene.pipeline
    margin = settings.mask_kernel // 2 + 2
    opacities = {
        eye: [content.images[eye][..., 3]] + ([content.cue_images[eye][..., 3]] if with_feature else []) for eye in EYES
    }
    out.region = {eye: support_region(opacities[eye], margin) for eye in EYES}
    if not with_feature:
        out.object_foreground = out.foreground
        return out
    out.object_foreground = {
        eye: out.foreground[eye] | ((content.cue_images[eye][..., 3] > FOREGROUND_OPACITY) & (out.probe_ids[eye] == 0))
        for eye in EYES
    }
    out.cue = {eye: to_display_rgb(content.cue_images[eye]) for eye in EYES}
    start = time.perf_counter()

    def mask_and_sums(eye: str) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], tuple[float, float]]:
        """Fig. 4's stages on the eye's support region (the mask zero outside it, as they would
        give it): the mask, the two luminances on the region, and the eye's dimming sums."""
        region = out.region[eye]
        mask = np.zeros(out.cue[eye].shape[:2], np.float32)
        cue, content = out.cue[eye][region], out.content[eye][region]
        lights = (luminance(content), luminance(cue))
        if is_empty(region):
            return mask, lights, (0.0, 0.0)
        mask[region] = feature_mask(
            cue, settings.enhancement, settings.mask_sigma, settings.mask_kernel, cue_luminance=lights[1]
        )
        return mask, lights, dimming_sums(mask[region], lights[1], lights[0])

    both = per_eye(mask_and_sums)
    out.mask = {eye: both[eye][0] for eye in EYES}
    out.region_luminances = {eye: both[eye][1] for eye in EYES}
    # One dimming factor for both eyes (select_feature on the pair).
    factor = np.float32(dimming_factor(*(sum(parts) for parts in zip(*(both[eye][2] for eye in EYES)))))
    out.feature_gain = {eye: out.mask[eye][out.region[eye]] * factor for eye in EYES}
    timings["masking_s"] = time.perf_counter() - start
    return out


def content_key(parts: Intermediates, settings: PipelineSettings) -> float:
    """Log-average luminance of the content over the foreground of both eyes (one key for both).

    A pair with no foreground at all (an empty classification) averages over every pixel.
    Each eye's sum is taken in its own thread; the pair's average is their sums over their counts.
    """
    delta = settings.log_delta
    if any(np.any(parts.foreground[eye]) for eye in EYES):  # the foreground lies in the support region

        def region_sum(eye: str) -> tuple[float, int]:
            region = parts.region[eye]
            lights = parts.region_luminances.get(eye, (None, None))[0]
            return log_sum(parts.content[eye][region], parts.foreground[eye][region], delta, image_luminance=lights)

        parts_of = per_eye(region_sum)
    else:
        parts_of = per_eye(lambda eye: log_sum(parts.content[eye], None, delta))
    total, count = (sum(values) for values in zip(*parts_of.values()))
    return float(np.exp(total / count))


def thaumatrope_frames(
    parts: Intermediates, settings: PipelineSettings, key: float, log_avg: float, fill: float = 0.0
) -> dict[str, list[np.ndarray]]:
    """Tone-map content and feature with one key, interleave, paint the probes.

    ``fill`` (0 in the paper) adds that fraction of the mapped content to the feature's rows
    where the mask leaves them dark, weighted by ``1 - mask`` (before the clamp): the
    brightness match's last resort where the key alone would clip. The cue keeps its pixels.

    ``thaumatrope.interleave(tone_map(content), tone_map(feature))`` with the probes painted,
    fused: each row of the support region is mapped straight into the frame that shows it,
    from the luminances the masking computed, and the feature's rows from the cue and its
    gain (``tone_map(g c)`` is ``c`` times ``g mapping_factor(g L(c))``), so neither the
    feature nor the mapped images are built whole.
    """
    map_args = (log_avg, key, settings.white, settings.gain)

    def frames_of(eye: str) -> list[np.ndarray]:
        """Mapping and fusion on the support region (black outside: both map 0 to 0), then probes."""
        region = parts.region[eye]
        pair = [np.zeros(parts.content[eye].shape, np.float32) for _ in range(2)]
        if not is_empty(region):
            content, cue, gain = parts.content[eye][region], parts.cue[eye][region], parts.feature_gain[eye]
            content_light, cue_light = parts.region_luminances[eye]
            if fill > 0:
                content_share = 1.0 - parts.mask[eye][region]
                content_share *= np.float32(fill)
            views = [frame[region] for frame in pair]
            # The row pattern follows the image's rows, so the crop's first row sets the phase.
            pattern = feature_row_pattern(settings.period, settings.period, settings.feature_rows, region[0].start)
            for residue, shows_feature in enumerate(pattern):
                rows = slice(residue, None, settings.period)
                with_feature, with_content = views if shows_feature else views[::-1]
                scale_channels(content[rows], mapping_factor(content_light[rows], *map_args), out=with_content[rows])
                feature_factor = mapping_factor(gain[rows] * cue_light[rows], *map_args)
                feature_factor *= gain[rows]
                scale_channels(cue[rows], feature_factor, out=with_feature[rows])
                if fill > 0:
                    with_feature[rows] += content_share[rows][..., None] * with_content[rows]
            for view in views:
                np.clip(view, 0.0, 1.0, out=view)
                paint_probes(view, parts.probe_ids[eye][region], out=view)  # probes are opaque: inside the region
        return pair

    return per_eye(frames_of)


@dataclass(frozen=True)
class MatchSamples:
    """Foreground pixels of both eyes (at most MATCH_SAMPLES, a fixed pseudo-random subset) for the brightness
    search, channels first (``(3, N)``, float32): display values of the content and the selected
    feature, their luminances and largest channels, the mask, and the traditional stimulus's
    mean linear luminance and mean ``L*`` on these pixels."""

    content: np.ndarray
    content_light: np.ndarray
    content_max: np.ndarray
    feature: np.ndarray
    feature_light: np.ndarray
    feature_max: np.ndarray
    mask: np.ndarray
    reference: float
    reference_lightness: float


def match_samples(parts: Intermediates) -> MatchSamples:
    """The pixels the brightness search evaluates (see :class:`MatchSamples`)."""
    picks = {}
    for eye in EYES:
        region = parts.region[eye]
        picks[eye] = (
            np.nonzero(parts.object_foreground[eye][region]) if not is_empty(region) else (np.zeros(0, int),) * 2
        )
    sizes = [picks[eye][0].size for eye in EYES]
    chosen = np.arange(sum(sizes))
    if chosen.size > MATCH_SAMPLES:  # a fixed pseudo-random subset: a stride would alias with the image's rows
        chosen = np.sort(np.random.default_rng(0).choice(chosen.size, MATCH_SAMPLES, replace=False))
    pieces = []
    for number, eye in enumerate(EYES):
        start = sum(sizes[:number])
        mine = chosen[(chosen >= start) & (chosen < start + sizes[number])] - start
        if mine.size == 0:
            continue
        rows, cols = (index[mine] for index in picks[eye])
        region = parts.region[eye]
        content_light, cue_light = parts.region_luminances[eye]
        gain = parts.feature_gain[eye][rows, cols]
        pieces.append((
            parts.content[eye][region][rows, cols].T,
            content_light[rows, cols],
            parts.cue[eye][region][rows, cols].T * gain,
            cue_light[rows, cols] * gain,
            parts.mask[eye][region][rows, cols],
        ))
    if not pieces:
        flat, channels = np.zeros(0, np.float32), np.zeros((3, 0), np.float32)
        return MatchSamples(channels, flat, flat, channels, flat, flat, flat, 0.0, 0.0)
    content, feature = (
        np.ascontiguousarray(np.concatenate([p[k] for p in pieces], axis=1), dtype=np.float32) for k in (0, 2)
    )
    content_light, feature_light, mask = (np.concatenate([p[k] for p in pieces]).astype(np.float32) for k in (1, 3, 4))
    reference = linear_luminance(content)
    return MatchSamples(content, content_light, content.max(axis=0), feature, feature_light, feature.max(axis=0), mask,
                        float(reference.mean(dtype=np.float64)), float(lightness(reference).mean()))


def linear_luminance(channels: np.ndarray) -> np.ndarray:
    """Linear-light luminance of ``(3, N)`` display values (the table decode)."""
    light = srgb_decode_table(channels[0]) * np.float32(REC709[0])
    light += srgb_decode_table(channels[1]) * np.float32(REC709[1])
    light += srgb_decode_table(channels[2]) * np.float32(REC709[2])
    return light


def sampled_light(
    samples: MatchSamples, condition: str, level: float, blend: float, log_avg: float, settings: PipelineSettings
) -> tuple[np.ndarray, float]:
    """Per sampled pixel the time-averaged linear luminance of ``condition`` at ``level`` and
    ``blend`` (thaumatrope: the key and the fill; static: the gain and one minus the feature
    weight), and the share of the pixels clipped.

    Each pixel shows the content in one thaumatrope frame and the feature in the other, so its
    time average is the mean of the two, whatever the row pattern.
    """
    if condition == "thaumatrope":
        args = (log_avg, level, settings.white, settings.gain)
        content_factor = mapping_factor(samples.content_light, *args)
        feature_factor = mapping_factor(samples.feature_light, *args)
        feature = samples.feature * feature_factor
        if blend > 0:
            feature += samples.content * (np.float32(blend) * (1.0 - samples.mask) * content_factor)
            feature_max = np.maximum(np.maximum(feature[0], feature[1]), feature[2])
        else:
            feature_max = samples.feature_max * feature_factor
        clipped = (samples.content_max * content_factor >= CLIPPED_VALUE) | (feature_max >= CLIPPED_VALUE)
        light = linear_luminance(samples.content * content_factor)
        light += linear_luminance(feature)
        light *= np.float32(0.5)
    else:
        combined = samples.content + np.float32(1.0 - blend) * samples.feature
        combined *= np.float32(level)
        clipped = np.maximum(np.maximum(combined[0], combined[1]), combined[2]) >= CLIPPED_VALUE
        light = linear_luminance(combined)
    return light, float(clipped.mean()) if clipped.size else 0.0


def clipping_level(
    samples: MatchSamples, condition: str, blend: float, log_avg: float, settings: PipelineSettings
) -> float:
    """The highest level (key or gain) at which at most CLIPPING_SEARCH_BOUND of the samples
    clip, in closed form: each pixel's level of first clipping, and their quantile.

    A thaumatrope pixel's largest channel is ``c_max / L * I_hat(s L)`` with ``s = key / I_log``
    (Eq. 3-4), at white ``T`` where ``I_hat(x) = T L / c_max``: a quadratic in ``x``
    (fill 0; the fill's rows clip where the content does, so this is the bound the fill keeps).
    A static pixel clips at gain ``T / max(c + w f)``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        if condition == "thaumatrope":
            curvature = settings.gain / settings.white**2

            def first_clip(light: np.ndarray, largest: np.ndarray) -> np.ndarray:
                target = CLIPPED_VALUE * light.astype(np.float64) / largest
                linear = settings.gain - target
                x = (-linear + np.sqrt(linear * linear + 4 * curvature * target)) / (2 * curvature)
                return np.where((light > 0) & (largest > 0), x / light * log_avg, np.inf)

            crossing = np.minimum(
                first_clip(samples.content_light, samples.content_max),
                first_clip(samples.feature_light, samples.feature_max),
            )
        else:
            combined = samples.content + np.float32(1.0 - blend) * samples.feature
            peak = np.maximum(np.maximum(combined[0], combined[1]), combined[2]).astype(np.float64)
            crossing = np.where(peak > 0, CLIPPED_VALUE / peak, np.inf)
    allowed = int(np.floor(CLIPPING_SEARCH_BOUND * crossing.size))
    if allowed >= crossing.size:
        return np.inf
    return float(np.partition(crossing, allowed)[allowed]) * (1 - 1e-6)


def brightness_level(
    parts: Intermediates, settings: PipelineSettings, condition: str, log_avg: float
) -> tuple[dict, str | None]:
    """What ``condition`` is shown at under the scene's ``brightness`` mode: ``{"key", "fill"}``
    for the thaumatrope, ``{"gain", "feature_weight"}`` for the static sum; and a note when the
    match fell short.

    The level (key or gain) that matches, by Brent's method on its log (the match grows with
    it), no higher than the level at which more than CLIPPING_SEARCH_BOUND of the samples would
    clip (:func:`clipping_level`). Where that bound stops the match short, the smallest
    departure from the paper's stimulus that reaches it is taken, by Brent's method again: the
    thaumatrope's feature rows, at the bounded key, take a fill of the mapped content where the
    mask leaves them dark (a bright content: the feature's rows are dark, so the content's
    would have to be about twice as bright); the static sum weighs the feature down (content
    and feature both bright add up past white), its gain at the bound.
    """
    from scipy.optimize import brentq  # here: scipy.optimize is 200 ms of --help

    mode = settings.brightness

    def level_of(level: float, blend: float) -> dict:
        return (
            {"key": level, "fill": blend}
            if condition == "thaumatrope"
            else {"gain": level, "feature_weight": 1.0 - blend}
        )

    unmatched = level_of(settings.key if condition == "thaumatrope" else 1.0, 0.0)
    if mode == "paper":
        return unmatched, None
    samples = match_samples(parts)
    reference = samples.reference_lightness if mode == "perceptual" else samples.reference
    if reference <= 0:  # a black traditional: nothing to match
        return unmatched, None

    def excess(level: float, blend: float) -> float:
        light, _ = sampled_light(samples, condition, level, blend, log_avg, settings)
        reached = lightness(light).mean() if mode == "perceptual" else light.mean(dtype=np.float64)
        return float(reached) / reference - 1.0

    name = "key" if condition == "thaumatrope" else "gain"
    low, high = LEVEL_RANGE[condition]
    bound = min(high, clipping_level(samples, condition, 0.0, log_avg, settings))
    if bound <= low:
        return level_of(low, 0.0), f"more than {CLIPPING_SEARCH_BOUND:.0%} of the foreground clips at every {name}"
    if excess(low, 0.0) > 0:
        return level_of(low, 0.0), f"cannot match: even {name} {low:g} is brighter than the traditional stimulus"
    if excess(bound, 0.0) >= 0:
        level = float(np.exp(brentq(lambda u: excess(float(np.exp(u)), 0.0), np.log(low), np.log(bound), xtol=1e-3)))
        return level_of(level, 0.0), None
    held = f"{name} held at {bound:.4g} to clip at most {CLIPPING_SEARCH_BOUND:.0%} of the samples"
    if condition == "thaumatrope":
        def short(blend: float) -> float:
            return excess(bound, blend)
    else:
        def short(blend: float) -> float:
            return excess(min(high, clipping_level(samples, condition, blend, log_avg, settings)), blend)
    if short(1.0) < 0:
        level = (
            bound
            if condition == "thaumatrope"
            else min(high, clipping_level(samples, condition, 1.0, log_avg, settings))
        )
        return (
            level_of(level, 1.0),
            (
                f"cannot match: {held}, "
                f"even with the {'fill' if condition == 'thaumatrope' else 'feature weight'} at its end"
            ),
        )
    blend = float(brentq(short, 0.0, 1.0, xtol=2e-3))
    level = (
        bound if condition == "thaumatrope" else min(high, clipping_level(samples, condition, blend, log_avg, settings))
    )
    return level_of(level, blend), None


def build_stimulus(scene: Scene, condition: str, caster, prepared: PreparedVolume | None = None) -> Stimulus:
    """All frames of one condition, with a record of parameters, timings and brightness."""
    if condition not in CONDITIONS:
        raise InputError(f"unknown condition {condition!r} (use one of {', '.join(CONDITIONS)})")
    parts = render_intermediates(scene, caster, prepared, with_feature=condition != "traditional")
    start = time.perf_counter()
    key, level, note = scene.pipeline.key, None, None
    if condition == "traditional":
        frames = traditional_frames(parts)
    else:
        log_avg = content_key(parts, scene.pipeline)
        level, note = brightness_level(parts, scene.pipeline, condition, log_avg)
        if condition == "static":
            gain, weight = level["gain"], level["feature_weight"]
            frames = {
                eye: [
                    paint_probes(
                        static_combination(parts.content[eye], parts.feature[eye], gain, weight), parts.probe_ids[eye]
                    )
                ]
                for eye in EYES
            }
        else:
            key = level["key"]
            frames = thaumatrope_frames(parts, scene.pipeline, key, log_avg, level["fill"])
    parts.timings["mapping_and_fusion_s"] = time.perf_counter() - start
    traditional = frames if condition == "traditional" else traditional_frames(parts)  # the brightness reference
    lights = region_lights(parts, frames)
    traditional_lights = lights if condition == "traditional" else region_lights(parts, traditional)
    record = stimulus_record(scene, condition, parts, frames, traditional, key, lights, traditional_lights)
    record["brightness"] = brightness_record(
        scene.pipeline, condition, parts, frames, traditional, level, note, lights, traditional_lights
    )
    if not record["brightness"]["within_tolerance"]:
        parts.warnings.append(tolerance_warning(record["brightness"]))
    elif note:
        parts.warnings.append(note)
    return Stimulus(condition, frames, record)


def region_lights(parts: Intermediates, frames: dict[str, list[np.ndarray]]) -> dict[str, list[np.ndarray]]:
    """Per eye and frame, the linear-light luminance of the frame on the eye's support region
    (black outside it), decoded once for every brightness figure of the record."""
    return per_eye(lambda eye: [luminance(srgb_to_linear(frame[parts.region[eye]])) for frame in frames[eye]])


def condition_statistics(parts: Intermediates, frames, traditional, lights, traditional_lights) -> BrightnessStatistics:
    """``thaumatrope.brightness_statistics`` of the frames on each eye's support region (black outside it)."""
    crops = [parts.region[eye] for eye in EYES]
    return brightness_statistics(
        [[frame[crop] for frame in frames[eye]] for eye, crop in zip(EYES, crops)],
        [traditional[eye][0][crop] for eye, crop in zip(EYES, crops)],
        [parts.object_foreground[eye][crop] for eye, crop in zip(EYES, crops)],
        [lights[eye] for eye in EYES],
        [traditional_lights[eye][0] for eye in EYES],
    )


def brightness_record(
    settings: PipelineSettings,
    condition: str,
    parts: Intermediates,
    frames,
    traditional,
    level,
    note,
    lights,
    traditional_lights,
) -> dict:
    """The ``brightness`` part of stimulus.json: mode, level, ratios, clipping, tolerance."""
    stats = condition_statistics(parts, frames, traditional, lights, traditional_lights)
    ratio = stats.luminance_ratio
    clipped = stats.clipped_share
    within = condition == "traditional" or (
        ratio is not None and abs(ratio - 1) <= LUMINANCE_TOLERANCE and clipped <= CLIPPING_TOLERANCE
    )
    if stats.foreground_pixels == 0:
        within = True  # nothing is shown: nothing to be brighter or darker
    return {
        "mode": settings.brightness,
        "condition": condition,
        "display_model": DISPLAY_MODEL,
        "level": level,
        "luminance_ratio": 1.0 if condition == "traditional" and ratio is not None else ratio,
        "lightness_ratio": 1.0 if condition == "traditional" and ratio is not None else stats.lightness_ratio,
        "clipped_share": clipped,
        "traditional_clipped_share": stats.reference_clipped_share,
        "foreground_pixels": stats.foreground_pixels,
        "tolerance": {"luminance": LUMINANCE_TOLERANCE, "clipped_share": CLIPPING_TOLERANCE},
        "within_tolerance": bool(within),
        "note": note,
    }


def tolerance_warning(brightness: dict) -> str:
    """One line: how a stimulus misses the brightness tolerance, and what to do."""
    ratio, clipped = brightness["luminance_ratio"], brightness["clipped_share"]
    misses = []
    if ratio is None or abs(ratio - 1) > LUMINANCE_TOLERANCE:
        shown = "n/a" if ratio is None else f"{ratio:.3f}x"
        misses.append(f"time-averaged luminance {shown} the traditional (tolerance {LUMINANCE_TOLERANCE:.0%})")
    if clipped > CLIPPING_TOLERANCE:
        misses.append(f"{clipped:.1%} of the foreground clipped (at most {CLIPPING_TOLERANCE:.0%})")
    advice = ("set [thaumatrope] brightness = \"linear\" to match it" if brightness["mode"] == "paper"
              else brightness["note"] or "no level of this mode reaches the tolerance")
    return (
        f"{brightness['condition']} stimulus out of brightness tolerance ({brightness['mode']} mode): "
        f"{'; '.join(misses)}: {advice}"
    )


def traditional_frames(parts: Intermediates) -> dict[str, list[np.ndarray]]:
    """The traditional condition: the content with its probes painted."""
    return {eye: [paint_probes(parts.content[eye], parts.probe_ids[eye])] for eye in EYES}


def stimulus_record(
    scene, condition, parts: Intermediates, frames, traditional, key, lights, traditional_lights
) -> dict:
    """The JSON-ready description of a stimulus (see data_schema/stimulus.schema.json); ``lights``
    and ``traditional_lights``: :func:`region_lights` of the frames and of the traditional's."""
    pixels = {eye: frames[eye][0].shape[0] * frames[eye][0].shape[1] for eye in EYES}
    per_frame = {
        f"{eye}_{i + 1}": float(light.sum(dtype=np.float64)) / pixels[eye]
        for eye in EYES
        for i, light in enumerate(lights[eye])
    }
    shown = [f for eye in EYES for f in frames[eye]]
    plain = [traditional[eye][0] for eye in EYES]
    time_average = float(np.mean(list(per_frame.values())))  # = displayed_luminance(shown), each frame once
    reference = float(np.mean([traditional_lights[eye][0].sum(dtype=np.float64) / pixels[eye] for eye in EYES]))
    values_average = float(np.mean([luminance(f).mean() for f in shown]))
    values_reference = float(np.mean([luminance(f).mean() for f in plain]))
    return {
        "condition": condition,
        "settings": scene.settings(),
        "key_used": key,
        "opacity_scale": None if parts.scale is None else dataclasses.asdict(parts.scale),
        "probe_truth": parts.probe_truth,
        "timings_s": parts.timings,
        "luminance": {
            "frames": per_frame,
            "time_average": time_average,
            "traditional": reference,
            "relative_to_traditional": time_average / reference if reference > 0 else None,
            "display_values_relative_to_traditional": values_average / values_reference
            if values_reference > 0
            else None,
        },
        "warnings": parts.warnings,
    }


def frame_names(stimulus: Stimulus) -> dict[str, np.ndarray]:
    """File stem per frame: ``left_1``, ``right_1`` (and ``left_2``, ``right_2``)."""
    return {f"{eye}_{i + 1}": frame for eye in EYES for i, frame in enumerate(stimulus.frames[eye])}


def anaglyph(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Red-cyan colour anaglyph: red channel from the left eye, green and blue from the right."""
    return np.concatenate([left[..., :1], right[..., 1:3]], axis=-1)


def write_stimulus(stimulus: Stimulus, out_dir) -> list:
    """Frames as lossless PNG, stimulus.json, and previews for a person without a 3D display.

    ``preview.png`` is an animated PNG (lossless) of left|right side by side that alternates
    the frames; ``anaglyph.png`` is a red-cyan view of the frames time-averaged (in linear light).
    """
    out_dir = Path(out_dir)
    written = []
    for stem, frame in frame_names(stimulus).items():
        write_png(out_dir / f"{stem}.png", frame)
        written.append(out_dir / f"{stem}.png")
    pairs = [
        np.concatenate([stimulus.frames["left"][i], stimulus.frames["right"][i]], axis=1)
        for i in range(len(stimulus.frames["left"]))
    ]
    images = [Image.fromarray(np.clip(np.rint(p * 255), 0, 255).astype(np.uint8), "RGB") for p in pairs]
    preview = write_atomically(
        out_dir / "preview.png",
        lambda partial: images[0].save(
            partial, format="PNG", save_all=len(images) > 1, append_images=images[1:], duration=100, loop=0
        ),
    )
    mean = {eye: time_averaged(stimulus.frames[eye]) for eye in EYES}
    write_png(out_dir / "anaglyph.png", anaglyph(mean["left"], mean["right"]))
    write_json(out_dir / "stimulus.json", stimulus.record)
    return written + [preview, out_dir / "anaglyph.png", out_dir / "stimulus.json"]


def cached_stimulus(
    scene: Scene,
    condition: str,
    key: str,
    cache_dir,
    caster_factory,
    prepared: PreparedVolume | None = None,
    record: dict | None = None,
):
    """The cache folder of this stimulus: found under ``key``, else built, written and stored.

    Returns ``(folder, stimulus)``, ``stimulus`` being None on a cache hit. ``caster_factory``
    makes the ray caster only when something must be rendered; ``record`` adds fields to
    stimulus.json.
    """
    hit = cache.lookup(Path(cache_dir), key)
    if hit is not None:
        return hit, None
    ensure_folder(cache_dir, "stimulus cache", create=False)  # before the rendering, not after it
    stimulus = build_stimulus(scene, condition, caster_factory(), prepared)
    stimulus.record.update({"cache_key": key, **(record or {})})
    with cache.staging(Path(cache_dir), key) as staging:  # in the cache: a killed run's frames are removed there
        write_stimulus(stimulus, staging)
        return cache.store(Path(cache_dir), key, Path(staging)), stimulus
