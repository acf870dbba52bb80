"""The GLSL ray caster against independent computations: the float64 reference and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import build, save_volume

from renderer.reference import render_reference

TOLERANCE = 1e-3  # per channel, against the float64 reference: a quarter of an 8-bit level

TF_POINTS = [
    [0.0, 0.0, 0.0, 0.0, 0.0],
    [0.15, 1.0, 0.6, 0.2, 0.0],
    [0.3, 0.2, 0.7, 1.0, 0.15],
    [0.6, 1.0, 1.0, 0.9, 0.3],
    [1.0, 1.0, 0.3, 0.3, 0.9],
]


def entry_step(classification: np.ndarray) -> float:
    """Largest change of associated colour or opacity between neighbouring entries of a
    post-classification table (0 for a pre-integrated one, read bilinearly).

    Read at the nearest entry, a float32 sample within rounding of an entry boundary may land
    on the other side than the float64 reference's: one sample off by one entry. A steep
    table (the cue's opacities scaled 6x) makes that step larger than ``TOLERANCE``.
    """
    if classification.ndim == 3:
        return 0.0
    associated = np.concatenate([classification[:, :3] * classification[:, 3:], classification[:, 3:]], axis=1)
    return float(np.abs(np.diff(associated, axis=0)).max())


def phantom_scene(**overrides) -> dict:
    """A small anisotropic, rotated Shepp-Logan scene with probes and a cut."""
    scene = {
        "volume": {"phantom": "shepp_logan", "resolution": [28, 24, 20], "spacing": [1.0, 1.3, 1.6]},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": TF_POINTS},
        "render": {"width": 48, "height": 36, "early_termination": 1.0},
        "view": {"azimuth": 25, "elevation": -15, "roll": 5, "volume_width_mm": 220},
        "cuts": [{"point": [0.5, 0.5, 0.6], "normal": [0.2, 0.1, 1.0]}],
        "probes": {"red": [0.45, 0.5, 0.4], "green": [0.55, 0.45, 0.45], "radius": 0.05},
    }
    for key, value in overrides.items():
        scene[key] = {**scene.get(key, {}), **value} if isinstance(value, dict) else value
    return scene


VARIANTS = {
    "post": {},
    "preintegrated": {"transfer_function": {"points": TF_POINTS, "preintegrated": True}},
    "shaded": {"shading": {"enabled": True, "light_direction": [0.5, -0.3, -1.0]}},
    "jittered": {"render": {"width": 48, "height": 36, "early_termination": 1.0, "jitter_seed": 1234}},
    "coarse_step": {"render": {"width": 48, "height": 36, "early_termination": 1.0, "step": 2.0}},
    "early_termination": {"render": {"width": 48, "height": 36, "early_termination": 0.8}},
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
@pytest.mark.parametrize("eye", ["left", "right"])
def test_gpu_matches_float64_reference(caster, variant, eye):
    scene, _, inputs = build(phantom_scene(**VARIANTS[variant]))
    assert 0 < inputs.occupancy.mean() < 1, "the scene must exercise empty-space skipping"
    gpu, gpu_probe = caster.render(inputs, scene.camera, eye)
    ref, ref_probe = render_reference(inputs, scene.camera, eye)
    assert ref[..., 3].mean() > 0.1, "the reference image must hold content"
    assert np.abs(gpu - ref).max() <= TOLERANCE
    np.testing.assert_array_equal(gpu_probe[..., 0], ref_probe[..., 0])
    assert np.abs(gpu_probe[..., 1] - ref_probe[..., 1]).max() <= TOLERANCE


@pytest.mark.parametrize("variant", ["post", "preintegrated", "jittered", "coarse_step", "early_termination"])
def test_skipping_keeps_every_sample_that_matters(caster, variant):
    """Per pixel, the samples with non-zero opacity the GPU composites (after empty-space
    skipping and the per-brick runs) are exactly those of the reference, which skips nothing,
    on a rotated, anisotropic, cut view."""
    from renderer.raycast import GpuRayCaster

    scene, _, inputs = build(phantom_scene(**VARIANTS[variant]))
    counted = GpuRayCaster(caster.ctx).sample_counts(inputs, scene.camera, "left")
    reference = np.zeros(counted.shape[:2], dtype=np.int64)
    render_reference(inputs, scene.camera, "left", counts=reference)
    assert reference.sum() > 1000, "the view must hold visible samples"
    np.testing.assert_array_equal(counted[..., 1], reference)
    assert (counted[..., 0] >= counted[..., 1]).all()


def test_skipping_keeps_every_sample_that_matters_in_every_ray_octant(caster):
    """The octant maps and their exits, per view: eight views whose rays run along the eight
    diagonals of texture space, on a volume no side of which is a multiple of the brick size."""
    from renderer.raycast import GpuRayCaster

    counter = GpuRayCaster(caster.ctx)
    octants_seen = set()
    for azimuth in (45, 135, 225, 315):
        for elevation in (-35, 35):
            scene, _, inputs = build(
                phantom_scene(
                    volume={"resolution": [27, 23, 21]}, view={"azimuth": azimuth, "elevation": elevation, "roll": 0}
                )
            )
            counted = counter.sample_counts(inputs, scene.camera, "left")
            reference = np.zeros(counted.shape[:2], dtype=np.int64)
            render_reference(inputs, scene.camera, "left", counts=reference)
            assert reference.sum() > 500, "the view must hold visible samples"
            np.testing.assert_array_equal(
                counted[..., 1], reference, err_msg=f"azimuth {azimuth}, elevation {elevation}"
            )
            _, directions = scene.camera.pixel_rays("left")
            d = directions.reshape(-1, 3) @ inputs.world_to_texture[:3, :3].T
            octants_seen |= set(np.unique((d[:, 0] < 0) + 2 * (d[:, 1] < 0) + 4 * (d[:, 2] < 0)).tolist())
    assert octants_seen == set(range(8))


@pytest.mark.parametrize("shape", [(20, 24, 28), (17, 9, 33), (8, 8, 8)])
def test_coarse_brick_ranges_from_fine_ones_equal_the_direct_ranges(shape):
    from renderer.march import BRICK_SIZE, COARSE_BRICK_SIZE, brick_value_ranges, coarser_ranges

    values = np.random.default_rng(4).random(shape).astype(np.float32)
    fine = brick_value_ranges(values, BRICK_SIZE)
    coarse = coarser_ranges(*fine, COARSE_BRICK_SIZE // BRICK_SIZE)
    direct = brick_value_ranges(values, COARSE_BRICK_SIZE)
    np.testing.assert_array_equal(coarse[0], direct[0])
    np.testing.assert_array_equal(coarse[1], direct[1])


@pytest.mark.parametrize("shape", [(20, 24, 28), (17, 9, 33)])
def test_brick_ranges_hold_every_trilinear_sample_in_the_brick_and_no_more(shape):
    """Bricks lie on the trilinear cells: every sample inside a brick's box (scipy's trilinear
    interpolation, clamped at the edges) lies within its range, and the range is exactly the
    voxels ``b*B .. (b+1)*B`` (clamped), so no needless voxel widens it."""
    from scipy.ndimage import map_coordinates

    from renderer.march import BRICK_SIZE, brick_bounds, brick_value_ranges

    rng = np.random.default_rng(5)
    values = rng.random(shape).astype(np.float32)
    lows, highs = brick_value_ranges(values, BRICK_SIZE)
    dims = np.array(shape[::-1], dtype=np.float64)  # x, y, z
    for brick in np.ndindex(lows.shape):  # (z, y, x)
        index = np.array(brick[::-1])
        low, high = brick_bounds(index, index, BRICK_SIZE, dims)
        points = low + (high - low) * np.r_[rng.random((200, 3)), [[0, 0, 0], [1, 1, 1]]]  # corners too
        voxel = (points * dims - 0.5)[:, ::-1].T  # (z, y, x) voxel coordinates
        samples = map_coordinates(values.astype(np.float64), voxel, order=1, mode="nearest")
        assert np.all(samples >= lows[brick] - 1e-6) and np.all(samples <= highs[brick] + 1e-6)
        block = values[tuple(slice(b * BRICK_SIZE, min((b + 1) * BRICK_SIZE, n - 1) + 1) for b, n in zip(brick, shape))]
        assert lows[brick] == block.min() and highs[brick] == block.max()


@pytest.mark.parametrize("shape, density", [((6, 5, 7), 0.08), ((9, 4, 11), 0.02), ((3, 3, 3), 0.0)])
def test_octant_distances_are_the_largest_empty_cubes_ahead(shape, density):
    """Brute force: per brick and ray octant, the largest cube with the brick as its corner,
    extending along the octant's signs, that holds no visible brick (past the grid is empty)."""
    from renderer.march import MAX_EMPTY_REACH, octant_distances

    occupancy = (np.random.default_rng(7).random(shape) < density).astype(np.uint8)
    occupancy[0, 0, 0] = 1 if density else 0
    cap = 2 * MAX_EMPTY_REACH + 2
    distances = octant_distances(occupancy)
    nx = shape[2]
    for octant in range(8):
        signs = [-1 if octant & bit else 1 for bit in (4, 2, 1)]  # z, y, x
        for brick in np.ndindex(shape):
            side = 0
            while side < cap:
                corner = [b if s > 0 else b - side for b, s in zip(brick, signs)]
                cube = occupancy[tuple(slice(max(c, 0), max(c + side + 1, 0)) for c in corner)]
                if cube.any():
                    break
                side += 1
            assert distances[brick[0], brick[1], (octant // 4) * nx + brick[2], octant % 4] == side, (octant, brick)


def test_coarse_steps_march_coarse_bricks():
    from renderer.march import BRICK_SIZE, COARSE_BRICK_SIZE

    assert build(phantom_scene(**VARIANTS["coarse_step"]))[2].brick_size == COARSE_BRICK_SIZE
    assert build(phantom_scene())[2].brick_size == BRICK_SIZE


def test_proxy_box_holds_every_ray_that_sees_something(caster):
    """Every pixel whose reference ray (which skips nothing) meets material or a probe has a
    ray that crosses the proxy box, and every probe sphere lies inside the box."""
    import dataclasses

    from renderer.march import proxy_box

    scene, _, inputs = build(phantom_scene())
    low, high = proxy_box(inputs)
    rgba, probe = render_reference(inputs, scene.camera, "left")
    sees = (rgba[..., 3] > 0) | (probe[..., 0] > 0)
    assert sees.mean() > 0.1 and not sees.all()
    origin, directions = scene.camera.pixel_rays("left")
    to_texture = inputs.world_to_texture
    o = to_texture[:3, :3] @ origin + to_texture[:3, 3]
    d = directions @ to_texture[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        near, far = (low - o) / d, (high - o) / d
    enter = np.max(np.minimum(near, far), axis=-1)
    leave = np.min(np.maximum(near, far), axis=-1)
    crosses = leave >= np.maximum(enter, 0.0)
    assert crosses[sees].all()
    assert crosses.mean() < 0.9, "the box must leave some of the screen out, or it proves nothing"
    directions = np.random.default_rng(0).normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for centre, radius in zip(inputs.probes[:, :3], inputs.probes[:, 3]):
        surface = np.c_[centre + radius * directions, np.ones(500)] @ to_texture.T
        assert np.all(surface[:, :3] >= low) and np.all(surface[:, :3] <= high)
    assert (
        proxy_box(dataclasses.replace(inputs, occupancy=np.zeros_like(inputs.occupancy), probes=np.zeros((0, 4))))
        is None
    )


@pytest.mark.parametrize("case", ["mirrored", "eye_inside", "mirrored_eye_inside"])
def test_proxy_box_shades_every_pixel_that_sees_something(caster, case):
    """The caster rasterises the proxy box's back faces. A winding read the wrong way round (a
    mirroring placement) or faces clipped away (the eye inside the box) would leave pixels
    clear that the reference, which casts every ray, fills."""
    import dataclasses

    from renderer.march import proxy_box

    view = {"azimuth": 25, "elevation": -15, "roll": 5, "volume_width_mm": 1800 if "inside" in case else 220}
    scene, _, inputs = build(phantom_scene(view=view))
    if "mirrored" in case:
        inputs = dataclasses.replace(inputs, texture_to_world=np.diag([-1.0, 1.0, 1.0, 1.0]) @ inputs.texture_to_world)
        assert np.linalg.det(inputs.texture_to_world[:3, :3]) < 0
    if "inside" in case:
        low, high = proxy_box(inputs)
        eye = inputs.world_to_texture @ np.append(scene.camera.eye_position("left"), 1.0)
        assert np.all(eye[:3] > low) and np.all(eye[:3] < high), "the eye must sit inside the proxy box"
    gpu = caster.render(inputs, scene.camera, "left")[0]
    ref = render_reference(inputs, scene.camera, "left")[0]
    assert (ref[..., 3] > 0.01).mean() > 0.2, "the reference must hold content"
    assert np.abs(gpu - ref).max() <= TOLERANCE


@pytest.mark.parametrize(("cuts", "probes"), [(0, 0), (3, 1), (4, 2)])
def test_cut_and_probe_counts_compiled_in_match_the_reference(caster, cuts, probes):
    """The shader is compiled per count of cuts and probes; each count against the reference."""
    import dataclasses

    scene, _, inputs = build(phantom_scene())
    normals = np.array([[0.2, 0.1, 1.0], [1.0, 0.0, 0.3], [0.0, -1.0, 0.2], [-0.5, 0.5, -1.0]])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    planes = np.c_[normals, [-40.0, -60.0, -70.0, -80.0]][:cuts]  # n.x + w > 0 removed: all cut away the rim
    inputs = dataclasses.replace(inputs, cut_planes=planes, probes=inputs.probes[:probes])
    gpu, gpu_probe = caster.render(inputs, scene.camera, "left")
    ref, ref_probe = render_reference(inputs, scene.camera, "left")
    assert ref[..., 3].mean() > 0.05
    assert np.abs(gpu - ref).max() <= TOLERANCE
    np.testing.assert_array_equal(gpu_probe[..., 0], ref_probe[..., 0])
    assert set(np.unique(ref_probe[..., 0])) == set(range(probes + 1))


def test_every_combination_of_modes_assembles_and_compiles(caster):
    """Each stage's pieces define what the march calls, in every combination of modes (the
    tests above render the modes against the reference); a stage without a mode is refused."""
    import itertools

    from renderer.raycast import SHADER_DIR, STAGES, fragment_source

    for combination in itertools.product(*STAGES.values()):
        source = fragment_source(dict(zip(STAGES, combination)), 1, 1)
        assert "$" not in source and source.startswith("#version"), combination
        caster.ctx.program(
            vertex_shader=(SHADER_DIR / "raycast.vert.glsl").read_text(), fragment_shader=source
        ).release()
    with pytest.raises(ValueError):
        fragment_source({"classify": "post", "light": "none", "composite": "content"}, 0, 0)


def test_early_termination_error_is_bounded(caster):
    scene, _, inputs = build(phantom_scene(render={"width": 48, "height": 36, "early_termination": 0.8}))
    full = build(phantom_scene())[2]
    gpu = caster.render(inputs, scene.camera, "left")[0]
    ref = render_reference(full, scene.camera, "left")[0]
    assert np.abs(gpu - ref).max() <= 1 - 0.8 + TOLERANCE
    assert np.abs(gpu - ref).max() > TOLERANCE, "termination at 0.8 must change something here"


def test_jitter_is_seeded(caster):
    def image(seed):
        scene, _, inputs = build(phantom_scene(render={"width": 48, "height": 36, "jitter_seed": seed}))
        return caster.render(inputs, scene.camera, "left")[0]

    np.testing.assert_array_equal(image(7), image(7))
    assert np.abs(image(7) - image(8)).max() > 1e-3


def slab_scene(tmp_path, step: float, preintegrated: bool, alpha: float = 0.05, depth: int = 64) -> dict:
    data = np.full((depth, 9, 9), 0.5, dtype=np.float32)
    path = save_volume(tmp_path / "slab.npz", data)
    return {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [[0.0, 0.8, 0.4, 0.2, alpha], [1.0, 0.8, 0.4, 0.2, alpha]],
            "preintegrated": preintegrated,
        },
        "render": {"width": 5, "height": 5, "step": step, "early_termination": 1.0},
        "stereo": {"interocular_mm": 0.0},
        "view": {"volume_width_mm": 100.0},
    }


@pytest.mark.parametrize("preintegrated", [False, True])
@pytest.mark.parametrize("step", [0.25, 0.5, 1.0, 2.0, 4.0])
def test_homogeneous_slab_closed_form(caster, tmp_path, step, preintegrated):
    """Face-on slab of L voxels: the centre pixel is c (1 - (1 - a)^(L / d0)) whatever the step."""
    scene, _, inputs = build(slab_scene(tmp_path, step, preintegrated))
    image = caster.render(inputs, scene.camera, "left")[0]
    alpha, depth = 0.05, 64
    expected_opacity = 1 - (1 - alpha) ** depth
    centre = image[2, 2]
    np.testing.assert_allclose(centre[3], expected_opacity, atol=2e-5)
    np.testing.assert_allclose(centre[:3], np.array([0.8, 0.4, 0.2]) * expected_opacity, atol=2e-5)


@pytest.mark.parametrize(("step", "alpha"), [(0.5, 0.2), (2.0, 0.02)])  # stopped by opacity / by the depth
def test_samples_that_matter_counted_alike_and_in_closed_form(caster, tmp_path, step, alpha):
    """A slab of L voxels at opacity a per voxel, rays stopping at 0.99: a ray composites
    min(L / step, ceil(log(0.01) / log(1 - a_step))) samples, on the GPU's counting variant
    and in the reference."""
    from renderer.raycast import GpuRayCaster

    document = slab_scene(tmp_path, step, False, alpha=alpha)
    document["render"]["early_termination"] = 0.99
    scene, _, inputs = build(document)
    counted = GpuRayCaster(caster.ctx).sample_counts(inputs, scene.camera, "left")
    reference = np.zeros((5, 5), dtype=np.int64)
    render_reference(inputs, scene.camera, "left", counts=reference)
    per_step = 1 - (1 - alpha) ** step
    expected = min(64 / step, np.ceil(np.log(0.01) / np.log(1 - per_step)))
    assert reference[2, 2] == expected
    np.testing.assert_array_equal(counted[..., 1], reference)


def test_slab_with_step_not_dividing_depth(caster, tmp_path):
    """A step that does not divide the depth is off by at most part of one step's opacity."""
    scene, _, inputs = build(slab_scene(tmp_path, 0.7, False))
    centre = caster.render(inputs, scene.camera, "left")[0][2, 2]
    exact = 1 - 0.95**64
    one_step = 1 - 0.95**0.7
    assert abs(centre[3] - exact) <= one_step


def test_probe_is_pure_when_unobstructed_and_attenuated_behind_material(caster, tmp_path):
    data = np.zeros((32, 32, 32), dtype=np.float32)
    data[20:, :, :16] = 1.0  # material in front (z grows towards the viewer), left half only
    path = save_volume(tmp_path / "half.npz", data)
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0.0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [1.0, 1, 1, 1, 0.05]]},
        "render": {"width": 65, "height": 49, "early_termination": 1.0},
        "stereo": {"interocular_mm": 0.0},
        # red behind the material, green in the empty right half at the same depth.
        "probes": {"red": [0.25, 0.5, 0.3], "green": [0.75, 0.5, 0.3], "radius": 0.06},
    }
    scene, _, inputs = build(document)
    image, mask = caster.render(inputs, scene.camera, "left")
    red, green = mask[..., 0] == 1, mask[..., 0] == 2
    assert red.sum() > 10 and green.sum() > 10
    np.testing.assert_array_equal(image[green], np.tile([0.0, 1.0, 0.0, 1.0], (green.sum(), 1)))
    np.testing.assert_array_equal(mask[..., 1][green], 1.0)
    # Behind 12 voxels of opacity 0.05 per voxel: visibility about 0.95^12 (rays are near-axial).
    visibility = mask[..., 1][red]
    assert np.all(np.abs(visibility - 0.95**12) < 0.03)
    ref, ref_mask = render_reference(inputs, scene.camera, "left")
    np.testing.assert_allclose(mask[..., 1], ref_mask[..., 1], atol=TOLERANCE)
    assert np.abs(image - ref).max() <= TOLERANCE


CUE_VARIANTS = {
    **{name: VARIANTS[name] for name in ("post", "preintegrated", "shaded")},
    # Early termination at 0.8: the cue (opacities x6) stops long before the content.
    "post_terminated": {"render": {"width": 48, "height": 36, "early_termination": 0.8}},
    "preintegrated_terminated": {
        **VARIANTS["preintegrated"],
        "render": {"width": 48, "height": 36, "early_termination": 0.8},
    },
}


@pytest.mark.parametrize("variant", sorted(CUE_VARIANTS))
def test_one_march_for_content_and_cue_equals_two_renders(caster, variant):
    """The cue marched along the content's samples equals its own render (and the reference)."""
    import dataclasses

    from renderer.render import march_inputs

    scene, prepared, content = build(phantom_scene(**CUE_VARIANTS[variant]))
    cue_transfer = scene.transfer.scaled_opacity(6.0)
    cue = dataclasses.replace(march_inputs(scene, prepared, cue_transfer), probes=np.zeros((0, 4)))
    both = caster.render_with_cue(march_inputs(scene, prepared, cue_transfer=cue_transfer), scene.camera, "left")
    alone_content = caster.render(content, scene.camera, "left")
    alone_cue = caster.render(cue, scene.camera, "left")[0]
    np.testing.assert_allclose(both[0], alone_content[0], atol=1e-6)
    np.testing.assert_array_equal(both[1][..., 0], alone_content[1][..., 0])
    np.testing.assert_allclose(both[2], alone_cue, atol=1e-6)
    off = np.abs(both[2] - render_reference(cue, scene.camera, "left")[0]).max(axis=-1)
    assert (off > TOLERANCE).sum() <= 3  # a sample on an entry boundary, at most a few pixels
    assert off.max() <= TOLERANCE + entry_step(cue.classification)
    assert np.abs(both[2] - both[0]).max() > 0.1  # the cue really is another image


def test_cue_pass_must_be_classified_and_lit_as_the_content(caster):
    import dataclasses

    from renderer.march import CuePass

    scene, _, content = build(phantom_scene())
    with pytest.raises(ValueError, match="no cue pass"):
        caster.render_with_cue(content, scene.camera, "left")
    table = content.classification
    preintegrated = CuePass(table[:, None, :].repeat(len(table), axis=1))
    for cue in (preintegrated, CuePass(table, np.zeros(content.values.shape, np.float32))):
        with pytest.raises(ValueError, match="classified .* and lit"):
            caster.render_with_cue(dataclasses.replace(content, cue=cue), scene.camera, "left")


def test_cue_pass_sees_the_empty_space_either_classification_can(caster):
    """A brick only the cue's classification makes visible is marched: the one march's cue
    equals the cue's own render."""
    import dataclasses

    from renderer.march import occupancy_grid
    from renderer.render import march_inputs
    from renderer.transfer import TransferFunction

    scene, prepared, _ = build(phantom_scene())
    lows, highs = prepared.brick_lows, prepared.brick_highs
    clear = TransferFunction.from_points([[0.0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0]])
    joined = march_inputs(scene, prepared, clear, cue_transfer=scene.transfer)
    assert not occupancy_grid(lows, highs, joined.classification).any()
    np.testing.assert_array_equal(joined.occupancy, occupancy_grid(lows, highs, joined.cue.classification))
    _, _, cue = caster.render_with_cue(joined, scene.camera, "left")
    without_probes = dataclasses.replace(march_inputs(scene, prepared), probes=np.zeros((0, 4)))
    alone = caster.render(without_probes, scene.camera, "left")[0]
    assert alone[..., 3].max() > 0.1
    np.testing.assert_allclose(cue, alone, atol=1e-6)


def test_octant_maps_are_built_once_per_occupancy_content(caster, monkeypatch):
    """Equal occupancy in distinct arrays (another stimulus of the same scene) reuses the maps."""
    import dataclasses

    from renderer import raycast

    scene, _, inputs = build(phantom_scene())
    caster.forget()  # earlier tests rendered the same scene: its maps may be cached already
    built = []
    real = raycast.octant_distances
    monkeypatch.setattr(raycast, "octant_distances", lambda occupancy: built.append(1) or real(occupancy))
    first = caster.render(inputs, scene.camera, "left")[0]
    again = dataclasses.replace(inputs, occupancy=inputs.occupancy.copy())
    np.testing.assert_array_equal(caster.render(again, scene.camera, "left")[0], first)
    assert len(built) == 1
    changed = inputs.occupancy.copy()
    changed[changed > 0] = 0  # another content: built anew (nothing visible)
    caster.render(dataclasses.replace(inputs, occupancy=changed, probes=np.zeros((0, 4))), scene.camera, "left")
    assert len(built) == 2


def lane_shares(caster, inputs, camera) -> tuple[np.ndarray, bool]:
    """The counting variant's per-pixel channels (taken, with opacity, sample passes, brick-test
    passes), and whether the GL is llvmpipe, whose fragment groups (8 lanes, two 2x2 quads side
    by side) the tests' finer checks describe; on another GL only what holds for any group
    size is checked (a busy lane's share of a pass is at least 1)."""
    from renderer.raycast import GpuRayCaster

    counted = GpuRayCaster(caster.ctx).sample_counts(inputs, camera, "left").astype(np.float64)
    return counted, "llvmpipe" in caster.ctx.info["GL_RENDERER"]


def test_lane_shares_are_the_group_size_over_its_busy_lanes(caster, tmp_path):
    """A wide slab seen face-on, one brick for the whole volume: every ray takes the same N
    samples in one run, so a group of g busy fragments runs N sample passes and one brick-test
    pass for its 8 lanes, and each of the g fragments has 8 / g of every pass. The image is 30
    pixels wide, not a multiple of the groups' 4: the last column of groups is half busy."""
    import dataclasses

    data = np.full((16, 64, 64), 0.5, dtype=np.float32)
    document = {
        "volume": {"path": str(save_volume(tmp_path / "wide_slab.npz", data))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {"points": [[0.0, 0.8, 0.4, 0.2, 0.5], [1.0, 0.8, 0.4, 0.2, 0.5]]},
        "render": {"width": 30, "height": 22, "step": 0.5, "early_termination": 0.99},
        "stereo": {"interocular_mm": 0.0},
        "view": {"volume_width_mm": 1200.0},
    }
    scene, _, inputs = build(document)
    one_brick = dataclasses.replace(inputs, occupancy=np.ones((1, 1, 1), dtype=bool), brick_size=64)
    counted, llvmpipe = lane_shares(caster, one_brick, scene.camera)
    samples = np.ceil(np.log(0.01) / np.log(0.5**0.5))  # opacity per half-voxel step: 1 - 0.5^0.5
    np.testing.assert_array_equal(counted[..., 0], samples)
    steps, tests = counted[..., 2], counted[..., 3]
    assert (tests >= 1 - 1e-6).all(), "no lane shares measured: the counting variant needs GL_ARB_shader_ballot"
    np.testing.assert_allclose(steps, samples * tests, rtol=1e-6)
    if not llvmpipe:
        return
    group_sizes = np.rint(8.0 / tests).astype(int)
    np.testing.assert_allclose(tests, 8.0 / group_sizes, rtol=1e-6)
    for size in np.unique(group_sizes):
        assert (group_sizes == size).sum() % size == 0, f"groups of {size} fragments must come whole"
    assert (group_sizes == 8).mean() > 0.5
    assert (group_sizes[:, 28:] <= 4).all(), "the last two columns fill half of each group"


def test_lane_shares_count_the_longest_lane_of_each_group(caster):
    """Rays of unequal length: the sample passes are at least each 2x4-pixel block's longest
    ray times 8 (a block the proxy box's triangles split runs as two groups, and more passes),
    so more than the samples taken."""
    scene, _, inputs = build(phantom_scene())
    counted, llvmpipe = lane_shares(caster, inputs, scene.camera)
    counted = counted[::-1]  # row 0 at the bottom, as gl_FragCoord
    taken, steps = counted[..., 0], counted[..., 2]
    assert steps.sum() >= taken.sum() * (1 - 1e-6), "a busy lane's share of a pass is at least 1"
    if not llvmpipe:
        return
    height, width = taken.shape
    block_longest = taken.reshape(height // 2, 2, width // 4, 4).max(axis=(1, 3))
    assert block_longest.sum() * 8 > 1.1 * taken.sum(), "the view must hold rays of unequal length"
    assert steps.sum() >= block_longest.sum() * 8 * (1 - 1e-6)
    assert steps.sum() <= 8 * taken.sum()


def test_a_jump_past_the_probe_composites_nothing_behind_it(caster, tmp_path):
    """Empty space in front, material behind; the green probe floats in the empty part. The
    rays through it jump from the box face over the probe to the material's face: the march
    must end there, as the reference does, not composite the first sample past the jump
    (the probe would then read less than fully visible)."""
    data = np.zeros((32, 32, 32), dtype=np.float32)
    data[:16] = 1.0  # the rays run towards -z: z >= 16 is in front
    document = {
        "volume": {"path": str(save_volume(tmp_path / "half.npz", data))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [
                [0.0, 0.8, 0.4, 0.2, 0.0],
                [0.02, 0.8, 0.4, 0.2, 0.0],
                [0.05, 0.8, 0.4, 0.2, 0.3],
                [1.0, 0.8, 0.4, 0.2, 0.3],
            ]
        },
        "render": {"width": 48, "height": 36, "early_termination": 1.0},
        "stereo": {"interocular_mm": 0.0},
        "probes": {"red": [0.5, 0.5, 0.25], "green": [0.5, 0.5, 0.75], "radius": 0.1},
    }
    scene, _, inputs = build(document)
    _, directions = scene.camera.pixel_rays("left")
    assert (directions.reshape(-1, 3) @ inputs.world_to_texture[:3, :3].T)[:, 2].max() < 0
    gpu, gpu_probe = caster.render(inputs, scene.camera, "left")
    ref, ref_probe = render_reference(inputs, scene.camera, "left")
    green = ref_probe[..., 0] == 2
    assert green.sum() > 10 and (ref_probe[..., 1][green] == 1.0).all()
    np.testing.assert_array_equal(gpu_probe[..., 0], ref_probe[..., 0])
    assert np.abs(gpu_probe[..., 1] - ref_probe[..., 1]).max() <= TOLERANCE
    assert np.abs(gpu - ref).max() <= TOLERANCE


def test_pre_integration_starts_each_run_from_the_value_where_it_lands(caster, tmp_path):
    """Pre-integrated, with invisible but non-zero values in front (a ramp below the transfer
    function's first opacity) and material behind: a ray jumps over the ramp and the run that
    follows must begin its first segment at the value where it landed, not at one fetched
    before the jump."""
    data = np.zeros((32, 32, 32), dtype=np.float32)
    data[16:] = np.linspace(0.0, 0.15, 32, dtype=np.float32)[None, None, :]  # in front: transparent
    data[:16] = 0.8
    document = {
        "volume": {"path": str(save_volume(tmp_path / "ramp.npz", data))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [
                [0.0, 1.0, 0.2, 0.1, 0.0],
                [0.2, 1.0, 0.2, 0.1, 0.0],
                [0.25, 1.0, 0.2, 0.1, 0.9],
                [1.0, 0.1, 0.3, 1.0, 0.9],
            ],
            "preintegrated": True,
        },
        "render": {"width": 40, "height": 30, "early_termination": 1.0},
        "stereo": {"interocular_mm": 0.0},
    }
    scene, _, inputs = build(document)
    assert 0 < inputs.occupancy.mean() < 1
    gpu = caster.render(inputs, scene.camera, "left")[0]
    ref = render_reference(inputs, scene.camera, "left")[0]
    assert ref[..., 3].max() > 0.5
    assert np.abs(gpu - ref).max() <= TOLERANCE
