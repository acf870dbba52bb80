"""Milliseconds per eye image: our GLSL ray caster beside VTK's two volume mappers and vispy.

``python -m benchmarks.run [--quick]`` renders each shared scan (Engine, Bonsai, CThead, MNI)
with our caster, ``vtkFixedPointVolumeRayCastMapper``, ``vtkGPUVolumeRayCastMapper`` and vispy's ``Volume`` in
one process: same values, transfer function, camera, image size and world sample distance.
Each renderer gets one warm-up render (shader compilation, uploads) and then ``N`` timed
renders, taken round-robin so that drifts in machine load hit all of them alike; the median
is reported, in wall-clock time and in CPU time of all the process's threads (which a busy,
shared machine disturbs less). A timed render includes the read-back of the image into host
memory.

Writes ``results/bench_render.csv`` (one row per scan and renderer, machine facts in every
row) and ``results/bench_<scan>_<renderer>.png``; prints the table and the machine facts.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
from collections.abc import Callable
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
from PIL import Image

from benchmarks import peers
from benchmarks.compare import displayed_uint8, error_8bit
from benchmarks.peers import vtk_peer
from benchmarks.scenes import SCANS, bench_scene
from benchmarks.timing import RESULTS, command_line, cpu_jiffies, cpu_model, print_facts, steal_share, time_round_robin
from renderer.raycast import GpuRayCaster
from renderer.render import march_inputs, prepare_volume

OURS = "ours"
VTK_PEERS = ("vtk_fixedpoint", "vtk_gpu")
PEERS = (*VTK_PEERS, "vispy")
LABELS = {OURS: "ours", **peers.LABELS}
#: Image size and timed repeats (after one warm-up) for a full and a ``--quick`` run.
FULL = (1024, 768, 3)
QUICK = (256, 192, 1)


@dataclass
class Measurement:
    """Timings of one renderer on one scan (wall and process CPU time), and its distance from ours."""

    scan: str
    width: int
    height: int
    renderer: str
    repeats: int
    median_ms: float
    min_ms: float
    max_ms: float
    median_cpu_ms: float
    ratio_to_faster_vtk: float | None = None
    cpu_ratio_to_faster_vtk: float | None = None
    ratio_to_fastest_peer: float | None = None
    rmse_vs_ours: float | None = None


def machine_facts(caster: GpuRayCaster, command: str) -> dict[str, str]:
    """Date, CPU, OpenGL and VTK facts that the numbers depend on."""
    info = caster.ctx.info
    facts = {
        "date": datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": command,
        "host_cpus": str(os.cpu_count()),
        "usable_cpus": str(len(os.sched_getaffinity(0))),
        "cpu_model": cpu_model(),
        "load_average_1min": f"{os.getloadavg()[0]:.2f}",
        "python": platform.python_version(),
        "gl_renderer": info["GL_RENDERER"],
        "gl_version": info["GL_VERSION"],
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", "unset (llvmpipe default: one thread per core)"),
        "vtk_version": "not installed",
        "vtk_gl_renderer": "",
        "vtk_threads": "",
    }
    if vtk_peer is not None:
        facts["vtk_version"] = vtk_peer.vtk_version()
        facts["vtk_gl_renderer"] = vtk_peer.gl_renderer()
        facts["vtk_threads"] = f"{vtk_peer.vtk_default_threads()} (vtkMultiThreader default)"
    return facts


def bench_scan(name: str, width: int, height: int, repeats: int, caster: GpuRayCaster) -> list[Measurement]:
    """Time every renderer on one scan and save their images."""
    scene = bench_scene(name, width, height)
    inputs = march_inputs(scene, prepare_volume(scene))

    def ours() -> np.ndarray:
        with caster.ctx:
            rgba, _ = caster.render(inputs, scene.camera, "left")
        return rgba

    renderers: dict[str, Callable[[], np.ndarray]] = {OURS: ours}
    running = {key: factory(scene, inputs) for key, factory in peers.factories().items()}
    renderers.update({key: peer.render for key, peer in running.items()})
    try:
        images, wall, cpu = time_round_robin(renderers, repeats)
    finally:
        for peer in running.values():
            peer.close()
        with caster.ctx:  # release our textures in our context, not whichever VTK left current
            caster.forget()

    images[OURS] = displayed_uint8(images[OURS])
    RESULTS.mkdir(exist_ok=True)
    rows = []
    for key, image in images.items():
        Image.fromarray(image).save(RESULTS / f"bench_{name}_{key}.png")
        ms, median_cpu = wall[key], statistics.median(cpu[key])
        rows.append(Measurement(name, width, height, key, repeats, statistics.median(ms), min(ms), max(ms), median_cpu))
        if key != OURS:
            rows[-1].rmse_vs_ours = error_8bit(image, images[OURS])[0]
    vtk_rows = [row for row in rows if row.renderer in VTK_PEERS]
    if vtk_rows:
        rows[0].ratio_to_faster_vtk = rows[0].median_ms / min(row.median_ms for row in vtk_rows)
        rows[0].cpu_ratio_to_faster_vtk = rows[0].median_cpu_ms / min(row.median_cpu_ms for row in vtk_rows)
    if running:
        rows[0].ratio_to_fastest_peer = rows[0].median_ms / min(row.median_ms for row in rows[1:])
    return rows


def print_table(rows: list[Measurement]) -> None:
    """Per scan: median wall and CPU ms per eye image, ours / faster VTK and / fastest peer, RMSE of each peer
    against ours."""
    renderers = (OURS, *PEERS)
    header = ["scan", "size", "N", *(f"{LABELS[k]} ms" for k in renderers), "ours / faster VTK", "ours / fastest peer"]
    header += [f"{LABELS[k]} CPU ms" for k in renderers] + ["CPU ratio"]
    header += [f"RMSE {LABELS[k]}" for k in PEERS]
    lines = [header]

    def cell(value: float | None, digits: int) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    for scan in dict.fromkeys(row.scan for row in rows):
        by = {row.renderer: row for row in rows if row.scan == scan}
        ours = by[OURS]
        line = [scan, f"{ours.width}x{ours.height}", str(ours.repeats)]
        line += [cell(by[k].median_ms if k in by else None, 1) for k in renderers]
        line.append(cell(ours.ratio_to_faster_vtk, 2))
        line.append(cell(ours.ratio_to_fastest_peer, 2))
        line += [cell(by[k].median_cpu_ms if k in by else None, 1) for k in renderers]
        line.append(cell(ours.cpu_ratio_to_faster_vtk, 2))
        line += [cell(by[k].rmse_vs_ours if k in by else None, 2) for k in PEERS]
        lines.append(line)
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    for line in lines:
        cells = [text.rjust(width) if i else text.ljust(width) for i, (text, width) in enumerate(zip(line, widths))]
        print("  ".join(cells))


def write_csv(path: Path, rows: list[Measurement], facts: dict[str, str]) -> None:
    """One row per scan and renderer, each carrying the machine facts."""
    rounded = [{k: round(v, 3) if isinstance(v, float) else v for k, v in asdict(row).items()} for row in rows]
    records = [{**row, **facts} for row in rounded]
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="256x192 images, 1 timed repeat (default 1024x768, 3)")
    parser.add_argument("--repeats", type=int, help="timed repeats after the warm-up (overrides the default)")
    parser.add_argument("--scans", nargs="+", choices=list(SCANS), default=list(SCANS), help="scans to run")
    args = parser.parse_args(argv)
    if args.repeats is not None and args.repeats < 1:
        parser.error("--repeats must be at least 1")
    width, height, repeats = QUICK if args.quick else FULL
    repeats = args.repeats or repeats

    caster = peers.our_caster()
    facts = machine_facts(caster, command_line("benchmarks.run", argv))
    print_facts(facts)

    rows: list[Measurement] = []
    before = cpu_jiffies()
    for name in args.scans:
        rows += bench_scan(name, width, height, repeats, caster)
    facts["cpu_steal"] = steal_share(before, cpu_jiffies())
    print()
    print(f"ms per eye image, median of {repeats} after 1 warm-up: wall clock, then CPU time of all threads.")
    print("VTK FP: vtkFixedPointVolumeRayCastMapper, VTK GPU: vtkGPUVolumeRayCastMapper, vispy: scene.visuals.Volume.")
    print("RMSE: each peer's image against ours, 8-bit units.")
    print_table(rows)
    out = RESULTS / "bench_render.csv"
    write_csv(out, rows, facts)
    print(f"\nCPU time taken by the hypervisor (steal) during the run: {facts['cpu_steal']}")
    print(f"wrote {out} and {len(rows)} images to {RESULTS}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
