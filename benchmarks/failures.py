"""Where methods fail: extreme settings for ours and VTK's mappers, against a float64 reference.

``python -m benchmarks.failures [--quick]`` renders one image per case and renderer and says
what broke: a hang (cut off by a timeout), a crash, an error and its message, or an artefact
measured against ``renderer.reference.render_reference``.

The cases start from the benchmark scenes (``benchmarks.scenes``: cyclopean eye, front view,
termination at ``1 - 1/255``) at 160x120 pixels, so that the float64 reference is quick:

- ``baseline``: the Engine scan with the renderer's defaults (step 1/2 voxel);
- ``step_1_16`` and ``step_8``: a sample step of 1/16 voxel and of 8 voxels;
- ``opacity_1`` and ``opacity_1e-4``: every non-zero opacity of the transfer function set to
  1.0 (each reference step opaque: a hard surface) or to 1e-4 (nearly transparent);
- ``grazing``: elevation 89.9 degrees, so the Engine's two large faces are seen edge-on and
  the rays run nearly parallel to them;
- ``inside``: the eye 20 mm inside the volume (viewing distance 30 mm, less than half the
  volume's 100 mm depth), the screen shrunk to keep the field of view;
- ``mni``, ``mni_noise_0.05`` and ``mni_noise_0.15``: the MNI brain scan, clean and with
  seeded Gaussian noise of 5% and 15% of the value window added to the windowed values
  (clipped to [0, 1]; brick ranges recomputed, so empty-space skipping sees the noise). The
  transfer function is clear below 0.3, so 5% noise leaves the air transparent and 15%
  does not;
- ``eta_1e-4`` and ``eta_1`` (ours only): the thaumatrope stimulus (``build_stimulus``) of the
  shipped scene ``protocols/scenes/engine_A.toml`` with Eq. 2's penetration ``eta`` at 1e-4,
  where ``n = floor(eta w / d0) = 0`` must end in a clear error, and at 1.0.

Each case and renderer runs in its own subprocess with a timeout, so a hang is cut off and
reported, and a crash takes only its own row. Renderers: ours (``GpuRayCaster``), VTK's
FixedPoint and GPU mappers (``benchmarks.vtk_peer``; for a rotated view VTK gets the upright
volume and the inversely rotated camera, which is the same picture, since its peer takes
axis-aligned volumes only), and vispy's ``Volume`` (``benchmarks.vispy_peer``, which takes the
rotated placement as it is), whichever are installed. Time: one warm-up, then the median of up to 3 timed renders
(wall and process CPU). For the eta cases the time is the whole ``build_stimulus``, and the
image compared is the additional cue (the scene with opacities scaled by ``beta``), whose
march Eq. 2 decides.

Errors, in 8-bit units (RMSE over pixels and channels, and the maximum), of the image as
displayed (ours and the reference rounded to 8 bits like VTK's RGBA8):

- against the reference on the same inputs (same step, transfer function, camera): what the
  renderer gets wrong in doing the job it was given. VTK's floor is its baseline row (its
  box ends at the outer voxel centres, ours half a voxel further out; FP composites in
  fixed point);
- against a fine reference at 1/8-voxel step (``--quick`` skips it): the artefact a user
  sees, undersampling included.

A row's outcome is ``timed out``, ``crashed`` or ``error`` (``clear error, as required``
where the case asks for one); for a finished render, ``differs from reference`` where its
RMSE against the same-inputs reference exceeds the renderer's own baseline row's by more
than ``ARTEFACT_RMSE``, ``artefact`` where its RMSE against the fine reference does, both,
or ``ok``; ``non-finite pixels`` where ours wrote NaN or infinity. For ours the samples
taken and those with non-zero opacity are counted too (``GpuRayCaster.sample_counts``), which shows
what noise does to empty-space skipping.

Prints the table and writes ``results/bench_failures.csv`` (machine facts in every row),
``results/bench_failures.md`` and ``results/bench_failures.png`` (every image, by case
and renderer).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from benchmarks.compare import displayed_uint8, error_8bit
from benchmarks.scenes import bench_scene
from benchmarks.timing import command_line, print_facts
from renderer.march import brick_value_ranges, rotation_matrix
from renderer.render import PreparedVolume, march_inputs, prepare_volume
from renderer.scene import Scene, load_scene
from renderer.transfer import TransferFunction
from renderer.volume import Volume

ROOT = Path(__file__).resolve().parent.parent
STIMULUS_SCENE = ROOT / "protocols" / "scenes" / "engine_A.toml"
IMAGE_SIZE = (160, 120)
FINE_STEP = 1.0 / 8.0
NOISE_SEED = 0
#: RMSE (8-bit units) above the renderer's own baseline row's that counts as a finding.
ARTEFACT_RMSE = 2.0
MAX_REPEATS = 3
#: Timed renders stop at one where the warm-up says MAX_REPEATS would take longer than this.
TIMED_BUDGET_S = 10.0

OURS = "ours"
VTK_PEERS = ("vtk_fixedpoint", "vtk_gpu")
PEERS = (*VTK_PEERS, "vispy")
REFERENCE, FINE_REFERENCE = "reference", "fine_reference"
Result = TypeVar("Result")
LABELS = {
    OURS: "ours",
    "vtk_fixedpoint": "VTK FP",
    "vtk_gpu": "VTK GPU",
    "vispy": "vispy",
    REFERENCE: "reference",
    FINE_REFERENCE: "fine reference",
}


@dataclass(frozen=True)
class Case:
    """One extreme setting: which scan it starts from and what it changes."""

    name: str
    what: str
    scan: str  # a scan of benchmarks.scenes
    in_quick: bool
    with_peers: bool = True
    step: float | None = None  # voxels
    opacity: float | None = None  # every non-zero control-point opacity set to this
    elevation: float = 0.0  # degrees
    viewing_distance_mm: float | None = None  # screen (at the volume centre) to eye; FOV kept
    noise_sigma: float = 0.0  # Gaussian noise on the windowed values
    penetration: float | None = None  # Eq. 2's eta: a stimulus of STIMULUS_SCENE instead of a plain render
    error_expected: str = ""  # text the required clear error contains


CASES = (
    Case("baseline", "Engine, renderer defaults (step 1/2 voxel)", "engine", True),
    Case("step_1_16", "step 1/16 voxel", "engine", False, step=1.0 / 16.0),
    Case("step_8", "step 8 voxels", "engine", True, step=8.0),
    Case("opacity_1", "every non-zero opacity 1.0 per reference step", "engine", False, opacity=1.0),
    Case("opacity_1e-4", "every non-zero opacity 1e-4 per reference step", "engine", False, opacity=1e-4),
    Case("grazing", "elevation 89.9 deg: the large faces edge-on", "engine", True, elevation=89.9),
    Case(
        "inside",
        "eye 20 mm inside the volume (viewing distance 30 mm < half depth 50 mm)",
        "engine",
        True,
        viewing_distance_mm=30.0,
    ),
    Case("mni", "MNI scan, renderer defaults", "mni", True),
    Case("mni_noise_0.05", "MNI + Gaussian noise, sigma 5% of the window", "mni", False, noise_sigma=0.05),
    Case(
        "mni_noise_0.15",
        "MNI + Gaussian noise, sigma 15% of the window (air reaches the visible range)",
        "mni",
        True,
        noise_sigma=0.15,
    ),
    Case(
        "eta_1e-4",
        "stimulus, penetration 1e-4 (Eq. 2: n = 0)",
        "engine",
        True,
        with_peers=False,
        penetration=1e-4,
        error_expected="n = 0",
    ),
    Case("eta_1", "stimulus, penetration 1.0", "engine", False, with_peers=False, penetration=1.0),
)
CASES_BY_NAME = {case.name: case for case in CASES}
#: The case whose rows give each renderer's floors (see ARTEFACT_RMSE), per scan.
BASELINES = {"engine": "baseline", "mni": "mni"}


@dataclass
class Row:
    """One case and renderer: outcome, time, and errors against both references."""

    case: str
    renderer: str
    outcome: str = ""
    status: str = ""  # ok, error, timed out, crashed
    message: str = ""
    repeats: int = 0
    median_ms: float | None = None
    median_cpu_ms: float | None = None
    rmse_vs_reference: float | None = None
    max_vs_reference: float | None = None
    rmse_vs_fine: float | None = None
    max_vs_fine: float | None = None
    nonfinite_pixels: int | None = None
    samples_taken: int | None = None  # ours: after empty-space skipping and early termination
    visible_samples: int | None = None  # ours: samples with non-zero opacity
    notes: str = ""


# ----------------------------------------------------------------------------- building a case


def with_opacity(transfer: TransferFunction, opacity: float) -> TransferFunction:
    """The same control points with every non-zero opacity replaced by ``opacity``."""
    points = transfer.points.copy()
    points[points[:, 4] > 0, 4] = opacity
    return TransferFunction.from_points(points)


def with_noise(prepared: PreparedVolume, sigma: float, seed: int = NOISE_SEED) -> PreparedVolume:
    """Windowed values plus seeded Gaussian noise of ``sigma``, clipped to [0, 1], re-bricked.

    The volume's raw data stays clean: the march reads the values only.
    """
    rng = np.random.default_rng(seed)
    values = prepared.values + np.float32(sigma) * rng.standard_normal(prepared.values.shape, dtype=np.float32)
    np.clip(values, 0.0, 1.0, out=values)
    lows, highs = brick_value_ranges(values)
    return PreparedVolume(prepared.volume, values, lows, highs, prepared.window, prepared.seconds)


def case_scene(case: Case) -> Scene:
    """The case's scene (for the eta cases the stimulus scene with its penetration)."""
    width, height = IMAGE_SIZE
    if case.penetration is not None:
        scene = load_scene(STIMULUS_SCENE)
        camera = dataclasses.replace(scene.camera, width_px=width, height_px=height)
        return dataclasses.replace(
            scene, camera=camera, pipeline=dataclasses.replace(scene.pipeline, penetration=case.penetration)
        )
    scene = bench_scene(case.scan, width, height)
    changes: dict = {"elevation": case.elevation}
    if case.step is not None:
        changes["step_voxels"] = case.step
    if case.opacity is not None:
        changes["transfer"] = with_opacity(scene.transfer, case.opacity)
    if case.viewing_distance_mm is not None:
        shrink = case.viewing_distance_mm / scene.camera.viewing_distance_mm
        changes["camera"] = dataclasses.replace(
            scene.camera,
            viewing_distance_mm=case.viewing_distance_mm,
            screen_width_mm=scene.camera.screen_width_mm * shrink,
        )
    return dataclasses.replace(scene, **changes)


def case_volume(case: Case, scene: Scene, cache: Path) -> PreparedVolume:
    """The scene's prepared volume with the case's noise, prepared once per run and kept in ``cache``.

    The first child that needs a volume prepares it and saves it as ``.npy`` files; the
    children after it load them, which spares each of them the loading and bricking.
    """
    folder = cache / f"{Path(scene.volume['path']).name}_noise{case.noise_sigma:g}"
    names = ("data", "values", "brick_lows", "brick_highs", "affine", "window")
    if folder.is_dir():
        data, values, lows, highs, affine, window = (np.load(folder / f"{name}.npy") for name in names)
        return PreparedVolume(
            Volume(data, affine, scene.name), values, lows, highs, (float(window[0]), float(window[1])), 0.0
        )
    prepared = prepare_volume(scene)
    if case.noise_sigma > 0:
        prepared = with_noise(prepared, case.noise_sigma)
    partial = cache / f"{folder.name}.partial"
    partial.mkdir()
    arrays = (
        prepared.volume.data,
        prepared.values,
        prepared.brick_lows,
        prepared.brick_highs,
        prepared.volume.affine,
        np.array(prepared.window),
    )
    for name, array in zip(names, arrays):
        np.save(partial / f"{name}.npy", array)
    partial.rename(folder)
    return prepared


def vtk_camera_for_rotation(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, focal point and view-up that show the upright volume as ``scene`` shows the rotated one.

    Our world point is ``p = R q`` for the upright volume's point ``q``, so a camera at ``e``
    looking at ``p`` sees what a camera at ``R^T e``, turned by ``R^T``, sees of ``q``.
    """
    rotation = rotation_matrix(scene.azimuth, scene.elevation, scene.roll)
    camera = scene.camera
    eye = camera.eye_position("cyclopean")
    focal = np.array([eye[0], eye[1], camera.screen_z_mm])
    return rotation.T @ eye, rotation.T @ focal, rotation.T @ np.array([0.0, 1.0, 0.0])


# ----------------------------------------------------------------------------- the child


def timed(run: Callable[[], Result], warm_up: bool = True) -> tuple[Result, dict]:
    """Run (after a warm-up) up to MAX_REPEATS times; the last result and the median times."""
    repeats = 1
    if warm_up:
        start = time.perf_counter()
        run()
        repeats = MAX_REPEATS if (time.perf_counter() - start) * MAX_REPEATS <= TIMED_BUDGET_S else 1
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        result = run()
        wall.append(1000.0 * (time.perf_counter() - start))
        cpu.append(1000.0 * (time.process_time() - start_cpu))
    return result, {"repeats": repeats, "median_ms": statistics.median(wall), "median_cpu_ms": statistics.median(cpu)}


def stimulus_role(case: Case, role: str, cache: Path) -> tuple[np.ndarray, dict]:
    """Eta cases: our whole stimulus (timed) and its cue image, or the reference of that cue.

    Ours calls ``build_stimulus`` first, so that an error Eq. 2 raises is the pipeline's own.
    """
    from renderer.stimulus import build_stimulus, cue_opacity_scale

    scene = case_scene(case)
    prepared = case_volume(case, scene, cache)
    notes: list[str] = []
    if role == OURS:
        from renderer.raycast import GpuRayCaster

        caster = GpuRayCaster()
        stimulus, timing = timed(lambda: build_stimulus(scene, "thaumatrope", caster, prepared))
        frames = [frame for frames in stimulus.frames.values() for frame in frames]
        timing["nonfinite_pixels"] = int(sum(np.count_nonzero(~np.isfinite(frame)) for frame in frames))
        notes = stimulus.record["warnings"]
    scale = cue_opacity_scale(scene, prepared)
    cue = dataclasses.replace(
        march_inputs(scene, prepared, scene.transfer.scaled_opacity(scale.beta)), probes=np.zeros((0, 4))
    )
    if role == REFERENCE:
        from renderer.reference import render_reference

        return timed(lambda: displayed_uint8(render_reference(cue, scene.camera, "left")[0]), warm_up=False)
    timing["notes"] = "; ".join([f"beta {scale.beta:.3g}, n = {scale.samples}", *notes])
    return displayed_uint8(caster.render(cue, scene.camera, "left")[0]), timing


def run_role(case: Case, role: str, cache: Path) -> tuple[np.ndarray, dict]:
    """Run in the child: one renderer (or reference) on one case; the 8-bit image and timings."""
    if role in VTK_PEERS:
        from benchmarks import vtk_peer

        vtk_peer.open_display()  # before any other EGL user in this process
    if case.penetration is not None:
        return stimulus_role(case, role, cache)
    scene = case_scene(case)
    prepared = case_volume(case, scene, cache)
    if role == FINE_REFERENCE:
        scene = dataclasses.replace(scene, step_voxels=min(FINE_STEP, scene.step))
    inputs = march_inputs(scene, prepared)
    if role in (REFERENCE, FINE_REFERENCE):
        from renderer.reference import render_reference

        return timed(lambda: displayed_uint8(render_reference(inputs, scene.camera, "left")[0]), warm_up=False)
    if role == OURS:
        from renderer.raycast import GpuRayCaster

        caster = GpuRayCaster()
        rgba, timing = timed(lambda: caster.render(inputs, scene.camera, "left")[0])
        timing["nonfinite_pixels"] = int(np.count_nonzero(~np.isfinite(rgba)))
        counts = GpuRayCaster(caster.ctx).sample_counts(inputs, scene.camera, "left")
        timing["samples_taken"] = int(counts[..., 0].sum(dtype=np.float64))
        timing["visible_samples"] = int(counts[..., 1].sum(dtype=np.float64))
        return displayed_uint8(rgba), timing
    if role == "vispy":  # vispy's transform takes our rotated placement as it is
        from benchmarks.vispy_peer import VispyPeer

        peer = VispyPeer(role, scene, inputs)
        try:
            return timed(peer.render)
        finally:
            peer.close()
    upright = dataclasses.replace(scene, azimuth=0.0, elevation=0.0, roll=0.0)
    peer = vtk_peer.VtkPeer(role, upright, march_inputs(upright, prepared))
    position, focal, up = vtk_camera_for_rotation(scene)
    vtk_camera = peer.renderer.GetActiveCamera()
    vtk_camera.SetPosition(*position)
    vtk_camera.SetFocalPoint(*focal)
    vtk_camera.SetViewUp(*up)
    try:
        return timed(peer.render)
    finally:
        peer.close()


def child_main(case_name: str, role: str, image_path: Path) -> int:
    """Print one JSON line: the timings, or the error; save the image as ``.npy``."""
    try:
        image, result = run_role(CASES_BY_NAME[case_name], role, image_path.parent)
    except Exception as error:  # any failure is the row's outcome, reported, not raised
        print(json.dumps({"status": "error", "message": f"{type(error).__name__}: {error}"}), flush=True)
        return 1
    np.save(image_path, image)
    print(json.dumps({"status": "ok", **result}), flush=True)
    return 0


# ----------------------------------------------------------------------------- the parent


def run_child(case: Case, role: str, folder: Path, timeout_s: float) -> tuple[dict, np.ndarray | None]:
    """One role of one case in a fresh subprocess; its result and image (None if it failed)."""
    image_path = folder / f"{case.name}__{role}.npy"
    command = [sys.executable, "-m", "benchmarks.failures", "--child", case.name, role, str(image_path)]
    try:
        done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"status": "timed out", "message": f"no result within {timeout_s:.0f} s (cut off)"}, None
    lines = done.stdout.strip().splitlines()
    if done.returncode < 0:
        return {"status": "crashed", "message": f"killed by signal {-done.returncode}"}, None
    if not lines:
        reason = done.stderr.strip().splitlines()
        return {"status": "crashed", "message": reason[-1] if reason else f"exit code {done.returncode}"}, None
    result = json.loads(lines[-1])
    return result, np.load(image_path) if result["status"] == "ok" else None


def outcome(row: Row, case: Case, floors: tuple[float, float | None] | None) -> str:
    """The row's verdict (see the module docstring).

    ``floors``: the RMSE of the renderer's baseline row against the reference and the fine
    reference (the baseline row is judged against its own, so against zero excess; the fine
    one is None where the baseline had no fine reference); None where the scan has no
    baseline row for this renderer (no floor: 0).
    """
    if row.status == "error":
        return "clear error, as required" if case.error_expected and case.error_expected in row.message else "error"
    if row.status != "ok":
        return row.status
    if case.error_expected:
        return "no error, though one is required"
    reference_floor, fine_floor = floors or (0.0, 0.0)
    findings = []
    if row.nonfinite_pixels:
        findings.append("non-finite pixels")
    if row.rmse_vs_reference is not None and row.rmse_vs_reference > reference_floor + ARTEFACT_RMSE:
        findings.append("differs from reference")
    if row.rmse_vs_fine is not None and row.rmse_vs_fine > (fine_floor or 0.0) + ARTEFACT_RMSE:
        findings.append("artefact")
    return ", ".join(findings) or "ok"


def case_rows(
    case: Case,
    renderers: tuple[str, ...],
    fine: bool,
    folder: Path,
    timeout_s: float,
    floors: dict,
    images: dict,
    log: Callable[[str], None],
) -> list[Row]:
    """The references and every renderer on one case, compared; their images go into ``images``."""
    references: dict[str, np.ndarray | None] = {}
    rows = []
    fine_is_reference = case.step is not None and case.step <= FINE_STEP  # already at least as fine
    roles = [REFERENCE] + ([FINE_REFERENCE] if fine and case.penetration is None and not fine_is_reference else [])
    roles += [OURS] + ([peer for peer in renderers if peer in PEERS] if case.with_peers else [])
    for role in roles:
        result, image = run_child(case, role, folder, timeout_s)
        row = Row(
            case.name,
            role,
            status=result["status"],
            message=result.get("message", ""),
            repeats=result.get("repeats", 0),
            median_ms=result.get("median_ms"),
            median_cpu_ms=result.get("median_cpu_ms"),
            nonfinite_pixels=result.get("nonfinite_pixels"),
            samples_taken=result.get("samples_taken"),
            visible_samples=result.get("visible_samples"),
            notes=result.get("notes", ""),
        )
        images[(case.name, role)] = image
        if role in (REFERENCE, FINE_REFERENCE):
            references[role] = image
            if fine and fine_is_reference:
                references[FINE_REFERENCE] = images[(case.name, FINE_REFERENCE)] = image
        elif image is not None:
            if references.get(REFERENCE) is not None:
                row.rmse_vs_reference, row.max_vs_reference = error_8bit(image, references[REFERENCE])
            if references.get(FINE_REFERENCE) is not None:
                row.rmse_vs_fine, row.max_vs_fine = error_8bit(image, references[FINE_REFERENCE])
        if case.name == BASELINES.get(case.scan) and row.rmse_vs_reference is not None:
            floors[(case.scan, role)] = (row.rmse_vs_reference, row.rmse_vs_fine)
        row.outcome = outcome(row, case, floors.get((case.scan, role)))
        log(
            f"{case.name} {LABELS[role]}: {row.outcome}"
            + (f" ({row.message})" if row.message else "")
            + (f", {row.median_ms:.0f} ms" if row.median_ms is not None else "")
            + (f", RMSE {row.rmse_vs_reference:.2f}" if row.rmse_vs_reference is not None else "")
        )
        rows.append(row)
    return rows


def cell(value: float | None, digits: int = 1) -> str:
    """A number for the table, ``-`` where there is none."""
    return "-" if value is None else f"{value:.{digits}f}"


TABLE_HEADER = [
    "case",
    "renderer",
    "outcome",
    "ms",
    "CPU ms",
    "RMSE vs ref",
    "max vs ref",
    "RMSE vs fine",
    "max vs fine",
    "samples M (visible)",
    "message / notes",
]


def table_lines(rows: list[Row]) -> list[list[str]]:
    """The table's header and one line per row."""
    lines = [TABLE_HEADER]
    for r in rows:
        lines.append(
            [
                r.case,
                LABELS[r.renderer],
                r.outcome,
                cell(r.median_ms, 0),
                cell(r.median_cpu_ms, 0),
                cell(r.rmse_vs_reference, 2),
                cell(r.max_vs_reference, 0),
                cell(r.rmse_vs_fine, 2),
                cell(r.max_vs_fine, 0),
                "-" if r.samples_taken is None else f"{r.samples_taken / 1e6:.2f} ({r.visible_samples / 1e6:.2f})",
                "; ".join(part for part in (r.message, r.notes) if part),
            ]
        )
    return lines


def print_table(rows: list[Row]) -> None:
    """The table, aligned, for the terminal."""
    lines = table_lines(rows)
    widths = [max(len(line[i]) for line in lines) for i in range(len(TABLE_HEADER) - 1)]
    for line in lines:
        print("  ".join(text.ljust(width) for text, width in zip(line, widths)) + "  " + line[-1])


def chart_images(path: Path, rows: list[Row], images: dict) -> None:
    """Every image in a grid: a row per case, a column per renderer, the outcome under each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(row.case for row in rows))
    roles = list(dict.fromkeys(row.renderer for row in rows))
    fig, axes = plt.subplots(len(cases), len(roles), figsize=(1.9 * len(roles), 1.65 * len(cases)), squeeze=False)
    by = {(row.case, row.renderer): row for row in rows}
    for i, case in enumerate(cases):
        for j, role in enumerate(roles):
            ax = axes[i][j]
            ax.set_xticks([])
            ax.set_yticks([])
            row = by.get((case, role))
            image = images.get((case, role))
            if image is not None:
                ax.imshow(image)
            if row is not None:
                ax.set_xlabel(
                    row.outcome if row.rmse_vs_fine is None else f"{row.outcome}\nfine RMSE {row.rmse_vs_fine:.1f}",
                    fontsize=6,
                )
            elif image is not None:
                ax.set_xlabel("the reference (as fine)", fontsize=6)
            if i == 0:
                ax.set_title(LABELS[role], fontsize=8)
            if j == 0:
                ax.set_ylabel(case, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_markdown(path: Path, rows: list[Row], cases: list[Case], facts: dict[str, str]) -> None:
    """The table as Markdown, with the cases, the command and the machine."""
    lines = [
        "# Where methods fail",
        "",
        (
            f"`{facts['command']}`, {facts['date']}; {facts['host_cpus']} CPUs ({facts['cpu_model']}), "
            f"{facts['gl_renderer']}, {facts['gl_version']}; VTK {facts['vtk_version']}; load average "
            f"{facts['load_average_1min']}."
        ),
        "",
        (
            f"{IMAGE_SIZE[0]}x{IMAGE_SIZE[1]} pixels, one cyclopean image per case and renderer, each in its own "
            "process with a timeout. "
            "Errors in 8-bit units against the float64 reference on the same inputs (ref) and at a 1/8-voxel step "
            "(fine). "
            f"Outcome: 'differs from reference' where the RMSE against ref is more than {ARTEFACT_RMSE:g} above the "
            "renderer's "
            "own baseline row's (engine: baseline, MNI: mni), 'artefact' where the RMSE against fine is. "
            "Samples: ours, taken (with non-zero opacity), in millions."
        ),
        "",
        "| case | what |",
        "|---|---|",
        *(f"| {case.name} | {case.what} |" for case in cases),
        "",
    ]
    table = table_lines(rows)
    lines.append("| " + " | ".join(table[0]) + " |")
    lines.append("|" + "---|" * len(table[0]))
    lines += ["| " + " | ".join(text.replace("|", "\\|") for text in line) + " |" for line in table[1:]]
    path.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    """Run the cases; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.failures", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a subset of the cases, no fine reference")
    parser.add_argument(
        "--timeout", type=float, help="seconds before a case's render is cut off (default 120, --quick 60)"
    )
    parser.add_argument("--child", nargs=3, metavar=("CASE", "ROLE", "IMAGE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        case_name, role, image_path = args.child
        return child_main(case_name, role, Path(image_path))

    # Imported here, not at the top: benchmarks.run imports VTK, which a child rendering ours must not load.
    from benchmarks import peers
    from benchmarks.run import RESULTS, machine_facts

    facts = machine_facts(peers.our_caster(), command_line("benchmarks.failures", argv))
    print_facts(facts)
    installed = peers.factories()
    renderers = (OURS, *(peer for peer in PEERS if peer in installed))
    cases = [case for case in CASES if case.in_quick or not args.quick]
    timeout_s = args.timeout or (60.0 if args.quick else 120.0)

    started = time.perf_counter()

    def log(text: str) -> None:
        print(f"[{time.perf_counter() - started:5.0f} s] {text}", flush=True)

    rows: list[Row] = []
    floors: dict[tuple[str, str], tuple[float, float | None]] = {}
    images: dict[tuple[str, str], np.ndarray | None] = {}
    with tempfile.TemporaryDirectory(prefix="bench_failures_") as scratch:
        for case in cases:
            rows += case_rows(case, renderers, not args.quick, Path(scratch), timeout_s, floors, images, log)
    facts["run_seconds"] = f"{time.perf_counter() - started:.0f}"

    print()
    print_table(rows)
    RESULTS.mkdir(exist_ok=True)
    records = [
        {k: round(v, 3) if isinstance(v, float) else v for k, v in dataclasses.asdict(row).items()} | facts
        for row in rows
    ]
    with (RESULTS / "bench_failures.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)
    write_markdown(RESULTS / "bench_failures.md", rows, cases, facts)
    chart_images(RESULTS / "bench_failures.png", rows, images)
    print(
        f"\nrun took {facts['run_seconds']} s; wrote {RESULTS}/bench_failures.csv, bench_failures.md and "
        "bench_failures.png"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
