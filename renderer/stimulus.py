"""The three stimulus conditions from one scene: traditional, static and thaumatrope.

``build_stimulus`` renders what a condition needs (the content; for static and thaumatrope
also the additional cue, the same scene with opacities scaled by Eq. 2's ``beta`` and without
probes, so that the probes leave no outline in the selected feature; content and cue come
from one march that shares every sample) and runs the stages of
``renderer.thaumatrope``. Probe pixels are painted pure red and green in every final frame.

The static and thaumatrope stimuli are made as bright as the traditional one by
``renderer.brightness`` (the match, its tolerance and the brightness figures of the record);
this module orchestrates: it renders, runs the stages, assembles the frames and the record,
writes the files and serves the stimulus cache.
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
from renderer.brightness import (
    add_fill,
    brightness_level,
    brightness_record,
    condition_statistics,
    displayed_frames,
    lightness_warning,
    tolerance_warning,
)
from renderer.camera import EYES
from renderer.render import PreparedVolume, march_inputs, prepare_volume, render_stereo, to_display_rgb
from renderer.scene import PipelineSettings, Scene
from renderer.thaumatrope import (
    OpacityScale,
    dimming_factor,
    dimming_sums,
    feature_mask,
    feature_row_pattern,
    log_sum,
    luminance,
    mapping_factor,
    opacity_scale,
    paint_probes,
    scale_channels,
    static_combination,
    time_averaged,
)
from thaumatrope.errors import InputError, naming
from thaumatrope.output import ensure_folder, write_atomically, write_json, write_png

CONDITIONS = ("traditional", "static", "thaumatrope")
#: Content pixels more opaque than this are foreground for the log-average of Eq. 3.
FOREGROUND_OPACITY = 1e-3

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
    where the mask leaves them dark, weighted by ``1 - mask``, each channel held at the larger of
    the feature's and the content's (``brightness.add_fill``): the brightness match's last
    resort where the key alone would clip. The cue keeps its pixels.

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
                    add_fill(with_feature[rows], with_content[rows], content_share[rows][..., None])
            for view in views:
                np.clip(view, 0.0, 1.0, out=view)
                paint_probes(view, parts.probe_ids[eye][region], out=view)  # probes are opaque: inside the region
        return pair

    return per_eye(frames_of)


def build_stimulus(scene: Scene, condition: str, caster, prepared: PreparedVolume | None = None) -> Stimulus:
    """All frames of one condition, with a record of parameters, timings and brightness."""
    if condition not in CONDITIONS:
        raise InputError(f"unknown condition {condition!r} (use one of {', '.join(CONDITIONS)})")
    parts = render_intermediates(scene, caster, prepared, with_feature=condition != "traditional")
    settings = scene.pipeline
    start = time.perf_counter()
    key, match = settings.key, None
    if condition == "traditional":
        frames = traditional_frames(parts, settings.traditional_gain)
    else:
        log_avg = content_key(parts, settings)
        searched = time.perf_counter()
        match = brightness_level(parts, settings, condition, log_avg)
        parts.timings["brightness_match_s"] = time.perf_counter() - searched
        if condition == "static":
            gain, weight = match.level["gain"], match.level["feature_weight"]
            frames = {
                eye: [
                    paint_probes(
                        static_combination(parts.content[eye], parts.feature[eye], gain, weight), parts.probe_ids[eye]
                    )
                ]
                for eye in EYES
            }
        else:
            key = match.level["key"]
            frames = thaumatrope_frames(parts, settings, key, log_avg, match.level["fill"])
    searching = parts.timings.get("brightness_match_s", 0.0)
    parts.timings["mapping_and_fusion_s"] = time.perf_counter() - start - searching
    start = time.perf_counter()
    # the brightness reference
    traditional = frames if condition == "traditional" else traditional_frames(parts, settings.traditional_gain)
    shown = displayed_frames(frames, parts.region, per_eye)
    traditional_shown = shown if condition == "traditional" else displayed_frames(traditional, parts.region, per_eye)
    record = stimulus_record(scene, condition, parts, frames, traditional, key, shown, traditional_shown)
    stats = condition_statistics(parts, condition, shown, traditional_shown, settings)
    record["brightness"] = brightness_record(settings, condition, match, stats)
    parts.timings["brightness_statistics_s"] = time.perf_counter() - start  # the traditional's frames included
    if not record["brightness"]["within_tolerance"]:
        parts.warnings.append(tolerance_warning(record["brightness"]))
    elif match is not None and match.note:
        parts.warnings.append(match.note)
    gap = lightness_warning(record["brightness"])
    if gap:
        parts.warnings.append(gap)
    return Stimulus(condition, frames, record)


def traditional_frames(parts: Intermediates, gain: float = 1.0) -> dict[str, list[np.ndarray]]:
    """The traditional condition: the content (its display values times ``gain``,
    ``[thaumatrope] traditional_gain``) with its probes painted."""
    if gain == 1:
        return {eye: [paint_probes(parts.content[eye], parts.probe_ids[eye])] for eye in EYES}
    return {
        eye: [paint_probes(np.minimum(parts.content[eye] * np.float32(gain), 1.0), parts.probe_ids[eye])]
        for eye in EYES
    }


def stimulus_record(
    scene, condition, parts: Intermediates, frames, traditional, key, shown, traditional_shown
) -> dict:
    """The JSON-ready description of a stimulus (see data_schema/stimulus.schema.json); ``shown``
    and ``traditional_shown``: ``brightness.displayed_frames`` of the frames and of the traditional's."""
    pixels = {eye: frames[eye][0].shape[0] * frames[eye][0].shape[1] for eye in EYES}
    per_frame = {
        f"{eye}_{i + 1}": float(frame.light.sum(dtype=np.float64)) / pixels[eye]
        for eye in EYES
        for i, frame in enumerate(shown[eye])
    }
    time_average = float(np.mean(list(per_frame.values())))  # = displayed_luminance(shown), each frame once
    reference = float(np.mean([traditional_shown[eye][0].light.sum(dtype=np.float64) / pixels[eye] for eye in EYES]))

    def luma(images: dict[str, list[np.ndarray]]) -> float:
        """Mean display-value luma of every frame (black outside the support region)."""
        return float(np.mean([
            luminance(image[parts.region[eye]]).sum(dtype=np.float64) / pixels[eye]
            for eye in EYES for image in images[eye]
        ]))

    values_average, values_reference = luma(frames), luma({eye: traditional[eye][:1] for eye in EYES})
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
