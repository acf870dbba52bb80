"""Brightness across the three conditions: the match of static and thaumatrope to the
traditional stimulus, and the figures every ``stimulus.json`` records of it.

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
paper's stimulus that can is taken (:func:`brightness_level`), but never one that cuts the
thaumatrope's temporal modulation under :data:`MODULATION_SEARCH_FLOOR` of the paper
stimulus's: then ``[thaumatrope] traditional_gain`` (named in the note) dims the traditional
to what the thaumatrope reaches. A stimulus whose luminance lies more than
:data:`LUMINANCE_TOLERANCE` from the traditional's, that clips more than
:data:`CLIPPING_TOLERANCE` of the foreground, or (the thaumatrope) whose modulation is under
:data:`MODULATION_FLOOR` of the paper stimulus's, is out of tolerance: its record says so and
carries a warning; a mean ``L*`` more than :data:`LIGHTNESS_WARNING` off is warned of in every mode:

>>> print(tolerance_warning({"condition": "thaumatrope", "mode": "linear", "luminance_ratio": 1.0,
...                          "clipped_share": 0.01, "modulation_share": 0.3, "note": None}))
thaumatrope stimulus out of brightness tolerance (linear mode): temporal modulation 0.30x the paper \
stimulus's (at least 0.5x): no level of this mode reaches the tolerance

The functions read the stages' outputs of ``renderer.stimulus`` (:class:`StageOutputs`); they
import nothing from it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from renderer.camera import EYES
from renderer.scene import PipelineSettings
from renderer.thaumatrope import (
    CLIPPED_VALUE,
    REC709,
    feature_row_pattern,
    lightness,
    mapping_factor,
    srgb_decode_table,
    srgb_to_linear,
)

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
#: A thaumatrope whose temporal modulation (mean |frame 1 - frame 2| over the mean, linear light,
#: over the foreground) falls under this share of the paper stimulus's (key S_key, no fill, the
#: same scene) is out of tolerance, like a brightness miss: its feature is no longer shown as the paper shows it.
MODULATION_FLOOR = 0.5
#: ... and the search holds the sampled share at this (a margin for the whole frames and the samples).
MODULATION_SEARCH_FLOOR = 0.55
#: A static or thaumatrope stimulus whose mean L* lies further than this from the traditional's is warned of.
LIGHTNESS_WARNING = 0.10
#: The traditional_gain a note suggests makes the traditional this much darker than the held thaumatrope
#: reaches on the samples, so that under it the fill matches short of the modulation floor.
GAIN_SUGGESTION_MARGIN = 0.02
#: Pixels with the mask at least this are the selected feature's, for its contrast.
FEATURE_MASK_THRESHOLD = 0.5



class StageOutputs(Protocol):
    """What the match reads of the stages' outputs (``renderer.stimulus.Intermediates``), per eye:
    the display-value images, the support regions, the compared foreground, the mask, the
    feature's gain and luminances on the region."""

    content: dict[str, np.ndarray]
    cue: dict[str, np.ndarray] | None
    mask: dict[str, np.ndarray] | None
    feature_gain: dict[str, np.ndarray] | None
    region_luminances: dict[str, tuple[np.ndarray, np.ndarray]]
    object_foreground: dict[str, np.ndarray]
    region: dict[str, tuple[slice, slice]]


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


def _pixel_ranks(shape: tuple[int, int]) -> np.ndarray:
    """A fixed pseudo-random number in [0, 1) per eye and pixel of an image of ``shape`` (seed 0)."""
    return _ranks_of(tuple(int(n) for n in shape))


@functools.cache
def _ranks_of(shape: tuple[int, int]) -> np.ndarray:
    return np.random.default_rng(0).random((len(EYES), *shape), dtype=np.float32)


def match_samples(parts: StageOutputs, traditional_gain: float = 1.0) -> MatchSamples:
    """The pixels the brightness search evaluates (see :class:`MatchSamples`).

    A pixel of the compared foreground is taken where its fixed pseudo-random rank lies under
    ``MATCH_SAMPLES / foreground pixels``: nearly equal foregrounds give nearly equal samples (a
    pixel more or less changes about one sample), so the levels found move continuously with
    the input; a stride would alias with the image's rows. ``traditional_gain`` scales the
    content's display values for the traditional stimulus's reference figures.
    """
    foregrounds = {eye: parts.object_foreground[eye][parts.region[eye]] for eye in EYES}
    total = sum(int(np.count_nonzero(foregrounds[eye])) for eye in EYES)
    share = MATCH_SAMPLES / total if total > MATCH_SAMPLES else 1.0
    pieces = []
    for number, eye in enumerate(EYES):
        region = parts.region[eye]
        chosen = foregrounds[eye]
        if share < 1.0:
            chosen = chosen & (_pixel_ranks(parts.object_foreground[eye].shape)[number][region] < np.float32(share))
        rows, cols = np.nonzero(chosen)  # an empty region gives none
        if rows.size == 0:
            continue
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
    reference = linear_luminance(content if traditional_gain == 1 else content * np.float32(traditional_gain))
    return MatchSamples(content, content_light, content.max(axis=0), feature, feature_light, feature.max(axis=0), mask,
                        float(reference.mean(dtype=np.float64)), float(lightness(reference).mean()))


def linear_luminance(channels: np.ndarray) -> np.ndarray:
    """Linear-light luminance of ``(3, N)`` display values (the table decode)."""
    light = srgb_decode_table(channels[0]) * np.float32(REC709[0])
    light += srgb_decode_table(channels[1]) * np.float32(REC709[1])
    light += srgb_decode_table(channels[2]) * np.float32(REC709[2])
    return light


def add_fill(feature: np.ndarray, content: np.ndarray, share: np.ndarray) -> np.ndarray:
    """The feature's rows with the fill, in place: ``feature + share * content``, each channel
    held at the larger of the two (``share``: per pixel ``fill * (1 - mask)``, broadcast over
    the channels). So the fill brightens the rows where the mask leaves them dark, and takes no
    channel past white where neither the content nor the feature is: the feature's frame clips
    only where one of them does, and the clipping bound of the key holds at every fill.

    >>> add_fill(np.array([0.1, 0.9]), np.array([0.8, 0.8]), np.array([0.5, 0.5])).round(2).tolist()
    [0.5, 0.9]
    """
    ceiling = np.maximum(feature, content)
    feature += share * content
    return np.minimum(feature, ceiling, out=feature)


def thaumatrope_sample_lights(
    samples: MatchSamples, key: float, fill: float, log_avg: float, settings: PipelineSettings
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sampled pixel at ``key`` and ``fill``: the linear luminance of the frame showing its
    content, of the frame showing its feature, and whether either clips."""
    args = (log_avg, key, settings.white, settings.gain)
    content_factor = mapping_factor(samples.content_light, *args)
    feature_factor = mapping_factor(samples.feature_light, *args)
    content = samples.content * content_factor
    feature = samples.feature * feature_factor
    if fill > 0:
        add_fill(feature, content, np.float32(fill) * (1.0 - samples.mask))
        feature_max = np.maximum(np.maximum(feature[0], feature[1]), feature[2])
    else:
        feature_max = samples.feature_max * feature_factor
    clipped = (samples.content_max * content_factor >= CLIPPED_VALUE) | (feature_max >= CLIPPED_VALUE)
    return linear_luminance(content), linear_luminance(feature), clipped


def modulation_of(first: np.ndarray, second: np.ndarray) -> float:
    """Temporal modulation of two frames' linear luminances over the same pixels: mean
    ``|first - second|`` over the mean of their time average (0 for a black pair).

    >>> modulation_of(np.array([1.0, 0.5]), np.array([0.0, 0.5]))
    1.0
    """
    average = 0.5 * (float(first.sum(dtype=np.float64)) + float(second.sum(dtype=np.float64)))
    return float(np.abs(first - second).sum(dtype=np.float64)) / average if average > 0 else 0.0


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
        light, feature_light, clipped = thaumatrope_sample_lights(samples, level, blend, log_avg, settings)
        light += feature_light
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
    (fill 0; the fill's rows clip only where the content or the feature does, :func:`add_fill`,
    so this is the bound at every fill). A static pixel clips at gain ``T / max(c + w f)``.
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


@dataclass(frozen=True)
class Match:
    """What the brightness match chose for a stimulus (:func:`brightness_level`)."""

    #: ``{"key", "fill"}`` for the thaumatrope, ``{"gain", "feature_weight"}`` for the static sum.
    level: dict
    #: Which lever matched (:data:`STRATEGIES`).
    strategy: str
    #: Why the match fell short, and what would reach it; None when it did not.
    note: str | None = None
    #: The thaumatrope's modulation at the paper's levels (key ``S_key``, no fill), on the samples.
    paper_modulation: float | None = None


#: The match's levers, as recorded: the paper's levels (``paper`` mode or nothing to match), the
#: level alone, the thaumatrope's fill, the fill held at the modulation floor, the static sum's
#: feature weight.
STRATEGIES = ("paper", "level", "fill", "fill held at the modulation floor", "feature weight")


def brightness_level(parts: StageOutputs, settings: PipelineSettings, condition: str, log_avg: float) -> Match:
    """What ``condition`` is shown at under the scene's ``brightness`` mode (:class:`Match`).

    The level (key or gain) that matches, by Brent's method on its log (the match grows with
    it), no higher than the level at which more than CLIPPING_SEARCH_BOUND of the samples would
    clip (:func:`clipping_level`). Where that bound stops the match short, the smallest
    departure from the paper's stimulus that reaches it is taken, by Brent's method again: the
    thaumatrope's feature rows, at the bounded key, take a fill of the mapped content where the
    mask leaves them dark (a bright content: the feature's rows are dark, so the content's
    would have to be about twice as bright); the static sum weighs the feature down (content
    and feature both bright add up past white), its gain at the bound.

    The fill evens the two frames out, so it is taken only as far as the thaumatrope's
    temporal modulation stays at :data:`MODULATION_SEARCH_FLOOR` of the paper stimulus's: past
    that the fill is held there, the stimulus falls short of the traditional's brightness,
    and the note names the ``[thaumatrope] traditional_gain`` that dims the traditional
    stimulus (the static follows it) to what the thaumatrope reaches, which keeps both.
    """
    from scipy.optimize import brentq  # here: scipy.optimize is 200 ms of --help

    mode = settings.brightness
    thaumatrope = condition == "thaumatrope"

    def level_of(level: float, blend: float) -> dict:
        return {"key": level, "fill": blend} if thaumatrope else {"gain": level, "feature_weight": 1.0 - blend}

    unmatched = level_of(settings.key if thaumatrope else 1.0, 0.0)
    samples = match_samples(parts, settings.traditional_gain)
    paper_modulation = None
    if thaumatrope:
        paper_modulation = modulation_of(*thaumatrope_sample_lights(samples, settings.key, 0.0, log_avg, settings)[:2])
    reference = samples.reference_lightness if mode == "perceptual" else samples.reference
    if mode == "paper" or reference <= 0:  # replication, or a black traditional: nothing to match
        return Match(unmatched, "paper", None, paper_modulation)

    def match(level: dict, strategy: str, note: str | None = None) -> Match:
        return Match(level, strategy, note, paper_modulation)

    def excess(level: float, blend: float) -> float:
        light, _ = sampled_light(samples, condition, level, blend, log_avg, settings)
        reached = lightness(light).mean() if mode == "perceptual" else light.mean(dtype=np.float64)
        return float(reached) / reference - 1.0

    name = "key" if thaumatrope else "gain"
    low, high = LEVEL_RANGE[condition]
    bound = min(high, clipping_level(samples, condition, 0.0, log_avg, settings))
    if bound <= low:
        return match(
            level_of(low, 0.0),
            "level",
            f"more than {CLIPPING_SEARCH_BOUND:.0%} of the foreground clips at every {name}",
        )
    if excess(low, 0.0) > 0:
        return match(
            level_of(low, 0.0), "level", f"cannot match: even {name} {low:g} is brighter than the traditional stimulus"
        )
    if excess(bound, 0.0) >= 0:
        level = float(np.exp(brentq(lambda u: excess(float(np.exp(u)), 0.0), np.log(low), np.log(bound), xtol=1e-9)))
        return match(level_of(level, 0.0), "level")
    held = f"{name} held at {bound:.4g} to clip at most {CLIPPING_SEARCH_BOUND:.0%} of the samples"
    if thaumatrope:
        return _fill_match(samples, settings, log_avg, bound, held, excess, paper_modulation, match)

    def weighed_bound(blend: float) -> float:
        return min(high, clipping_level(samples, condition, blend, log_avg, settings))

    if excess(weighed_bound(1.0), 1.0) < 0:
        return match(
            level_of(weighed_bound(1.0), 1.0),
            "feature weight",
            f"cannot match: {held}, even with the feature weight at 0",
        )
    blend = float(brentq(lambda b: excess(weighed_bound(b), b), 0.0, 1.0, xtol=1e-9))
    return match(level_of(weighed_bound(blend), blend), "feature weight")


def _fill_match(samples, settings, log_avg, key, held, excess, paper_modulation, match) -> Match:
    """The thaumatrope's fill at ``key`` (the clipping bound): the one that matches, unless it
    cuts the modulation under the search floor (see :func:`brightness_level`)."""
    from scipy.optimize import brentq

    def modulation(fill: float) -> float:
        return modulation_of(*thaumatrope_sample_lights(samples, key, fill, log_avg, settings)[:2])

    floor = MODULATION_SEARCH_FLOOR * (paper_modulation or 0.0)
    if excess(key, 1.0) >= 0:
        fill = float(brentq(lambda f: excess(key, f), 0.0, 1.0, xtol=1e-9))
        if modulation(fill) >= floor:
            return match({"key": key, "fill": fill}, "fill")
        needed, note = fill, f"a fill of {fill:.2f} matches it"
    else:
        needed, note = 1.0, f"cannot match: {held}, even with the fill at its end"
        if modulation(1.0) >= floor:
            return match({"key": key, "fill": 1.0}, "fill", note)
    fill = 0.0 if modulation(0.0) <= floor else float(brentq(lambda f: modulation(f) - floor, 0.0, needed, xtol=1e-9))
    light, feature_light, _ = thaumatrope_sample_lights(samples, key, fill, log_avg, settings)
    gain = _traditional_gain_reaching(samples, settings, 0.5 * (light + feature_light))
    return match(
        {"key": key, "fill": fill},
        "fill held at the modulation floor",
        f"{note} but cuts the modulation under {MODULATION_SEARCH_FLOOR:g}x the paper stimulus's, so the fill "
        f"is held at {fill:.2f}: [thaumatrope] traditional_gain = {gain:.3f} dims the traditional stimulus (the "
        "static follows it) to what this thaumatrope reaches, which keeps both in tolerance",
    )


def _traditional_gain_reaching(samples: MatchSamples, settings: PipelineSettings, light: np.ndarray) -> float:
    """The ``traditional_gain`` at which the traditional stimulus on the samples is as bright (in the
    mode's sense) as ``light``, the time-averaged luminance another stimulus reaches there."""
    from scipy.optimize import brentq

    perceptual = settings.brightness == "perceptual"
    reached = float(lightness(light).mean()) if perceptual else float(light.mean(dtype=np.float64))
    reached *= 1.0 - GAIN_SUGGESTION_MARGIN

    def short(gain: float) -> float:
        reference = linear_luminance(samples.content * np.float32(gain))
        return (float(lightness(reference).mean()) if perceptual else float(reference.mean(dtype=np.float64))) - reached

    if short(settings.traditional_gain) <= 0:
        return settings.traditional_gain
    return float(np.floor(1000 * brentq(short, 1e-4, settings.traditional_gain, xtol=1e-6)) / 1000)  # as printed


@dataclass(frozen=True)
class Displayed:
    """A frame as the display shows it, on the eye's support region: per pixel the linear
    luminance of its 8-bit codes (as the PNG holds them) and whether a channel is at 255."""

    light: np.ndarray
    clipped: np.ndarray


@functools.cache
def _code_light_table() -> np.ndarray:
    """Per 8-bit code and channel: the code's linear light times the channel's Rec. 709 weight,
    ``(256, 1, 3)`` float32 (a table for ``cv2.LUT``)."""
    codes = np.arange(256, dtype=np.float64) / 255.0
    return (srgb_to_linear(codes)[:, None] * np.asarray(REC709)[None, :]).astype(np.float32).reshape(256, 1, 3)


def displayed(frame: np.ndarray) -> Displayed:
    """:class:`Displayed` of a frame (float display values, H x W x 3): rounded to 8 bits as
    ``write_png`` rounds, decoded exactly per code (sRGB), weighed (Rec. 709); OpenCV, one pass each.

    >>> shown = displayed(np.array([[[1.0, 1.0, 1.0], [0.5, 0.5, 0.5]]], np.float32))
    >>> [round(float(y), 4) for y in shown.light[0]], shown.clipped.tolist()
    ([1.0, 0.2159], [[True, False]])
    """
    import cv2  # here: OpenCV's import is 100 ms of --help

    if frame.size == 0:
        return Displayed(np.zeros(frame.shape[:2], np.float32), np.zeros(frame.shape[:2], bool))
    codes = cv2.convertScaleAbs(np.asarray(frame, np.float32), alpha=255.0)
    ones = np.ones((1, 3), np.float32)
    light = cv2.transform(cv2.LUT(codes, _code_light_table()), ones).reshape(frame.shape[:2])
    at_white = cv2.threshold(codes, 254, 1, cv2.THRESH_BINARY)[1]
    clipped = cv2.transform(at_white, ones.astype(np.float32)).reshape(frame.shape[:2]) > 0
    return Displayed(light, clipped)


@dataclass(frozen=True)
class BrightnessStatistics:
    """A condition's frames against the traditional stimulus over the foreground, both eyes
    pooled (per eye where a field says so).

    Light is display-referred: the 8-bit codes shown, sRGB-decoded (IEC 61966-2-1), Rec. 709
    weights, display white 1. A pixel's light is its time average over the frames shown in
    alternation (Talbot-Plateau); ``lightness`` is the mean CIE ``L*`` of that time average.
    """

    luminance: float  # mean time-averaged linear luminance over the foreground
    reference_luminance: float
    lightness: float
    reference_lightness: float
    clipped_share: float  # foreground pixels with a channel at full white in any frame
    reference_clipped_share: float
    foreground_pixels: int
    #: Per eye and ``both``: mean |frame 1 - frame 2| over the mean time average (0 for one frame).
    modulation: dict[str, float] = field(default_factory=dict)
    #: Per eye and ``both``: Michelson contrast, in the image that shows the selected feature, of
    #: its pixels (mask at least FEATURE_MASK_THRESHOLD) against the rest of the foreground;
    #: None without a feature.
    feature_contrast: dict[str, float | None] | None = None

    @property
    def luminance_ratio(self) -> float | None:
        """Time-averaged luminance over the traditional's; None when the traditional is black."""
        return self.luminance / self.reference_luminance if self.reference_luminance > 0 else None

    @property
    def lightness_ratio(self) -> float | None:
        """Mean ``L*`` over the traditional's; None when the traditional is black."""
        return self.lightness / self.reference_lightness if self.reference_lightness > 0 else None


def brightness_statistics(
    shown: list[list[Displayed]],
    references: list[Displayed],
    foregrounds: list[np.ndarray],
    feature_lights: list[np.ndarray] | None = None,
    masks: list[np.ndarray] | None = None,
    names: tuple[str, ...] = EYES,
) -> BrightnessStatistics:
    """:class:`BrightnessStatistics` of one condition, pooled over images (both eyes, ``names``).

    Per image ``i``: ``shown[i]`` its frames (one, or two that alternate), ``references[i]``
    the traditional stimulus, ``foregrounds[i]`` the boolean mask of the pixels compared;
    ``feature_lights[i]`` the linear luminance of the image that shows the selected feature
    and ``masks[i]`` the feature's mask, where there is a feature.

    >>> grey = displayed(np.full((2, 2, 3), 0.5, np.float32)); black = displayed(np.zeros((2, 2, 3), np.float32))
    >>> stats = brightness_statistics([[grey, black]], [grey], [np.ones((2, 2), bool)], names=("one",))
    >>> round(stats.luminance_ratio, 3), stats.modulation
    (0.5, {'one': 2.0, 'both': 2.0})
    """
    sums = np.zeros(6)
    count = 0
    swing, mean = {}, {}
    contrast = np.zeros((len(shown), 4))
    for index, (frames, reference, foreground) in enumerate(zip(shown, references, foregrounds, strict=True)):
        foreground = np.asarray(foreground, dtype=bool)
        lights = [frame.light[foreground] for frame in frames]
        light = lights[0].astype(np.float64)
        for more in lights[1:]:
            light += more
        light /= len(lights)
        plain = reference.light[foreground].astype(np.float64)
        clipped = frames[0].clipped
        for frame in frames[1:]:
            clipped = clipped | frame.clipped
        sums += [
            light.sum(),
            plain.sum(),
            lightness(light).sum(),
            lightness(plain).sum(),
            np.count_nonzero(clipped[foreground]),
            np.count_nonzero(reference.clipped[foreground]),
        ]
        count += int(foreground.sum())
        swing[names[index]] = float(np.abs(lights[0] - lights[-1]).sum(dtype=np.float64))
        mean[names[index]] = float(light.sum())
        if feature_lights is not None:
            selected = np.asarray(masks[index]) >= FEATURE_MASK_THRESHOLD
            inside, outside = foreground & selected, foreground & ~selected
            feature_light = feature_lights[index]
            contrast[index] = [
                feature_light[inside].sum(dtype=np.float64), np.count_nonzero(inside),
                feature_light[outside].sum(dtype=np.float64), np.count_nonzero(outside),
            ]

    def ratio(top: float, bottom: float) -> float:
        return top / bottom if bottom > 0 else 0.0

    modulation = {name: ratio(swing[name], mean[name]) for name in names}
    modulation["both"] = ratio(sum(swing.values()), sum(mean.values()))
    feature_contrast = None
    if feature_lights is not None:
        feature_contrast = {name: michelson(*map(float, contrast[index])) for index, name in enumerate(names)}
        feature_contrast["both"] = michelson(*map(float, contrast.sum(axis=0)))
    means = sums / count if count else np.zeros(6)
    return BrightnessStatistics(*(float(m) for m in means), foreground_pixels=count, modulation=modulation,
                                feature_contrast=feature_contrast)


def michelson(inside: float, inside_count: float, outside: float, outside_count: float) -> float | None:
    """Michelson contrast of two regions' mean luminances from their sums and counts; None where
    a region is empty or both are black."""
    if inside_count == 0 or outside_count == 0:
        return None
    a, b = inside / inside_count, outside / outside_count
    return (a - b) / (a + b) if a + b > 0 else None


def displayed_frames(frames: dict[str, list[np.ndarray]], regions: dict[str, tuple[slice, slice]], per_eye) -> dict:
    """Per eye and frame, :func:`displayed` of the frame on the eye's support region (black
    outside it), once for every brightness figure of the record; ``per_eye`` runs the eyes."""
    return per_eye(lambda eye: [displayed(frame[regions[eye]]) for frame in frames[eye]])


def condition_statistics(
    parts: StageOutputs, condition: str, shown: dict, traditional: dict, settings: PipelineSettings
) -> BrightnessStatistics:
    """:func:`brightness_statistics` of a condition's frames (``shown``, :func:`displayed_frames`)
    against the traditional's on each eye's support region. The image that shows the selected
    feature: the static frame, or per row the thaumatrope frame that shows the feature there."""
    crops = {eye: parts.region[eye] for eye in EYES}
    feature_lights = masks = None
    if condition != "traditional" and parts.mask is not None:
        masks = [parts.mask[eye][crops[eye]] for eye in EYES]
        feature_lights = []
        for eye in EYES:
            if condition == "static":
                feature_lights.append(shown[eye][0].light)
                continue
            first, second = shown[eye][0].light, shown[eye][1].light
            rows = feature_row_pattern(first.shape[0], settings.period, settings.feature_rows, crops[eye][0].start)
            feature_lights.append(np.where(rows[:, None], first, second))
    return brightness_statistics(
        [shown[eye] for eye in EYES],
        [traditional[eye][0] for eye in EYES],
        [parts.object_foreground[eye][crops[eye]] for eye in EYES],
        feature_lights,
        masks,
    )


def brightness_record(
    settings: PipelineSettings, condition: str, match: Match | None, stats: BrightnessStatistics
) -> dict:
    """The ``brightness`` part of stimulus.json: mode, level and lever, ratios, clipping,
    modulation, the feature's contrast, tolerance."""
    traditional = condition == "traditional"
    ratio = 1.0 if traditional and stats.luminance_ratio is not None else stats.luminance_ratio
    lightness_ratio = 1.0 if traditional and ratio is not None else stats.lightness_ratio
    clipped = stats.clipped_share
    paper = None if match is None else match.paper_modulation
    share = stats.modulation["both"] / paper if condition == "thaumatrope" and paper else None
    within = traditional or (
        ratio is not None
        and abs(ratio - 1) <= LUMINANCE_TOLERANCE
        and clipped <= CLIPPING_TOLERANCE
        and (share is None or share >= MODULATION_FLOOR)
    )
    if stats.foreground_pixels == 0:
        within = True  # nothing is shown: nothing to be brighter or darker
    return {
        "mode": settings.brightness,
        "condition": condition,
        "display_model": DISPLAY_MODEL,
        "level": None if match is None else match.level,
        "strategy": None if match is None else match.strategy,
        "traditional_gain": settings.traditional_gain,
        "luminance_ratio": ratio,
        "lightness_ratio": lightness_ratio,
        "lightness_gap": None if lightness_ratio is None else lightness_ratio - 1.0,
        "clipped_share": clipped,
        "traditional_clipped_share": stats.reference_clipped_share,
        "modulation": stats.modulation,
        "paper_modulation": paper,
        "modulation_share": share,
        "feature_contrast": stats.feature_contrast,
        "foreground_pixels": stats.foreground_pixels,
        "tolerance": {
            "luminance": LUMINANCE_TOLERANCE,
            "clipped_share": CLIPPING_TOLERANCE,
            "modulation_share": MODULATION_FLOOR,
            "lightness_warning": LIGHTNESS_WARNING,
        },
        "within_tolerance": bool(within),
        "note": None if match is None else match.note,
    }


def tolerance_warning(brightness: dict) -> str:
    """One line: how a stimulus misses the brightness tolerance, and what to do."""
    ratio, clipped = brightness["luminance_ratio"], brightness["clipped_share"]
    share = brightness.get("modulation_share")
    misses = []
    if ratio is None or abs(ratio - 1) > LUMINANCE_TOLERANCE:
        shown = "n/a" if ratio is None else f"{ratio:.3f}x"
        misses.append(f"time-averaged luminance {shown} the traditional (tolerance {LUMINANCE_TOLERANCE:.0%})")
    if clipped > CLIPPING_TOLERANCE:
        misses.append(f"{clipped:.1%} of the foreground clipped (at most {CLIPPING_TOLERANCE:.0%})")
    if share is not None and share < MODULATION_FLOOR:
        misses.append(f"temporal modulation {share:.2f}x the paper stimulus's (at least {MODULATION_FLOOR:g}x)")
    advice = ("set [thaumatrope] brightness = \"linear\" to match it" if brightness["mode"] == "paper"
              else brightness["note"] or "no level of this mode reaches the tolerance")
    return (
        f"{brightness['condition']} stimulus out of brightness tolerance ({brightness['mode']} mode): "
        f"{'; '.join(misses)}: {advice}"
    )


def lightness_warning(brightness: dict) -> str | None:
    """One line when a stimulus's mean ``L*`` lies more than LIGHTNESS_WARNING from the
    traditional's (in any mode), else None."""
    gap = brightness["lightness_gap"]
    if brightness["condition"] == "traditional" or gap is None or abs(gap) <= LIGHTNESS_WARNING:
        return None
    advice = (
        "brightness = \"perceptual\" matches L* instead"
        if brightness["mode"] != "perceptual"
        else "no level of this mode matches it"
    )
    return (
        f"{brightness['condition']} stimulus: mean L* {gap:+.1%} against the traditional's "
        f"({brightness['mode']} mode; warned past {LIGHTNESS_WARNING:.0%}): perceived brightness differs; {advice}"
    )
