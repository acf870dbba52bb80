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
paper's stimulus that can is taken (:func:`brightness_level`). A stimulus whose luminance lies
more than :data:`LUMINANCE_TOLERANCE` from the traditional's, or that clips more than
:data:`CLIPPING_TOLERANCE` of the foreground, is out of tolerance: its record says so and
carries a warning:

>>> print(tolerance_warning({"condition": "static", "mode": "paper", "luminance_ratio": 1.2,
...                          "clipped_share": 0.0, "note": None}))
static stimulus out of brightness tolerance (paper mode): time-averaged luminance 1.200x the traditional \
(tolerance 5%): set [thaumatrope] brightness = "linear" to match it

The functions read the stages' outputs of ``renderer.stimulus`` (:class:`StageOutputs`); they
import nothing from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from renderer.camera import EYES
from renderer.scene import PipelineSettings
from renderer.thaumatrope import (
    CLIPPED_VALUE,
    REC709,
    BrightnessStatistics,
    brightness_statistics,
    lightness,
    mapping_factor,
    srgb_decode_table,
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


def match_samples(parts: StageOutputs) -> MatchSamples:
    """The pixels the brightness search evaluates (see :class:`MatchSamples`)."""
    picks = {}
    for eye in EYES:
        region = parts.region[eye]
        picks[eye] = (
            np.nonzero(parts.object_foreground[eye][region])  # an empty region gives none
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
    parts: StageOutputs, settings: PipelineSettings, condition: str, log_avg: float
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





def condition_statistics(parts: StageOutputs, frames, traditional, lights, traditional_lights) -> BrightnessStatistics:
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
    parts: StageOutputs,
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
