"""The probe rules (renderer.probe_rules) against independent float64 computations, on volumes
the tests build, the phantoms and a NIfTI file nibabel ships; and render.json's geometry,
from which anyone can recompute the probe truth."""

from __future__ import annotations

import dataclasses
import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import save_volume

from data_schema import validate
from renderer.camera import StereoCamera
from renderer.probe_rules import (
    MAX_SEPARATION,
    TIE_THRESHOLD_ARCMIN,
    disc_front_opacity,
    measure_probes,
    probe_view,
    silhouette_centres,
)
from renderer.probes import suggest_probes
from renderer.render import prepare_volume, render_stereo
from renderer.scene import scene_from_dict
from thaumatrope.cli import main

ROOT = Path(__file__).resolve().parents[1]
#: Air 0, translucent dentin 0.5 (opacity 0.015 per reference step), opaque core 1.0 (0.5 per step).
TOOTH_TRANSFER = [
    [0.0, 1, 1, 1, 0.0],
    [0.3, 1, 1, 1, 0.0],
    [0.4, 1, 0.9, 0.8, 0.015],
    [0.6, 1, 0.9, 0.8, 0.015],
    [0.7, 1, 1, 1, 0.5],
    [1.0, 1, 1, 1, 0.5],
]
#: Two probes inside the tooth's dentin, red nearer (volume coordinates; larger z is nearer).
IN_DENTIN = ([0.5, 0.5, 0.56], [0.535, 0.5, 0.535])


@pytest.fixture(scope="module")
def tooth(tmp_path_factory) -> Path:
    """A "tooth": an opaque core (z under 0.35) in a translucent dentin shell (z up to 0.65), air in front."""
    n = 64
    centre = (np.arange(n) + 0.5) / n
    z, y, x = np.meshgrid(centre, centre, centre, indexing="ij")
    data = np.zeros((n, n, n), dtype=np.float32)
    data[(z < 0.65) & (abs(x - 0.5) < 0.35) & (abs(y - 0.5) < 0.35)] = 0.5
    data[(z < 0.35) & (abs(x - 0.5) < 0.3) & (abs(y - 0.5) < 0.3)] = 1.0
    return save_volume(tmp_path_factory.mktemp("tooth") / "tooth.npz", data)


def tooth_document(path: Path, red, green, step: float = 0.5, width: int = 256, height: int = 192) -> dict:
    return {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": TOOTH_TRANSFER},
        "render": {"width": width, "height": height, "step": step},
        "probes": {"red": list(red), "green": list(green)},
    }


def measures_of(document: dict):
    scene = scene_from_dict(document)
    return measure_probes(probe_view(scene, prepare_volume(scene)))


@pytest.mark.parametrize("step", [0.25, 0.5, 0.75, 1.0, 2.0])
def test_probes_in_translucent_dentin_pass_at_every_ray_step(tooth, step):
    """Opacity 0.015 per reference step: embedded, whatever the scene's ray step, with the same numbers."""
    measures = measures_of(tooth_document(tooth, *IN_DENTIN, step=step))
    assert measures.problems() == []
    reference = measures_of(tooth_document(tooth, *IN_DENTIN, step=0.5)).record()
    assert measures.record() == reference
    assert all(share == 1.0 for share in measures.embedded_share.values())
    assert abs(measures.centre_opacity["red"] - 0.015) < 1e-6


def test_a_probe_in_air_in_front_of_the_tooth_is_refused(tooth):
    """8.4 mm in front of the dentin (0.042 of the 200 mm width): no material, one line naming it."""
    red = [0.5, 0.5, 0.65 + 0.042]
    problems = measures_of(tooth_document(tooth, red, [0.535, 0.5, 0.62])).problems()
    embedded = [p for p in problems if ": embedded: " in p]
    assert [p.split(":")[0] for p in embedded] == ["red probe"], problems
    assert "opacity 0.0000 per reference step at its centre, 0% of its volume in material" in embedded[0]


def test_a_probe_behind_the_opaque_core_is_refused_for_occlusion(tooth):
    problems = measures_of(tooth_document(tooth, [0.5, 0.5, 0.30], [0.535, 0.5, 0.54])).problems()
    occluded = [p for p in problems if ": occlusion: " in p]
    assert {p.split(" eye")[0] for p in occluded} == {f"red probe: occlusion: in the {e}" for e in ("left", "right")}
    assert "100% of its disc lies behind more than 0.5 opacity" in occluded[0]


def test_probes_too_far_apart_are_refused(tooth):
    """41% of the width apart: one line with the number."""
    problems = measures_of(tooth_document(tooth, [0.3, 0.5, 0.56], [0.71, 0.5, 0.55])).problems()
    assert [p for p in problems if "separation" in p] == [
        (
            "red and green probes: separation: centres 41.0% of the volume width (82.0 mm) apart, at most 5%; "
            "move them closer"
        )
    ]


def test_front_opacity_is_the_closed_form_of_a_uniform_block(tmp_path):
    """Material of opacity a per reference step filling the box: 1 - (1 - a)^(L / d0) along every
    ray of the disc, L from the box face to the sphere (ray-box and ray-sphere in closed form)."""
    path = save_volume(tmp_path / "block.npz", np.full((32, 32, 32), 0.5, dtype=np.float32))
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0, 1, 1, 1, 0.05], [1, 1, 1, 1, 0.05]], "opacity_unit_distance": 2.0},
        "view": {"azimuth": 20.0, "elevation": -10.0},
        "probes": {"red": [0.4, 0.55, 0.6], "green": [0.45, 0.5, 0.5]},
    }
    scene = scene_from_dict(document)
    view = probe_view(scene, prepare_volume(scene))
    centre, radius = view.probes[0, :3], view.probes[0, 3]
    reference_mm = 2.0 * 200.0 / 32
    for eye in ("left", "right"):
        measured = disc_front_opacity(view, eye, centre, radius)
        origin = scene.camera.eye_position(eye)
        # the same disc rays, rebuilt: the tangent cone's cross-section
        axis = (centre - origin) / np.linalg.norm(centre - origin)
        side = np.cross(axis, [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(side, axis)
        tangent = radius / np.sqrt(np.sum((centre - origin) ** 2) - radius**2)
        cells = (np.arange(9) + 0.5) / 9 * 2 - 1
        disc = np.array([(a, b) for a in cells for b in cells if a * a + b * b < 1])
        rays = axis + tangent * (disc[:, :1] * side + disc[:, 1:] * up)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        w2t = view.world_to_texture
        o_t = w2t[:3, :3] @ origin + w2t[:3, 3]
        d_t = rays @ w2t[:3, :3].T
        entry = np.max(np.minimum(-o_t / d_t, (1 - o_t) / d_t), axis=1)  # slab method: box entry
        b = rays @ (centre - origin)
        hit = b - np.sqrt(b**2 - (np.sum((centre - origin) ** 2) - radius**2))
        expected = 1 - (1 - 0.05) ** ((hit - entry) / reference_mm)
        # the march's midpoint samples place the box face to half a sample (a quarter voxel):
        # (1 - 0.3) * ln(1 / 0.95) * (3.125 / 2) / 12.5 = 0.0045 of opacity at most
        np.testing.assert_allclose(measured, expected, atol=0.005)
        assert expected.min() > 0.25  # a test of the length, not of zero


@pytest.mark.parametrize("eye", ["left", "right"])
def test_silhouette_centre_is_the_centroid_of_the_sphere_s_pixels(eye):
    """The closed-form ellipse centre against the centroid of a fine grid of screen points whose
    rays meet the sphere (an independent ray-sphere test), for eccentric spheres."""
    camera = StereoCamera()
    centres = np.array([[120.0, -60.0, -40.0], [-90.0, 80.0, 50.0], [0.0, 0.0, 0.0]])
    radius = 12.0
    expected = []
    origin = camera.eye_position(eye)
    for centre in centres:
        guess = origin[:2] + (centre[:2] - origin[:2]) * (origin[2] - camera.screen_z_mm) / (origin[2] - centre[2])
        grid = np.linspace(-25, 25, 1001)
        gx, gy = np.meshgrid(guess[0] + grid, guess[1] + grid)
        points = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, camera.screen_z_mm)], axis=1)
        rays = points - origin
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        along = rays @ (centre - origin)
        miss = np.sum((centre - origin) ** 2) - along**2
        inside = miss <= radius**2
        expected.append(points[inside, :2].mean(axis=0))
        assert not inside.reshape(gx.shape)[[0, -1]].any()  # the grid holds the whole silhouette
    np.testing.assert_allclose(silhouette_centres(camera, eye, centres, radius), expected, atol=0.01)


def test_tie_is_the_on_screen_disparity_not_the_vergence_angle():
    """Two probes at one depth, far off-centre: their vergence angles differ by more than the
    threshold (eccentricity), their on-screen disparities not at all: refused as tied. And the
    on-screen difference matches the projection's closed form, e * D * (1/z_near - 1/z_far)."""
    camera = StereoCamera()
    view = dataclasses.replace(_empty_view(camera), probes=np.array([[150.0, 0, 0, 2.4], [130.0, 0, 0, 2.4]]))

    def vergence(p):
        left, right = p - camera.eye_position("left"), p - camera.eye_position("right")
        return np.degrees(np.arccos(left @ right / np.linalg.norm(left) / np.linalg.norm(right))) * 60

    assert abs(vergence(view.probes[0, :3]) - vergence(view.probes[1, :3])) > TIE_THRESHOLD_ARCMIN
    measures = measure_probes(view, material=False)
    assert measures.nearer == "tie" and measures.disparity_difference_px == 0.0
    assert any(": tied on screen: " in p for p in measures.problems())
    near, far = 600.0 - 2.0, 600.0 + 2.0  # eye distances along the axis
    shifted = dataclasses.replace(view, probes=np.array([[150.0, 0, 2.0, 2.4], [130.0, 0, -2.0, 2.4]]))
    measures = measure_probes(shifted, material=False)
    expected_mm = camera.interocular_mm * camera.viewing_distance_mm * (1 / near - 1 / far)
    expected_px = expected_mm / camera.screen_width_mm * camera.width_px
    assert measures.nearer == "red"
    assert abs(measures.disparity_difference_px - expected_px) < 1e-3
    assert abs(measures.disparity_difference_arcmin - np.degrees(np.arctan(expected_mm / 600)) * 60) < 2e-3


def _empty_view(camera: StereoCamera):
    scene = scene_from_dict({"volume": {"phantom": "shells", "resolution": 8}})
    return dataclasses.replace(probe_view(scene, prepare_volume(scene)), camera=camera)


def nifti_document() -> dict:
    """The anatomical MRI nibabel ships (a core dependency)."""
    from nibabel.testing import data_path

    return {
        "volume": {"path": str(Path(data_path) / "anatomical.nii")},
        "transfer_function": {
            "points": [[0, 1, 1, 1, 0], [0.3, 1, 1, 1, 0], [0.6, 1, 0.9, 0.8, 0.03], [1, 1, 1, 1, 0.2]]
        },
        "render": {"width": 512, "height": 384},
    }


PLACEMENT_CASES = [
    ("shells", 0, True),
    ("shells", 3, False),
    ("machined_part", 1, True),
    ("shepp_logan", 2, False),
    ("nifti", 5, False),
]


@pytest.mark.parametrize("volume, seed, red_nearer", PLACEMENT_CASES)
def test_place_probes_proposes_a_pair_that_passes_every_rule(volume, seed, red_nearer):
    """Several volumes and seeds: the placement passes the rules as a scene file renders them, in
    the order asked for, under 5% of the width apart."""
    document = (
        nifti_document()
        if volume == "nifti"
        else {"volume": {"phantom": volume, "resolution": 40}, "render": {"width": 512, "height": 384}}
    )
    scene = scene_from_dict(document)
    found = suggest_probes(probe_view(scene, prepare_volume(scene)), red_nearer, seed=seed)
    placed = {**document, "probes": {"red": found.red.tolist(), "green": found.green.tolist()}}
    measures = measures_of(placed)
    assert measures.problems() == []
    assert measures.nearer == ("red" if red_nearer else "green")
    assert measures.separation <= MAX_SEPARATION


@pytest.mark.parametrize("seed, red_nearer", [(4, False)])
def test_place_probes_puts_the_tooth_s_probes_in_its_dentin(tooth, seed, red_nearer):
    """The only place both embedded and seen: the translucent shell, not the air or the opaque core."""
    document = tooth_document(tooth, *IN_DENTIN)
    scene = scene_from_dict(document)
    found = suggest_probes(probe_view(scene, prepare_volume(scene)), red_nearer, seed=seed)
    measures = measures_of({**document, "probes": {"red": found.red.tolist(), "green": found.green.tolist()}})
    assert measures.problems() == [] and measures.nearer == ("red" if red_nearer else "green")
    assert all(abs(measures.centre_opacity[name] - 0.015) < 1e-3 for name in ("red", "green"))


def test_render_json_reproduces_the_probe_truth_and_the_drawn_probes(tooth, tmp_path, caster):
    """From render.json alone: the probes' world centres (texture-to-world times the settings'
    volume coordinates), their depths along the view matrix's axis, and their pixels through the
    projection matrix, in float64 NumPy; the pixels agree with where the GPU drew each probe."""
    document = tooth_document(tooth, *IN_DENTIN)
    scene_path = tmp_path / "tooth.toml"
    red, green = IN_DENTIN
    scene_path.write_text(
        f'[volume]\npath = "{tooth}"\n[window]\nmode = "fixed"\nlow = 0.0\nhigh = 1.0\n'
        f"[transfer_function]\npoints = {TOOTH_TRANSFER}\n[render]\nwidth = 256\nheight = 192\n"
        f"[probes]\nred = {red}\ngreen = {green}\n"
    )
    assert main(["render", str(scene_path), "--out", str(tmp_path)]) == 0
    record = json.loads((tmp_path / "render.json").read_text())
    validate(record, "render", "render.json")
    camera = record["camera"]
    t2w = np.array(camera["texture_to_world"])
    probes = record["settings"]["probes"]
    centres = [t2w @ np.append(probes[name], 1.0) for name in ("red", "green")]
    pixels = {}
    for eye in ("left", "right"):
        view = np.array(camera["eyes"][eye]["view_matrix"])
        projection = np.array(camera["eyes"][eye]["projection_matrix"])
        eye_space = [view @ c for c in centres]
        if eye == "left":
            depths = [-p[2] for p in eye_space]  # the eye looks along -z
            truth = record["probe_truth"]
            assert truth["nearer"] == ("red" if depths[0] < depths[1] else "green")
            np.testing.assert_allclose([truth["red_depth_mm"], truth["green_depth_mm"]], depths, atol=1e-9)
            np.testing.assert_allclose(truth["depth_difference_mm"], abs(depths[0] - depths[1]), atol=1e-9)
        for name, point in zip(("red", "green"), eye_space):
            clip = projection @ point
            ndc = clip[:2] / clip[3]
            pixels[f"{name} {eye}"] = [(ndc[0] + 1) / 2 * camera["width_px"], (1 - ndc[1]) / 2 * camera["height_px"]]
    rules = record["probe_rules"]
    for key, pixel in pixels.items():
        np.testing.assert_allclose(rules["silhouette_centroid_px"][key], pixel, atol=0.01)
    for name in ("red", "green"):
        assert abs(rules["disparity_px"][name] - (pixels[f"{name} right"][0] - pixels[f"{name} left"][0])) < 0.01
    scene = scene_from_dict(document)
    from renderer.render import march_inputs

    masks = render_stereo(scene, march_inputs(scene, prepare_volume(scene)), caster).probe_masks
    for eye, mask in masks.items():
        for index, name in enumerate(("red", "green"), start=1):
            rows, cols = np.nonzero(mask[..., 0] == index)
            drawn = [cols.mean() + 0.5, rows.mean() + 0.5]
            np.testing.assert_allclose(drawn, pixels[f"{name} {eye}"], atol=0.35)  # a few pixels' quantisation


def test_plan_refuses_probes_too_far_apart(tmp_path, capsys):
    """The separation rule holds in plan, not only in place-probes: refused, never called balanced."""
    (tmp_path / "scenes").mkdir()
    for name in ("shells_A", "shells_B", "machined_part_A", "machined_part_B"):
        text = (ROOT / "protocols" / "scenes" / f"{name}.toml").read_text()
        (tmp_path / "scenes" / f"{name}.toml").write_text(text)
    shutil.copy(ROOT / "protocols" / "demo.toml", tmp_path / "demo.toml")
    broken = tmp_path / "scenes" / "shells_B.toml"
    probes = tomllib.loads(broken.read_text())["probes"]
    far = [min(0.9, probes["green"][0] + 0.3), probes["green"][1], probes["green"][2]]
    text = broken.read_text()
    broken.write_text(text.replace(f"green = {json.dumps(probes['green'])}", f"green = {far}"))
    assert tomllib.loads(broken.read_text())["probes"]["green"] == far
    code = main(["plan", str(tmp_path / "demo.toml")])
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"{broken}: red and green probes: separation: centres" in err[0], err
    assert "balanced" not in captured.out
