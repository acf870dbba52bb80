"""Conventions fixed by independent computations: value window, reference step, view rotation,
cutting planes, shading direction, feature dimming and probe placement.

Expectations are derived from the documentation (docs/scene-format.md, module docstrings), not
from the code: world x points right, y up, z towards the viewer (eyes on +z looking along -z),
image row 0 is the top row, and an angle about an axis turns by the right-hand rule.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import build, save_volume

from renderer.march import rotation_matrix
from renderer.reference import render_reference

ROOT = Path(__file__).resolve().parents[1]
REC709 = np.array([0.2126, 0.7152, 0.0722])


def block_scene(tmp_path: Path, data: np.ndarray, **overrides) -> dict:
    """A scene of ``data`` (nz, ny, nx): value 1 white at exactly 0.1 opacity per voxel, 0 clear, one centred eye."""
    document = {
        "volume": {"path": str(save_volume(tmp_path / "block.npz", data))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [[0.0, 1, 1, 1, 0.0], [0.5, 1, 1, 1, 0.0], [0.75, 1, 1, 1, 0.1], [1.0, 1, 1, 1, 0.1]]
        },
        "render": {"width": 48, "height": 32, "early_termination": 1.0},
        "stereo": {"interocular_mm": 0.0},
    }
    document.update(overrides)
    return document


# --- 1. value window ------------------------------------------------------------------------


def test_fixed_window_maps_low_to_0_and_high_to_1():
    from renderer.volume import window_values

    data = np.array([[[0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0]]])
    out = window_values(data, mode="fixed", low=10.0, high=30.0)
    np.testing.assert_allclose(out.ravel(), [0, 0, 0, 0.25, 0.5, 1, 1], atol=1e-7)


def test_percentile_window_uses_the_requested_percentiles(tmp_path):
    """Bounds are ``np.percentile(data, [low, high])``, in the function and through a scene."""
    from renderer.volume import window_bounds, window_values

    data = (np.random.default_rng(0).random((4, 5, 6)) * 100.0).astype(np.float32)
    lo, hi = np.percentile(data.astype(np.float64), [10.0, 80.0])
    expected = np.clip((data.astype(np.float64) - lo) / (hi - lo), 0.0, 1.0)
    np.testing.assert_allclose(window_bounds(data, "percentile", 10.0, 80.0), (lo, hi), rtol=1e-6)
    np.testing.assert_allclose(window_values(data, "percentile", 10.0, 80.0), expected, atol=1e-6)
    document = {"volume": {"path": str(save_volume(tmp_path / "v.npz", data))}}
    document["window"] = {"mode": "percentile", "low": 10.0, "high": 80.0}
    _, prepared, _ = build(document)
    np.testing.assert_allclose(prepared.window, (lo, hi), rtol=1e-6)
    np.testing.assert_allclose(prepared.values, expected, atol=1e-6)
    assert np.mean(prepared.values == 0.0) == pytest.approx(0.10, abs=0.01)
    assert np.mean(prepared.values == 1.0) == pytest.approx(0.20, abs=0.01)


# --- 2. reference step d0 -------------------------------------------------------------------


@pytest.mark.parametrize(("step", "preintegrated"), [(0.5, False), (1.0, False), (1.0, True), (4.0, True)])
def test_slab_closed_form_with_reference_step_2(caster, tmp_path, step, preintegrated):
    """alpha is per d0 = 2 voxels: a 64-voxel slab gives 1 - (1 - a)^(64 / 2), GPU and reference."""
    data = np.full((64, 9, 9), 0.5, dtype=np.float32)
    document = {
        "volume": {"path": str(save_volume(tmp_path / "slab.npz", data))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [[0.0, 0.8, 0.4, 0.2, 0.05], [1.0, 0.8, 0.4, 0.2, 0.05]],
            "preintegrated": preintegrated,
            "opacity_unit_distance": 2.0,
        },
        "render": {"width": 5, "height": 5, "step": step, "early_termination": 1.0},
        "stereo": {"interocular_mm": 0.0},
        "view": {"volume_width_mm": 100.0},
    }
    scene, _, inputs = build(document)
    expected = 1 - (1 - 0.05) ** (64 / 2.0)
    for image in (caster.render(inputs, scene.camera, "left")[0], render_reference(inputs, scene.camera, "left")[0]):
        np.testing.assert_allclose(image[2, 2, 3], expected, atol=2e-5)
        np.testing.assert_allclose(image[2, 2, :3], np.array([0.8, 0.4, 0.2]) * expected, atol=2e-5)


# --- 3. view rotation -----------------------------------------------------------------------

X, Y, Z = np.eye(3)


@pytest.mark.parametrize(
    ("angles", "images"),
    [
        # Right-hand rule about y: x -> -z, z -> x.
        ((90, 0, 0), (-Z, Y, X)),
        # About x: y -> z, z -> -y.
        ((0, 90, 0), (X, Z, -Y)),
        # About z: x -> y, y -> -x.
        ((0, 0, 90), (Y, -X, Z)),
        # Roll first, then elevation, then azimuth: x -z-> y -x-> z -y-> x; y -> -x -> -x -> z;
        # z -> z -> -y -> -y.
        ((90, 90, 90), (X, Z, -Y)),
        # Elevation before azimuth: z -x-> -y -y-> -y (the other order would give x).
        ((90, 90, 0), (-Z, X, -Y)),
        # Roll before elevation: x -z-> y -x-> z (the other order would give y).
        ((0, 90, 90), (Z, -X, -Y)),
    ],
)
def test_rotation_matrix_turns_the_axes_as_documented(angles, images):
    """Columns are the images of x, y, z under "roll about z, then elevation about x, then azimuth about y"."""
    rotation = rotation_matrix(*angles)
    for axis, image in zip((X, Y, Z), images):
        np.testing.assert_allclose(rotation @ axis, image, atol=1e-12)


def test_rotation_matrix_is_a_proper_rotation_composed_of_the_three_turns():
    for az, el, ro in np.random.default_rng(1).uniform(-180, 180, size=(5, 3)):
        rotation = rotation_matrix(az, el, ro)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0)
        composed = rotation_matrix(az, 0, 0) @ rotation_matrix(0, el, 0) @ rotation_matrix(0, 0, ro)
        np.testing.assert_allclose(rotation, composed, atol=1e-12)


@pytest.mark.parametrize(
    ("angles", "blob", "side"),
    [
        ((0, 0, 0), (0.85, 0.5, 0.5), "right"),  # +x is right
        ((0, 0, 0), (0.5, 0.85, 0.5), "up"),  # +y is up
        ((90, 0, 0), (0.5, 0.5, 0.85), "right"),  # azimuth 90: z -> x
        ((-90, 0, 0), (0.5, 0.5, 0.85), "left"),
        ((0, 90, 0), (0.5, 0.5, 0.85), "down"),  # elevation 90: z -> -y
        ((0, 0, 90), (0.85, 0.5, 0.5), "up"),  # roll 90: x -> y
        ((90, 90, 0), (0.5, 0.5, 0.85), "down"),  # z -> -y -> -y
        ((90, 90, 90), (0.5, 0.5, 0.85), "down"),  # z -> z -> -y -> -y
        ((90, 90, 90), (0.85, 0.5, 0.5), "right"),  # x -> y -> z -> x
    ],
)
def test_rendered_material_moves_the_documented_way(caster, tmp_path, angles, blob, side):
    """A small blob at a known volume position shows on the screen side the rotation convention implies."""
    n = 24
    centres = (np.arange(n) + 0.5) / n
    z, y, x = np.meshgrid(centres, centres, centres, indexing="ij")
    data = ((x - blob[0]) ** 2 + (y - blob[1]) ** 2 + (z - blob[2]) ** 2 < 0.1**2).astype(np.float32)
    view = {"azimuth": angles[0], "elevation": angles[1], "roll": angles[2]}
    scene, _, inputs = build(block_scene(tmp_path, data, view=view, render={"width": 40, "height": 40}))
    alpha = caster.render(inputs, scene.camera, "left")[0][..., 3].astype(np.float64)
    assert alpha.sum() > 1.0
    rows, columns = np.indices(alpha.shape) + 0.5
    right = (alpha * columns).sum() / alpha.sum() - 20.0  # pixels right of the image centre
    up = 20.0 - (alpha * rows).sum() / alpha.sum()  # pixels above it
    expected = {"right": (1, 0), "left": (-1, 0), "up": (0, 1), "down": (0, -1)}[side]
    # The blob sits 0.35 of a 200 mm volume off centre: about 8 pixels of 345 mm / 40.
    np.testing.assert_allclose([right, up], 8.1 * np.array(expected), atol=1.5)


# --- 4. cutting planes ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("angles", "normal", "removed"),
    [
        ((90, 0, 0), (0.0, 0.0, 1.0), "right"),  # azimuth 90 turns the normal z to world +x
        ((0, 90, 0), (0.0, 0.0, 1.0), "bottom"),  # elevation 90: z -> -y
        ((0, 0, 90), (1.0, 0.0, 0.0), "top"),  # roll 90: x -> y
        ((0, 0, 90), (-1.0, 0.0, 0.0), "bottom"),
    ],
)
def test_cut_removes_the_half_its_rotated_normal_points_to(caster, tmp_path, angles, normal, removed):
    """A uniform block cut through its centre: rays through the removed screen half meet nothing
    (the eye is on the axis, so a world half-space x > 0 projects to screen x > 0), and rays through
    the kept half cross the whole 24-voxel depth."""
    data = np.ones((24, 24, 24), dtype=np.float32)
    view = {"azimuth": angles[0], "elevation": angles[1], "roll": angles[2]}
    cuts = [{"point": [0.5, 0.5, 0.5], "normal": list(normal)}]
    scene, _, inputs = build(block_scene(tmp_path, data, view=view, cuts=cuts, render={"width": 48, "height": 48}))
    for image in (caster.render(inputs, scene.camera, "left")[0], render_reference(inputs, scene.camera, "left")[0]):
        alpha = image[..., 3]
        halves = {"right": alpha[:, 24:], "left": alpha[:, :24], "top": alpha[:24], "bottom": alpha[24:]}
        assert halves[removed].max() == 0.0
        # Inner rays of the kept half, by the half removed: within 85 mm (12 pixels) of the axis
        # they cross the 200 mm cube from face to face.
        kept = {
            "right": np.s_[14:34, 14:23],
            "left": np.s_[14:34, 25:34],
            "top": np.s_[25:34, 14:34],
            "bottom": np.s_[14:23, 14:34],
        }
        assert alpha[kept[removed]].min() >= 1 - 0.9**24 - 0.06  # at most part of a step short


# --- 5. shading -----------------------------------------------------------------------------


@pytest.mark.parametrize(("light", "lit_side"), [((1, 0, 0), "left"), ((-1, 0, 0), "right"), ((0, -1, 0), "top")])
def test_shading_darkens_away_from_the_light(caster, tmp_path, light, lit_side):
    """A uniform block, turned (azimuth 90), lit along an eye-space axis: brightness per unit
    opacity falls steadily from the side the light comes from to the side it travels to."""
    data = np.ones((24, 24, 24), dtype=np.float32)
    shading = {"enabled": True, "ambient": 0.3, "diffuse": 0.7, "light_direction": list(light)}
    document = block_scene(tmp_path, data, view={"azimuth": 90}, shading=shading, render={"width": 48, "height": 48})
    scene, _, inputs = build(document)
    image = caster.render(inputs, scene.camera, "left")[0]
    shade = image[..., 0] / np.maximum(image[..., 3], 1e-6)  # white material: the mean shading weight
    footprint = shade[14:34, 14:34]  # rays through the block's full depth
    profile = footprint.mean(axis=0) if lit_side in ("left", "right") else footprint.mean(axis=1)
    if lit_side in ("right", "bottom"):
        profile = profile[::-1]  # from the lit side on
    assert np.all(np.diff(profile) <= 1e-4)
    assert profile[0] - profile[-1] > 0.1


@pytest.mark.parametrize("d0", [1.0, 2.0])
def test_light_volume_closed_form_on_the_coarse_grid(tmp_path, d0):
    """Light along -z through a homogeneous volume: each 2-voxel block absorbs 1 - (1 - a)^(2 / d0)
    (two voxels of opacity a per d0), so block k from the lit face holds 1 - (1 - a)^(2 k / d0)."""
    data = np.ones((16, 16, 16), dtype=np.float32)
    document = block_scene(tmp_path, data, shading={"enabled": True, "light_direction": [0.0, 0.0, -1.0]})
    document["transfer_function"] = {**document["transfer_function"], "opacity_unit_distance": d0}
    _, _, inputs = build(document)
    occlusion = inputs.light_occlusion
    assert occlusion.shape == (8, 8, 8)
    k = np.arange(8)[::-1]  # z grows towards the viewer; the light enters at the top z slice
    expected = 1 - (1 - 0.1) ** (2 * k / d0)
    np.testing.assert_allclose(occlusion, np.broadcast_to(expected[:, None, None], occlusion.shape), atol=1e-5)


@pytest.mark.parametrize("direction", [(0.5, 0.0, 1.0), (-0.4, 0.3, 1.0), (1.0, -0.5, 0.0), (0.3, -1.0, -0.6)])
def test_oblique_light_carries_the_shadow_along_the_light(direction):
    """A one-voxel occluder's shadow, slice by slice, is centred on the light's line through it."""
    from renderer.shading import light_occlusion

    d = np.array(direction, dtype=np.float64)
    major = int(np.argmax(np.abs(d)))
    source = np.array([14, 14, 14])  # x, y, z: the shadow stays clear of the edges
    source[major] = 2 if d[major] > 0 else 25
    opacity = np.zeros((28, 28, 28))
    opacity[source[2], source[1], source[0]] = 1.0
    occlusion = light_occlusion(opacity, d, 0.5).astype(np.float64)
    grid = np.indices(opacity.shape)[::-1]  # x, y, z index of every voxel
    for j in range(1, 8):
        plane = source[major] + j * int(np.sign(d[major]))
        weights = np.take(occlusion, plane, axis=2 - major)
        assert weights.sum() > 0.5
        for lateral in (i for i in range(3) if i != major):
            coordinate = np.take(grid[lateral], plane, axis=2 - major)
            centroid = (weights * coordinate).sum() / weights.sum()
            assert centroid == pytest.approx(source[lateral] + j * d[lateral] / abs(d[major]), abs=0.02)


def _blur_1d(a: np.ndarray, axis: int, sigma: float) -> np.ndarray:
    """Gaussian of ``sigma`` along ``axis``, radius ``int(3 sigma + 0.5)``, edges replicated."""
    radius = int(3.0 * sigma + 0.5)
    offsets = np.arange(-radius, radius + 1)
    weights = np.exp(-0.5 * (offsets / sigma) ** 2)
    weights /= weights.sum()
    n = a.shape[axis]
    return sum(w * np.take(a, np.clip(np.arange(n) + o, 0, n - 1), axis=axis) for w, o in zip(weights, offsets))


def _shift_1d(a: np.ndarray, axis: int, amount: float) -> np.ndarray:
    """``out[i] = a(i - amount)``, linear interpolation, clamped to the edge."""
    n = a.shape[axis]
    source = np.clip(np.arange(n) - amount, 0, n - 1)
    low = np.floor(source).astype(int)
    high = np.minimum(low + 1, n - 1)
    w = (source - low).reshape([-1 if i == axis else 1 for i in range(a.ndim)])
    return (1 - w) * np.take(a, low, axis=axis) + w * np.take(a, high, axis=axis)


def documented_light_occlusion(opacity: np.ndarray, direction: np.ndarray, sigma: float) -> np.ndarray:
    """shading.py's recurrence in float64, written out: O_0 = 0, O_k = blur(shift(O_{k-1} + (1 - O_{k-1}) a_{k-1})),
    slices along the voxel axis nearest the light, taken in the order the light travels."""
    major = int(np.argmax(np.abs(direction)))
    axis = 2 - major  # array axes are (z, y, x)
    n = opacity.shape[axis]
    order = range(n) if direction[major] > 0 else range(n - 1, -1, -1)
    lateral_axes = [a for a in range(3) if a != axis]  # array axes of a slice, in order
    out = np.zeros_like(opacity, dtype=np.float64)
    carried = np.zeros([opacity.shape[a] for a in lateral_axes])
    for k in order:
        index = [slice(None)] * 3
        index[axis] = k
        out[tuple(index)] = carried
        carried = carried + (1 - carried) * opacity[tuple(index)]
        for slice_axis, array_axis in enumerate(lateral_axes):
            carried = _shift_1d(carried, slice_axis, direction[2 - array_axis] / abs(direction[major]))
        if sigma > 0:
            for slice_axis in range(2):
                carried = _blur_1d(carried, slice_axis, sigma)
    return out


@pytest.mark.parametrize("sigma", [0.0, 0.8])
@pytest.mark.parametrize("direction", [(0.3, -0.5, 1.0), (-1.0, 0.4, 0.2), (0.2, -1.0, -0.7), (0.0, 0.0, -1.0)])
def test_light_volume_equals_a_float64_rewrite_of_the_documented_recurrence(direction, sigma):
    from renderer.shading import light_occlusion

    opacity = np.random.default_rng(7).random((6, 7, 8)) * 0.6
    d = np.array(direction, dtype=np.float64)
    np.testing.assert_allclose(
        light_occlusion(opacity, d, sigma), documented_light_occlusion(opacity, d, sigma), atol=1e-6
    )


# --- 6. feature dimming with a fractional mask ----------------------------------------------


def test_dimming_factor_with_a_fractional_mask():
    """factor = min(1, sum(m L_content) / sum(m L(m cue))), pooled over both eyes, by hand."""
    from renderer.thaumatrope import dimming_factor, dimming_sums, luminance, select_feature

    rng = np.random.default_rng(3)
    cue = rng.uniform(0.5, 1.0, size=(2, 4, 5, 3))
    content = rng.uniform(0.0, 0.4, size=(2, 4, 5, 3))
    mask = rng.uniform(0.1, 0.9, size=(2, 4, 5))
    content_light = float(np.sum(mask * (content @ REC709)))
    feature_light = float(np.sum(mask * ((mask[..., None] * cue) @ REC709)))
    expected = content_light / feature_light
    assert 0.3 < expected < 1.0
    sums = dimming_sums(mask, luminance(cue), luminance(content))
    np.testing.assert_allclose(sums, (content_light, feature_light), rtol=1e-12)
    assert dimming_factor(*sums) == pytest.approx(expected, rel=1e-12)
    feature, factor = select_feature(cue, mask, content)
    assert factor == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(feature, cue * mask[..., None] * expected, rtol=1e-12)
    assert select_feature(cue, mask, cue)[1] == 1.0  # never brightened


# --- 7. probe placement ---------------------------------------------------------------------


def small_phantom_scene(name: str = "shepp_logan_A") -> tuple[str, dict]:
    """A shipped phantom scene (rotated view) at 48^3 voxels and 256x192 pixels: its text and dict."""
    text = (ROOT / "protocols" / "scenes" / f"{name}.toml").read_text().replace("resolution = 128", "resolution = 48")
    assert "resolution = 48" in text and text.count("[render]\n") == 1
    text = text.replace("[render]\n", "[render]\nwidth = 256\nheight = 192\n")
    return text, tomllib.loads(text)


#: (red nearer, least visibility) pairs searched; 0.8 is above what the first candidate would have.
SEARCHES = [(True, 0.5), (False, 0.8)]


@pytest.fixture(scope="module")
def suggested():
    """suggest_probes on the small Shepp-Logan scene, per search of ``SEARCHES``."""
    from renderer.probe_rules import probe_view
    from renderer.probes import suggest_probes

    _, document = small_phantom_scene()
    scene, prepared, _ = build(document)
    found = {key: suggest_probes(probe_view(scene, prepared), key[0], min_visibility=key[1]) for key in SEARCHES}
    return {key: (placement.red, placement.green) for key, placement in found.items()}


@pytest.mark.parametrize("search", SEARCHES)
def test_suggested_probes_meet_the_documented_conditions(caster, suggested, search):
    """Inside the volume, under 5% of its width apart, in the requested depth order, and both
    visible in both eyes' GPU renders (no hidden-probe warning, and the best pixel passes at least
    the transmittance asked for: its ray reaches the sphere's front before its centre)."""
    from renderer.camera import probe_depth_truth
    from renderer.render import hidden_probe_warnings, render_stereo

    red_nearer, min_visibility = search
    red, green = suggested[search]
    assert np.all((red > 0) & (red < 1) & (green > 0) & (green < 1))
    _, document = small_phantom_scene()
    document["probes"] = {"red": red.tolist(), "green": green.tolist(), "radius": 0.012}
    scene, _, inputs = build(document)
    t2w = inputs.texture_to_world
    red_world, green_world = [(t2w @ np.append(p, 1.0))[:3] for p in (red, green)]
    assert np.linalg.norm(red_world - green_world) < 0.05 * scene.volume_width_mm
    truth = probe_depth_truth(scene.camera, red_world, green_world)
    assert truth["nearer"] == ("red" if red_nearer else "green")
    result = render_stereo(scene, inputs, caster)
    assert hidden_probe_warnings(result.probe_masks) == []
    for eye, mask in result.probe_masks.items():
        for index in (1, 2):
            drawn = mask[..., 0] == index
            assert np.any(drawn), f"probe {index} not drawn in the {eye} eye"
            assert mask[..., 1][drawn].max() >= min_visibility - 0.05


def test_place_probes_cli_prints_a_probes_table(tmp_path, capsys, suggested):
    """``place-probes`` passes its flags on, prints the suggestion as a [probes] table, exits 0."""
    from thaumatrope.cli import main

    text, _ = small_phantom_scene()
    path = tmp_path / "scene.toml"
    path.write_text(text)
    assert main(["place-probes", str(path), "--green-nearer", "--min-visibility", "0.8"]) == 0
    printed = tomllib.loads(capsys.readouterr().out)
    assert set(printed) == {"probes"}
    red, green = suggested[(False, 0.8)]
    np.testing.assert_allclose(printed["probes"]["red"], red, atol=6e-4)
    np.testing.assert_allclose(printed["probes"]["green"], green, atol=6e-4)
    assert printed["probes"]["radius"] == 0.012
