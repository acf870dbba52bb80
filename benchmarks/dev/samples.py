"""Where the ray caster's time goes: samples per image, the share that meets material, ns per sample.

For the four benchmark scans (``benchmarks/scenes.py``) at 1024x768: the samples taken (after
empty-space skipping and early termination), those whose classification has non-zero
opacity, and the CPU time per sample taken. If nearly every sample taken meets material,
better skipping cannot buy much; the cost per sample is then the limit. Also the time to
build the empty-space octant maps (``renderer.march.octant_distances``) once per transfer
function, least of 3.
Run: ``python -m benchmarks.dev.samples``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from benchmarks.scenes import SCANS, bench_scene
from renderer.march import octant_distances
from renderer.raycast import GpuRayCaster
from renderer.render import march_inputs, prepare_volume


def main(argv: list[str] | None = None) -> int:
    """Print one line per scan."""
    argparse.ArgumentParser(prog="python -m benchmarks.dev.samples", description=__doc__.splitlines()[0]).parse_args(
        argv
    )  # no options: --help, and a refusal of any other argument
    counting, timing = GpuRayCaster(), GpuRayCaster()
    print("scan    samples taken  with opacity > 0  CPU ms  ns per sample (all threads)  octant maps ms")
    for name in SCANS:
        scene = bench_scene(name, 1024, 768)
        inputs = march_inputs(scene, prepare_volume(scene))
        counts = counting.sample_counts(inputs, scene.camera, "left")
        taken, visible = float(counts[..., 0].sum()), float(counts[..., 1].sum())
        timing.render(inputs, scene.camera, "left")  # warm-up
        cpu = []
        for _ in range(3):
            start = time.process_time()
            timing.render(inputs, scene.camera, "left")
            cpu.append(time.process_time() - start)
        ms = 1000 * statistics.median(cpu)
        maps = []
        for _ in range(3):
            start = time.perf_counter()
            octant_distances(inputs.occupancy)
            maps.append(1000 * (time.perf_counter() - start))
        print(
            f"{name:7} {taken / 1e6:11.1f}M  {visible / 1e6:9.1f}M ({visible / taken:4.0%})  {ms:6.0f}  "
            f"{1e6 * ms / taken:6.1f}"
            f"  {min(maps):27.0f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
