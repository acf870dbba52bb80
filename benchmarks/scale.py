"""Scale: time and peak memory from 64^3 to 512^3 voxels and from 256x192 to 1920x1080 pixels.

``python -m benchmarks.scale [--quick]`` runs two sweeps of one scene, the Shepp-Logan head
phantom (``renderer.phantoms``: a translucent brain inside a faint skull, with ventricles and
small features, so rays cross several translucent layers), for our caster and VTK's
FixedPoint and GPU mappers (``benchmarks.vtk_peer``):

- volume sweep: the phantom at 64^3, 96^3, 128^3, 192^3, 256^3, 384^3 and 512^3 voxels, at
  512x384 pixels;
- image sweep: 256x192, 512x384, 1024x768 and 1920x1080 pixels, at 256^3 voxels;
- ``--quick``: 64^3 and 128^3 at 256x192, and 256x192 and 512x384 at 128^3.

The full run takes about 4 minutes here (2 cores, llvmpipe), 512^3 being the largest part
(512 MiB of float32 values on the host and as much again in the texture).

Choices that keep the points comparable:

- Same picture at every resolution: the transfer function (the shipped Shepp-Logan setting
  A's control points, post-classified) is the same, and its opacity unit distance is
  ``(N - 1) / 127`` voxels, i.e. the same physical length (one voxel of the 128^3 phantom,
  whose voxels are ``100 / (N - 1)`` mm apart) at every ``N``; otherwise a finer volume
  would also be a more opaque one and early termination would hide the growth. The step is the scene's
  default, half a voxel, so the samples per ray double with ``N``. Cyclopean eye, front view, termination at
  ``1 - 1/255`` as in ``benchmarks.scenes``.
- One subprocess per point and renderer, so that no point inherits another's caches, heap
  or textures, and a point that runs past its time limit is cut off and reported as such.
  The phantom is generated and bricked once per resolution in the parent and handed over
  as ``.npy`` files, so the child's memory is the renderer's given its inputs (windowed
  values, brick ranges; the values array doubles as the volume's data), not the phantom
  generator's.
- Time per eye image: one warm-up render (shader compilation, uploads), then up to 3 timed
  renders (fewer where the warm-up shows they would take more than ``TIMED_BUDGET_S``);
  the median of wall-clock time and of process CPU time (all threads, llvmpipe's included,
  which a busy shared machine disturbs less than wall time). A render includes reading
  the image back.
- Memory: the child reads its resident set after the inputs are ready (``VmRSS``), resets
  the kernel's high-water mark (``/proc/self/clear_refs``), renders, and reads the peak
  (``VmHWM``). On llvmpipe, textures live in host memory, so that peak includes them.
  Texture sizes are also given: ours exactly as ``GpuRayCaster`` uploads them (float32
  volume, uint8 empty-space distances per 4^3 brick, float32 table, float32 RGBA and
  probe targets); VTK GPU's as the float32 scalar texture and an RGBA8 + depth frame
  buffer, assuming VTK uploads float scalars unconverted (VTK does not report it); VTK FP
  renders on the CPU and only draws its RGBA8 image.
- Work: rays x visible samples, the sum over pixels of the samples with non-zero opacity,
  counted by our caster's counting variant (``GpuRayCaster.sample_counts``, ``benchmarks.dev.samples``); it
  is a property
  of the scene, used as the x axis for all renderers. Per renderer, ``time = c * S^k`` is
  fitted by least squares in log-log over all its points (wall and CPU time separately).

Writes ``results/bench_scale.csv`` (every point, machine facts in every row),
``results/bench_scale_fit.csv`` and the log-log charts ``results/bench_scale_volume.png``
(time against voxels), ``bench_scale_image.png`` (time against pixels),
``bench_scale_work.png`` (time against rays x visible samples, with the fits) and
``bench_scale_memory.png`` (peak memory against voxels).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from benchmarks.scenes import TERMINATION_OPACITY
from benchmarks.timing import command_line, cpu_jiffies, print_facts, steal_share
from renderer.march import MarchInputs
from renderer.render import PreparedVolume, march_inputs, prepare_volume
from renderer.scene import Scene, scene_from_dict
from renderer.volume import Volume

PHANTOM = "shepp_logan"
#: The shipped scene ``protocols/scenes/shepp_logan_A.toml``'s control points (value, r, g, b, alpha).
TRANSFER_POINTS = [
    [0.00, 0.0, 0.0, 0.0, 0.0],
    [0.05, 0.2, 0.3, 0.8, 0.0],
    [0.15, 0.3, 0.5, 1.0, 0.01],
    [0.25, 1.0, 0.7, 0.3, 0.05],
    [0.35, 1.0, 0.4, 0.6, 0.08],
    [0.50, 0.5, 0.5, 0.5, 0.0],
    [0.90, 0.9, 0.9, 0.9, 0.0],
    [1.00, 0.9, 0.9, 0.9, 0.03],
]
#: The resolution at which the opacities are per voxel; at N voxels the unit distance is (N - 1) / (this - 1) voxels.
OPACITY_RESOLUTION = 128

OURS = "ours"
PEERS = ("vtk_fixedpoint", "vtk_gpu")
RENDERERS = (OURS, *PEERS)
LABELS = {OURS: "ours", "vtk_fixedpoint": "VTK FP", "vtk_gpu": "VTK GPU"}
COLOURS = {OURS: "tab:blue", "vtk_fixedpoint": "tab:orange", "vtk_gpu": "tab:green"}

MAX_REPEATS = 3
#: Timed renders stop at one where the warm-up says MAX_REPEATS would take longer than this.
TIMED_BUDGET_S = 20.0
MIB = 1024.0 * 1024.0


@dataclass(frozen=True)
class Plan:
    """The two sweeps and the time limit of one point (one renderer at one size)."""

    volume_sizes: tuple[int, ...]
    volume_sweep_image: tuple[int, int]
    image_sizes: tuple[tuple[int, int], ...]
    image_sweep_volume: int
    point_timeout_s: float


FULL = Plan(
    (64, 96, 128, 192, 256, 384, 512), (512, 384), ((256, 192), (512, 384), (1024, 768), (1920, 1080)), 256, 300.0
)
QUICK = Plan((64, 128), (256, 192), ((256, 192), (512, 384)), 128, 60.0)


@dataclass(frozen=True)
class Point:
    """One volume resolution and image size, and the sweeps it belongs to."""

    resolution: int
    width: int
    height: int
    sweeps: tuple[str, ...]


@dataclass
class Measurement:
    """One renderer at one point: status, times, memory and work."""

    sweeps: str
    renderer: str
    resolution: int
    voxels: int
    width: int
    height: int
    rays: int
    status: str  # "ok", "timed out", "failed"
    error: str = ""
    repeats: int = 0
    warmup_ms: float | None = None
    median_ms: float | None = None
    min_ms: float | None = None
    max_ms: float | None = None
    median_cpu_ms: float | None = None
    rss_inputs_mib: float | None = None
    peak_rss_mib: float | None = None
    texture_mib: float | None = None
    samples_taken: int | None = None  # ours only: after empty-space skipping and early termination
    visible_samples: int | None = None  # from ours, copied to every renderer of the point
    ns_per_visible_sample: float | None = None  # median CPU time / visible samples


def points(plan: Plan) -> list[Point]:
    """Every point of both sweeps, a point in both sweeps once."""
    sweeps: dict[tuple[int, int, int], list[str]] = {}
    for resolution in plan.volume_sizes:
        sweeps.setdefault((resolution, *plan.volume_sweep_image), []).append("volume")
    for width, height in plan.image_sizes:
        sweeps.setdefault((plan.image_sweep_volume, width, height), []).append("image")
    return [Point(r, w, h, tuple(names)) for (r, w, h), names in sorted(sweeps.items())]


def scale_scene(resolution: int, width: int, height: int) -> Scene:
    """The phantom at ``resolution``^3 seen from the front at ``width`` x ``height`` pixels."""
    return scene_from_dict(
        {
            "name": f"{PHANTOM}_{resolution}",
            "volume": {"phantom": PHANTOM, "resolution": resolution},
            "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
            "transfer_function": {
                "points": TRANSFER_POINTS,
                "opacity_unit_distance": (resolution - 1) / (OPACITY_RESOLUTION - 1),
            },
            "render": {"width": width, "height": height, "early_termination": TERMINATION_OPACITY},
            "stereo": {"interocular_mm": 0.0},
        }
    )


# ----------------------------------------------------------------------------- the child


def cache_prepared(resolution: int, folder: Path) -> Path:
    """Generate, window and brick the phantom once; save what a child needs as ``.npy`` files."""
    prepared = prepare_volume(scale_scene(resolution, 2, 2))
    target = folder / f"{PHANTOM}_{resolution}"
    target.mkdir()
    np.save(target / "values.npy", prepared.values)
    np.save(target / "brick_lows.npy", prepared.brick_lows)
    np.save(target / "brick_highs.npy", prepared.brick_highs)
    np.save(target / "affine.npy", prepared.volume.affine)
    return target


def load_prepared(folder: Path) -> PreparedVolume:
    """What :func:`cache_prepared` saved; the windowed values double as the volume's data."""
    values = np.load(folder / "values.npy")
    volume = Volume(values, np.load(folder / "affine.npy"), PHANTOM)
    return PreparedVolume(
        volume, values, np.load(folder / "brick_lows.npy"), np.load(folder / "brick_highs.npy"), (0.0, 1.0), 0.0
    )


def memory_kib(field_name: str) -> int:
    """A ``/proc/self/status`` memory field (``VmRSS``, ``VmHWM``) in KiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field_name + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field_name}")


def reset_peak_rss() -> None:
    """Set the process's resident high-water mark (``VmHWM``) to its current resident set."""
    Path("/proc/self/clear_refs").write_text("5")


def texture_bytes(renderer: str, inputs: MarchInputs, width: int, height: int) -> int:
    """GPU-side bytes of a render (see the module docstring for what each renderer counts)."""
    if renderer == OURS:
        volume = inputs.values.size * 4
        distances = inputs.occupancy.size
        table = np.asarray(inputs.classification, dtype=np.float32).nbytes
        targets = width * height * (4 + 2) * 4
        return volume + distances + table + targets
    if renderer == "vtk_gpu":
        return inputs.values.size * 4 + width * height * (4 + 4)
    return width * height * 4


def measure_point(renderer: str, resolution: int, width: int, height: int, cache: Path) -> dict:
    """Run in the child: warm-up, timed renders, memory and (ours) the sample counts."""
    if renderer != OURS:
        from benchmarks import vtk_peer

        vtk_peer.open_display()
    scene = scale_scene(resolution, width, height)
    inputs = march_inputs(scene, load_prepared(cache))
    rss_inputs = memory_kib("VmRSS")
    reset_peak_rss()

    if renderer == OURS:
        from renderer.raycast import GpuRayCaster

        caster = GpuRayCaster()
        render = lambda: caster.render(inputs, scene.camera, "left")
    else:
        peer = vtk_peer.VtkPeer(renderer, scene, inputs)
        render = peer.render

    start = time.perf_counter()
    render()
    warmup = time.perf_counter() - start
    repeats = MAX_REPEATS if warmup * MAX_REPEATS <= TIMED_BUDGET_S else 1
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        render()
        wall.append(1000.0 * (time.perf_counter() - start))
        cpu.append(1000.0 * (time.process_time() - start_cpu))
    result = {
        "repeats": repeats,
        "warmup_ms": 1000.0 * warmup,
        "median_ms": statistics.median(wall),
        "min_ms": min(wall),
        "max_ms": max(wall),
        "median_cpu_ms": statistics.median(cpu),
        "rss_inputs_mib": rss_inputs / 1024.0,
        "peak_rss_mib": memory_kib("VmHWM") / 1024.0,
        "texture_mib": texture_bytes(renderer, inputs, width, height) / MIB,
    }
    if renderer == OURS:
        counts = GpuRayCaster(caster.ctx).sample_counts(inputs, scene.camera, "left")
        result["samples_taken"] = int(counts[..., 0].sum(dtype=np.float64))
        result["visible_samples"] = int(counts[..., 1].sum(dtype=np.float64))
    return result


# ----------------------------------------------------------------------------- the parent


def run_point(renderer: str, point: Point, cache: Path, timeout_s: float) -> Measurement:
    """One renderer at one point in a fresh subprocess, cut off after ``timeout_s``."""
    row = Measurement(
        sweeps="+".join(point.sweeps),
        renderer=renderer,
        resolution=point.resolution,
        voxels=point.resolution**3,
        width=point.width,
        height=point.height,
        rays=point.width * point.height,
        status="ok",
    )
    request = json.dumps(
        {
            "renderer": renderer,
            "resolution": point.resolution,
            "width": point.width,
            "height": point.height,
            "cache": str(cache),
        }
    )
    command = [sys.executable, "-m", "benchmarks.scale", "--child", request]
    try:
        done = subprocess.run(
            command,
            check=False,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            cwd=Path(__file__).resolve().parent.parent,
        )
    except subprocess.TimeoutExpired:
        row.status, row.error = "timed out", f"no result within {timeout_s:.0f} s"
        return row
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        row.status = "failed"
        reason = done.stderr.strip().splitlines()
        row.error = reason[-1] if reason else f"exit code {done.returncode}"
        return row
    for key, value in json.loads(lines[-1]).items():
        setattr(row, key, value)
    return row


def fit_power_law(work: np.ndarray, ms: np.ndarray) -> tuple[float, float]:
    """Least squares in log-log: ``ms = c * work^k``; returns ``(k, c)``."""
    slope, intercept = np.polyfit(np.log10(work), np.log10(ms), 1)
    return float(slope), float(10.0**intercept)


def fits(rows: list[Measurement]) -> list[dict]:
    """Per renderer and clock, the power law of time against rays x visible samples."""
    out = []
    for renderer in RENDERERS:
        mine = [r for r in rows if r.renderer == renderer and r.status == "ok" and r.visible_samples]
        if len(mine) < 2:
            continue
        work = np.array([r.visible_samples for r in mine], dtype=np.float64)
        for clock, attribute in (("wall", "median_ms"), ("cpu", "median_cpu_ms")):
            slope, constant = fit_power_law(work, np.array([getattr(r, attribute) for r in mine]))
            out.append(
                {
                    "renderer": renderer,
                    "clock": clock,
                    "points": len(mine),
                    "slope_k": round(slope, 4),
                    "constant_c_ms": constant,
                }
            )
    return out


def log_axes(ax) -> None:
    """Log scales on both axes, the y axis labelled at 1, 2 and 5 times each power of ten."""
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())


def label_x(ax, ticks: list[int], labels: list[str]) -> None:
    """Ticks on the x axis at the measured sizes only, with their names."""
    from matplotlib.ticker import NullLocator

    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticks(ticks, labels)


def chart_time(rows: list[Measurement], sweep: str, path: Path) -> None:
    """Time per eye image against voxels (volume sweep) or pixels (image sweep), log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_of = (lambda r: r.voxels) if sweep == "volume" else (lambda r: r.rays)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for renderer in RENDERERS:
        mine = sorted((r for r in rows if r.renderer == renderer and sweep in r.sweeps and r.status == "ok"), key=x_of)
        if not mine:
            continue
        xs = [x_of(r) for r in mine]
        missing = sum(1 for r in rows if r.renderer == renderer and sweep in r.sweeps and r.status != "ok")
        note = f" ({missing} point{'s' * (missing > 1)} did not finish)" if missing else ""
        ax.plot(xs, [r.median_ms for r in mine], "o-", color=COLOURS[renderer], label=f"{LABELS[renderer]} wall{note}")
        ax.plot(
            xs,
            [r.median_cpu_ms for r in mine],
            "s--",
            color=COLOURS[renderer],
            mfc="none",
            label=f"{LABELS[renderer]} CPU",
        )
    log_axes(ax)
    fixed = [r for r in rows if sweep in r.sweeps][:1]
    if sweep == "volume":
        ticks = sorted({r.voxels for r in rows if "volume" in r.sweeps})
        label_x(ax, ticks, [f"{round(t ** (1 / 3))}³" for t in ticks])
        ax.set_xlabel("volume (voxels)")
        title = (
            f"Time against volume size at {fixed[0].width}x{fixed[0].height}" if fixed else "Time against volume size"
        )
    else:
        sizes = sorted({(r.rays, r.width, r.height) for r in rows if "image" in r.sweeps})
        label_x(ax, [s[0] for s in sizes], [f"{w}x{h}" for _, w, h in sizes])
        ax.set_xlabel("image (pixels)")
        title = f"Time against image size, {fixed[0].resolution}³ voxels" if fixed else "Time against image size"
    ax.set_ylabel("ms per eye image (median)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def chart_work(rows: list[Measurement], fitted: list[dict], path: Path) -> None:
    """Time against rays x visible samples, every point, with the fitted power laws."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for renderer in RENDERERS:
        mine = [r for r in rows if r.renderer == renderer and r.status == "ok" and r.visible_samples]
        if not mine:
            continue
        work = np.array([r.visible_samples for r in mine], dtype=np.float64)
        span = np.geomspace(work.min(), work.max(), 50)
        for clock, attribute, marker, line in (("wall", "median_ms", "o", "-"), ("cpu", "median_cpu_ms", "s", "--")):
            ax.plot(
                work,
                [getattr(r, attribute) for r in mine],
                marker,
                color=COLOURS[renderer],
                mfc=None if clock == "wall" else "none",
                ls="none",
            )
            fit = next((f for f in fitted if f["renderer"] == renderer and f["clock"] == clock), None)
            if fit:
                label = f"{LABELS[renderer]} {clock}: {fit['constant_c_ms']:.2e} S^{fit['slope_k']:.2f} ms"
                ax.plot(span, fit["constant_c_ms"] * span ** fit["slope_k"], line, color=COLOURS[renderer], label=label)
    log_axes(ax)
    ax.set_xlabel("rays x visible samples S (samples with opacity > 0, summed over pixels)")
    ax.set_ylabel("ms per eye image (median)")
    ax.set_title("Time against work, both sweeps; least-squares power law in log-log", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def chart_memory(rows: list[Measurement], path: Path) -> None:
    """Peak resident memory (and our texture bytes) against voxels, volume sweep."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    sweep = sorted((r for r in rows if "volume" in r.sweeps), key=lambda r: r.voxels)
    for renderer in RENDERERS:
        mine = [r for r in sweep if r.renderer == renderer and r.peak_rss_mib]
        if mine:
            ax.plot(
                [r.voxels for r in mine],
                [r.peak_rss_mib for r in mine],
                "o-",
                color=COLOURS[renderer],
                label=f"{LABELS[renderer]} peak RSS",
            )
    ours = [r for r in sweep if r.renderer == OURS and r.texture_mib]
    if ours:
        ax.plot(
            [r.voxels for r in ours],
            [r.texture_mib for r in ours],
            "^:",
            color=COLOURS[OURS],
            label="ours: texture bytes",
        )
        ax.plot(
            [r.voxels for r in ours],
            [r.rss_inputs_mib for r in ours],
            "k:",
            label="ours: resident before rendering (inputs)",
        )
    ticks = sorted({r.voxels for r in sweep})
    log_axes(ax)
    label_x(ax, ticks, [f"{round(t ** (1 / 3))}³" for t in ticks])
    ax.set_xlabel("volume (voxels, float32)")
    ax.set_ylabel("MiB")
    ax.set_title(
        f"Peak memory against volume size at {sweep[0].width}x{sweep[0].height}" if sweep else "Peak memory",
        fontsize=10,
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(path: Path, records: list[dict]) -> None:
    """Rows of dicts with the same keys."""
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)


def print_table(rows: list[Measurement]) -> None:
    """One line per point and renderer."""

    def cell(value: float | None, digits: int = 0) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    header = [
        "sweeps",
        "volume",
        "image",
        "renderer",
        "status",
        "N",
        "wall ms",
        "CPU ms",
        "peak MiB",
        "tex MiB",
        "visible M",
        "ns/visible (CPU)",
    ]
    lines = [header]
    for r in rows:
        lines.append(
            [
                r.sweeps,
                f"{r.resolution}^3",
                f"{r.width}x{r.height}",
                LABELS[r.renderer],
                r.status,
                str(r.repeats),
                cell(r.median_ms),
                cell(r.median_cpu_ms),
                cell(r.peak_rss_mib),
                cell(r.texture_mib),
                cell(None if r.visible_samples is None else r.visible_samples / 1e6, 1),
                cell(r.ns_per_visible_sample, 1),
            ]
        )
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    for line in lines:
        print(
            "  ".join(
                text.rjust(width) if i > 3 else text.ljust(width) for i, (text, width) in enumerate(zip(line, widths))
            )
        )


def main(argv: list[str] | None = None) -> int:
    """Run both sweeps; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="64^3 and 128^3 at 256x192; 256x192 and 512x384 at 128^3")
    parser.add_argument("--child", help=argparse.SUPPRESS)  # one point in this process (JSON request), result as JSON
    args = parser.parse_args(argv)
    if args.child:
        request = json.loads(args.child)
        result = measure_point(
            request["renderer"], request["resolution"], request["width"], request["height"], Path(request["cache"])
        )
        print(json.dumps(result), flush=True)
        return 0

    plan = QUICK if args.quick else FULL
    # Imported here, not at the top: benchmarks.run imports VTK, which a child rendering ours must not load.
    from benchmarks import peers
    from benchmarks.run import RESULTS, machine_facts

    facts = machine_facts(peers.our_caster(), command_line("benchmarks.scale", argv))
    print_facts(facts)
    installed = peers.factories()
    renderers = tuple(renderer for renderer in RENDERERS if renderer == OURS or renderer in installed)

    todo = points(plan)
    rows: list[Measurement] = []
    started, before = time.perf_counter(), cpu_jiffies()
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as scratch:
        caches: dict[int, Path] = {}
        for number, point in enumerate(todo, start=1):
            if point.resolution not in caches:
                print(
                    f"[{time.perf_counter() - started:6.0f} s] preparing {PHANTOM} at {point.resolution}^3 ...",
                    flush=True,
                )
                caches[point.resolution] = cache_prepared(point.resolution, Path(scratch))
            point_rows = []
            for renderer in renderers:
                row = run_point(renderer, point, caches[point.resolution], plan.point_timeout_s)
                point_rows.append(row)
                timing = (
                    f"{row.median_ms:.0f} ms wall, {row.median_cpu_ms:.0f} ms CPU, peak {row.peak_rss_mib:.0f} MiB"
                    if row.status == "ok"
                    else f"{row.status}: {row.error}"
                )
                print(
                    f"[{time.perf_counter() - started:6.0f} s] point {number}/{len(todo)} {point.resolution}^3 "
                    f"{point.width}x{point.height} {LABELS[renderer]}: {timing}",
                    flush=True,
                )
            visible = point_rows[0].visible_samples if point_rows[0].renderer == OURS else None
            for row in point_rows:
                row.visible_samples = visible
                if visible and row.status == "ok":
                    row.ns_per_visible_sample = 1e6 * row.median_cpu_ms / visible
            rows += point_rows
    facts["cpu_steal"] = steal_share(before, cpu_jiffies())
    facts["run_seconds"] = f"{time.perf_counter() - started:.0f}"

    fitted = fits(rows)
    RESULTS.mkdir(exist_ok=True)
    records = [{k: round(v, 3) if isinstance(v, float) else v for k, v in asdict(r).items()} | facts for r in rows]
    write_csv(RESULTS / "bench_scale.csv", records)
    if fitted:
        write_csv(
            RESULTS / "bench_scale_fit.csv", [f | {"date": facts["date"], "command": facts["command"]} for f in fitted]
        )
    chart_time(rows, "volume", RESULTS / "bench_scale_volume.png")
    chart_time(rows, "image", RESULTS / "bench_scale_image.png")
    chart_work(rows, fitted, RESULTS / "bench_scale_work.png")
    chart_memory(rows, RESULTS / "bench_scale_memory.png")

    print()
    print(f"ms per eye image: median of up to {MAX_REPEATS} after 1 warm-up, each point in its own process.")
    print_table(rows)
    print("\nPower law time = c * S^k, S = rays x visible samples (least squares in log-log):")
    for f in fitted:
        print(
            f"  {LABELS[f['renderer']]:8} {f['clock']:4}  k = {f['slope_k']:.3f}  c = {f['constant_c_ms']:.3e} ms  "
            f"({f['points']} points)"
        )
    print(
        f"\nCPU time taken by the hypervisor (steal) during the run: {facts['cpu_steal']}; run took "
        f"{facts['run_seconds']} s"
    )
    print(f"wrote {RESULTS}/bench_scale.csv, bench_scale_fit.csv and bench_scale_{{volume,image,work,memory}}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
