"""A scene's sampling chosen from the measured error of its final frames (the library behind ``thaumatrope tune``).

Every candidate :class:`Sampling` (step 1/4 to 4 voxels, post-classified or pre-integrated,
two table sizes each, early termination 0.99 or 0.999; at 1/8 voxel too when none of those
holds, as on Marschner-Lobb A at 1024x768) is judged on what a participant sees:
the final frames of every condition, both eyes, over the object's pixels, against the same
frames made from the float64 reference (``renderer.reference``: pre-integrated, 512-entry
table, 1/8-voxel step, termination 0.9999; see *The reference* below). The choice is the
cheapest candidate, by its time on the caster, whose error meets the target in every part:
content and cue come from one march that shares every sample (``GpuRayCaster.render_with_cue``),
so they take one sampling, and the time of a candidate is that march's.

The parts (:data:`PARTS`), each made by the stages of ``renderer.thaumatrope`` as
``renderer.stimulus`` makes them (:func:`displayed_frames`):

- ``traditional``: the content over black, clamped;
- ``static``: content plus the selected feature (the cue masked by its own gradient, ``S_en``
  times the blurred gradient magnitude of its luminance, clipped to 1, and dimmed to the
  content's luminance), times the static gain, clamped;
- ``thaumatrope``: the two frames, each pixel once as mapped content (Eq. 3-4) and once as
  mapped feature (with the match's fill); the error of a pixel is the mean over the two frames;
- ``fused``: the two frames' time average in linear light (Talbot-Plateau), as the eye sees
  them at 120 Hz.

What the frames are shown at is fixed for candidate and reference alike, so that only the
sampling differs: the log-average of Eq. 3 and the dimming factor from the reference (over
the foreground, resp. the masks, of every patch of both eyes), the brightness match's levels
(the thaumatrope's key and fill, the static gain and feature weight) from the stimulus the
scene's own sampling gives at the measured size (``renderer.stimulus.build_stimulus``). A
level search of its own per candidate would add the search's jumps to the sampling's error.

The reference is pre-integrated because a post-classified one is not converged in the masked
parts: a dense cue (Eq. 2's beta) classifies a thin band of values almost opaque, and at a value
step between voxels a post-classified ray meets that band or misses it from pixel to pixel; the
mask (``S_en`` times the gradient) turns the speckle into outlines. Against the converged frames
(pre-integrated at 1/32 voxel, 1024 entries), on patches at 384x288, a post-classified reference
at 1/8 voxel errs 1.6-39 codes RMSE in the static frames of Shepp-Logan A, Engine A, Bonsai B
and Marschner-Lobb A (Shepp-Logan A at 1/32 still 20), with its traditional frames within 0.34.
Pre-integration integrates each segment's run of values, so the band is never stepped over: at
1/8 voxel with 512 entries every part lies within 0.53 codes of the converged frames (at 1/16
within 0.32), and the post-classified references approach them as their step shrinks
(``python -m benchmarks.tune_reference``; ``tests/test_tune.py`` checks it on Shepp-Logan A).

The mask needs image neighbourhoods, so the error is measured on *patches*, not scattered
rays: :data:`PATCH_INNER` pixels square, each rendered with a margin of
:func:`patch_margin` pixels (the gradient's one and the blur's radius), within which the
mask of the inner pixels equals the whole image's exactly (tested). The patches lie on a
stratified grid over the object's rows and columns in each eye (one patch drawn at random in
each cell), so they cover the object as scattered rays did; the rendered rays are
``(1 + 2 margin / inner)^2`` = 2.25 times the scored pixels. Pixels are scored where the
reference content or cue is more opaque than ``FOREGROUND_OPACITY`` (the object's pixels).
Each image is in 8-bit units; the candidate is rounded as a display shows it, the reference is
not. The error is the RMSE over the scored pixels and the three channels.

Default target: ``DEFAULT_ERROR`` = 2.0 codes RMSE of every displayed part. No 8-bit image
comes nearer the reference than the reference itself rounded to 8 bits: its *8-bit floor*,
1/sqrt(12) = 0.29 codes for values that spread evenly, printed with every tuning. On an 8-bit
sRGB display one code is about one just-noticeable difference at mid-grey in a uniform field,
and in an image the content masks more; an error spread over the image at twice the display's
own step stays at the edge of what a participant can see. A target below the floor asks for
the impossible; the command says so.

Uncertainty: pixels of one patch are correlated, so the patch is the unit of the interval.
The mean squared error is the ratio of the patches' summed squared errors to their scored
pixels; its CLT interval is the ratio estimator's, ``R +- z sqrt(var(e_i - R n_i) / k) /
mean(n_i)`` over the ``k`` patches of both eyes (``confidence`` 0.95); the RMSE's is its square
root. A candidate meets the target when every part's upper end does, so the choice holds at
that confidence. ``DEFAULT_RAYS`` = 4096 scored pixels per eye: 16 patches of 16 x 16.

Times are measured at the measured size on :func:`march_clock`; the warning of ``stimulus``
compares times as ratios, which the size changes little. The size matters to the error: the
mask is a gradient per pixel, so tune at the size shown (the default: the scene's).

The command checks its choice on a fresh set of patches (the next seed); a choice that fails
there is dropped for the next cheapest.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_schema import validate
from renderer.camera import EYES
from renderer.march import CuePass, MarchInputs
from renderer.reference import render_reference_pixels
from renderer.render import PreparedVolume, march_inputs, prepare_volume, scene_light_occlusion
from renderer.scene import PipelineSettings, Scene
from renderer.stimulus import FOREGROUND_OPACITY, build_stimulus, cue_opacity_scale, support_region
from renderer.thaumatrope import (
    dimming_factor,
    dimming_sums,
    feature_mask,
    log_average,
    luminance,
    mapping_factor,
    scale_channels,
    time_averaged,
)
from renderer.transfer import POST_TABLE_SIZE
from thaumatrope.errors import InputError
from thaumatrope.output import write_atomically

DEFAULT_ERROR = 2.0
#: Scored pixels per eye (whole patches: rounded up to a multiple of PATCH_INNER squared).
DEFAULT_RAYS = 4096
DEFAULT_CONFIDENCE = 0.95
#: Side of a patch's scored square, pixels.
PATCH_INNER = 16
#: The displayed parts measured (see the module docstring).
PARTS = ("traditional", "static", "thaumatrope", "fused")
#: The reference march: 1/8-voxel step, pre-integrated with a 512-entry table, no early stop to
#: speak of (see the module docstring for why pre-integrated).
REFERENCE_STEP = 0.125
REFERENCE_PREINTEGRATED = True
REFERENCE_TABLE_SIZE = 512
REFERENCE_TERMINATION = 0.9999
#: A post-classified reference's table (``benchmarks.accuracy``'s), for the convergence checks.
POST_REFERENCE_TABLE_SIZE = 4096
STEPS = (0.25, 0.5, 1.0, 2.0, 4.0)
#: Tried only when no candidate of ``STEPS`` meets the target (on the tuning's and the fresh patches).
FINER_STEPS = (0.125,)
POST_TABLE_SIZES = (1024, 4096)
PRE_TABLE_SIZES = (128, 256)
TERMINATIONS = (0.99, 0.999)
#: Timed marches per candidate, one per round, after the warm-up (the least kept).
TIMING_ROUNDS = 3
#: ``stimulus`` warns when the scene's sampling costs more than this times the tuned choice.
COST_RATIO_WARNING = 2.0
#: Scored pixels per eye of the estimate ``stimulus`` makes for an untuned scene.
ESTIMATE_RAYS = 1024


@dataclass(frozen=True)
class Sampling:
    """One candidate: sample step (voxels), classification, table size, early termination."""

    step: float
    preintegrated: bool
    table_size: int
    termination: float

    @classmethod
    def of(cls, scene: Scene) -> Sampling:
        """The sampling a scene uses now."""
        return cls(
            float(scene.step), bool(scene.preintegrated), int(scene.classification_size), float(scene.early_termination)
        )

    def applied(self, scene: Scene) -> Scene:
        """``scene`` with this sampling."""
        return dataclasses.replace(
            scene,
            step_voxels=self.step,
            preintegrated=self.preintegrated,
            table_size=self.table_size,
            early_termination=self.termination,
        )

    @property
    def label(self) -> str:
        """``step 1 pre-integrated 256, stop 0.99``."""
        mode = "pre-integrated" if self.preintegrated else "post-classified"
        return f"step {self.step:g} {mode} {self.table_size}, stop {self.termination:g}"


def reference_sampling(step: float = REFERENCE_STEP, preintegrated: bool = REFERENCE_PREINTEGRATED) -> Sampling:
    """The reference's sampling (a finer ``step`` or post-classification for convergence checks)."""
    size = REFERENCE_TABLE_SIZE if preintegrated else POST_REFERENCE_TABLE_SIZE
    return Sampling(step, preintegrated, size, REFERENCE_TERMINATION)


def candidates(steps: tuple[float, ...] = STEPS) -> list[Sampling]:
    """Every candidate sampling at ``steps``."""
    out = []
    for step in steps:
        for preintegrated, sizes in ((False, POST_TABLE_SIZES), (True, PRE_TABLE_SIZES)):
            out += [Sampling(step, preintegrated, size, stop) for size in sizes for stop in TERMINATIONS]
    return out


@dataclass(frozen=True)
class Estimate:
    """RMSE (8-bit units) from patches, with its interval."""

    rmse: float
    low: float
    high: float
    rays: int  # scored pixels

    @classmethod
    def of(cls, sums: np.ndarray, counts: np.ndarray, confidence: float = DEFAULT_CONFIDENCE) -> Estimate:
        """From per-patch summed squared errors and scored pixels: the ratio estimator's CLT
        interval of the mean squared error, square-rooted (patches without a scored pixel count
        as patches: the object's share of the image is part of the sampling).

        >>> e = Estimate.of(np.array([4.0, 4.0]), np.array([4, 4]))
        >>> e.rmse, e.low, e.high, e.rays
        (1.0, 1.0, 1.0, 8)
        """
        from scipy.stats import norm  # here, not at the top: scipy.stats alone is 2 s of every `thaumatrope --help`

        sums, counts = np.asarray(sums, dtype=np.float64), np.asarray(counts, dtype=np.float64)
        total = counts.sum()
        if total == 0:
            return cls(0.0, 0.0, 0.0, 0)
        ratio = float(sums.sum() / total)
        k = sums.size
        spread = np.std(sums - ratio * counts, ddof=1) if k > 1 else float("inf")
        half = float(norm.ppf(0.5 + confidence / 2) * spread / np.sqrt(k) / counts.mean()) if k > 1 else float("inf")
        return cls(float(np.sqrt(ratio)), float(np.sqrt(max(ratio - half, 0.0))), float(np.sqrt(ratio + half)),
                   int(total))


def patch_margin(settings: PipelineSettings) -> int:
    """Pixels around a patch within which the mask of its inner pixels is found: the central
    difference's one and the blur's radius."""
    return settings.mask_kernel // 2 + 1


@dataclass(frozen=True)
class Patches:
    """Rectangular patches of one eye's image: top-left corners of the rendered rectangles
    (inner plus ``margin`` on every side) and their size."""

    tops: np.ndarray
    lefts: np.ndarray
    rows: int
    columns: int
    margin: int

    def pixels(self, width: int) -> np.ndarray:
        """Flat pixel indices (``row * width + column``), patch by patch, row by row."""
        rows = self.tops[:, None, None] + np.arange(self.rows)[None, :, None]
        columns = self.lefts[:, None, None] + np.arange(self.columns)[None, None, :]
        return (rows * width + columns).ravel()

    def cut(self, image: np.ndarray) -> np.ndarray:
        """The patches of an (H, W, C) image, (k, rows, columns, C)."""
        return np.stack([image[t : t + self.rows, c : c + self.columns] for t, c in zip(self.tops, self.lefts)])

    @property
    def inner(self) -> tuple[slice, slice]:
        """The scored rectangle within a patch."""
        return slice(self.margin, self.rows - self.margin), slice(self.margin, self.columns - self.margin)


def place_patches(
    region: tuple[slice, slice], width: int, height: int, count: int, inner: int, margin: int, seed: int
) -> Patches:
    """About ``count`` patches on a stratified grid over ``region`` (the object's rows and
    columns): one drawn at random in each cell of a grid of the region's aspect, every patch
    whole inside the image. A patch larger than the image is refused."""
    side = inner + 2 * margin
    if side > min(width, height):
        raise InputError(f"a tuning patch of {side} pixels does not fit the {width}x{height} image: measure larger")
    rows, columns = region
    top0, top1 = max(rows.start - margin, 0), max(min(rows.stop + margin, height) - side, 0)
    left0, left1 = max(columns.start - margin, 0), max(min(columns.stop + margin, width) - side, 0)
    top1, left1 = max(top1, top0), max(left1, left0)
    span_y, span_x = top1 - top0 + 1, left1 - left0 + 1
    across = max(1, min(span_x, int(round(np.sqrt(count * span_x / span_y)))))
    down = max(1, min(span_y, int(np.ceil(count / across))))
    rng = np.random.default_rng(seed)
    y_edges = np.linspace(top0, top1 + 1, down + 1)
    x_edges = np.linspace(left0, left1 + 1, across + 1)
    ys = np.floor(y_edges[:-1, None] + rng.random((down, across)) * np.diff(y_edges)[:, None]).astype(int)
    xs = np.floor(x_edges[None, :-1] + rng.random((down, across)) * np.diff(x_edges)[None, :]).astype(int)
    ys, xs = np.minimum(ys, height - side).ravel(), np.minimum(xs, width - side).ravel()
    return Patches(ys, xs, side, side, margin)


@dataclass(frozen=True)
class Levels:
    """What the frames are shown at, the same for every candidate (see the module docstring)."""

    log_average: float  # Eq. 3's I_log of the reference content
    dimming: float  # select_feature's factor, both eyes pooled
    key: float  # the thaumatrope's S_key
    fill: float
    gain: float  # the static sum's
    feature_weight: float


def stimulus_levels(scene: Scene, caster, prepared: PreparedVolume) -> dict[str, float]:
    """The brightness match's levels at the scene's own sampling: ``key``, ``fill``, ``gain``,
    ``feature_weight`` (the paper's when ``[thaumatrope] brightness = "paper"``)."""
    settings = scene.pipeline
    levels = {"key": settings.key, "fill": 0.0, "gain": 1.0, "feature_weight": 1.0}
    if settings.brightness != "paper":
        for condition in ("static", "thaumatrope"):
            levels.update(build_stimulus(scene, condition, caster, prepared).record["brightness"]["level"] or {})
    return {name: float(value) for name, value in levels.items()}


def masks_of(cues: np.ndarray, settings: PipelineSettings) -> np.ndarray:
    """The feature mask (Fig. 4(c)) of each patch's cue display values (k, s, s, 3), float64."""
    return np.stack([
        feature_mask(cue, settings.enhancement, settings.mask_sigma, settings.mask_kernel) for cue in cues
    ])


def reference_levels(reference: dict[str, dict[str, np.ndarray]], patches: dict[str, Patches], scene: Scene,
                     brightness: dict[str, float]) -> Levels:
    """:class:`Levels` from the reference patches of both eyes and the match's levels."""
    settings = scene.pipeline
    lights, regions, content_light, feature_light = [], [], 0.0, 0.0
    for eye in EYES:
        inner = (slice(None), *patches[eye].inner)
        content = np.clip(reference[eye]["content"][..., :3], 0.0, 1.0)
        cue = np.clip(reference[eye]["cue"][..., :3], 0.0, 1.0)
        mask = masks_of(cue, settings)[inner]
        sums = dimming_sums(mask, luminance(cue[inner]), luminance(content[inner]))
        content_light, feature_light = content_light + sums[0], feature_light + sums[1]
        lights.append(content[inner].reshape(-1, 3))
        regions.append((reference[eye]["content"][inner][..., 3] > FOREGROUND_OPACITY).ravel())
    pixels, region = np.concatenate(lights), np.concatenate(regions)
    key = log_average(pixels[:, None, :], region[:, None] if region.any() else None, settings.log_delta)
    return Levels(key, dimming_factor(content_light, feature_light), **brightness)


def displayed_frames(content: np.ndarray, cue: np.ndarray, levels: Levels, settings: PipelineSettings,
                     inner: tuple[slice, slice]) -> dict[str, np.ndarray]:
    """Per part (:data:`PARTS`), the displayed images of patches (k, s, s, 4 content and cue
    RGBA, associated colour) on their ``inner`` square, in 8-bit units, float64; the
    thaumatrope's two images are stacked on a last axis (the pixel as content, as feature).

    The stages of ``renderer.stimulus``: display values over black, the mask on the whole
    patch, the feature dimmed by the pooled factor; the static sum with its gain and weight;
    Eq. 3-4 with one key for content and feature, the fill added to the feature's rows before
    the clamp; the fused image in linear light.
    """
    content_rgb = np.clip(content[..., :3], 0.0, 1.0)
    cue_rgb = np.clip(cue[..., :3], 0.0, 1.0)
    mask = masks_of(cue_rgb, settings)
    window = (slice(None), *inner)
    content_rgb, cue_rgb, mask = content_rgb[window], cue_rgb[window], mask[window]
    feature = cue_rgb * (mask * levels.dimming)[..., None]
    static = np.clip(levels.gain * (content_rgb + levels.feature_weight * feature), 0.0, 1.0)
    args = (levels.log_average, levels.key, settings.white, settings.gain)
    mapped_content = scale_channels(content_rgb, mapping_factor(luminance(content_rgb), *args))
    mapped_feature = scale_channels(feature, mapping_factor(luminance(feature), *args))
    if levels.fill > 0:
        mapped_feature = mapped_feature + (levels.fill * (1.0 - mask))[..., None] * mapped_content
    pair = np.clip(np.stack([mapped_content, mapped_feature], axis=-1), 0.0, 1.0)
    fused = time_averaged([pair[..., 0], pair[..., 1]])
    return {
        "traditional": 255.0 * content_rgb,
        "static": 255.0 * static,
        "thaumatrope": 255.0 * pair,
        "fused": 255.0 * fused,
    }


def object_pixels(reference: dict[str, np.ndarray], inner: tuple[slice, slice]) -> np.ndarray:
    """The scored pixels of each patch's inner square: reference content or cue more opaque
    than FOREGROUND_OPACITY, (k, s, s)."""
    window = (slice(None), *inner)
    return (reference["content"][window][..., 3] > FOREGROUND_OPACITY) | (
        reference["cue"][window][..., 3] > FOREGROUND_OPACITY
    )


def patch_errors(shown: dict[str, np.ndarray], exact: dict[str, np.ndarray], scored: np.ndarray
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per part: each patch's summed squared error (mean over channels, and over the two
    frames of the thaumatrope) over its scored pixels, and their number."""
    counts = scored.sum(axis=(1, 2))
    out = {}
    for part in PARTS:
        squared = (np.rint(shown[part]) - exact[part]) ** 2
        per_pixel = squared.reshape(squared.shape[:3] + (-1,)).mean(axis=-1)
        out[part] = ((per_pixel * scored).sum(axis=(1, 2)), counts)
    return out


def pooled(per_eye: list[dict[str, tuple[np.ndarray, np.ndarray]]], confidence: float) -> dict[str, Estimate]:
    """One :class:`Estimate` per part from the patches of both eyes."""
    return {
        part: Estimate.of(np.concatenate([e[part][0] for e in per_eye]), np.concatenate([e[part][1] for e in per_eye]),
                          confidence)
        for part in PARTS
    }


def part_inputs(scene: Scene, prepared: PreparedVolume, lights: dict | None = None) -> dict[str, MarchInputs]:
    """The march inputs of the content and of the cue (Eq. 2's ``beta``), without probes; the
    content's carry the cue's classification and light volume as their cue pass (one march).

    ``lights`` keeps the light volumes between samplings that share them (their classification
    table size: ``scene_light_occlusion`` reads a post-classification table), so that each is
    computed and uploaded once.
    """
    scale = cue_opacity_scale(scene, prepared)
    transfers = {"content": scene.transfer, "cue": scene.transfer.scaled_opacity(scale.beta)}
    unlit = dataclasses.replace(scene, shading=dataclasses.replace(scene.shading, enabled=False))
    out = {}
    for part, transfer in transfers.items():
        inputs = dataclasses.replace(march_inputs(unlit, prepared, transfer), probes=np.zeros((0, 4)))
        if scene.shading.enabled:
            key = (part, POST_TABLE_SIZE if scene.preintegrated else scene.classification_size)
            if lights is None or key not in lights:
                light = scene_light_occlusion(scene, prepared, transfer, inputs.texture_to_world)
                if lights is None:
                    lights = {}
                lights[key] = light
            inputs = dataclasses.replace(inputs, light_occlusion=lights[key])
        out[part] = inputs
    cue = CuePass(out["cue"].classification, out["cue"].light_occlusion)
    out["content"] = dataclasses.replace(out["content"], cue=cue)
    return out


def caster_images(scene: Scene, inputs: dict[str, MarchInputs], caster, eye: str) -> dict[str, np.ndarray]:
    """Content and cue of one eye from the caster (one march), full images."""
    content, _, cue = caster.render_with_cue(inputs["content"], scene.camera, eye)
    return {"content": content, "cue": cue}


def march_clock(caster) -> tuple[str, object]:
    """The clock a march is timed with: process CPU time on a software GL (llvmpipe: the march is
    this process's threads' work, which other load on a shared machine does not add to), wall
    time on a GPU."""
    software = "llvmpipe" in str(caster.ctx.info.get("GL_RENDERER", "")).lower()
    return ("cpu", time.process_time) if software else ("wall", time.perf_counter)


def march_ms(scene: Scene, inputs: dict[str, MarchInputs], caster, eye: str, clock=time.perf_counter) -> float:
    """ms of one content-and-cue march of one eye (read-back included), its textures already uploaded.

    One untimed march first: the caster keeps a few textures, and a round over every candidate
    evicts the others' tables and light volumes, which a stimulus uploads once for both eyes.
    """
    caster.render_with_cue(inputs["content"], scene.camera, eye)
    start = clock()
    caster.render_with_cue(inputs["content"], scene.camera, eye)
    return 1000.0 * (clock() - start)


def reference_patches(scene: Scene, prepared: PreparedVolume, patches: dict[str, Patches],
                      sampling: Sampling | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The float64 reference of content and cue on each eye's patches, RGBA (k, rows, columns, 4)
    each, at ``sampling`` (default :func:`reference_sampling`)."""
    fine = (sampling or reference_sampling()).applied(scene)
    inputs = part_inputs(fine, prepared)
    width = scene.camera.width_px
    out = {}
    for eye, placed in patches.items():
        shape = (len(placed.tops), placed.rows, placed.columns, 4)
        out[eye] = {
            part: render_reference_pixels(march, fine.camera, eye, placed.pixels(width))[0].reshape(shape)
            for part, march in inputs.items()
        }
    return out


def caster_patches(scene: Scene, inputs: dict[str, MarchInputs], caster, patches: dict[str, Patches]
                   ) -> dict[str, dict[str, np.ndarray]]:
    """Content and cue of each eye from the caster (one march per eye), cut into the patches, float64."""
    out = {}
    for eye, placed in patches.items():
        images = caster_images(scene, inputs, caster, eye)
        out[eye] = {part: placed.cut(image).astype(np.float64) for part, image in images.items()}
    return out


def object_regions(scene: Scene, prepared: PreparedVolume, caster) -> dict[str, tuple[slice, slice]]:
    """Per eye, the rows and columns holding the object (content or cue visible) at the scene's sampling."""
    inputs = part_inputs(scene, prepared)
    out = {}
    for eye in EYES:
        images = caster_images(scene, inputs, caster, eye)
        out[eye] = support_region([images["content"][..., 3], images["cue"][..., 3]], 0)
    return out


def patches_for(scene: Scene, regions: dict[str, tuple[slice, slice]], rays: int, seed: int) -> dict[str, Patches]:
    """Each eye's patches: ``rays`` scored pixels (rounded up to whole patches), eyes seeded apart."""
    camera = scene.camera
    count = max(1, int(np.ceil(rays / PATCH_INNER**2)))
    margin = patch_margin(scene.pipeline)
    return {
        eye: place_patches(regions[eye], camera.width_px, camera.height_px, count, PATCH_INNER, margin,
                           2 * seed + number)
        for number, eye in enumerate(EYES)
    }


@dataclass
class Truth:
    """The reference's displayed parts on a set of patches: what every candidate is compared with."""

    patches: dict[str, Patches]
    exact: dict[str, dict[str, np.ndarray]]  # per eye, per part (8-bit, unrounded)
    scored: dict[str, np.ndarray]  # per eye, (k, s, s)

    def errors(self, images: dict[str, dict[str, np.ndarray]], levels: Levels, settings: PipelineSettings,
               confidence: float) -> dict[str, Estimate]:
        """Each part's :class:`Estimate` of a candidate's patches (``caster_patches``)."""
        per_eye = []
        for eye, placed in self.patches.items():
            shown = displayed_frames(images[eye]["content"], images[eye]["cue"], levels, settings, placed.inner)
            per_eye.append(patch_errors(shown, self.exact[eye], self.scored[eye]))
        return pooled(per_eye, confidence)

    def rmse_from(self, other: Truth) -> dict[str, float]:
        """Each part's RMSE (codes) of these frames from ``other``'s on the same patches, over
        ``other``'s scored pixels, both eyes: how far one reference is from another."""
        return other._pooled_rmse(lambda eye, part: self.exact[eye][part] - other.exact[eye][part])

    def floors(self) -> dict[str, float]:
        """The 8-bit floor per part: the displayed reference rounded to 8 bits, against itself."""
        return self._pooled_rmse(lambda eye, part: np.rint(self.exact[eye][part]) - self.exact[eye][part])

    def _pooled_rmse(self, difference) -> dict[str, float]:
        """Each part's RMSE of ``difference(eye, part)`` (k, s, s, channels...) over the scored
        pixels of both eyes, channels averaged per pixel."""
        out = {}
        for part in PARTS:
            squared = total = 0.0
            for eye in self.patches:
                values = difference(eye, part)
                per_pixel = (values**2).reshape(values.shape[:3] + (-1,)).mean(axis=-1)
                squared += float((per_pixel * self.scored[eye]).sum())
                total += float(self.scored[eye].sum())
            out[part] = float(np.sqrt(squared / total)) if total else 0.0
        return out


def truth_of(scene: Scene, prepared: PreparedVolume, patches: dict[str, Patches], brightness: dict[str, float],
             levels: Levels | None = None, sampling: Sampling | None = None) -> tuple[Truth, Levels]:
    """The reference (at ``sampling``, default :func:`reference_sampling`) on ``patches`` and what
    the frames are shown at (``levels``: from this reference unless given)."""
    reference = reference_patches(scene, prepared, patches, sampling)
    levels = levels or reference_levels(reference, patches, scene, brightness)
    exact, scored = {}, {}
    for eye, placed in patches.items():
        exact[eye] = displayed_frames(reference[eye]["content"], reference[eye]["cue"], levels, scene.pipeline,
                                      placed.inner)
        scored[eye] = object_pixels(reference[eye], placed.inner)
    return Truth(patches, exact, scored), levels


@dataclass
class Measurement:
    """One candidate on one scene: its time on the caster and the errors of its displayed parts."""

    sampling: Sampling
    ms: float
    errors: dict[str, Estimate]

    def meets(self, target: float) -> bool:
        """Whether the upper end of every part's interval is within ``target``."""
        return all(e.high <= target for e in self.errors.values())

    def as_dict(self, target: float) -> dict:
        """JSON-ready (``data_schema/tune.schema.json``, ``candidates`` items)."""
        return {
            **dataclasses.asdict(self.sampling),
            "ms": round(self.ms, 3),
            "meets_target": self.meets(target),
            "errors": {
                part: {k: round(v, 4) if isinstance(v, float) else v for k, v in dataclasses.asdict(e).items()}
                for part, e in self.errors.items()
            },
        }


def measure(scene: Scene, prepared: PreparedVolume, caster, samplings: list[Sampling], truth: Truth, levels: Levels,
            confidence: float = DEFAULT_CONFIDENCE, rounds: int = TIMING_ROUNDS, progress=None, tick=None
            ) -> list[Measurement]:
    """Each sampling's displayed errors on ``truth``'s patches, and its time on the caster.

    The error render is each sampling's warm-up; then ``rounds`` timed marches of every
    sampling (:func:`march_ms`, left eye, on :func:`march_clock`), taken in turn so that swings
    in the machine's load hit all alike, and the least of each kept: other work only ever adds time.
    ``progress(measurement)`` is called for each once it is measured; ``tick(done, more)`` counts
    the work: ``tick(0, n)`` first with the renders to come, then ``tick(1, 0)`` after each.
    """
    tick = tick or (lambda done, more: None)
    tick(0, len(samplings) * (1 + rounds))
    lights: dict = {}
    _, clock = march_clock(caster)
    prepared_inputs = []
    out = []
    for sampling in samplings:
        candidate = sampling.applied(scene)
        inputs = part_inputs(candidate, prepared, lights)
        images = caster_patches(candidate, inputs, caster, truth.patches)
        prepared_inputs.append((candidate, inputs))
        out.append(Measurement(sampling, float("inf"), truth.errors(images, levels, scene.pipeline, confidence)))
        tick(1, 0)
    for _ in range(rounds):
        for measurement, (candidate, inputs) in zip(out, prepared_inputs):
            measurement.ms = min(measurement.ms, march_ms(candidate, inputs, caster, "left", clock))
            tick(1, 0)
    if progress is not None:
        for measurement in out:
            progress(measurement)
    return out


def choose(measurements: list[Measurement], target: float) -> tuple[Measurement | None, Measurement | None]:
    """The cheapest measurement meeting ``target``, and the next cheaper one (which fails)."""
    by_time = sorted(measurements, key=lambda m: m.ms)
    chosen = next((m for m in by_time if m.meets(target)), None)
    if chosen is None:
        return None, None
    cheaper = [m for m in by_time if m.ms < chosen.ms]
    return chosen, (cheaper[-1] if cheaper else None)


def fingerprint(scene: Scene) -> str:
    """What a tuning depends on besides the sampling: every setting but the sampling, size, name,
    probes and the traditional stimulus's gain; the volume by its file's name, not where this
    checkout finds it."""
    settings = scene.settings()
    for key in ("name", "probes"):
        settings.pop(key)
    if "path" in settings["volume"]:
        settings["volume"] = {**settings["volume"], "path": Path(settings["volume"]["path"]).name}
    settings["render"] = {"jitter_seed": settings["render"]["jitter_seed"]}
    for key in ("preintegrated", "table_size"):
        settings["transfer_function"].pop(key)
    settings["thaumatrope"].pop("traditional_gain")  # the traditional's brightness, not the sampling's error
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass


@dataclass
class TuneResult:
    """What ``tune`` measured on one scene and what it chose."""

    scene: Scene
    target: float
    confidence: float
    size: tuple[int, int]
    rays: int  # scored pixels per eye
    seed: int
    floors: dict[str, float]
    levels: Levels
    patches: int  # per eye
    measurements: list[Measurement]
    chosen: Measurement | None
    next_cheaper: Measurement | None
    check: dict[str, Estimate] | None  # the chosen sampling on fresh patches
    dropped: list[Measurement]  # cheaper choices that failed the check
    clock: str = "wall"  # what ``ms`` counts: "cpu" (process, software GL) or "wall"

    def record(self) -> dict:
        """JSON-ready (``data_schema/tune.schema.json``)."""
        current = Sampling.of(self.scene)
        return {
            "scene": self.scene.name,
            "fingerprint": fingerprint(self.scene),
            "target_rmse": self.target,
            "confidence": self.confidence,
            "size": list(self.size),
            "rays": self.rays,
            "patches": {"per_eye": self.patches, "inner": PATCH_INNER, "margin": patch_margin(self.scene.pipeline)},
            "seed": self.seed,
            "clock": self.clock,
            "levels": {k: round(v, 6) for k, v in dataclasses.asdict(self.levels).items()},
            "floor": {part: round(v, 4) for part, v in self.floors.items()},
            "scene_sampling": dataclasses.asdict(current),
            "chosen": None if self.chosen is None else dataclasses.asdict(self.chosen.sampling),
            "next_cheaper": None if self.next_cheaper is None else dataclasses.asdict(self.next_cheaper.sampling),
            "check_fresh_patches": None
            if self.check is None
            else {part: round(e.high, 4) for part, e in self.check.items()},
            "candidates": [m.as_dict(self.target) for m in self.measurements],
        }


def checked_choice(measurements: list[Measurement], target: float, confidence: float, fresh: Truth, levels: Levels,
                   scene: Scene, prepared: PreparedVolume, caster
                   ) -> tuple[Measurement | None, dict[str, Estimate] | None, list[Measurement]]:
    """The cheapest of ``measurements`` that meets ``target`` and does again on the ``fresh``
    patches, its estimates there, and the cheaper ones that met it and failed there."""
    dropped = []
    for candidate in sorted((m for m in measurements if m.meets(target)), key=lambda m: m.ms):
        applied = candidate.sampling.applied(scene)
        images = caster_patches(applied, part_inputs(applied, prepared), caster, fresh.patches)
        estimates = fresh.errors(images, levels, scene.pipeline, confidence)
        if all(e.high <= target for e in estimates.values()):
            return candidate, estimates, dropped
        dropped.append(candidate)
    return None, None, dropped


def tune(
    scene: Scene,
    caster,
    target: float = DEFAULT_ERROR,
    rays: int = DEFAULT_RAYS,
    seed: int = 0,
    confidence: float = DEFAULT_CONFIDENCE,
    samplings: list[Sampling] | None = None,
    prepared: PreparedVolume | None = None,
    rounds: int = TIMING_ROUNDS,
    progress=None,
    finer: list[Sampling] | None = None,
    tick=None,
) -> TuneResult:
    """Measure every candidate on ``scene`` (at its camera's size), choose, and check the choice
    on fresh patches. When none holds, the ``finer`` ones (default: :func:`candidates` at
    :data:`FINER_STEPS` when ``samplings`` is not given) are measured and chosen from in turn.
    ``progress`` and ``tick``: as :func:`measure`'s."""
    prepared = prepared or prepare_volume(scene)
    camera = scene.camera
    if finer is None:
        finer = [] if samplings is not None else candidates(FINER_STEPS)
    samplings = list(samplings or candidates())
    if Sampling.of(scene) not in samplings + finer:
        samplings.append(Sampling.of(scene))  # the scene's own sampling is always measured
    regions = object_regions(scene, prepared, caster)
    brightness = stimulus_levels(scene, caster, prepared)
    patches = patches_for(scene, regions, rays, seed)
    truth, levels = truth_of(scene, prepared, patches, brightness)
    fresh: list[Truth] = []  # the check's patches, made once a candidate meets the target

    def checked(batch: list[Measurement]) -> tuple[Measurement | None, dict[str, Estimate] | None, list[Measurement]]:
        if not any(m.meets(target) for m in batch):
            return None, None, []
        if not fresh:
            fresh.append(truth_of(scene, prepared, patches_for(scene, regions, rays, seed + 1), brightness, levels)[0])
        return checked_choice(batch, target, confidence, fresh[0], levels, scene, prepared, caster)

    measurements = measure(scene, prepared, caster, samplings, truth, levels, confidence, rounds, progress, tick)
    chosen, check, dropped = checked(measurements)
    if chosen is None and finer:
        more = measure(scene, prepared, caster, finer, truth, levels, confidence, rounds, progress, tick)
        measurements = measurements + more
        chosen, check, failed = checked(more)
        dropped += failed
    next_cheaper = None
    if chosen is not None:
        cheaper = sorted((m for m in measurements if m.ms < chosen.ms), key=lambda m: m.ms)
        next_cheaper = cheaper[-1] if cheaper else None
    per_eye = len(patches["left"].tops)
    return TuneResult(scene, target, confidence, (camera.width_px, camera.height_px), per_eye * PATCH_INNER**2, seed,
                      truth.floors(), levels, per_eye, measurements, chosen, next_cheaper, check, dropped,
                      march_clock(caster)[0])


def estimated_error(scene: Scene, caster, prepared: PreparedVolume | None = None, rays: int = ESTIMATE_RAYS
                    ) -> dict[str, Estimate]:
    """The scene's own sampling measured as ``tune`` measures a candidate, on fewer patches
    (``rays`` scored pixels per eye) and at the paper's levels (no brightness match: the
    estimate of an untuned scene stays cheap)."""
    prepared = prepared or prepare_volume(scene)
    settings = scene.pipeline
    brightness = {"key": settings.key, "fill": 0.0, "gain": 1.0, "feature_weight": 1.0}
    inputs = part_inputs(scene, prepared)
    whole = {eye: caster_images(scene, inputs, caster, eye) for eye in EYES}  # one march per eye serves both
    regions = {eye: support_region([whole[eye]["content"][..., 3], whole[eye]["cue"][..., 3]], 0) for eye in EYES}
    patches = patches_for(scene, regions, rays, 0)
    truth, levels = truth_of(scene, prepared, patches, brightness)
    images = {
        eye: {part: patches[eye].cut(image).astype(np.float64) for part, image in whole[eye].items()} for eye in EYES
    }
    return truth.errors(images, levels, settings, DEFAULT_CONFIDENCE)


def chart(result: TuneResult, path: Path) -> Path:
    """Speed against accuracy, one panel per displayed part: every candidate with its interval,
    target and floor, the choice marked."""
    import matplotlib.ticker
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    plain = matplotlib.ticker.FuncFormatter(lambda value, _: f"{value:g}")
    figure = Figure(figsize=(5 * len(PARTS), 4.4))  # no pyplot: nothing process-wide is chosen
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(PARTS), sharey=True)
    series = sorted(
        {(m.sampling.preintegrated, m.sampling.table_size, m.sampling.termination) for m in result.measurements}
    )
    for axis, part in zip(axes, PARTS):
        for preintegrated, size, stop in series:
            points = sorted(
                (
                    m
                    for m in result.measurements
                    if (m.sampling.preintegrated, m.sampling.table_size, m.sampling.termination)
                    == (preintegrated, size, stop)
                ),
                key=lambda m: m.sampling.step,
            )
            x = [m.ms for m in points]
            y = [max(m.errors[part].rmse, 1e-2) for m in points]
            low = [max(y_i - max(m.errors[part].low, 1e-2), 0) for y_i, m in zip(y, points)]
            high = [m.errors[part].high - y_i for y_i, m in zip(y, points)]
            label = f"{'pre-integrated' if preintegrated else 'post-classified'} {size}, stop {stop:g}"
            axis.errorbar(x, y, yerr=[low, high], marker="o", markersize=3, capsize=2, linewidth=1, label=label)
            for m, x_i, y_i in zip(points, x, y):
                axis.annotate(f"{m.sampling.step:g}", (x_i, y_i), textcoords="offset points", xytext=(3, 3), fontsize=6)
        axis.axhline(result.target, color="black", linewidth=1, label=f"target {result.target:g}")
        axis.axhline(result.floors[part], color="grey", linestyle="--", linewidth=1, label="8-bit floor")
        for marked, style, name in (
            (result.chosen, {"marker": "*", "s": 220, "color": "gold", "edgecolors": "black"}, "chosen"),
            (
                result.next_cheaper,
                {"marker": "X", "s": 120, "color": "red", "edgecolors": "black"},
                "next cheaper (fails)",
            ),
        ):
            if marked is not None:
                axis.scatter([marked.ms], [max(marked.errors[part].rmse, 1e-2)], zorder=5, label=name, **style)
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.xaxis.set_major_formatter(plain)
        axis.xaxis.set_minor_formatter(plain)
        axis.yaxis.set_major_formatter(plain)
        axis.set_xlabel(f"ms per eye ({result.clock}), content and cue, one march")
        axis.set_title(part)
        axis.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMSE of the displayed 8-bit frames over the object (codes)")
    axes[-1].legend(fontsize=6, loc="upper right")
    width, height = result.size
    figure.suptitle(
        f"{result.scene.name}, {width}x{height}, {result.patches} patches per eye: speed against accuracy "
        "(labels: step in voxels)"
    )
    figure.tight_layout()
    write_atomically(path, lambda partial: figure.savefig(partial, dpi=100, format="png"))
    return path


def write_choice(scene_path: Path, sampling: Sampling, record_name: str, target: float) -> None:
    """Write the sampling into the scene file, keeping its comments and order; name the record.

    ``[render] step``, ``early_termination`` and ``tuning``; ``[transfer_function] preintegrated``
    and ``table_size``. Missing tables are added at the end. The scene file is changed in place
    (:func:`~thaumatrope.output.write_in_place`): its mode, owner and hard links stay; a link, a
    read-only file or one that is not a regular file is refused (``tune --write`` checks it
    before measuring, with :func:`~thaumatrope.output.check_in_place`).
    """
    import tomlkit  # here: tomlkit is 10 ms of --help, and only --write needs it

    from renderer.inputs import read_text
    from thaumatrope.output import write_in_place

    document = tomlkit.parse(read_text(scene_path, "scene file"))
    note = f"chosen by `thaumatrope tune` (target RMSE {target:g})"
    transfer = document.setdefault("transfer_function", tomlkit.table())
    render = document.setdefault("render", tomlkit.table())
    for table, key, value in (
        (transfer, "preintegrated", sampling.preintegrated),
        (transfer, "table_size", sampling.table_size),
        (render, "step", sampling.step),
        (render, "early_termination", sampling.termination),
    ):
        item = tomlkit.item(value)
        item.comment(note)
        item.trivia.comment_ws = "  "
        table[key] = item
    render["tuning"] = record_name
    write_in_place(scene_path, tomlkit.dumps(document))


def read_record(path: Path) -> dict:
    """A tune record, validated."""
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: tune record not found (run `thaumatrope tune SCENE --write`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"{path}: cannot read tune record ({error})") from None
    validate(record, "tune", str(path))
    return record


def sampling_warning(scene: Scene, caster_factory=None) -> str | None:
    """One line when the scene's sampling misses its tuned target or costs over 2x the tuned choice.

    A tuned scene: cheap, reads the tune record the scene names (``[render] tuning``) and
    measures nothing. An untuned scene: None, or with ``caster_factory`` (``stimulus`` gives
    it) the displayed error of its sampling estimated on a few patches
    (:func:`estimated_error`), and a line when it misses ``DEFAULT_ERROR``. None when the
    sampling is within target and cost. ``stimulus`` and ``prepare`` print it.
    """
    fix = f"run `thaumatrope tune {scene.source or scene.name} --write`"
    if scene.tuning is None:
        camera = scene.camera
        if caster_factory is None or min(camera.width_px, camera.height_px) < PATCH_INNER + 2 * patch_margin(
            scene.pipeline
        ):
            return None  # nothing to measure with, or an image smaller than a patch
        try:
            estimates = estimated_error(scene, caster_factory())
        except InputError:
            return None  # a scene the stimulus refuses: it names the problem itself
        worst, part = max((e.high, part) for part, e in estimates.items())
        if worst <= DEFAULT_ERROR:
            return None
        return (f"untuned sampling {Sampling.of(scene).label}: its {part} frames are estimated up to {worst:.2f} codes "
                f"RMSE from the reference, over the target {DEFAULT_ERROR:g}; {fix}")
    try:
        record = read_record(scene.tuning)
    except InputError as error:
        return f"{error}; {fix}"
    if record["fingerprint"] != fingerprint(scene):
        return f"the scene changed since its sampling was tuned ({scene.tuning.name}); {fix}"
    current = dataclasses.asdict(Sampling.of(scene))
    same = lambda row: all(row[key] == value for key, value in current.items())
    row = next((row for row in record["candidates"] if same(row)), None)
    if row is None:
        return f"sampling {Sampling(**current).label} was not measured by the tune record {scene.tuning.name}; {fix}"
    target = record["target_rmse"]
    if not row["meets_target"]:
        worst = max(estimate["high"] for estimate in row["errors"].values())
        return (
            f"sampling {Sampling(**current).label} misses the target RMSE {target:g} (up to {worst:.2f} codes); {fix}"
        )
    chosen = record["chosen"]
    chosen_row = (
        None
        if chosen is None
        else next((r for r in record["candidates"] if all(r[k] == v for k, v in chosen.items())), None)
    )
    if chosen_row is not None and row["ms"] > COST_RATIO_WARNING * chosen_row["ms"]:
        return (f"sampling {Sampling(**current).label} costs {row['ms'] / chosen_row['ms']:.1f}x the tuned choice "
                f"({Sampling(**chosen).label}); {fix}")
    return None
