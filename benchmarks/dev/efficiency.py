"""How close our caster runs to this machine's limit: the samples that matter at measured throughput.

``python -m benchmarks.dev.efficiency [--quick]``. For each shared scan (benchmark scenes, 512x384;
``--quick`` 160x120), one eye:

- **samples that matter**: from the float64 reference (``renderer.reference``, which skips
  nothing), per ray the samples with non-zero opacity composited before the transmittance
  falls to 1% (opacity 0.99): empty space and what lies behind opaque material excluded;
- **throughput**: ``benchmarks.dev.throughput.trilinear_throughput``: the measured cost of one
  classified ray-march sample (a filtered 3D fetch, a table fetch, a composite) on this
  machine's GL, in wall and CPU ns, marching along the texture axis where it is cheapest;
- **our time**: ``GpuRayCaster.render`` of the same scene, early termination at the same
  opacity 0.99 (the renderer's default; the benchmark scenes' 1 - 1/255 matches VTK GPU for
  the side-by-side benchmarks and would take samples past the ones that matter), median
  after a warm-up, wall and CPU;
- **samples taken**: ours, after empty-space skipping and early termination (the caster's
  counting variant), for comparison, and the passes the SIMD groups ran: llvmpipe shades 8
  fragments at once (two 2x2 quads) and runs each pass of a loop for all 8 lanes while any is
  in it, so a group runs its longest run in every brick, its idle lanes along (at about 80%
  of a busy lane's cost, ``benchmarks.dev.control_flow``). The counting variant measures them
  (``lane_share`` in ``raycast.frag.glsl``, by ballot; a lower bound, and not measured on a GL
  without GL_ARB_shader_ballot): the **sample passes** and the **brick-test passes**, in lanes;
  the **lockstep factor** is sample passes over samples taken.

Efficiency = samples that matter x ns per sample / our time (wall with wall, CPU with CPU).
Target: at least 50%. A figure near 100% means only fewer samples could be faster;
our time also pays for ray setup, the empty-space tests and skipped-sample bookkeeping. The
efficiency is the product of three factors, printed with it: samples that matter over samples
taken (the air inside visible bricks), samples taken over sample passes (lockstep), and the
**pass share**: the sample passes at the measured throughput over our time (what is left is
the brick tests, ray set-up and read-back).

Writes ``results/bench_efficiency.csv``.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np

from benchmarks.dev.throughput import trilinear_throughput
from benchmarks.scenes import SCANS, bench_scene
from benchmarks.timing import RESULTS, write_rows
from renderer.raycast import GpuRayCaster
from renderer.reference import render_reference
from renderer.render import march_inputs, prepare_volume

FULL = (512, 384, 3)
QUICK = (160, 120, 1)
MATTER_OPACITY = 0.99  # transmittance 1%


def measure_scan(name: str, width: int, height: int, repeats: int, caster: GpuRayCaster, counter: GpuRayCaster) -> dict:
    """Samples that matter, samples taken, the groups' sample and brick-test passes, and our
    median time for one scan."""
    scene = bench_scene(name, width, height)
    inputs = dataclasses.replace(march_inputs(scene, prepare_volume(scene)), termination_opacity=MATTER_OPACITY)
    counts = np.zeros((height, width), dtype=np.int64)
    start = time.perf_counter()
    render_reference(inputs, scene.camera, "left", counts=counts)
    reference_s = time.perf_counter() - start
    with caster.ctx:
        counted = counter.sample_counts(inputs, scene.camera, "left").astype(np.float64)
        caster.render(inputs, scene.camera, "left")  # warm-up
        wall, cpu = [], []
        for _ in range(repeats):
            begin, begin_cpu = time.perf_counter(), time.process_time()
            caster.render(inputs, scene.camera, "left")
            wall.append(1000.0 * (time.perf_counter() - begin))
            cpu.append(1000.0 * (time.process_time() - begin_cpu))
        caster.forget()
        counter.forget()
    return {
        "scan": name,
        "width": width,
        "height": height,
        "repeats": repeats,
        "samples_that_matter": int(counts.sum()),
        "samples_taken": int(counted[..., 0].sum()),
        "sample_passes": float(counted[..., 2].sum()),
        "brick_test_passes": float(counted[..., 3].sum()),
        "lockstep_factor": float(counted[..., 2].sum() / counted[..., 0].sum())
        if counted[..., 2].any()
        else float("nan"),
        "ours_ms": statistics.median(wall),
        "ours_cpu_ms": statistics.median(cpu),
        "reference_s": reference_s,
    }


def main(argv: list[str] | None = None) -> int:
    """Print one line per scan and write the CSV."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dev.efficiency", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK[0]}x{QUICK[1]}, one repeat (default {FULL[0]}x{FULL[1]}, {FULL[2]})",
    )
    args = parser.parse_args(argv)
    width, height, repeats = QUICK if args.quick else FULL
    caster = GpuRayCaster()
    counter = GpuRayCaster(caster.ctx)
    throughput_settings = {"size": (256, 192), "counts": (0, 16, 64), "repeats": 3} if args.quick else {}
    throughput = trilinear_throughput(caster.ctx, **throughput_settings)
    wall_ns, cpu_ns = throughput["wall_ns_per_sample"], throughput["cpu_ns_per_sample"]
    print(
        f"throughput (classified, {throughput['pattern']}, the fastest axis): {wall_ns:.2f} ns wall, {cpu_ns:.2f} ns "
        "CPU per sample",
        flush=True,
    )
    rows = []
    for name in SCANS:
        row = measure_scan(name, width, height, repeats, caster, counter)
        row["throughput_wall_ns"], row["throughput_cpu_ns"] = wall_ns, cpu_ns
        row["efficiency_wall"] = row["samples_that_matter"] * wall_ns * 1e-6 / row["ours_ms"]
        row["efficiency_cpu"] = row["samples_that_matter"] * cpu_ns * 1e-6 / row["ours_cpu_ms"]
        row["pass_share_cpu"] = row["sample_passes"] * cpu_ns * 1e-6 / row["ours_cpu_ms"]
        rows.append(row)
        print(
            f"  {name:7} samples that matter {row['samples_that_matter'] / 1e6:6.2f}M, taken "
            f"{row['samples_taken'] / 1e6:6.2f}M, "
            f"passes {row['sample_passes'] / 1e6:.2f}M (lockstep factor {row['lockstep_factor']:.2f}), "
            f"brick-test passes {row['brick_test_passes'] / 1e6:.2f}M; "
            f"ours {row['ours_ms']:.0f} ms (CPU {row['ours_cpu_ms']:.0f}); efficiency {row['efficiency_wall']:.0%} "
            "wall, "
            f"{row['efficiency_cpu']:.0%} CPU = {row['samples_that_matter'] / row['samples_taken']:.0%} of taken "
            f"x {1 / row['lockstep_factor']:.0%} of passes x pass share {row['pass_share_cpu']:.0%}  (reference "
            f"{row['reference_s']:.0f} s)",
            flush=True,
        )
    out = write_rows(RESULTS / "bench_efficiency.csv", rows)
    worst = min(min(row["efficiency_wall"], row["efficiency_cpu"]) for row in rows)
    print(f"target (at least 50%): {'met' if worst >= 0.5 else 'not met'} (lowest {worst:.0%}); wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
