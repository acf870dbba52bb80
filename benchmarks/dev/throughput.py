"""Trilinear-sample throughput of this machine's OpenGL: the limit a ray caster runs against.

A fragment shader (``throughput.frag.glsl``) over a ``W x H`` RGBA32F target takes ``K``
filtered fetches per fragment from an R32F 3D texture with linear filtering, clamped to edge
(the format and filter of our volume texture, ``renderer.raycast``; ``textureLod`` at level 0
as in our caster: plain ``texture()`` measured the same within the noise), and accumulates them
into its output, so that the compiler can drop none. Positions differ per fragment and per
sample, so nothing is folded or cached away:

- **coherent-x, -y, -z**: a ray march, the case that matters: each fragment's ray enters a face
  of the texture at its pixel's place and steps half a voxel per sample along the x, y or z
  axis, fanning out a little; neighbouring fragments fetch neighbouring texels (``0.9 n / W``
  voxels apart for an ``n^3`` texture). The axis matters: llvmpipe stores a 3D texture x
  fastest, so a march along z moves a slice per voxel (through 256³, measured 17-20% dearer
  than along x or y; through 64³, which stays in the caches, the same).
- **random**: each sample at a hashed position (10 bits per axis); its cost per sample
  includes the hash (a few integer operations), so it is an upper bound for incoherent
  fetches.

Each pattern runs plain (the raw fetch, summed) and **classified**: each value then looked up
in a ``POST_TABLE_SIZE`` x 1 RGBA32F table at the nearest entry and composited front to back,
our post-classified path (``raycast.frag.glsl`` without skipping or early termination).

A timed render is the draw, ``glFinish`` and a read-back of one pixel. For each case, ``K``
runs over a few counts from 0 (the baseline: rasterising and writing the target) and the
medians over repeats (taken round-robin over ``K`` so that load swings hit all counts alike)
are fitted by least squares to ``time = a + b * (W * H * K)``; ``b`` is the cost of one
sample. Wall time and the process's CPU time are both fitted: llvmpipe shades on one
rasterizer thread per core (``LP_NUM_THREADS`` unless set), and process CPU time covers all of
them, so on 2 cores CPU ns per sample is about twice the wall figure when both threads work.
When other processes take the cores, wall figures swing (and exceed the CPU ones: the threads
waited); the CPU figure is then the one to compare.

:func:`trilinear_throughput` gives the coherent classified case along the fastest axis (the
tightest limit), for efficiency figures ("the time the samples that matter need at this
throughput / our render time").
``python -m benchmarks.dev.throughput [--quick]`` prints the table and writes
``results/bench_throughput.csv`` with the machine facts in every row.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

import moderngl
import numpy as np

from benchmarks.timing import RESULTS, command_line, cpu_jiffies, cpu_model, print_facts, steal_share
from renderer.transfer import POST_TABLE_SIZE
from thaumatrope.gl import standalone_context

SHADER = Path(__file__).resolve().parent / "throughput.frag.glsl"
VERTEX_SHADER = Path(__file__).resolve().parent / "throughput.vert.glsl"
MARCH_AXES = {"coherent-x": 0, "coherent-y": 1, "coherent-z": 2}
PATTERNS = (*MARCH_AXES, "random")
#: Image size, samples per fragment (0 first: the baseline) and repeats, full and ``--quick``.
FULL = ((384, 288), (0, 32, 64, 128), 5)
QUICK = ((256, 192), (0, 32, 64), 5)
#: Texture edges (voxels) measured by ``main``.
TEXTURE_SIZES = (64, 256)


@dataclass
class Throughput:
    """The fitted cost of one sample in one case."""

    pattern: str
    classified: bool
    texture_size: int
    width: int
    height: int
    sample_counts: str
    repeats: int
    wall_ns_per_sample: float
    cpu_ns_per_sample: float
    samples_per_second: float  # from wall time
    baseline_wall_ms: float  # the fit's intercept a
    baseline_cpu_ms: float


class ThroughputBench:
    """The test textures and the shader programs on one context."""

    def __init__(self, ctx: moderngl.Context, texture_size: int, seed: int = 0) -> None:
        self.ctx = ctx
        self.texture_size = texture_size
        n = texture_size
        #: The volume's values (z, y, x): uniform in [0, 1), so no fetch can be predicted.
        self.values = np.random.default_rng(seed).random((n, n, n), dtype=np.float32)
        self.volume = ctx.texture3d((n, n, n), 1, self.values.tobytes(), dtype="f4")
        self.volume.repeat_x = self.volume.repeat_y = self.volume.repeat_z = False
        self.volume.filter = (moderngl.LINEAR, moderngl.LINEAR)
        ramp = np.linspace(0.0, 1.0, POST_TABLE_SIZE, dtype=np.float32)
        #: The classification table (N, 4) as ours: a colour ramp, opacity up to 0.02 per sample as in our scenes.
        self.table = np.stack([ramp, ramp[::-1], np.full(POST_TABLE_SIZE, 0.5, np.float32), 0.02 * ramp], axis=-1)
        self.table_texture = ctx.texture((POST_TABLE_SIZE, 1), 4, self.table.tobytes(), dtype="f4")
        self.table_texture.repeat_x = self.table_texture.repeat_y = False
        self.table_texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._programs: dict[tuple[str, bool], moderngl.Program] = {}

    def program(self, pattern: str, classified: bool) -> moderngl.Program:
        """The shader for one case, compiled once."""
        key = (pattern, classified)
        if key not in self._programs:
            defines = [name for name, on in (("RANDOM", pattern == "random"), ("CLASSIFIED", classified)) if on]
            first, _, rest = SHADER.read_text().partition("\n")
            source = "\n".join([first, *(f"#define {d}" for d in defines), rest])
            program = self.ctx.program(vertex_shader=VERTEX_SHADER.read_text(), fragment_shader=source)
            set_uniforms(
                program,
                volume_values=0,
                classification=1,
                step=0.5 / self.texture_size,
                march_axis=MARCH_AXES.get(pattern, 0),
            )
            self._programs[key] = program
        return self._programs[key]

    @contextmanager
    def target(self, program: moderngl.Program, size: tuple[int, int]) -> Iterator[moderngl.Framebuffer]:
        """A ``size`` RGBA32F framebuffer, bound with its viewport, and ``program`` set up for it."""
        width, height = size
        set_uniforms(program, image_size_px=(width, height))
        texture = self.ctx.texture((width, height), 4, dtype="f4")
        fbo = self.ctx.framebuffer(color_attachments=[texture])
        try:
            fbo.use()
            self.ctx.viewport = (0, 0, width, height)
            yield fbo
        finally:
            fbo.release()
            texture.release()

    def time_render(
        self, program: moderngl.Program, fbo: moderngl.Framebuffer, sample_count: int
    ) -> tuple[float, float, np.ndarray]:
        """Wall and process CPU seconds of one draw with ``sample_count`` samples per fragment, and
        the bottom-left pixel's RGBA, read back to know the draw has finished."""
        program["sample_count"].value = sample_count
        self.volume.use(0)
        self.table_texture.use(1)
        fbo.use()
        vao = self.ctx.vertex_array(program, [])
        try:
            start, start_cpu = time.perf_counter(), time.process_time()
            vao.render(moderngl.TRIANGLES, vertices=3)
            self.ctx.finish()
            pixel = np.frombuffer(fbo.read(viewport=(0, 0, 1, 1), components=4, dtype="f4"), np.float32)
            return time.perf_counter() - start, time.process_time() - start_cpu, pixel
        finally:
            vao.release()

    def measure(
        self, pattern: str, classified: bool, size: tuple[int, int], counts: tuple[int, ...], repeats: int
    ) -> Throughput:
        """Fit ``time = a + b * samples`` over ``counts`` samples per fragment (see module docstring)."""
        width, height = size
        program = self.program(pattern, classified)
        with self.target(program, size) as fbo:
            self.time_render(program, fbo, max(counts))  # warm-up: compilation, first use of the textures
            wall: dict[int, list[float]] = {k: [] for k in counts}
            cpu: dict[int, list[float]] = {k: [] for k in counts}
            for _ in range(repeats):
                for k in counts:
                    seconds, cpu_seconds, _ = self.time_render(program, fbo, k)
                    wall[k].append(seconds)
                    cpu[k].append(cpu_seconds)
        samples = np.array([width * height * k for k in counts], dtype=np.float64)
        a_wall, b_wall = fit_line(samples, np.array([statistics.median(wall[k]) for k in counts]))
        a_cpu, b_cpu = fit_line(samples, np.array([statistics.median(cpu[k]) for k in counts]))
        return Throughput(
            pattern=pattern,
            classified=classified,
            texture_size=self.texture_size,
            width=width,
            height=height,
            sample_counts=" ".join(map(str, counts)),
            repeats=repeats,
            wall_ns_per_sample=1e9 * b_wall,
            cpu_ns_per_sample=1e9 * b_cpu,
            samples_per_second=1.0 / b_wall if b_wall > 0 else float("inf"),
            baseline_wall_ms=1e3 * a_wall,
            baseline_cpu_ms=1e3 * a_cpu,
        )

    def release(self) -> None:
        """Free the textures and programs."""
        for program in self._programs.values():
            program.release()
        self.volume.release()
        self.table_texture.release()


def set_uniforms(program: moderngl.Program, **values) -> None:
    """Set the uniforms the program has (the plain and random variants compile some away)."""
    for name, value in values.items():
        if name in program:
            program[name].value = value


def fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares intercept and slope of ``y = a + b x``.

    >>> [round(v, 9) for v in fit_line(np.array([0.0, 1.0, 2.0]), np.array([1.0, 3.0, 5.0]))]
    [1.0, 2.0]
    """
    b, a = np.polyfit(x, y, 1)
    return float(a), float(b)


def trilinear_throughput(
    ctx: moderngl.Context,
    texture_size: int = 256,
    size: tuple[int, int] = FULL[0],
    counts: tuple[int, ...] = FULL[1],
    repeats: int = FULL[2],
) -> dict[str, float | int | str | bool]:
    """The coherent classified case along the axis with the least CPU time per sample: one
    ray-march sample looked up and composited (see module docstring).

    Keys as :class:`Throughput` (``pattern`` names the axis): ``wall_ns_per_sample`` and
    ``cpu_ns_per_sample`` (all of llvmpipe's threads) are the cost of one such sample on this
    machine. Enters ``ctx`` itself, so a peer's context left current in the same process does
    not matter.
    """
    with ctx:
        bench = ThroughputBench(ctx, texture_size)
        try:
            return asdict(
                min(
                    (bench.measure(axis, True, size, counts, repeats) for axis in MARCH_AXES),
                    key=lambda row: row.cpu_ns_per_sample,
                )
            )
        finally:
            bench.release()


def machine_facts(ctx: moderngl.Context, command: str) -> dict[str, str]:
    """Date, CPU and OpenGL facts that the numbers depend on (as ``benchmarks.run``, without the peers')."""
    return {
        "date": datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": command,
        "host_cpus": str(os.cpu_count()),
        "usable_cpus": str(len(os.sched_getaffinity(0))),
        "cpu_model": cpu_model(),
        "load_average_1min": f"{os.getloadavg()[0]:.2f}",
        "python": platform.python_version(),
        "gl_renderer": ctx.info["GL_RENDERER"],
        "gl_version": ctx.info["GL_VERSION"],
        "lp_num_threads": os.environ.get("LP_NUM_THREADS", "unset (llvmpipe default: one thread per core)"),
    }


def print_table(rows: list[Throughput]) -> None:
    """One line per case: ns per sample (wall, CPU), samples per second, the baseline."""
    print(
        "texture  pattern     classified  wall ns/sample  CPU ns/sample  Msamples/s  baseline wall ms  baseline CPU ms"
    )
    for row in rows:
        print(
            f"{row.texture_size:>4}^3  {row.pattern:<11} {'yes' if row.classified else 'no':<10}  "
            f"{row.wall_ns_per_sample:14.2f}  {row.cpu_ns_per_sample:13.2f}  {row.samples_per_second / 1e6:10.1f}  "
            f"{row.baseline_wall_ms:16.1f}  {row.baseline_cpu_ms:15.1f}"
        )


def main(argv: list[str] | None = None) -> int:
    """Measure every case; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dev.throughput", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="256x192 fragments, K up to 64 (default 384x288, K up to 128)"
    )
    args = parser.parse_args(argv)
    size, counts, repeats = QUICK if args.quick else FULL

    ctx = standalone_context()
    facts = machine_facts(ctx, command_line("benchmarks.dev.throughput", argv))
    print_facts(facts)
    rows: list[Throughput] = []
    before = cpu_jiffies()
    for texture_size in TEXTURE_SIZES:
        bench = ThroughputBench(ctx, texture_size)
        try:
            rows += [bench.measure(p, c, size, counts, repeats) for p in PATTERNS for c in (False, True)]
        finally:
            bench.release()
    facts["cpu_steal"] = steal_share(before, cpu_jiffies())
    print(f"\n{size[0]}x{size[1]} fragments, K = {' '.join(map(str, counts))} samples each, median of {repeats};")
    print("time = a + b * samples fitted; b per sample (CPU: all llvmpipe threads), a the baseline.")
    print_table(rows)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "bench_throughput.csv"
    records = [
        {**{k: round(v, 4) if isinstance(v, float) else v for k, v in asdict(row).items()}, **facts} for row in rows
    ]
    with out.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(records[0]))
        writer.writeheader()
        writer.writerows(records)
    print(f"\nCPU time taken by the hypervisor (steal) during the run: {facts['cpu_steal']}")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
