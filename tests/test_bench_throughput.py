"""The GL throughput microbenchmark (benchmarks/dev/throughput.py) samples what it says it samples.

Each case's shader is run for one small image and its bottom-left pixel compared with the same
K samples taken in NumPy (trilinear, clamped to edge; the table read at the nearest entry), so
that the timed work is known to be K fetches per fragment along the documented path. The
peers need the bench extra and are checked by their benchmarks instead.
"""

from __future__ import annotations

import doctest

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from benchmarks.dev import throughput
from benchmarks.dev.throughput import ThroughputBench
from renderer.transfer import nearest_entry

SIZE = (8, 6)
SAMPLES = 24


def pcg_hash(v: np.uint32) -> np.uint32:
    """The shader's ``pcg_hash`` in uint32 arithmetic."""
    state = np.uint32(v) * np.uint32(747796405) + np.uint32(2891336453)
    word = ((state >> ((state >> np.uint32(28)) + np.uint32(4))) ^ state) * np.uint32(277803737)
    return (word >> np.uint32(22)) ^ word


def sample_positions(pattern: str, texture_size: int) -> np.ndarray:
    """Texture coordinates (K, 3) of the bottom-left fragment's samples."""
    pixel = 0.5 / np.array(SIZE, dtype=np.float64)
    if pattern in throughput.MARCH_AXES:
        origin = np.append(0.05 + 0.9 * pixel, 0.0)  # (across, across, along)
        direction = np.append(0.2 * (pixel - 0.5), 1.0)
        direction /= np.linalg.norm(direction)
        along = throughput.MARCH_AXES[pattern]
        order = [0, 1]
        order.insert(along, 2)  # texture axis i takes component order[i]
        return (origin + ((np.arange(SAMPLES) + 0.5) * 0.5 / texture_size)[:, None] * direction)[:, order]
    with np.errstate(over="ignore"):
        seed = pcg_hash(np.uint32(0) ^ pcg_hash(np.uint32(0)))
        positions = []
        for _ in range(SAMPLES):
            seed = pcg_hash(seed)
            positions.append([(int(seed) >> shift) & 1023 for shift in (0, 10, 20)])
    return np.array(positions, dtype=np.float64) / 1024.0


def expected_pixel(bench: ThroughputBench, pattern: str, classified: bool) -> np.ndarray:
    """The fragment's accumulated RGBA, in float64."""
    n = bench.texture_size
    index = sample_positions(pattern, n) * n - 0.5  # x, y, z voxel coordinates
    values = map_coordinates(bench.values.astype(np.float64), index[:, ::-1].T, order=1, mode="nearest")
    if not classified:
        return np.full(4, values.sum())
    acc = np.zeros(4)
    for entry in bench.table[nearest_entry(values, bench.table.shape[0])].astype(np.float64):
        acc += (1.0 - acc[3]) * np.append(entry[:3] * entry[3], entry[3])
    return acc


@pytest.mark.parametrize("pattern", throughput.PATTERNS)
@pytest.mark.parametrize("classified", [False, True])
def test_fragment_takes_the_documented_samples(caster, pattern: str, classified: bool) -> None:
    bench = ThroughputBench(caster.ctx, texture_size=16)
    try:
        program = bench.program(pattern, classified)
        with bench.target(program, SIZE) as fbo:
            _, _, empty = bench.time_render(program, fbo, 0)
            _, _, pixel = bench.time_render(program, fbo, SAMPLES)
    finally:
        bench.release()
    assert np.all(empty == 0.0)
    np.testing.assert_allclose(pixel, expected_pixel(bench, pattern, classified), rtol=1e-5, atol=1e-7)


def test_doctests() -> None:
    assert doctest.testmod(throughput).failed == 0
