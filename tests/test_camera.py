"""Stereo geometry: off-axis rays, probe depth truth, and disparity in rendered images."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import build, save_volume

from renderer.camera import StereoCamera, probe_depth_truth
from thaumatrope.errors import InputError


def test_rays_pass_through_pixel_centres_on_the_screen():
    camera = StereoCamera(width_px=8, height_px=6, interocular_mm=60, viewing_distance_mm=500, screen_width_mm=80)
    for eye, x_eye in (("left", -30.0), ("right", 30.0)):
        origin, directions = camera.pixel_rays(eye)
        np.testing.assert_allclose(origin, [x_eye, 0, 500])
        # Intersect with the screen plane z = 0: pixel (row 0, column 0) is top left.
        hits = origin + directions * (-origin[2] / directions[..., 2:3])
        np.testing.assert_allclose(hits[0, 0, :2], [-40 + 5, 30 - 5])
        np.testing.assert_allclose(hits[-1, -1, :2], [40 - 5, -30 + 5])
        # Parallel axes: both eyes see the same screen rectangle (asymmetric frusta).
        np.testing.assert_allclose(camera.project(hits[2, 3], eye), [3.5, 2.5])


def test_clip_matrix_puts_points_where_their_rays_cross_the_screen():
    """The proxy box's projection (``world_to_clip``) against ``project``, an independent form."""
    camera = StereoCamera(
        width_px=64, height_px=48, interocular_mm=63, viewing_distance_mm=500, screen_width_mm=300, screen_z_mm=20
    )
    points = np.random.default_rng(3).uniform([-300, -200, -400], [300, 200, 450], size=(200, 3))  # eyes at z = 520
    for eye in ("left", "right"):
        clip = np.c_[points, np.ones(len(points))] @ camera.world_to_clip(eye).T
        ndc = clip[:, :2] / clip[:, 3:]
        pixels = np.stack([(ndc[:, 0] + 1) / 2 * 64, (1 - ndc[:, 1]) / 2 * 48], axis=1)
        np.testing.assert_allclose(pixels, [camera.project(point, eye) for point in points], atol=1e-9)
        np.testing.assert_allclose(clip[:, 3], 520 - points[:, 2])  # w: depth in front of the eye
        assert np.all(np.abs(clip[:, 2]) <= clip[:, 3])  # nothing in front of the eye is clipped
    behind = camera.world_to_clip("left") @ [0.0, 0.0, 520.0 - 1e-4, 1.0]  # nearer than near_mm
    assert not abs(behind[2]) <= behind[3]


@pytest.mark.parametrize(
    "red, green, nearer",
    [
        ((0, 0, 10), (0, 0, -10), "red"),  # red in front
        ((0, 0, -10), (0, 0, 10), "green"),  # red behind
        ((-200, 0, -1), (0, 0, 0), "green"),  # red far left, nearer the left eye, but deeper
        ((200, 0, 2), (0, 0, 0), "red"),  # red far right and slightly in front
        ((0, 0, 3), (0, 0, 3), "tie"),
    ],
)
def test_probe_depth_truth_is_along_the_viewing_axis(red, green, nearer):
    truth = probe_depth_truth(StereoCamera(), np.array(red, float), np.array(green, float))
    assert truth["nearer"] == nearer
    assert truth["depth_difference_mm"] == pytest.approx(abs(red[2] - green[2]))


def test_rendered_probe_disparity_matches_geometry(caster, tmp_path):
    """The nearer probe has the more crossed disparity, exactly where the projection says."""
    path = save_volume(tmp_path / "empty.npz", np.zeros((16, 16, 16), np.float32))
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "render": {"width": 161, "height": 121},
        "stereo": {"interocular_mm": 63, "viewing_distance_mm": 400, "screen_width_mm": 300},
        "view": {"volume_width_mm": 200},
        "probes": {"red": [0.3, 0.5, 0.9], "green": [0.7, 0.5, 0.1], "radius": 0.04},
    }
    scene, _, inputs = build(document)
    centroids = {}
    for eye in ("left", "right"):
        mask = caster.render(inputs, scene.camera, eye)[1]
        for index, name in ((1, "red"), (2, "green")):
            rows, cols = np.nonzero(mask[..., 0] == index)
            centroids[eye, name] = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
    for index, name in enumerate(("red", "green")):
        for eye in ("left", "right"):
            # A sphere's projection is an ellipse whose centre is near the projected centre.
            predicted = scene.camera.project(inputs.probes[index, :3], eye)
            assert np.abs(centroids[eye, name] - predicted).max() < 0.6
    disparity = {name: centroids["right", name][0] - centroids["left", name][0] for name in ("red", "green")}
    assert disparity["red"] < 0 < disparity["green"]  # red in front of the screen: crossed
    truth = probe_depth_truth(scene.camera, inputs.probes[0, :3], inputs.probes[1, :3])
    assert truth["nearer"] == "red"


@pytest.mark.parametrize(("width", "height"), [(0, 10), (10, 0), (16385, 10), (100_000_000, 1)])
def test_image_sizes_no_render_target_can_hold_are_refused(width, height):
    with pytest.raises(InputError, match="image size must be 1 to 16384 pixels a side"):
        StereoCamera(width_px=width, height_px=height)
    StereoCamera(width_px=16384, height_px=1)
