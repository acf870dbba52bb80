"""The ``thaumatrope`` command line.

Subcommands are registered through the entry-point group ``thaumatrope.commands`` (see
``pyproject.toml``), so this dispatcher imports no later stage: each package contributes its
own commands. Bad input ends with one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from importlib.metadata import entry_points, version
from pathlib import Path
from typing import NoReturn

from renderer import camera
from renderer.errors import InputError, naming, one_line
from renderer.gl import GLUnavailable


def package_version() -> str:
    """The installed distribution's version."""
    try:
        return version("thaumatrope")
    except Exception:
        return "0+unknown"


class OneLineParser(argparse.ArgumentParser):
    """A parser whose usage errors are one line, as every other bad input's (exit code 2)."""

    def error(self, message: str) -> NoReturn:
        """``thaumatrope: error: <command>: <problem> (see <command> --help)``, then exit 2."""
        command = self.prog.removeprefix("thaumatrope").strip()
        where = f"{command}: " if command else ""
        self.exit(2, f"thaumatrope: error: {where}{message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser with every registered subcommand (their parsers are of its class)."""
    parser = OneLineParser(prog="thaumatrope", description="Stereoscopic volume rendering studies (thaumatrope approach).")
    parser.add_argument("--version", action="version", version=package_version())
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for entry in sorted(entry_points(group="thaumatrope.commands"), key=lambda e: e.name):
        entry.load()(commands)
    return parser


class _HeldRecords(logging.Handler):
    """Collects the WARNING (and worse) records of library loggers (nibabel's header checks)."""

    def __init__(self, held: list[str]) -> None:
        super().__init__(logging.WARNING)
        self.held = held

    def emit(self, record: logging.LogRecord) -> None:
        self.held.append(one_line(record.getMessage()))


@contextmanager
def held_warnings() -> Iterator[list[str]]:
    """Hold what libraries warn (``warnings`` and WARNING log records) during a command, as one
    line each: printed after a command that succeeds, dropped before an error's one line.
    Exceptions of the block (a bug's traceback) leave the held lines to be printed."""
    held: list[str] = []
    handler = _HeldRecords(held)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("default")
            try:
                yield held
            finally:
                held.extend(f"{w.category.__name__}: {one_line(w.message)}" for w in caught)
    finally:
        root.removeHandler(handler)


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help, --version, or a usage error (one line, OneLineParser)
        return stop.code if isinstance(stop.code, int) else 2
    with held_warnings() as held:
        try:
            code = int(args.handler(args) or 0)
        except InputError as error:  # one line, whatever a quoted library message holds
            held.clear()  # a library's complaint about the same bad file would only precede the line
            print(f"thaumatrope: error: {one_line(error)}", file=sys.stderr)
            return 2
        except GLUnavailable as error:
            held.clear()
            print(f"thaumatrope: error: {error}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print("thaumatrope: interrupted", file=sys.stderr)
            return 130
        except BrokenPipeError:  # output piped into a reader that stopped (`| head`): end quietly
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 141
    for note in dict.fromkeys(held):
        print(f"thaumatrope: warning: {note}", file=sys.stderr)
    return code


def register_render(commands) -> None:
    """``thaumatrope render SCENE --out DIR [--float]``."""
    parser = commands.add_parser("render", help="render a scene's left/right pair to PNG", description="Render the left and right eye images of a scene file.")
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--float", action="store_true", help="also write left.npy and right.npy (float32 RGBA)")
    parser.set_defaults(handler=run_render)


def run_render(args) -> int:
    """Render a scene and write left.png, right.png and render.json (and the .npy files)."""
    import numpy as np
    from tqdm import tqdm

    from renderer.gl import renderer_name
    from renderer.output import check_target, ensure_folder, write_json, write_npy, write_png
    from renderer.probes import check_scene_probes
    from renderer.raycast import GpuRayCaster
    from renderer.render import march_inputs, prepare_volume, render_stereo, to_display_rgb
    from renderer.scene import load_scene

    scene = load_scene(args.scene)
    ensure_folder(args.out, "output", create=False)  # the outputs checked before the work that fills them
    for name in ("left.png", "right.png", "render.json", *(("left.npy", "right.npy") if args.float else ())):
        check_target(args.out / name)
    progress = tqdm(total=4, desc="render", unit="stage", file=sys.stderr, disable=None)
    progress.set_postfix_str("volume")
    prepared = prepare_volume(scene)
    check_scene_probes(scene, prepared, str(args.scene))
    progress.update()
    start = time.perf_counter()
    inputs = march_inputs(scene, prepared)
    classify_s = time.perf_counter() - start
    progress.update()
    progress.set_postfix_str("eyes")
    result = render_stereo(scene, inputs, GpuRayCaster())
    progress.update()
    for note in result.warnings:
        tqdm.write(f"thaumatrope: warning: {scene.name}: {note}", file=sys.stderr)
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
            "spacing_from": "phantom" if "phantom" in scene.volume else "scene" if "spacing" in scene.volume else "file",
            "direction": prepared.volume.direction.tolist(),
            "mirrored": bool(np.linalg.det(prepared.volume.direction) < 0),
            "origin_mm": prepared.volume.affine[:3, 3].tolist(),
            "extent_mm": prepared.volume.extent_mm.tolist(),
        },
        "step_mm_display": inputs.step_mm,
        "timings_s": {"load_and_window": prepared.seconds, "classify": classify_s, **result.timings},
        "probe_truth": result.probe_truth,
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
    parser.add_argument("--cache", type=Path, default=None, help="stimulus cache (default $THAUMATROPE_CACHE or ~/.cache/thaumatrope/stimuli)")
    parser.add_argument("--no-cache", action="store_true", help="render even when a cached stimulus exists")
    parser.set_defaults(handler=run_stimulus)


def run_stimulus(args) -> int:
    """Build (or fetch from the cache) one condition's stimulus and write it to ``--out``."""
    from renderer import cache
    from renderer.output import ensure_folder
    from renderer.probes import check_scene_probes
    from renderer.raycast import GpuRayCaster
    from renderer.render import prepare_volume
    from renderer.scene import load_scene
    from renderer.stimulus import cached_stimulus
    from renderer.tune import sampling_warning

    scene = load_scene(args.scene)
    if (note := sampling_warning(scene)) is not None:
        print(f"thaumatrope: warning: {scene.name}: {note}", file=sys.stderr)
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
        print(f"thaumatrope: warning: {scene.name}: {note}", file=sys.stderr)
    cache.copy_out(folder, args.out)
    print(args.out / "stimulus.json")
    return 0


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)`` (argparse type; sides 1 to ``MAX_IMAGE_SIDE``)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WxH (e.g. 640x480)") from None
    if not (1 <= width <= camera.MAX_IMAGE_SIDE and 1 <= height <= camera.MAX_IMAGE_SIDE):
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be 1 to {camera.MAX_IMAGE_SIDE}")
    return width, height


def seed(text: str) -> int:
    """A non-negative integer seed (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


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
            "Search a lattice of probe centres over the volume for the best pair that passes the probe checks of render, "
            "stimulus and plan (off features, near material, visible, apart on screen, not tied in depth), under 5%% of "
            "the width apart; print it as a [probes] table, with what was rejected and why as comments."
        ),
    )
    parser.add_argument("scene", type=Path, help="scene file (TOML)")
    order = parser.add_mutually_exclusive_group(required=True)
    order.add_argument("--red-nearer", action="store_true", help="the red probe is the nearer one")
    order.add_argument("--green-nearer", action="store_true", help="the green probe is the nearer one")
    parser.add_argument("--seed", type=seed, default=0, help="search seed, a non-negative integer (default 0)")
    parser.add_argument("--min-visibility", type=transmittance, default=0.5, help="least transmittance to each probe, in (0, 1] (default 0.5)")
    parser.set_defaults(handler=run_place_probes)


def run_place_probes(args) -> int:
    """Print a ``[probes]`` table for the scene file."""
    from renderer.probes import suggest_probes
    from renderer.render import march_inputs, prepare_volume
    from renderer.scene import load_scene

    scene = load_scene(args.scene)
    unshaded = dataclasses.replace(scene, shading=dataclasses.replace(scene.shading, enabled=False))  # no light needed
    inputs = march_inputs(unshaded, prepare_volume(scene))
    radius = scene.probes.radius if scene.probes else 0.012
    with naming(str(args.scene)):
        found = suggest_probes(inputs, scene.camera, args.red_nearer, args.seed, min_visibility=args.min_visibility, probe_radius=radius)
    fmt = lambda v: "[" + ", ".join(f"{x:.3f}" for x in v) + "]"
    for line in found.report():  # TOML comments: the output stays a table to paste
        print(f"# {line}")
    print(f"[probes]\nred = {fmt(found.red)}\ngreen = {fmt(found.green)}\nradius = {radius}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
