"""The whole thaumatrope stimulus against the fastest peer's two plain eye images.

``python -m benchmarks.stimulus_cost [--quick]``. For each shared scan (the benchmark scenes
of ``benchmarks.scenes``, 1024x768; ``--quick`` 256x192), in one process, round-robin after a
warm-up each, median of wall and process CPU time:

- ours: ``renderer.stimulus.build_stimulus(scene, "thaumatrope")``: Eq. 2, content and cue
  marched together for both eyes, feature masking, luminance mapping and fusion of both eyes,
  the brightness match with its modulation guard, and the stimulus record (its brightness
  statistics included), the whole call timed, with the volume prepared once as a study does;
- each installed peer (``benchmarks.peers``): two plain renders of the same view, i.e. the
  traditional condition's content alone;
- for scale, our own two plain renders of that view (the march alone, no cue, no stages).

Target: ours at most 0.5x the fastest peer's two eyes in process CPU time (wall times on a
shared machine swing more; ``--peers vtk_fixedpoint`` runs the fastest peer alone). The
benchmark scenes' ``interocular_mm = 0`` (so that VTK's symmetric camera can match) makes
both eyes the cyclopean view; each eye is still rendered, so the cost is that of a stereo
pair. Printed per scan with ours: the wall time of its stages (``stimulus.json timings_s``).

Writes ``results/bench_stimulus_cost.csv``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from benchmarks import peers
from benchmarks.scenes import SCANS, bench_scene
from benchmarks.timing import RESULTS, write_rows
from renderer.camera import EYES
from renderer.raycast import GpuRayCaster
from renderer.render import march_inputs, prepare_volume
from renderer.stimulus import build_stimulus

FULL = (1024, 768, 3)
QUICK = (256, 192, 1)
#: The target: our whole stimulus at most this times the fastest peer's two eyes, in CPU time.
TARGET_CPU_RATIO = 0.5


def measure_scan(
    name: str, width: int, height: int, repeats: int, caster: GpuRayCaster, chosen: tuple[str, ...] | None = None
) -> dict[str, float | str]:
    """Median ms of our thaumatrope stimulus and of each peer's (of ``chosen``; None: every
    installed one) two eye renders."""
    scene = bench_scene(name, width, height)
    prepared = prepare_volume(scene)
    inputs = march_inputs(scene, prepared)
    running = {
        key: factory(scene, inputs)
        for key, factory in peers.factories().items()
        if chosen is None or key in chosen
    }

    stages: list[dict[str, float]] = []

    def ours() -> tuple[float, float]:
        start, start_cpu = time.perf_counter(), time.process_time()
        with caster.ctx:
            stimulus = build_stimulus(scene, "thaumatrope", caster, prepared)
        elapsed = 1000.0 * (time.perf_counter() - start), 1000.0 * (time.process_time() - start_cpu)
        stages.append(stimulus.record["timings_s"])
        return elapsed

    def pair(peer) -> tuple[float, float]:
        start, start_cpu = time.perf_counter(), time.process_time()
        peer.render()
        peer.render()
        return 1000.0 * (time.perf_counter() - start), 1000.0 * (time.process_time() - start_cpu)

    def ours_plain() -> tuple[float, float]:
        """Our own two plain eyes of the same view (the traditional's march alone), for scale."""
        start, start_cpu = time.perf_counter(), time.process_time()
        with caster.ctx:
            for eye in EYES:
                caster.render(inputs, scene.camera, eye)
        return 1000.0 * (time.perf_counter() - start), 1000.0 * (time.process_time() - start_cpu)

    jobs = {
        "ours_thaumatrope": ours,
        "ours_plain": ours_plain,
        **{key: (lambda peer=peer: pair(peer)) for key, peer in running.items()},
    }
    try:
        for job in jobs.values():
            job()  # warm-up: shaders, uploads, tables
        samples: dict[str, list[tuple[float, float]]] = {key: [] for key in jobs}
        for _ in range(repeats):
            for key, job in jobs.items():
                samples[key].append(job())
    finally:
        for peer in running.values():
            peer.close()
        with caster.ctx:
            caster.forget()
    row: dict[str, float | str] = {"scan": name, "width": width, "height": height, "repeats": repeats}
    for stage in ("render_s", "masking_s", "brightness_match_s", "mapping_and_fusion_s", "brightness_statistics_s"):
        row[f"ours_{stage[:-2]}_ms"] = 1000.0 * statistics.median(t.get(stage, 0.0) for t in stages[1:])
    for key, values in samples.items():
        row[f"{key}_ms"] = statistics.median(v[0] for v in values)
        row[f"{key}_cpu_ms"] = statistics.median(v[1] for v in values)
    if running:
        fastest = min(running, key=lambda key: row[f"{key}_ms"])
        fastest_cpu = min(running, key=lambda key: row[f"{key}_cpu_ms"])
        row["fastest_peer"] = fastest
        row["ratio"] = row["ours_thaumatrope_ms"] / row[f"{fastest}_ms"]
        row["cpu_ratio"] = row["ours_thaumatrope_cpu_ms"] / row[f"{fastest_cpu}_cpu_ms"]
        row["plain_cpu_ratio"] = row["ours_plain_cpu_ms"] / row[f"{fastest_cpu}_cpu_ms"]
    return row


def main(argv: list[str] | None = None) -> int:
    """Print one line per scan and write the CSV."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.stimulus_cost", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK[0]}x{QUICK[1]}, one repeat (default {FULL[0]}x{FULL[1]}, {FULL[2]})",
    )
    parser.add_argument(
        "--peers",
        type=lambda text: tuple(text.split(",")),
        help=f"peers to run, comma-separated, of {', '.join(peers.LABELS)} (default every installed one)",
    )
    parser.add_argument(
        "--scans",
        type=lambda text: tuple(text.split(",")),
        default=tuple(SCANS),
        help=f"scans, comma-separated (default {','.join(SCANS)})",
    )
    parser.add_argument("--repeats", type=int, help="timed rounds per scan (default 3; --quick 1)")
    args = parser.parse_args(argv)
    for asked, known, what in ((args.peers or (), peers.LABELS, "peer"), (args.scans, SCANS, "scan")):
        unknown = [name for name in asked if name not in known]
        if unknown:
            parser.error(f"unknown {what} {unknown[0]!r} (use {', '.join(known)})")
    width, height, repeats = QUICK if args.quick else FULL
    repeats = args.repeats or repeats
    caster = peers.our_caster()
    rows = []
    print(
        f"ms, median of {repeats}: our whole thaumatrope stimulus (both eyes) / the fastest peer's two plain eye "
        "renders"
    )
    shown = [key for key in peers.factories() if args.peers is None or key in args.peers]
    for name in args.scans:
        row = measure_scan(name, width, height, repeats, caster, args.peers)
        rows.append(row)
        peer_cells = ", ".join(
            f"{peers.LABELS[k]} {row[f'{k}_ms']:.0f} (CPU {row[f'{k}_cpu_ms']:.0f})" for k in shown
        )
        ratio = (
            f"; ratio {row['ratio']:.2f}, CPU {row['cpu_ratio']:.2f} (our two plain eyes: CPU "
            f"{row['ours_plain_cpu_ms']:.0f}, {row['plain_cpu_ratio']:.2f})"
            if "ratio" in row
            else ""
        )
        print(
            f"  {name:7} ours {row['ours_thaumatrope_ms']:.0f} (CPU {row['ours_thaumatrope_cpu_ms']:.0f}); "
            f"{peer_cells}{ratio}",
            flush=True,
        )
        print(
            f"          ours, wall ms: render {row['ours_render_ms']:.0f}, masking {row['ours_masking_ms']:.0f}, "
            f"brightness match {row['ours_brightness_match_ms']:.1f}, mapping and fusion "
            f"{row['ours_mapping_and_fusion_ms']:.0f}, "
            f"brightness statistics {row['ours_brightness_statistics_ms']:.0f}",
            flush=True,
        )
    out = write_rows(RESULTS / "bench_stimulus_cost.csv", rows)
    if rows and "ratio" in rows[0]:
        worst = max(row["cpu_ratio"] for row in rows)
        print(
            f"target (CPU at most {TARGET_CPU_RATIO}x): {'met' if worst <= TARGET_CPU_RATIO else 'not met'} "
            f"(worst CPU ratio {worst:.2f}, worst wall ratio {max(row['ratio'] for row in rows):.2f})"
        )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
