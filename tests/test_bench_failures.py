"""The cheap, deterministic parts of benchmarks.failures and benchmarks.scale (no rendering, no timing)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks import failures, scale
from benchmarks.compare import error_8bit
from benchmarks.scenes import bench_scene
from renderer.march import brick_value_ranges, rotation_matrix
from renderer.render import PreparedVolume, prepare_volume
from renderer.transfer import TransferFunction
from renderer.volume import Volume, affine_from_spacing


def test_with_opacity_replaces_only_the_non_zero_opacities():
    transfer = TransferFunction.from_points([[0.0, 0, 0, 0, 0.0], [0.5, 1, 0, 0, 0.02], [1.0, 1, 1, 1, 0.5]])
    changed = failures.with_opacity(transfer, 1.0)
    assert changed.points[:, 4].tolist() == [0.0, 1.0, 1.0]
    assert np.array_equal(changed.points[:, :4], transfer.points[:, :4])


def test_with_noise_is_seeded_clipped_and_rebricked():
    values = np.full((8, 8, 8), 0.5, dtype=np.float32)
    values[0] = 0.0
    lows, highs = brick_value_ranges(values)
    prepared = PreparedVolume(Volume(values, affine_from_spacing((1, 1, 1))), values, lows, highs, (0.0, 1.0), 0.0)
    first, second = failures.with_noise(prepared, 0.3), failures.with_noise(prepared, 0.3)
    assert np.array_equal(first.values, second.values)
    assert first.values.min() >= 0.0 and first.values.max() <= 1.0
    assert not np.array_equal(first.values, values)
    expected_lows, expected_highs = brick_value_ranges(first.values)
    assert np.array_equal(first.brick_lows, expected_lows) and np.array_equal(first.brick_highs, expected_highs)
    assert np.array_equal(prepared.values, values)  # the input is left alone


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.0, 89.9, 0.0), (30.0, 25.0, 10.0)])
def test_vtk_camera_turned_back_by_the_rotation_is_our_camera(angles):
    scene = dataclasses.replace(bench_scene("engine", 160, 120), azimuth=angles[0], elevation=angles[1], roll=angles[2])
    position, focal, up = failures.vtk_camera_for_rotation(scene)
    rotation = rotation_matrix(*angles)
    eye = scene.camera.eye_position("cyclopean")
    assert np.allclose(rotation @ position, eye)
    assert np.allclose(rotation @ focal, [eye[0], eye[1], scene.camera.screen_z_mm])
    assert np.allclose(rotation @ up, [0.0, 1.0, 0.0])


def test_inside_case_keeps_the_field_of_view():
    base = bench_scene("engine", 160, 120)
    inside = failures.case_scene(failures.CASES_BY_NAME["inside"])
    assert inside.camera.eye_position("cyclopean")[2] == pytest.approx(30.0)
    assert inside.camera.screen_width_mm / inside.camera.viewing_distance_mm == pytest.approx(
        base.camera.screen_width_mm / base.camera.viewing_distance_mm
    )


def test_error_8bit():
    reference = np.zeros((2, 2, 3), dtype=np.uint8)
    image = reference.copy()
    image[0, 0, 0] = 255
    rmse, largest = error_8bit(image, reference)
    assert largest == 255.0
    assert rmse == pytest.approx(255.0 / np.sqrt(12.0))


def test_outcome_rules():
    plain, required = failures.CASES_BY_NAME["baseline"], failures.CASES_BY_NAME["eta_1e-4"]
    row = failures.Row("baseline", "ours", status="ok", rmse_vs_reference=2.5, rmse_vs_fine=3.0)
    assert failures.outcome(row, plain, floors=(1.0, 1.5)) == "ok"
    assert failures.outcome(row, plain, floors=(0.0, 1.5)) == "differs from reference"
    assert failures.outcome(row, plain, floors=(1.0, 0.5)) == "artefact"
    assert failures.outcome(row, plain, floors=None) == "differs from reference, artefact"
    assert failures.outcome(dataclasses.replace(row, nonfinite_pixels=3), plain, (1.0, 1.5)) == "non-finite pixels"
    assert failures.outcome(failures.Row("x", "ours", status="timed out"), plain, None) == "timed out"
    assert (
        failures.outcome(
            failures.Row("x", "ours", status="error", message="InputError: Eq. 2 has n = 0"), required, None
        )
        == "clear error, as required"
    )
    assert (
        failures.outcome(failures.Row("x", "ours", status="error", message="ValueError: other"), required, None)
        == "error"
    )
    assert (
        failures.outcome(failures.Row("x", "ours", status="ok"), required, None) == "no error, though one is required"
    )


def test_case_names_are_unique_and_every_scan_has_a_baseline():
    names = [case.name for case in failures.CASES]
    assert len(names) == len(set(names))
    assert {case.scan for case in failures.CASES} <= set(failures.BASELINES)
    assert all(failures.BASELINES[case.scan] in names for case in failures.CASES)


def test_scale_points_share_the_point_both_sweeps_hold():
    points = scale.points(scale.QUICK)
    assert [(p.resolution, p.width, p.height) for p in points] == [(64, 256, 192), (128, 256, 192), (128, 512, 384)]
    assert [p.sweeps for p in points] == [("volume",), ("volume", "image"), ("image",)]
    full = scale.points(scale.FULL)
    assert len(full) == len(scale.FULL.volume_sizes) + len(scale.FULL.image_sizes) - 1


def test_power_law_fit_recovers_slope_and_constant():
    work = np.array([1e5, 1e6, 1e7, 1e8])
    slope, constant = scale.fit_power_law(work, 3e-4 * work**0.9)
    assert slope == pytest.approx(0.9)
    assert constant == pytest.approx(3e-4)


def test_scale_scene_keeps_the_physical_reference_step():
    """The opacity unit distance grows with the resolution, so opacity per millimetre of the phantom stays the same."""
    reference_mm = []
    for resolution in (16, 32):
        scene = scale.scale_scene(resolution, 8, 6)
        reference_mm.append(scene.opacity_unit_distance * float(prepare_volume(scene).volume.spacing.min()))
    assert reference_mm[0] == pytest.approx(reference_mm[1], rel=1e-12)
