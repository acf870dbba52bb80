"""The paper's method figures and the brightness table (the library behind ``thaumatrope figures`` and ``brightness``).

``figures`` regenerates, for any scene and one eye, the panels of the paper's Figs. 1, 3, 4, 5
and 6 as PNG files, from the stages the stimuli are made with (``renderer.stimulus``,
``renderer.thaumatrope``), so that the method can be checked by eye:

- Fig. 1: the content, the additional cue (opacity scaled by Eq. 2's ``beta``), the selected
  feature, and the two thaumatrope frames.
- Fig. 3: the scene without probes at ``beta = 1``, ``beta = 2``, and at the ``beta`` of 10% and
  2% penetration.
- Fig. 4: the cue, its gradient magnitude (normalised to its maximum), the mask, the feature.
- Fig. 5: content (left) beside selected feature (right), tone-mapped with keys 0.1, 0.6, 0.25.
- Fig. 6: the two thaumatrope frames, exactly as ``build_stimulus`` makes them (probes painted).

Each distinct image is rendered once: Fig. 3 reuses the cue (and, for a scene without probes,
the content) where its ``beta`` is the same. ``brightness`` tabulates per scene and
brightness mode (``paper``, ``linear``, ``perceptual``) the static and thaumatrope stimuli
against the traditional one: time-averaged luminance and ``L*`` ratios, clipped share, the
level the mode chose and whether the stimulus is within tolerance; ``--figure`` draws it.

matplotlib is imported inside the function that draws, so that ``renderer.cli`` (which
imports this module for its defaults) keeps ``thaumatrope --help`` quick.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import time
from pathlib import Path

import numpy as np

from renderer.brightness import CLIPPING_TOLERANCE, LUMINANCE_TOLERANCE, MODULATION_FLOOR, brightness_level
from renderer.render import PreparedVolume, march_inputs, prepare_volume, to_display_rgb
from renderer.scene import Scene
from renderer.stimulus import (
    build_stimulus,
    content_key,
    cue_opacity_scale,
    render_intermediates,
    thaumatrope_frames,
)
from renderer.thaumatrope import gradient_magnitude, tone_map
from thaumatrope.errors import InputError
from thaumatrope.output import ensure_folder, write_atomically

#: Fig. 3's panels: file stem -> ("beta", opacity scale) or ("eta", penetration).
OPACITY_PANELS = {
    "fig3a_beta1": ("beta", 1.0),
    "fig3b_beta2": ("beta", 2.0),
    "fig3c_eta10": ("eta", 0.10),
    "fig3d_eta2": ("eta", 0.02),
}
#: Fig. 5's panels: file stem -> the key ``S_key`` of Eq. 3.
KEY_PANELS = {"fig5a_key0.1": 0.1, "fig5b_key0.6": 0.6, "fig5c_key0.25": 0.25}
#: Brightness CSV columns (one row per scene and mode): CSV name -> Markdown heading.
BRIGHTNESS_COLUMNS = {
    "scene": "scene",
    "mode": "mode",
    "static_luminance": "static L/L_trad",
    "static_lightness": "static L*/L*_trad",
    "static_clipped": "static clipped",
    "static_gain": "static gain",
    "static_feature_weight": "static feature weight",
    "static_feature_contrast": "static feature contrast",
    "static_strategy": "static lever",
    "static_within": "static in tolerance",
    "thaumatrope_luminance": "thaumatrope L/L_trad",
    "thaumatrope_lightness": "thaumatrope L*/L*_trad",
    "thaumatrope_clipped": "thaumatrope clipped",
    "thaumatrope_key": "thaumatrope key",
    "thaumatrope_fill": "thaumatrope fill",
    "thaumatrope_modulation": "thaumatrope modulation",
    "thaumatrope_paper_modulation": "paper modulation",
    "thaumatrope_modulation_share": "modulation / paper",
    "thaumatrope_feature_contrast": "thaumatrope feature contrast",
    "thaumatrope_strategy": "thaumatrope lever",
    "thaumatrope_within": "thaumatrope in tolerance",
    "traditional_gain": "traditional gain",
    "note": "notes",
}
BRIGHTNESS_MODES_SHOWN = ("paper", "linear", "perceptual")

def resized(scene: Scene, width: int | None, height: int | None) -> Scene:
    """The scene rendered at ``width`` x ``height`` pixels (each kept where None)."""
    camera = scene.camera
    width = camera.width_px if width is None else width
    height = camera.height_px if height is None else height
    return dataclasses.replace(scene, camera=dataclasses.replace(camera, width_px=width, height_px=height))


def with_pipeline(scene: Scene, **changes) -> Scene:
    """The scene with some ``[thaumatrope]`` settings replaced."""
    return dataclasses.replace(scene, pipeline=dataclasses.replace(scene.pipeline, **changes))


def panel_beta(scene: Scene, prepared: PreparedVolume, kind: str, value: float) -> float:
    """A Fig. 3 panel's opacity scale: given, or Eq. 2's for the penetration given."""
    return value if kind == "beta" else cue_opacity_scale(with_pipeline(scene, penetration=value), prepared).beta


def opacity_scaled_image(scene: Scene, prepared: PreparedVolume, caster, beta: float, eye: str) -> np.ndarray:
    """One eye of the scene with opacities scaled by ``beta``, without probes (as the cue is made)."""
    inputs = dataclasses.replace(
        march_inputs(scene, prepared, scene.transfer.scaled_opacity(beta)), probes=np.zeros((0, 4))
    )
    return to_display_rgb(caster.render(inputs, scene.camera, eye)[0])


def grey(values: np.ndarray) -> np.ndarray:
    """A single-channel image in [0, 1] as RGB."""
    return np.repeat(np.asarray(values)[..., None], 3, axis=-1)


def figure_panels(scene: Scene, caster, eye: str, progress) -> tuple[dict[str, np.ndarray], dict]:
    """Every panel (file stem -> RGB image in [0, 1]) and a record of betas, keys, timings and warnings."""
    progress.set_postfix_str("volume")
    prepared = prepare_volume(scene)
    progress.update()
    progress.set_postfix_str("content and cue")
    parts = render_intermediates(scene, caster, prepared)
    progress.update()
    timings = {"prepare_volume_s": prepared.seconds, **parts.timings}
    content, cue, mask, feature = parts.content[eye], parts.cue[eye], parts.mask[eye], parts.feature[eye]

    rendered = {parts.scale.beta: cue}
    if scene.probes is None:
        rendered[1.0] = content
    betas = {}
    panels = {}
    skipped = []
    for stem, (kind, value) in OPACITY_PANELS.items():
        progress.set_postfix_str(stem)
        try:
            betas[stem] = beta = panel_beta(scene, prepared, kind, value)
        except InputError as error:  # Eq. 2 breaks at this penetration (e.g. under one step): no panel
            betas[stem] = None
            skipped.append(f"{stem} not written: {error}")
            progress.update()
            continue
        if beta not in rendered:
            start = time.perf_counter()
            rendered[beta] = opacity_scaled_image(scene, prepared, caster, beta, eye)
            timings[f"render_{stem}_s"] = time.perf_counter() - start
        panels[stem] = rendered[beta]
        progress.update()

    progress.set_postfix_str("mapping and fusion")
    start = time.perf_counter()
    gradient = gradient_magnitude(cue)
    gradient_max = float(gradient.max())
    log_avg = content_key(parts, scene.pipeline)
    match = brightness_level(parts, scene.pipeline, "thaumatrope", log_avg)  # as build_stimulus shows it
    level, key_note = match.level, match.note
    key = level["key"]
    frames = thaumatrope_frames(parts, scene.pipeline, key, log_avg, level["fill"])[eye]
    settings = scene.pipeline
    for stem, panel_key in KEY_PANELS.items():
        mapped = [tone_map(image, log_avg, panel_key, settings.white, settings.gain) for image in (content, feature)]
        panels[stem] = np.concatenate(mapped, axis=1)
    panels.update(
        {
            "fig1a_content": content,
            "fig1b_cue": cue,
            "fig1c_selected_feature": feature,
            "fig1d_frame1": frames[0],
            "fig1d_frame2": frames[1],
            "fig4a_cue": cue,
            "fig4b_gradient_magnitude": grey(gradient / gradient_max if gradient_max > 0 else gradient),
            "fig4c_mask": grey(mask),
            "fig4d_selected_feature": feature,
            "fig6a_frame1": frames[0],
            "fig6b_frame2": frames[1],
        }
    )
    timings["mapping_and_fusion_s"] = time.perf_counter() - start
    progress.update()
    record = {
        "scene": scene.name,
        "eye": eye,
        "size_px": [scene.camera.width_px, scene.camera.height_px],
        "beta": {"cue": parts.scale.beta, **betas},
        "penetration": {
            "cue": settings.penetration,
            **{stem: value for stem, (kind, value) in OPACITY_PANELS.items() if kind == "eta"},
        },
        "opacity_scale": dataclasses.asdict(parts.scale),
        "key": {"fig1d_fig6": key, **KEY_PANELS},
        "content_log_average": log_avg,
        "gradient_magnitude_max": gradient_max,
        "timings_s": timings,
        "warnings": parts.warnings + ([key_note] if key_note else []) + skipped,
    }
    return panels, record


def brightness_rows(scene: Scene, caster, modes: tuple[str, ...], progress) -> list[dict]:
    """One row per mode: the scene's static and thaumatrope stimuli against its traditional one."""
    prepared = prepare_volume(scene)
    rows = []
    for mode in modes:
        row: dict = {"scene": scene.name, "mode": mode}
        notes = []
        for condition in ("static", "thaumatrope"):
            progress.set_postfix_str(f"{scene.name} {mode} {condition}")
            brightness = build_stimulus(with_pipeline(scene, brightness=mode), condition, caster, prepared).record[
                "brightness"
            ]
            level = brightness["level"]
            contrast = brightness["feature_contrast"]
            row.update({
                f"{condition}_luminance": brightness["luminance_ratio"],
                f"{condition}_lightness": brightness["lightness_ratio"],
                f"{condition}_clipped": brightness["clipped_share"],
                **{f"{condition}_{name}": value for name, value in level.items()},
                f"{condition}_feature_contrast": None if contrast is None else contrast["both"],
                f"{condition}_strategy": brightness["strategy"],
                f"{condition}_within": brightness["within_tolerance"],
                "traditional_gain": brightness["traditional_gain"],
            })
            if condition == "thaumatrope":
                row.update({
                    "thaumatrope_modulation": brightness["modulation"]["both"],
                    "thaumatrope_paper_modulation": brightness["paper_modulation"],
                    "thaumatrope_modulation_share": brightness["modulation_share"],
                })
            if brightness["note"]:
                notes.append(f"{condition}: {brightness['note']}")
            progress.update()
        row["note"] = "; ".join(notes)
        rows.append(row)
    return rows


def wide_table(rows: list[dict], modes: tuple[str, ...]) -> str:
    """Markdown: one line per scene, the modes side by side (luminance ratio and clipped share
    of static and thaumatrope each)."""
    parts = [
        ("static_luminance", "sta L"),
        ("static_clipped", "sta clip"),
        ("thaumatrope_luminance", "tha L"),
        ("thaumatrope_clipped", "tha clip"),
    ]
    columns = {"scene": "scene"}
    by_scene: dict[str, dict] = {}
    for row in rows:
        wide = by_scene.setdefault(row["scene"], {"scene": row["scene"]})
        for name, _ in parts:
            wide[f"{row['mode']}_{name}"] = row[name]
    for mode in modes:
        columns.update({f"{mode}_{name}": f"{mode} {label}" for name, label in parts})
    return markdown_table(list(by_scene.values()), columns)


def brightness_figure(path: Path, rows: list[dict], modes: tuple[str, ...]) -> None:
    """Bars per scene and mode: luminance ratio (the 5% band shaded) and clipped share, static and thaumatrope."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scenes = list(dict.fromkeys(row["scene"] for row in rows))
    lookup = {(row["scene"], row["mode"]): row for row in rows}
    figure = Figure(figsize=(12, 7), constrained_layout=True)  # no pyplot: nothing process-wide is chosen
    FigureCanvasAgg(figure)
    axes = figure.subplots(2, 2, sharex=True)
    positions = np.arange(len(scenes))
    width = 0.8 / len(modes)
    for column, condition in enumerate(("static", "thaumatrope")):
        for line, (field, label) in enumerate(
            (("luminance", "L / L_trad (time average)"), ("clipped", "clipped share"))
        ):
            axis = axes[line, column]
            for index, mode in enumerate(modes):
                values = [lookup[(scene, mode)][f"{condition}_{field}"] for scene in scenes]
                values = [np.nan if v is None else v for v in values]
                axis.bar(positions + (index - (len(modes) - 1) / 2) * width, values, width, label=mode)
            if field == "luminance":
                axis.axhspan(1 - LUMINANCE_TOLERANCE, 1 + LUMINANCE_TOLERANCE, color="0.85", zorder=0)
                axis.set_yscale("log")
            else:
                axis.axhline(CLIPPING_TOLERANCE, color="0.4", linestyle="--", linewidth=1)
            axis.set_title(f"{condition}: {label}")
            axis.set_xticks(positions, scenes, rotation=60, ha="right", fontsize=8)
    axes[0, 0].legend(title="brightness mode")

    def save(partial: Path) -> None:
        figure.savefig(partial, format="png", dpi=110)

    write_atomically(path, save)


def scene_brightness_figures(folder: Path, rows: list[dict]) -> list[Path]:
    """One PNG per scene in ``folder`` (``<scene>_brightness.png``): each mode's static and
    thaumatrope stimuli, luminance and L* ratio to the traditional against their temporal
    modulation (the static's is 0), with the luminance tolerance band and the modulation floor
    (its share of the paper stimulus's modulation)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    written = []
    markers = {"paper": "s", "linear": "o", "perceptual": "^"}
    for scene in dict.fromkeys(row["scene"] for row in rows):
        mine = [row for row in rows if row["scene"] == scene]
        figure = Figure(figsize=(6.4, 4.4), constrained_layout=True)
        FigureCanvasAgg(figure)
        axis = figure.subplots()
        band = (1 - LUMINANCE_TOLERANCE, 1 + LUMINANCE_TOLERANCE)
        axis.axhspan(*band, color="0.88", zorder=0, label="luminance tolerance")
        papers = [row["thaumatrope_paper_modulation"] for row in mine if row["thaumatrope_paper_modulation"]]
        paper = papers[0] if papers else None
        if paper:
            axis.axvline(MODULATION_FLOOR * paper, color="0.3", linestyle="--", linewidth=1,
                         label=f"modulation floor ({MODULATION_FLOOR:g} x paper's {paper:.2f})")
        for row in mine:
            for condition, colour, modulation in (
                ("static", "tab:blue", 0.0),
                ("thaumatrope", "tab:red", row["thaumatrope_modulation"]),
            ):
                marker = markers.get(row["mode"], "o")
                for field, filled in (("luminance", True), ("lightness", False)):
                    value = row[f"{condition}_{field}"]
                    if value is None:
                        continue
                    axis.scatter(
                        modulation, value, marker=marker, s=55, zorder=3,
                        facecolors=colour if filled else "none", edgecolors=colour,
                        label=f"{condition} {row['mode']}: {'L' if filled else 'L*'} / traditional",
                    )
        axis.set_xlabel("temporal modulation: mean |frame 1 - frame 2| / mean (linear light, foreground)")
        axis.set_ylabel("ratio to the traditional stimulus")
        axis.set_title(f"{scene}: brightness against modulation, per brightness mode", fontsize=10)
        axis.set_xlim(-0.05, max(2.0, *(row["thaumatrope_modulation"] or 0 for row in mine)) + 0.05)
        axis.legend(fontsize=6, loc="best", ncol=2)
        path = ensure_folder(folder, "--scene-figures") / f"{scene}_brightness.png"
        write_atomically(path, lambda partial, figure=figure: figure.savefig(partial, format="png", dpi=110))
        written.append(path)
    return written


def markdown_table(rows: list[dict], columns: dict[str, str]) -> str:
    """The rows as a Markdown table, numbers to 3 decimals."""

    def cell(value) -> str:
        if value is None:
            return "n/a"
        if isinstance(value, bool):
            return "yes" if value else "no"
        return f"{value:.3f}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(columns.values()) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row[name]) for name in columns) + " |" for row in rows]
    return "\n".join(lines)


def write_csv(path: Path, rows: list[dict], columns: dict[str, str]) -> None:
    """The rows as CSV (full precision), written to a temporary name first."""
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(path, text.getvalue())
