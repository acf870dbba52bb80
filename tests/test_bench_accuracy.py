"""The speed-against-accuracy benchmark's arithmetic (benchmarks/accuracy.py), on constructed cases."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.accuracy import Point, budget_ratios, quantization_floor


def test_quantization_floor_closed_forms():
    assert quantization_floor(np.arange(12.0).reshape(2, 2, 3)) == 0.0  # already 8-bit values
    assert quantization_floor(np.full((3, 3, 3), 10.25)) == pytest.approx(0.25)
    uniform = np.random.default_rng(0).uniform(0, 255, size=(200, 200, 3))
    assert quantization_floor(uniform) == pytest.approx(1 / np.sqrt(12), rel=0.01)  # rounding of a uniform spread


def point(renderer: str, ms: float, rmse: float) -> Point:
    return Point("scene", renderer, 1.0, 8, 6, ms, ms, rmse, rmse)


def test_budget_ratios_take_the_least_error_within_each_budget():
    points = [point("ours_post", 10, 4.0), point("ours_preint", 30, 1.0), point("ours_post_fine", 25, 2.0),
              point("vtk_gpu", 20, 3.0), point("vispy", 40, 0.5)]
    # 10 ms: no peer yet; every series of ours (the stricter termination too) counts as ours
    assert budget_ratios(points) == [(20, 4.0, 3.0), (25, 2.0, 3.0), (30, 1.0, 3.0), (40, 1.0, 0.5)]
    # without the stricter termination: its point is neither ours nor a peer's
    assert budget_ratios(points, ours_keys=("ours_post", "ours_preint")) == [
        (20, 4.0, 3.0),
        (25, 4.0, 3.0),
        (30, 1.0, 3.0),
        (40, 1.0, 0.5),
    ]


def test_displayed_uint8_rounds_clamps_and_zeroes_non_finite_values():
    from benchmarks.compare import displayed_uint8

    rgba = np.array(
        [[[0.5, 1.5, -0.2, 1.0], [np.nan, np.inf, -np.inf, 0.3], [0.002, 0.998, 1.0 / 255, 0.0]]], dtype=np.float32
    )
    np.testing.assert_array_equal(displayed_uint8(rgba), [[[128, 255, 0], [0, 255, 0], [1, 254, 1]]])
