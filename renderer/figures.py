"""``thaumatrope figures`` and ``thaumatrope brightness``: the paper's method figures, and brightness.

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
the content) where its ``beta`` is the same. ``brightness`` tabulates per scene the
time-averaged luminance of the thaumatrope and static stimuli relative to the traditional
content, and on request what key calibration reaches.

Like ``renderer.cli``, this module imports the pipeline only when a command runs.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from renderer.render import PreparedVolume
    from renderer.scene import Scene

#: Fig. 3's panels: file stem -> ("beta", opacity scale) or ("eta", penetration).
OPACITY_PANELS = {
    "fig3a_beta1": ("beta", 1.0),
    "fig3b_beta2": ("beta", 2.0),
    "fig3c_eta10": ("eta", 0.10),
    "fig3d_eta2": ("eta", 0.02),
}
#: Fig. 5's panels: file stem -> the key ``S_key`` of Eq. 3.
KEY_PANELS = {"fig5a_key0.1": 0.1, "fig5b_key0.6": 0.6, "fig5c_key0.25": 0.25}
#: Brightness table columns: CSV name -> Markdown heading.
BRIGHTNESS_COLUMNS = {
    "scene": "scene",
    "key": "key",
    "thaumatrope_luminance": "thaumatrope L/L_trad",
    "thaumatrope_display_values": "thaumatrope values/values_trad",
    "static_luminance": "static L/L_trad",
    "static_display_values": "static values/values_trad",
}
CALIBRATION_COLUMNS = {
    "calibrated_key": "calibrated key",
    "calibrated_luminance": "calibrated L/L_trad",
    "calibration_reached": "within 2%",
    "calibration_note": "why not",
}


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
    from renderer.stimulus import cue_opacity_scale

    return value if kind == "beta" else cue_opacity_scale(with_pipeline(scene, penetration=value), prepared).beta


def opacity_scaled_image(scene: Scene, prepared: PreparedVolume, caster, beta: float, eye: str) -> np.ndarray:
    """One eye of the scene with opacities scaled by ``beta``, without probes (as the cue is made)."""
    import numpy as np

    from renderer.render import march_inputs, to_display_rgb

    inputs = dataclasses.replace(march_inputs(scene, prepared, scene.transfer.scaled_opacity(beta)), probes=np.zeros((0, 4)))
    return to_display_rgb(caster.render(inputs, scene.camera, eye)[0])


def grey(values: np.ndarray) -> np.ndarray:
    """A single-channel image in [0, 1] as RGB."""
    import numpy as np

    return np.repeat(np.asarray(values)[..., None], 3, axis=-1)


def figure_panels(scene: Scene, caster, eye: str, progress) -> tuple[dict[str, np.ndarray], dict]:
    """Every panel (file stem -> RGB image in [0, 1]) and a record of betas, keys, timings and warnings."""
    import numpy as np

    from renderer.errors import InputError
    from renderer.render import prepare_volume
    from renderer.stimulus import content_key, render_intermediates, thaumatrope_frames, thaumatrope_key
    from renderer.thaumatrope import gradient_magnitude, tone_map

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
    log_avg = content_key(parts, scene)
    key, calibration = thaumatrope_key(parts, scene)
    key_note = calibration and calibration["note"]
    frames = thaumatrope_frames(parts, scene, key, log_avg)[eye]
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
        "penetration": {"cue": settings.penetration, **{stem: value for stem, (kind, value) in OPACITY_PANELS.items() if kind == "eta"}},
        "opacity_scale": dataclasses.asdict(parts.scale),
        "key": {"fig1d_fig6": key, **KEY_PANELS},
        "content_log_average": log_avg,
        "gradient_magnitude_max": gradient_max,
        "timings_s": timings,
        "warnings": parts.warnings + ([key_note] if key_note else []) + skipped,
    }
    return panels, record


def register_figures(commands) -> None:
    """``thaumatrope figures SCENE --out DIR [--width W --height H] [--eye left]``."""
    parser = commands.add_parser(
        "figures",
        help="regenerate the panels of the paper's Figs. 1, 3, 4, 5 and 6 for a scene",
        description="Write the panels of the paper's method figures (Figs. 1, 3, 4, 5, 6) for one eye of a scene as PNG, and figures.json.",
    )
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--width", type=int, default=None, help="image width in pixels (default: the scene's)")
    parser.add_argument("--height", type=int, default=None, help="image height in pixels (default: the scene's)")
    parser.add_argument("--eye", choices=("left", "right"), default="left", help="which eye's images (default left)")
    parser.set_defaults(handler=run_figures)


def run_figures(args) -> int:
    """Render the panels, write them as PNG and ``figures.json`` (files, betas, keys, timings)."""
    from tqdm import tqdm

    from renderer.cli import package_version
    from renderer.output import write_json, write_png
    from renderer.raycast import GpuRayCaster
    from renderer.scene import load_scene

    start = time.perf_counter()
    scene = resized(load_scene(args.scene), args.width, args.height)
    progress = tqdm(total=len(OPACITY_PANELS) + 4, desc="figures", unit="stage", file=sys.stderr, disable=None)
    panels, record = figure_panels(scene, GpuRayCaster(), args.eye, progress)
    progress.set_postfix_str("writing")
    write_start = time.perf_counter()
    files = []
    for stem, image in sorted(panels.items()):
        write_png(args.out / f"{stem}.png", image)
        files.append(f"{stem}.png")
    for stem in OPACITY_PANELS.keys() - panels.keys():  # a panel left out: not an earlier run's in its place
        (args.out / f"{stem}.png").unlink(missing_ok=True)
    record["timings_s"]["write_s"] = time.perf_counter() - write_start
    progress.update()
    progress.close()
    for note in record["warnings"]:
        print(f"thaumatrope: warning: {scene.name}: {note}", file=sys.stderr)
    record["timings_s"]["total_s"] = time.perf_counter() - start
    write_json(args.out / "figures.json", {"software_version": package_version(), "scene_file": str(args.scene), "files": files, **record})
    print(args.out / "figures.json")
    return 0


def brightness_row(scene: Scene, caster, calibrate: bool, progress) -> dict:
    """One scene's thaumatrope and static luminance relative to the traditional content (and calibration)."""
    from renderer.render import prepare_volume
    from renderer.stimulus import CALIBRATION_TOLERANCE, build_stimulus

    prepared = prepare_volume(scene)
    plain = with_pipeline(scene, calibrate_key=False)
    row = {"scene": scene.name, "key": plain.pipeline.key}
    for condition in ("thaumatrope", "static"):
        progress.set_postfix_str(f"{scene.name} {condition}")
        luminance = build_stimulus(plain, condition, caster, prepared).record["luminance"]
        row[f"{condition}_luminance"] = luminance["relative_to_traditional"]
        row[f"{condition}_display_values"] = luminance["display_values_relative_to_traditional"]
        progress.update()
    if calibrate:
        progress.set_postfix_str(f"{scene.name} calibration")
        record = build_stimulus(with_pipeline(scene, calibrate_key=True), "thaumatrope", caster, prepared).record
        reached = record["luminance"]["relative_to_traditional"]
        within = record["key_calibration"]["note"] is None and reached is not None and abs(reached - 1) <= CALIBRATION_TOLERANCE
        note = record["key_calibration"]["note"] or ("" if within else f"bisection ended at {reached:.3f} of the traditional luminance")
        row.update(calibrated_key=record["key_used"], calibrated_luminance=reached, calibration_reached=within, calibration_note=note)
        progress.update()
    return row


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
    from renderer.output import write_atomically

    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(path, text.getvalue())


def register_brightness(commands) -> None:
    """``thaumatrope brightness SCENE [SCENE ...] [--csv FILE] [--calibrate] [--width W --height H]``."""
    parser = commands.add_parser(
        "brightness",
        help="tabulate thaumatrope and static luminance relative to the traditional content",
        description="Per scene, the time-averaged luminance of the thaumatrope frames and of the static image relative to the traditional content, as a Markdown table.",
    )
    parser.add_argument("scenes", type=Path, nargs="+", metavar="SCENE", help="scene files (TOML)")
    parser.add_argument("--csv", type=Path, default=None, help="also write the table to this CSV file")
    parser.add_argument("--calibrate", action="store_true", help="also calibrate the key and say whether it reached 2%%")
    parser.add_argument("--width", type=int, default=None, help="image width in pixels (default: each scene's)")
    parser.add_argument("--height", type=int, default=None, help="image height in pixels (default: each scene's)")
    parser.set_defaults(handler=run_brightness)


def run_brightness(args) -> int:
    """Print the brightness table (and write it as CSV where asked)."""
    from tqdm import tqdm

    from renderer.raycast import GpuRayCaster
    from renderer.scene import load_scene

    scenes = [resized(load_scene(path), args.width, args.height) for path in args.scenes]
    columns = {**BRIGHTNESS_COLUMNS, **(CALIBRATION_COLUMNS if args.calibrate else {})}
    caster = GpuRayCaster()
    progress = tqdm(total=len(scenes) * (3 if args.calibrate else 2), desc="brightness", unit="stimulus", file=sys.stderr, disable=None)
    rows = []
    for scene in scenes:
        rows.append(brightness_row(scene, caster, args.calibrate, progress))
        caster.forget()
    progress.close()
    print(markdown_table(rows, columns))
    if args.csv is not None:
        write_csv(args.csv, rows, columns)
    return 0
