"""The control-flow microbenchmark (benchmarks/dev/control_flow.py) runs the work it says, per case.

Each case's shader is run on a small image and two fragments' sums compared with the same
fetches taken in NumPy (trilinear, clamped to edge): a branch or loop that no lane takes adds
nothing, one that every lane takes adds its 4 fetches per sample, and in the idle-lanes case the
fragment in column 2 stops after one sample while the one in column 0 takes all. The
never-taken branch and loop are also run with their threshold raised above every value, so
that they are taken (the loop twice per sample): the work behind them is there.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from benchmarks.dev.control_flow import CASES, ControlFlowBench

SIZE = (8, 6)
SAMPLES = 12
EXTRA_FETCHES = 4


def fetch(bench: ControlFlowBench, positions: np.ndarray) -> np.ndarray:
    """Trilinear values at texture coordinates (N, 3) (x, y, z), clamped to edge, in float64."""
    index = positions * bench.texture_size - 0.5
    return map_coordinates(bench.values.astype(np.float64), index[:, ::-1].T, order=1, mode="nearest")


def expected_sum(bench: ControlFlowBench, case: str, column: int, threshold: float = 0.0) -> float:
    """The accumulated value of the bottom-row fragment in ``column``, the never-taken cases'
    threshold at ``threshold`` (0: never taken; 2: the branch taken once, the loop twice)."""
    pixel = (np.array([column, 0]) + 0.5) / np.array(SIZE, dtype=np.float64)
    origin = np.array([0.0, *(0.05 + 0.9 * pixel)])
    direction = np.array([1.0, *(0.2 * (pixel - 0.5))])
    direction /= np.linalg.norm(direction)
    step = 0.5 / bench.texture_size
    trips = 1 if case == "idle lanes" and column & 2 else SAMPLES
    positions = origin + ((np.arange(trips) + 0.5) * step)[:, None] * direction
    total = fetch(bench, positions).sum()
    passes = {
        "branch every lane takes": 1,
        "branch no lane takes": int(threshold > 1),
        "loop no lane enters": 2 * int(threshold > 1),
    }.get(case, 0)
    shifted = direction[[2, 0, 1]]  # the shader's dir.zxy
    for extra in range(1, EXTRA_FETCHES + 1):
        total += passes * fetch(bench, positions + extra * step * shifted).sum()
    return float(total)


@pytest.mark.parametrize(
    ("case", "threshold"),
    [(case, 0.0) for case in CASES] + [("branch no lane takes", 2.0), ("loop no lane enters", 2.0)],
)
def test_each_case_takes_the_documented_fetches(caster, case: str, threshold: float) -> None:
    bench = ControlFlowBench(caster.ctx, texture_size=16)
    try:
        program = bench.program(case)
        if "branch_threshold" in program:
            program["branch_threshold"].value = threshold
        with bench.target(program, SIZE) as fbo:
            program["sample_count"].value = SAMPLES
            bench.volume.use(0)
            vao = caster.ctx.vertex_array(program, [])
            vao.render(vertices=3)
            vao.release()
            image = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(SIZE[1], SIZE[0], 4)
    finally:
        bench.release()
    for column in (0, 2):
        assert image[0, column, 0] == pytest.approx(expected_sum(bench, case, column, threshold), rel=1e-5)
