"""The renderer's commands: ``render``, ``stimulus``, ``place-probes``, ``figures``, ``brightness``, ``tune``, ``edit``.

Each ``register_*`` adds a parser to the ``thaumatrope`` dispatcher (``thaumatrope.cli``); each
``run_*`` parses nothing more, calls the library and prints. The pipeline is imported when a
command runs, so that ``thaumatrope --help`` does not load it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import tomlkit

from renderer.figures import (
    BRIGHTNESS_COLUMNS,
    BRIGHTNESS_MODES_SHOWN,
    OPACITY_PANELS,
    brightness_figure,
    brightness_rows,
    figure_panels,
    markdown_table,
    resized,
    scene_brightness_figures,
    wide_table,
    write_csv,
)
from renderer.tune import DEFAULT_ERROR, DEFAULT_RAYS, Measurement, Sampling, chart, tune, write_choice
from thaumatrope.arguments import parse_size, seed
from thaumatrope.errors import InputError, naming, warn
from thaumatrope.version import package_version


def register_render(commands) -> None:
    """``thaumatrope render SCENE --out DIR [--float]``."""
    parser = commands.add_parser(
        "render",
        help="render a scene's left/right pair to PNG",
        description="Render the left and right eye images of a scene file.",
    )
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--float", action="store_true", help="also write left.npy and right.npy (float32 RGBA)")
    parser.set_defaults(handler=run_render)


def run_render(args) -> int:
    """Render a scene and write left.png, right.png and render.json (and the .npy files)."""
    import numpy as np
    from tqdm import tqdm

    from renderer.probe_rules import check_scene_probes
    from renderer.raycast import GpuRayCaster
    from renderer.render import camera_record, march_inputs, prepare_volume, render_stereo, to_display_rgb
    from renderer.scene import load_scene
    from thaumatrope.gl import renderer_name
    from thaumatrope.output import check_target, ensure_folder, write_json, write_npy, write_png

    scene = load_scene(args.scene)
    ensure_folder(args.out, "output", create=False)  # the outputs checked before the work that fills them
    for name in ("left.png", "right.png", "render.json", *(("left.npy", "right.npy") if args.float else ())):
        check_target(args.out / name)
    progress = tqdm(total=4, desc="render", unit="stage", file=sys.stderr, disable=None)
    progress.set_postfix_str("volume")
    prepared = prepare_volume(scene)
    measures = check_scene_probes(scene, prepared, str(args.scene))
    progress.update()
    start = time.perf_counter()
    inputs = march_inputs(scene, prepared)
    classify_s = time.perf_counter() - start
    progress.update()
    progress.set_postfix_str("eyes")
    result = render_stereo(scene, inputs, GpuRayCaster())
    progress.update()
    for note in result.warnings:
        warn(f"{scene.name}: {note}")
    for eye in ("left", "right"):
        write_png(args.out / f"{eye}.png", to_display_rgb(result.images[eye]))
        if args.float:
            write_npy(args.out / f"{eye}.npy", result.images[eye].astype("float32"))
    record = {
        "software_version": package_version(),
        "gl_renderer": renderer_name(),
        "scene_file": str(args.scene),
        "settings": scene.settings(),
        "volume": {
            "name": prepared.volume.name,
            "shape_xyz": list(prepared.volume.shape_xyz),
            "spacing_mm": prepared.volume.spacing.tolist(),
            "spacing_from": "phantom"
            if "phantom" in scene.volume
            else "scene"
            if "spacing" in scene.volume
            else "file",
            "direction": prepared.volume.direction.tolist(),
            "mirrored": bool(np.linalg.det(prepared.volume.direction) < 0),
            "origin_mm": prepared.volume.affine[:3, 3].tolist(),
            "extent_mm": prepared.volume.extent_mm.tolist(),
        },
        "step_mm_display": inputs.step_mm,
        "timings_s": {"load_and_window": prepared.seconds, "classify": classify_s, **result.timings},
        "camera": camera_record(scene.camera, inputs.texture_to_world, inputs.probes),
        "probe_truth": result.probe_truth,
        "probe_rules": None if measures is None else measures.record(),
        "warnings": result.warnings,
    }
    write_json(args.out / "render.json", record)
    progress.update()
    progress.close()
    print(args.out / "left.png")
    print(args.out / "right.png")
    return 0


def register_stimulus(commands) -> None:
    """``thaumatrope stimulus SCENE --condition C --out DIR``."""
    parser = commands.add_parser(
        "stimulus",
        help="write the frames of one condition (traditional, static, thaumatrope)",
        description="Render a scene's stimulus for one condition: PNG frames per eye, stimulus.json and previews.",
    )
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    parser.add_argument("--condition", required=True, choices=("traditional", "static", "thaumatrope"))
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="stimulus cache (default $THAUMATROPE_CACHE or ~/.cache/thaumatrope/stimuli)",
    )
    parser.add_argument("--no-cache", action="store_true", help="render even when a cached stimulus exists")
    parser.set_defaults(handler=run_stimulus)


def run_stimulus(args) -> int:
    """Build (or fetch from the cache) one condition's stimulus and write it to ``--out``."""
    from renderer import cache
    from renderer.probe_rules import check_scene_probes
    from renderer.raycast import GpuRayCaster
    from renderer.render import prepare_volume
    from renderer.scene import load_scene
    from renderer.stimulus import cached_stimulus
    from renderer.tune import sampling_warning
    from thaumatrope.output import ensure_folder

    scene = load_scene(args.scene)
    if (note := sampling_warning(scene, GpuRayCaster)) is not None:
        warn(f"{scene.name}: {note}")
    ensure_folder(args.out, "output", create=False)  # made when the files are copied out
    cache_dir = args.cache or cache.default_cache_dir()
    if cache_dir.exists() and not cache_dir.is_dir():
        raise InputError(f"{cache_dir}: stimulus cache must be a folder, and this is a file")
    prepared = prepare_volume(scene)
    check_scene_probes(scene, prepared, str(args.scene))  # a cached stimulus of such a scene is refused too
    key = cache.stimulus_key(prepared.volume, scene.settings(), args.condition)
    if args.no_cache and (stale := cache.lookup(cache_dir, key)) is not None:
        shutil.rmtree(stale)
    record = {"software_version": package_version(), "scene_file": str(args.scene)}
    folder, stimulus = cached_stimulus(scene, args.condition, key, cache_dir, GpuRayCaster, prepared, record)
    if stimulus is None:
        print(f"thaumatrope: {scene.name} {args.condition}: from the cache ({key})", file=sys.stderr)
    recorded = stimulus.record if stimulus is not None else json.loads((folder / "stimulus.json").read_text())
    for note in recorded["warnings"]:  # a cached stimulus warns as it did when it was built
        warn(f"{scene.name}: {note}")
    cache.copy_out(folder, args.out)
    print(args.out / "stimulus.json")
    return 0


def transmittance(text: str) -> float:
    """A fraction in (0, 1] (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1], got {text!r}")
    return value


def register_place_probes(commands) -> None:
    """``thaumatrope place-probes SCENE (--red-nearer | --green-nearer)``."""
    parser = commands.add_parser(
        "place-probes",
        help="suggest red/green probe centres for a scene",
        description=(
            "Search a lattice of probe centres over the volume for "
            "the best pair that passes the probe rules of render, "
            "stimulus, plan, prepare and run (in view, embedded in material, under 5%% of "
            "the width apart, not tied on screen, apart on screen, not occluded); "
            "print it as a [probes] table, with what was rejected and why as comments."
        ),
    )
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    order = parser.add_mutually_exclusive_group(required=True)
    order.add_argument("--red-nearer", action="store_true", help="the red probe is the nearer one")
    order.add_argument("--green-nearer", action="store_true", help="the green probe is the nearer one")
    parser.add_argument("--seed", type=seed, default=0, help="search seed, a non-negative integer (default 0)")
    parser.add_argument(
        "--min-visibility",
        type=transmittance,
        default=0.5,
        help="least transmittance to each probe, in (0, 1] (default 0.5)",
    )
    parser.set_defaults(handler=run_place_probes)


def run_place_probes(args) -> int:
    """Print a ``[probes]`` table for the scene file."""
    from renderer.probe_rules import probe_view
    from renderer.probes import suggest_probes
    from renderer.render import prepare_volume
    from renderer.scene import load_scene

    scene = load_scene(args.scene)
    view = probe_view(scene, prepare_volume(scene))
    radius = scene.probes.radius if scene.probes else 0.012
    with naming(str(args.scene)):
        found = suggest_probes(
            view, args.red_nearer, args.seed, min_visibility=args.min_visibility, probe_radius=radius
        )
    fmt = lambda v: "[" + ", ".join(f"{x:.3f}" for x in v) + "]"
    for line in found.report():  # TOML comments: the output stays a table to paste
        print(f"# {line}")
    print(f"[probes]\nred = {fmt(found.red)}\ngreen = {fmt(found.green)}\nradius = {radius}")
    return 0


def register_edit(commands) -> None:
    """``thaumatrope edit SCENE`` or ``thaumatrope edit --new SCAN --out SCENE``."""
    parser = commands.add_parser(
        "edit",
        help="edit a scene in a window: transfer function, view, cuts, probes, the three conditions",
        description=(
            "Open a scene in the editor (docs/editor.md). With --new, first write a starting scene for a scan "
            "(window from its percentiles, a translucent and an opaque material from its histogram, probes "
            "from place-probes) to --out."
        ),
    )
    parser.add_argument("scene", type=Path, nargs="?", help="scene file (TOML) to edit")
    parser.add_argument("--new", type=Path, metavar="SCAN", help="a volume file or folder to start a scene from")
    parser.add_argument("--out", type=Path, help="where --new writes the starting scene (must not exist)")
    parser.add_argument("--no-window", action="store_true", help="write the starting scene (--new) and stop")
    parser.set_defaults(handler=run_edit)


def run_edit(args) -> int:
    """Write a starting scene (``--new``), then open the editor on the scene."""
    from renderer.editor.model import SceneEditor
    from renderer.editor.starter import starting_scene
    from renderer.inputs import read_text
    from renderer.scene import load_scene
    from thaumatrope.output import check_target, write_atomically

    if args.new is not None:
        if args.scene is not None or args.out is None:
            raise InputError("edit: --new SCAN needs --out SCENE.toml (and no scene argument)")
        if args.out.exists() or args.out.is_symlink():
            raise InputError(f"edit: {args.out} exists: --new writes a new scene (`edit {args.out}` opens it)")
        check_target(args.out)
        with naming(f"edit --new {args.new}"):
            text = tomlkit.dumps(starting_scene(args.new, args.out))
        write_atomically(args.out, text)
        print(args.out)
        scene_path = args.out
    elif args.scene is None:
        raise InputError("edit: name a scene file, or --new SCAN --out SCENE.toml")
    else:
        scene_path = args.scene
        check_target(scene_path)  # saving must be possible before any editing is done
        load_scene(scene_path)  # parsed and validated as every command does: a bad file is one line
    if args.no_window:
        return 0
    editor = SceneEditor(read_text(scene_path, "scene file"), scene_path)
    try:
        from renderer.editor.app import run_window  # imgui-bundle loads only for the window
    except ImportError as error:
        raise InputError(f"edit: the window needs imgui-bundle ({error}): pip install 'thaumatrope[editor]'") from None

    run_window(editor, scene_path)
    return 0


def register_figures(commands) -> None:
    """``thaumatrope figures SCENE --out DIR [--width W --height H] [--eye left]``."""
    parser = commands.add_parser(
        "figures",
        help="regenerate the panels of the paper's Figs. 1, 3, 4, 5 and 6 for a scene",
        description="Write the panels of the paper's method figures (Figs. 1, "
                    "3, 4, 5, 6) for one eye of a scene as PNG, and figures.json.",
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

    from renderer.raycast import GpuRayCaster
    from renderer.scene import load_scene
    from thaumatrope.output import write_json, write_png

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
        warn(f"{scene.name}: {note}")
    record["timings_s"]["total_s"] = time.perf_counter() - start
    write_json(
        args.out / "figures.json",
        {"software_version": package_version(), "scene_file": str(args.scene), "files": files, **record},
    )
    print(args.out / "figures.json")
    return 0


def register_brightness(commands) -> None:
    """``thaumatrope brightness SCENE [SCENE ...] [--modes M,...] [--csv FILE] [--figure PNG]
    [--scene-figures DIR] [--width W --height H]``."""
    parser = commands.add_parser(
        "brightness",
        help="tabulate static and thaumatrope brightness against the traditional stimulus, per brightness mode",
        description=(
            "Per scene and brightness mode (paper, linear, perceptual): "
            "the static and thaumatrope stimuli's time-averaged "
            "luminance and L* over the traditional stimulus's, "
            "the share of the foreground clipped, the level the mode chose. "
            "A scene whose volume file is missing is skipped with the reason."
        ),
    )
    parser.add_argument("scenes", type=Path, nargs="+", metavar="SCENE", help="scene files (TOML)")
    parser.add_argument(
        "--modes",
        default=",".join(BRIGHTNESS_MODES_SHOWN),
        help="brightness modes, comma-separated (default paper,linear,perceptual)",
    )
    parser.add_argument(
        "--csv", type=Path, default=None, help="also write the table (one row per scene and mode) to this CSV file"
    )
    parser.add_argument(
        "--figure", type=Path, default=None, help="also draw the ratios and clipped shares into this PNG file"
    )
    parser.add_argument(
        "--scene-figures",
        type=Path,
        default=None,
        metavar="DIR",
        help="also draw one figure per scene into this folder: brightness against temporal modulation, per mode",
    )
    parser.add_argument("--width", type=int, default=None, help="image width in pixels (default: each scene's)")
    parser.add_argument("--height", type=int, default=None, help="image height in pixels (default: each scene's)")
    parser.set_defaults(handler=run_brightness)


def run_brightness(args) -> int:
    """Print the tables (and write the CSV and figure where asked)."""
    from tqdm import tqdm

    from renderer.raycast import GpuRayCaster
    from renderer.render import volume_file_present
    from renderer.scene import load_scene
    from thaumatrope.output import ensure_folder

    modes = tuple(m.strip() for m in args.modes.split(","))
    if args.scene_figures is not None:
        ensure_folder(args.scene_figures, "--scene-figures", create=False)  # checked before the work
    if unknown := [m for m in modes if m not in BRIGHTNESS_MODES_SHOWN]:
        raise InputError(f"--modes: unknown brightness mode {unknown[0]!r} (use {', '.join(BRIGHTNESS_MODES_SHOWN)})")
    scenes = []
    for path in args.scenes:
        scene = resized(load_scene(path), args.width, args.height)
        if not volume_file_present(scene):
            print(f"thaumatrope: skipped {path}: its volume file {scene.volume['path']} is missing", file=sys.stderr)
            continue
        scenes.append(scene)
    caster = GpuRayCaster()
    progress = tqdm(
        total=len(scenes) * 2 * len(modes), desc="brightness", unit="stimulus", file=sys.stderr, disable=None
    )
    rows = []
    for scene in scenes:
        rows += brightness_rows(scene, caster, modes, progress)
        caster.forget()
    progress.close()
    print(wide_table(rows, modes))
    print()
    print(markdown_table(rows, BRIGHTNESS_COLUMNS))
    if args.csv is not None:
        write_csv(args.csv, rows, BRIGHTNESS_COLUMNS)
    if args.figure is not None and rows:
        brightness_figure(args.figure, rows, modes)
    if args.scene_figures is not None and rows:
        scene_brightness_figures(args.scene_figures, rows)
    return 0


def positive(text: str) -> float:
    """A number > 0 (argparse type)."""
    import argparse

    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


def ray_count(text: str) -> int:
    """An integer >= 16 (argparse type)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 16:
        raise argparse.ArgumentTypeError(f"must be an integer >= 16, got {text!r}")
    return value


def register_tune(commands) -> None:
    """``thaumatrope tune SCENE [--error E] [--rays N] [--size WxH] [--out DIR] [--write]``."""
    parser = commands.add_parser(
        "tune",
        help="choose a scene's sampling from its measured error",
        description="Measure candidate samplings of a scene by its final frames (every condition, both eyes) "
                    "against the same frames from the float64 reference and choose the cheapest within the target.",
    )
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    parser.add_argument("--error", type=positive, default=DEFAULT_ERROR,
                        help=f"target RMSE of the displayed 8-bit stimulus, in codes (default {DEFAULT_ERROR:g})")
    parser.add_argument(
        "--rays", type=ray_count, default=DEFAULT_RAYS,
        help=f"scored pixels per eye, in patches (default {DEFAULT_RAYS})",
    )
    parser.add_argument(
        "--size", type=parse_size, default=None, help="image size to measure at, WxH (default the scene's)"
    )
    parser.add_argument(
        "--seed", type=seed, default=0, help="seed of the patches, a non-negative integer (default 0)"
    )
    parser.add_argument("--out", type=Path, default=Path("."), help="folder for the chart and the record (default .)")
    parser.add_argument(
        "--write",
        action="store_true",
        help="write the choice into the scene file and the record beside it as SCENE.tune.json, named by the scene",
    )
    parser.set_defaults(handler=run_tune)


def run_tune(args) -> int:
    """Tune, print the choice and the next cheaper setting that failed, write chart and record."""
    from data_schema import validate
    from renderer.raycast import GpuRayCaster
    from renderer.render import prepare_volume
    from renderer.scene import load_scene
    from thaumatrope.output import check_in_place, check_target, ensure_folder, write_json

    scene = load_scene(args.scene)
    if args.write:  # the scene and its record checked before the measuring, not after it
        check_in_place(args.scene)
        check_target(Path(args.scene).with_name(f"{Path(args.scene).stem}.tune.json"), create_folder=False)
    ensure_folder(args.out, "output")
    if args.size is not None:
        scene = dataclasses.replace(
            scene, camera=dataclasses.replace(scene.camera, width_px=args.size[0], height_px=args.size[1])
        )
    from tqdm import tqdm

    prepared = prepare_volume(scene)
    caster = GpuRayCaster()
    width, height = scene.camera.width_px, scene.camera.height_px
    print(
        f"thaumatrope: tune {scene.name}: {width}x{height}, "
        f"{args.rays} scored pixels per eye in patches, target RMSE {args.error:g} codes of every displayed part",
        file=sys.stderr,
        flush=True,
    )
    bar = tqdm(total=0, desc="tune", unit="march", file=sys.stderr, disable=None)
    report = lambda m: bar.write(
        f"  {m.sampling.label:42} {m.ms:8.1f} ms  "
        + "  ".join(f"{part} {e.rmse:5.2f} [{e.low:.2f}, {e.high:.2f}]" for part, e in m.errors.items()),
        file=sys.stderr,
    )

    def tick(done: int, more: int) -> None:
        if more:
            bar.total += more
            bar.refresh()
        bar.update(done)

    with bar:
        result = tune(scene, caster, args.error, args.rays, args.seed, prepared=prepared, progress=report, tick=tick)
    record = result.record()
    validate(record, "tune", "tune record")
    stem = Path(args.scene).stem
    chart_path = chart(result, args.out / f"tune_{stem}.png")
    write_json(args.out / f"tune_{stem}.json", record)
    print("8-bit floor: " + ", ".join(f"{part} {floor:.3f}" for part, floor in result.floors.items()) + " codes")
    current = next(m for m in result.measurements if m.sampling == Sampling.of(scene))
    print(f"scene now:    {describe(current)}")
    if result.chosen is None:
        best = min(result.measurements, key=lambda m: max(e.high for e in m.errors.values()))
        below = (
            " (below the 8-bit floor: no 8-bit image can meet it)" if args.error < max(result.floors.values()) else ""
        )
        print(f"no candidate meets target RMSE {args.error:g}{below}; the most accurate: {describe(best)}")
        for dropped in result.dropped:
            print(f"  (met it, then failed on fresh patches: {dropped.sampling.label})")
        print(chart_path)
        return 1
    print(f"chosen:       {describe(result.chosen)}")
    print(
        "  checked on fresh patches: " + ", ".join(f"{part} <= {e.high:.2f}" for part, e in result.check.items())
    )
    for dropped in result.dropped:
        print(f"  (cheaper, dropped: failed on fresh patches: {dropped.sampling.label})")
    print(
        f"next cheaper: {describe(result.next_cheaper)} (fails)"
        if result.next_cheaper
        else "next cheaper: none (the cheapest candidate)"
    )
    if args.write:
        record_path = Path(args.scene).with_name(f"{stem}.tune.json")
        write_json(record_path, record)
        write_choice(Path(args.scene), result.chosen.sampling, record_path.name, args.error)
        print(f"wrote {args.scene} and {record_path}")
    print(chart_path)
    return 0


def describe(m: Measurement) -> str:
    """``step 1 ... : 12.3 ms, content 0.84 [0.80, 0.88], cue ...``."""
    parts = ", ".join(f"{part} {e.rmse:.2f} [{e.low:.2f}, {e.high:.2f}]" for part, e in m.errors.items())
    return f"{m.sampling.label}: {m.ms:.1f} ms, {parts}"
