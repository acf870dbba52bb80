"""What the editor renders and evaluates for the scene under edit, apart from any window: the
view (mono, anaglyph or side by side, at preview or full resolution), the value histogram, the
probe rules, the three conditions with their brightness figures, and saving.

It is a client of the renderer's public library, as the commands are: the loaded volume is
kept while the scene's ``[volume]`` and ``[window]`` stay the same, and everything else is
derived from the :class:`~renderer.scene.Scene` anew.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from renderer.probe_rules import probe_view, scene_probe_problems
from renderer.raycast import GpuRayCaster
from renderer.render import (
    PreparedVolume,
    light_receiver_offset,
    march_inputs,
    prepare_volume,
    render_stereo,
    to_display_rgb,
)
from renderer.scene import Scene, scene_from_dict
from renderer.stimulus import CONDITIONS, anaglyph, build_stimulus
from renderer.volume import check_values
from thaumatrope.errors import InputError
from thaumatrope.output import write_atomically

#: Eye-image size while an edit is under way (a drag): the full size follows when it stops.
PREVIEW_SIZE = (512, 384)
#: The coarsest sample distance (voxels) of a preview: a scene sampled finer is previewed at this
#: step while an edit is under way (opacity-corrected, so the picture keeps its brightness), as
#: VTK's ray casters lengthen their sample distance during interaction (AutoAdjustSampleDistances).
PREVIEW_STEP = 1.0
#: Bins of the value histogram under the transfer function.
HISTOGRAM_BINS = 128


def resized(scene: Scene, size: tuple[int, int]) -> Scene:
    """``scene`` with eye images of ``size`` (width, height) pixels on the same screen."""
    return dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width_px=size[0], height_px=size[1]))


def preview_scene(scene: Scene) -> Scene:
    """``scene`` as a preview renders it: ``PREVIEW_SIZE`` eye images, sampled at most every ``PREVIEW_STEP`` voxels."""
    return dataclasses.replace(resized(scene, PREVIEW_SIZE), step_voxels=max(scene.step, PREVIEW_STEP))


def unshaded(scene: Scene) -> Scene:
    """``scene`` without its light."""
    return dataclasses.replace(scene, shading=dataclasses.replace(scene.shading, enabled=False))


def shown_image(images: dict[str, np.ndarray], layout: str) -> np.ndarray:
    """Both eye images as the editor shows them: a red-cyan anaglyph, row-interleaved (even rows
    the left eye, as a passive polarised display shows them), or side by side, each squeezed to
    half width (as a side-by-side 3D display takes them)."""
    left, right = to_display_rgb(images["left"]), to_display_rgb(images["right"])
    if layout == "anaglyph":
        return anaglyph(left, right)
    if layout == "rows":
        rows = left.copy()
        rows[1::2] = right[1::2]
        return rows
    return np.concatenate([left[:, ::2], right[:, ::2]], axis=1)


class EditorSession:
    """Renders and evaluates an editor's scene; ``invalidate`` after every edit."""

    def __init__(self, editor) -> None:
        self.editor = editor
        self.caster: GpuRayCaster | None = None
        self._prepared: tuple[str, PreparedVolume] | None = None
        self.view: np.ndarray | None = None
        self.view_note = ""
        self.probe_verdict: list[str] | None = None
        self.condition_frames: dict[str, list[np.ndarray]] = {}
        self.condition_notes: dict[str, list[str]] = {}
        self._light = None  # the light volume of the last full render (previews reuse it)

    def attach(self, ctx) -> None:
        """Render with the window's OpenGL context (``None``: a headless one of its own)."""
        self.caster = GpuRayCaster(ctx)

    def invalidate(self) -> None:
        """The scene changed: what was evaluated for it is stale."""
        self.probe_verdict = None

    def prepared(self) -> PreparedVolume:
        """The scene's volume, windowed (loaded again only when ``[volume]`` or ``[window]`` changed)."""
        scene = self.editor.scene()
        key = json.dumps([scene.volume, scene.window], sort_keys=True)
        if self._prepared is None or self._prepared[0] != key:
            self._prepared = (key, prepare_volume(scene))
        return self._prepared[1]

    def probe_view(self):
        """The scene as the probe rules (and picking) see it."""
        return probe_view(self.editor.scene(), self.prepared())

    def histogram(self) -> tuple[np.ndarray, np.ndarray]:
        """Voxel counts of the windowed values in ``HISTOGRAM_BINS`` bins over [0, 1], and the bin edges."""
        values = self.prepared().values
        check_values(values)
        return np.histogram(values, bins=HISTOGRAM_BINS, range=(0.0, 1.0))

    def render_view(self, full: bool, layout: str) -> float:
        """Render the eyes ``layout`` shows (the left one alone for mono) at the scene's size when
        ``full``, else at ``PREVIEW_SIZE``, into :attr:`view`; the seconds it took.

        A preview (an edit under way) samples at most every ``PREVIEW_STEP`` voxels, and a shaded
        scene keeps the light volume of the last full render, as volume renderers lower their
        quality while the user drags: the light volume is most of a preview's cost (60% for
        Bonsai A); the full render follows once the scene is still."""
        scene = self.editor.scene() if full else preview_scene(self.editor.scene())
        start = time.perf_counter()
        prepared = self.prepared()
        if full or self._light is None or not scene.shading.enabled:
            inputs = march_inputs(scene, prepared)
            self._light = inputs.light_occlusion
        else:
            inputs = march_inputs(unshaded(scene), prepared)
            offset = light_receiver_offset(scene, prepared, inputs.texture_to_world, inputs.step_mm)
            inputs = dataclasses.replace(inputs, light_occlusion=self._light, light_offset=offset)
        if layout == "mono":
            self.view = to_display_rgb(self.caster.render(inputs, scene.camera, "left")[0])
        else:
            self.view = shown_image(render_stereo(scene, inputs, self.caster).images, layout)
        seconds = time.perf_counter() - start
        size = f"{scene.camera.width_px}x{scene.camera.height_px}"
        self.view_note = f"{layout}, {size} per eye, {seconds * 1000:.0f} ms" + ("" if full else " (preview)")
        return seconds

    def evaluate_probes(self) -> list[str]:
        """The probe rules' verdict on the scene: one line per problem, empty when every rule passes."""
        scene = self.editor.scene()
        self.probe_verdict = (
            ["the scene has no probes yet"] if scene.probes is None else scene_probe_problems(scene, self.prepared())
        )
        return self.probe_verdict

    def render_conditions(self, size: tuple[int, int]) -> None:
        """Left-eye frames of the three conditions at ``size``, with their brightness figures."""
        scene = resized(self.editor.scene(), size)
        prepared = self.prepared()
        self.condition_frames, self.condition_notes = {}, {}
        for condition in CONDITIONS:
            stimulus = build_stimulus(scene, condition, self.caster, prepared)
            self.condition_frames[condition] = [frame / 255.0 if frame.dtype == np.uint8 else frame
                                                for frame in stimulus.frames["left"]]
            self.condition_notes[condition] = condition_figures(stimulus.record)

    def save(self, path: Path) -> str:
        """Validate, write (atomically) and render the scene once to confirm; one line saying how it went."""
        text = self.editor.text()
        try:
            import tomllib

            scene = scene_from_dict(tomllib.loads(text), source=path)
            write_atomically(path, text)
        except InputError as error:
            return f"not saved: {error}"
        self.editor.mark_saved()
        problems = scene_probe_problems(scene, self.prepared()) if scene.probes is not None else ["no probes"]
        render_stereo(resized(scene, PREVIEW_SIZE), march_inputs(scene, self.prepared()), self.caster)
        if problems:
            return f"saved {path}; it renders, but {len(problems)} probe problem(s): {problems[0]}"
        return f"saved {path}; it renders and every probe rule passes"


def condition_figures(record: dict) -> list[str]:
    """Lines of a stimulus record's brightness and modulation figures, as the editor lists them
    under a condition (those the record holds)."""
    brightness = record.get("brightness", {})
    lines = []
    if (ratio := brightness.get("luminance_ratio")) is not None:
        lines.append(f"luminance {ratio:.3f}x traditional")
    if (gap := brightness.get("lightness_gap")) is not None:
        lines.append(f"L* gap {gap:+.1%}")
    if isinstance(modulation := brightness.get("modulation"), dict) and modulation.get("both"):
        share = brightness.get("modulation_share")
        lines.append(f"modulation {modulation['both']:.2f}" + (f" ({share:.0%} of paper)" if share else ""))
    if isinstance(contrast := brightness.get("feature_contrast"), dict) and contrast.get("both") is not None:
        lines.append(f"feature contrast {contrast['both']:.2f}")
    if not brightness.get("within_tolerance", True):
        lines.append("OUT of tolerance" + (f": {brightness['note']}" if brightness.get("note") else ""))
    return lines
