"""What a branch and an idle lane cost on this machine's GL: the facts the ray march is shaped by.

``python -m benchmarks.dev.control_flow [--quick]``. llvmpipe shades 8 fragments at once (two 2x2
quads) on 8-wide vectors. Every case marches ``K`` filtered fetches per fragment through a
random R32F 3D texture (``control_flow.frag.glsl``, the coherent march of ``benchmarks.dev.throughput``
along x) and is fitted, as there, to ``time = a + b * (W * H * K)``; ``b`` is the cost of one
step of one fragment:

- **baseline**: the fetch alone;
- **branch no lane takes**, **branch every lane takes**, **loop no lane enters**: per step, 4
  more fetches behind a data-dependent condition that is always false, always true, false.
  Equal costs mean the GL runs the body whatever the lanes decide;
- **idle lanes**: one quad of every 8-lane group stops after its first step, the other runs
  ``K``. If an idle lane cost as much as a busy one, the time would equal the baseline's; if
  nothing, half of it. The **idle lane's cost** is ``2 b_idle / b_baseline - 1``, as a share of
  a busy lane's.

Writes ``results/bench_control_flow.csv``.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

import moderngl

from benchmarks.dev.throughput import FULL, QUICK, VERTEX_SHADER, ThroughputBench, set_uniforms
from benchmarks.timing import RESULTS, write_rows
from thaumatrope.gl import standalone_context

SHADER = Path(__file__).resolve().parent / "control_flow.frag.glsl"
#: Case name -> the define that selects it in the shader (None: the baseline).
CASES = {
    "baseline": None,
    "branch no lane takes": "BRANCH_NEVER",
    "branch every lane takes": "BRANCH_ALWAYS",
    "loop no lane enters": "LOOP_NEVER",
    "idle lanes": "IDLE_LANES",
}
#: Texture edges: one that stays in the caches, one the size of the scans.
TEXTURE_SIZES = (64, 256)


class ControlFlowBench(ThroughputBench):
    """The throughput bench's texture, target and timing, with this module's shader cases."""

    def program(self, pattern: str, classified: bool = False) -> moderngl.Program:
        """The shader for case ``pattern`` (a key of :data:`CASES`; ``classified`` is the
        throughput bench's and unused), compiled once, its never-taken branches never taken."""
        key = (pattern, classified)
        if key not in self._programs:
            define = CASES[pattern]
            first, _, rest = SHADER.read_text().partition("\n")
            source = "\n".join([first, *([f"#define {define}"] if define else []), rest])
            program = self.ctx.program(vertex_shader=VERTEX_SHADER.read_text(), fragment_shader=source)
            set_uniforms(program, volume_values=0, step=0.5 / self.texture_size, branch_threshold=0.0)
            self._programs[key] = program
        return self._programs[key]


def main(argv: list[str] | None = None) -> int:
    """Print ns per fragment step per case and the idle lane's cost; write the CSV."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dev.control_flow", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK[0][0]}x{QUICK[0][1]} fragments (default {FULL[0][0]}x{FULL[0][1]})",
    )
    args = parser.parse_args(argv)
    size, counts, repeats = QUICK if args.quick else FULL
    ctx = standalone_context()
    print(
        f"{ctx.info['GL_RENDERER']}; {size[0]}x{size[1]} fragments, K = {' '.join(map(str, counts))}; CPU ns per "
        "fragment step:"
    )
    records = []
    for texture_size in TEXTURE_SIZES:
        bench = ControlFlowBench(ctx, texture_size)
        try:
            rows = {case: bench.measure(case, False, size, counts, repeats) for case in CASES}
        finally:
            bench.release()
        base = rows["baseline"].cpu_ns_per_sample
        idle_cost = 2 * rows["idle lanes"].cpu_ns_per_sample / base - 1
        print(f"{texture_size}^3 texture:")
        for case, row in rows.items():
            print(f"  {case:24} {row.cpu_ns_per_sample:6.2f}  ({row.cpu_ns_per_sample / base:.2f}x the baseline)")
        print(f"  an idle lane's step costs {idle_cost:.0%} of a busy lane's (0%: free, 100%: in full)", flush=True)
        drop = ("pattern", "classified")  # the throughput bench's fields: the case is the pattern, nothing classified
        records += [
            {"case": case, **{k: v for k, v in asdict(row).items() if k not in drop}, "idle_lane_cost": idle_cost}
            for case, row in rows.items()
        ]
    print(f"wrote {write_rows(RESULTS / 'bench_control_flow.csv', records)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
