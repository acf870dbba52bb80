"""From a scene to a stereo pair: volume, classification, march inputs, eye images.

The stages are kept apart so that later stages (the additional cue of the thaumatrope
pipeline) can reuse the loaded volume and its brick ranges and change only the transfer
function. Where the probes lie is computed once, by :func:`probe_spheres`: the march draws
them there and :func:`probe_truth`, the answer a depth judgment is scored against, reads them
from there.
"""

from __future__ import annotations

import glob
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from renderer.camera import EYES, StereoCamera, probe_depth_truth
from renderer.march import (
    BRICK_SIZE,
    CuePass,
    MarchInputs,
    brick_size_for,
    brick_value_ranges,
    coarser_ranges,
    occupancy_grid,
    placement,
    rotation_matrix,
)
from renderer.memory import PHANTOM_BYTES_PER_VOXEL, STIMULUS_BYTES_PER_PIXEL, require_memory
from renderer.phantoms import DEFAULT_RESOLUTION, make_phantom, parse_resolution
from renderer.readers import load_volume
from renderer.scene import Scene
from renderer.shading import light_occlusion
from renderer.transfer import (
    POST_TABLE_SIZE,
    TransferFunction,
    classification_table,
    nearest_entry,
    preintegration_table,
)
from renderer.volume import Volume, apply_window, check_values, value_histogram, window_bounds
from thaumatrope.errors import InputError, naming

#: A probe whose best pixel lets less than this fraction of its colour through is "hidden".
HIDDEN_PROBE_VISIBILITY = 0.25


@dataclass(frozen=True)
class PreparedVolume:
    """A scene's volume, windowed, with its per-brick value ranges (independent of the TF)."""

    volume: Volume
    values: np.ndarray
    brick_lows: np.ndarray
    brick_highs: np.ndarray
    window: tuple[float, float]  # data values mapped to 0 and 1
    seconds: float

    @cached_property
    def histogram(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct windowed values and their voxel counts (:func:`value_histogram`), once per volume."""
        return value_histogram(self.volume.data, *self.window)


def volume_file_present(scene: Scene) -> bool:
    """Whether the file (or folder, or glob of slices) a scene's volume names is there; phantoms always are."""
    if "path" not in scene.volume:
        return True
    path = scene.volume["path"]
    try:
        return Path(path).exists() or bool(glob.glob(path))
    except (OSError, ValueError):  # a name too long, a NUL byte: no such file
        return False


def load_scene_volume(scene: Scene) -> Volume:
    """The volume a scene names: a file (any supported format) or a phantom."""
    spec = scene.volume
    if "phantom" in spec:
        nx, ny, nz = parse_resolution(spec.get("resolution", DEFAULT_RESOLUTION))
        where = f"{scene.source or scene.name}: volume"
        require_memory(PHANTOM_BYTES_PER_VOXEL * nx * ny * nz, f"{where}: a {nx}x{ny}x{nz} {spec['phantom']} phantom")
        return make_phantom(spec["phantom"], spec.get("resolution"))
    if not volume_file_present(scene):
        where = f"{scene.source}: volume.path" if scene.source else "volume.path"
        raise InputError(
            f"{where}: {spec['path']}: file not found; supply it there, set THAUMATROPE_VOLUMES to the folder that "
            "holds it (for a path written {volumes}/...), or give another path"
        )
    volume = load_volume(
        spec["path"],
        format=spec.get("format"),
        slice_shape=tuple(spec["slice_shape"]) if "slice_shape" in spec else None,
        dtype=spec.get("dtype"),
        byte_order=spec.get("byte_order"),
        spacing=tuple(spec["spacing"]) if "spacing" in spec else None,
    )
    return volume


def prepare_volume(scene: Scene, volume: Volume | None = None) -> PreparedVolume:
    """Load (unless ``volume``, the scene's volume already loaded, is given), window and brick the scene's volume."""
    start = time.perf_counter()
    volume = load_scene_volume(scene) if volume is None else volume
    window = scene.window
    check_values(volume.data, volume.name)  # the volume's fault, not the window's
    with naming(f"{scene.source or scene.name}: [window]"):
        bounds = window_bounds(volume.data, window["mode"], window["low"], window["high"], name=volume.name)
    values = apply_window(volume.data, *bounds)
    lows, highs = brick_value_ranges(values)
    return PreparedVolume(volume, values, lows, highs, bounds, time.perf_counter() - start)


def march_inputs(
    scene: Scene,
    prepared: PreparedVolume,
    transfer: TransferFunction | None = None,
    cue_transfer: TransferFunction | None = None,
) -> MarchInputs:
    """Everything the ray march needs for this scene, with ``transfer`` replacing the scene's.

    With ``cue_transfer`` (the additional cue's classification, e.g. Eq. 2's opacity scaling)
    the inputs carry a :class:`~renderer.march.CuePass` marched along the content's samples:
    its table and light volume; the empty space is what neither classification can see.
    """
    transfer = transfer or scene.transfer
    volume = prepared.volume
    rotation, texture_to_world, scale = view_placement(scene, volume)
    voxel_mm = float(volume.spacing.min()) * scale
    step_mm = scene.step * voxel_mm
    step_ratio = scene.step / scene.opacity_unit_distance
    table = march_table(scene, transfer, step_ratio)
    cue_table = None if cue_transfer is None else march_table(scene, cue_transfer, step_ratio)
    brick_size = brick_size_for(scene.step)
    ranges = coarser_ranges(prepared.brick_lows, prepared.brick_highs, brick_size // BRICK_SIZE)
    occupancy = occupancy_grid(*ranges, table)
    if cue_table is not None:
        occupancy |= occupancy_grid(*ranges, cue_table)

    occlusion, cue_occlusion, offset = None, None, np.zeros(3)
    if scene.shading.enabled:
        occlusion = scene_light_occlusion(scene, prepared, transfer, texture_to_world)
        if cue_transfer is not None:
            cue_occlusion = scene_light_occlusion(scene, prepared, cue_transfer, texture_to_world)
        offset = light_receiver_offset(scene, prepared, texture_to_world, step_mm)

    return MarchInputs(
        values=prepared.values,
        texture_to_world=texture_to_world,
        step_mm=step_mm,
        classification=table,
        preintegrated=scene.preintegrated,
        occupancy=occupancy,
        brick_size=brick_size,
        termination_opacity=scene.early_termination,
        light_occlusion=occlusion,
        light_offset=offset,
        ambient=scene.shading.ambient,
        diffuse=scene.shading.diffuse,
        cut_planes=cut_planes_world(scene, rotation, texture_to_world),
        probes=probe_spheres(scene, texture_to_world),
        jitter_seed=scene.jitter_seed,
        cue=None if cue_table is None else CuePass(cue_table, cue_occlusion),
    )


def cut_planes_world(scene: Scene, rotation: np.ndarray, texture_to_world: np.ndarray) -> np.ndarray:
    """The scene's cutting planes in world coordinates, ``(k, 4)``: unit normal and offset, ``n.x + w > 0`` removed."""
    planes = []
    for cut in scene.cuts:
        normal_world = rotation @ np.asarray(cut.normal, dtype=np.float64)  # physical frame -> world
        normal_world /= np.linalg.norm(normal_world)
        point_world = (texture_to_world @ np.append(cut.point, 1.0))[:3]
        planes.append(np.append(normal_world, -normal_world @ point_world))
    return np.array(planes).reshape(-1, 4)


def march_table(scene: Scene, transfer: TransferFunction, step_ratio: float) -> np.ndarray:
    """The scene's classification table of ``transfer`` (pre-integrated or post-classification) at ``step_ratio``."""
    if scene.preintegrated:
        return preintegration_table(transfer, step_ratio, scene.classification_size)
    return classification_table(transfer, step_ratio, scene.classification_size)


def view_placement(scene: Scene, volume: Volume) -> tuple[np.ndarray, np.ndarray, float]:
    """The scene's view rotation, the volume's texture-to-world matrix under it and the physical-to-display scale."""
    rotation = rotation_matrix(scene.azimuth, scene.elevation, scene.roll)
    texture_to_world, scale = placement(volume.affine, volume.shape_xyz, rotation, scene.volume_width_mm)
    return rotation, texture_to_world, scale


def probe_spheres(scene: Scene, texture_to_world: np.ndarray) -> np.ndarray:
    """The probes the march draws: world centre xyz and radius, red then green, ``(2, 4)``;
    ``(0, 4)`` without probes."""
    if scene.probes is None:
        return np.zeros((0, 4))
    radius = scene.probes.radius * scene.volume_width_mm
    centres = [probe_world_centre(texture_to_world, c) for c in (scene.probes.red, scene.probes.green)]
    return np.array([np.append(c, radius) for c in centres])


def spheres_truth(camera: StereoCamera, spheres: np.ndarray) -> dict:
    """Which of the probe spheres (:func:`probe_spheres`) is nearer, and by how much
    (:func:`renderer.camera.probe_depth_truth`)."""
    return probe_depth_truth(camera, spheres[0, :3], spheres[1, :3])


def probe_truth(scene: Scene, volume: Volume) -> dict:
    """The answer a depth judgment of this scene is scored against: :func:`spheres_truth` of the
    probes placed as :func:`march_inputs` places them (the geometry alone, no rendering)."""
    _, texture_to_world, _ = view_placement(scene, volume)
    return spheres_truth(scene.camera, probe_spheres(scene, texture_to_world))


def probe_world_centre(texture_to_world: np.ndarray, volume_coordinates) -> np.ndarray:
    """World position of a point given in volume coordinates (fractions of each axis)."""
    return (texture_to_world @ np.append(np.asarray(volume_coordinates, dtype=np.float64), 1.0))[:3]


def camera_record(camera: StereoCamera, texture_to_world: np.ndarray, spheres: np.ndarray) -> dict:
    """The geometry that places the volume and the probes on each eye's image (``render.json``
    ``camera``): per eye its position, view matrix (world to eye: the eye at the origin looking
    along -z, axes parallel to the world's) and projection matrix (eye to OpenGL clip space; the
    normalised device ``(x, y)`` is pixel ``((x + 1) / 2 * width, (1 - y) / 2 * height)``), the
    volume's texture-to-world matrix and the probe spheres in world millimetres."""
    eyes = {}
    for eye in EYES:
        position = camera.eye_position(eye)
        view = np.eye(4)
        view[:3, 3] = -position
        eyes[eye] = {
            "position_mm": position.tolist(),
            "view_matrix": view.tolist(),
            "projection_matrix": (camera.world_to_clip(eye) @ np.linalg.inv(view)).tolist(),
        }
    return {
        "eyes": eyes,
        "width_px": camera.width_px,
        "height_px": camera.height_px,
        "screen_width_mm": camera.screen_width_mm,
        "screen_height_mm": camera.screen_height_mm,
        "screen_z_mm": camera.screen_z_mm,
        "viewing_distance_mm": camera.viewing_distance_mm,
        "texture_to_world": texture_to_world.tolist(),
        "probe_spheres_mm": spheres.tolist(),
    }


#: The light volume has this many voxels fewer per axis than the data: shading is smooth by
#: construction (each slice is blurred), so a finer one would only cost time.
LIGHT_DOWNSAMPLE = 2


def voxel_opacity(prepared: PreparedVolume, table_opacity: np.ndarray) -> np.ndarray:
    """Per-voxel opacity from a post-classification table read at the nearest entry (as the GPU reads one), float32.

    Integer data of at most 16 bits is classified once per distinct value and indexed.
    """
    size = table_opacity.shape[0]
    table_opacity = np.asarray(table_opacity, dtype=np.float32)
    data = prepared.volume.data
    if np.issubdtype(data.dtype, np.integer) and data.dtype.itemsize <= 2:
        smallest = int(data.min())
        levels = apply_window(np.arange(smallest, int(data.max()) + 1), *prepared.window)
        per_level = table_opacity[nearest_entry(levels, size)]
        return per_level[data.astype(np.int64) - smallest] if smallest else per_level[data]
    return table_opacity[nearest_entry(prepared.values, size)]


def scene_light_occlusion(
    scene: Scene, prepared: PreparedVolume, transfer: TransferFunction, texture_to_world: np.ndarray
) -> np.ndarray:
    """The gradient-free shading volume for this view (one for both eyes: a cyclopean light).

    Computed on a grid ``LIGHT_DOWNSAMPLE`` times coarser per axis: voxel opacities are
    averaged over each block and composited across its depth; the shader reads the light
    volume with the volume's texture coordinates, so its resolution is free. Voxel opacities
    come from a post-classification table of ``POST_TABLE_SIZE`` entries (or the scene's own
    size when it marches post-classified), also when the march is pre-integrated.
    """
    size = POST_TABLE_SIZE if scene.preintegrated else scene.classification_size
    per_voxel = classification_table(transfer, 1.0 / scene.opacity_unit_distance, size)[:, 3]
    opacity = voxel_opacity(prepared, per_voxel)
    factor = LIGHT_DOWNSAMPLE
    pads = [(0, (-n) % factor) for n in opacity.shape]
    blocks = np.pad(opacity, pads, mode="edge")
    nz, ny, nx = (n // factor for n in blocks.shape)
    mean = block_sums(blocks, factor) / np.float32(factor**3)
    block_opacity = 1.0 - (1.0 - mean) ** factor  # light crosses `factor` voxels per block
    light_world = np.asarray(scene.shading.light_direction, dtype=np.float64)
    index_to_world = texture_to_world[:3, :3] @ np.diag(1.0 / np.array([nx, ny, nz]))
    light_index = np.linalg.solve(index_to_world, light_world)
    return light_occlusion(block_opacity, light_index, scene.shading.blur_sigma / factor)


def light_receiver_offset(
    scene: Scene, prepared: PreparedVolume, texture_to_world: np.ndarray, step_mm: float
) -> np.ndarray:
    """Where a sample reads the light volume, relative to itself (texture coordinates): the
    receiver bias, ``light_bias_slices`` slices of the light volume towards the light.

    Without it a dense medium shadows itself: the light volume's occlusion rises from 0 to
    nearly 1 within one of its slices, far faster than that grid (or the ray's steps) can
    resolve, so a sample on a surface facing the light reads anything from fully lit to fully
    dark depending on where the surface cuts the slice grid and the ray's sample grid. A smooth
    surface then shows one contour band per slice of its height along the light (the
    volumetric form of shadow-map acne, and its remedy: a depth bias). The high-opacity cue
    showed them (``benchmarks.shading_bands``). With the bias, material less than the bias in
    front of a sample along the light does not shadow it; all material further away does.
    """
    nz, ny, nx = (-(-n // LIGHT_DOWNSAMPLE) for n in prepared.values.shape)
    index_to_world = texture_to_world[:3, :3] @ np.diag(1.0 / np.array([nx, ny, nz]))
    travel_world = np.asarray(scene.shading.light_direction, dtype=np.float64)
    travel_index = np.linalg.solve(index_to_world, travel_world)
    slice_world = index_to_world @ (travel_index / np.abs(travel_index).max())  # one slice along the sweep
    bias_world = -light_bias_slices(step_mm, float(np.linalg.norm(slice_world))) * slice_world
    return np.linalg.solve(texture_to_world[:3, :3], bias_world)


def light_bias_slices(step_mm: float, slice_mm: float) -> float:
    """Receiver bias in slices of the light volume (``light_receiver_offset``).

    One slice, so that a sample in the slice where the material begins is not shadowed by
    it, plus the larger of one slice and one ray step: the march reads the light at the back
    of its segment, up to a step past where the colour came from, and a tilted surface mixes
    in the neighbouring columns, whose material begins up to a slice earlier.

    >>> light_bias_slices(1.0, 2.0), light_bias_slices(5.0, 2.0)
    (2.0, 3.5)
    """
    return 1.0 + max(1.0, step_mm / slice_mm)


def block_sums(values: np.ndarray, factor: int) -> np.ndarray:
    """Sums over ``factor``^3 blocks of a ``(nz, ny, nx)`` array whose sides ``factor`` divides.

    One axis at a time, so that every sum runs over long contiguous rows (a 6-D reshape and
    ``mean(axis=(1, 3, 5))`` takes several times as long).
    """
    nz, ny, nx = (n // factor for n in values.shape)
    sums = values.reshape(nz, factor, -1).sum(axis=1)
    sums = sums.reshape(nz, ny, factor, -1).sum(axis=2)
    sums = sums.reshape(nz, ny, nx * factor)
    return sum(sums[..., i::factor] for i in range(1, factor)) + sums[..., 0::factor]


@dataclass
class StereoRender:
    """Both eye images of one march, with probe masks, timings and warnings."""

    images: dict[str, np.ndarray]
    probe_masks: dict[str, np.ndarray]
    probe_truth: dict | None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    cue_images: dict[str, np.ndarray] | None = None


def render_stereo(scene: Scene, inputs: MarchInputs, caster) -> StereoRender:
    """Render the left and right eye images with ``caster`` (a ``GpuRayCaster``).

    When ``inputs`` carry a cue pass its images come from the same march
    (``GpuRayCaster.render_with_cue``).
    """
    width, height = scene.camera.width_px, scene.camera.height_px
    require_memory(
        STIMULUS_BYTES_PER_PIXEL * width * height, f"{scene.source or scene.name}: [render] {width}x{height} pixels"
    )
    images, masks, timings, cue_images = {}, {}, {}, {}
    for eye in EYES:
        start = time.perf_counter()
        if inputs.cue is None:
            images[eye], masks[eye] = caster.render(inputs, scene.camera, eye)
        else:
            images[eye], masks[eye], cue_images[eye] = caster.render_with_cue(inputs, scene.camera, eye)
        timings[f"{eye}_s"] = time.perf_counter() - start
    truth = None
    notes = []
    if scene.probes is not None:
        truth = spheres_truth(scene.camera, inputs.probes)
        notes = hidden_probe_warnings(masks)
    return StereoRender(images, masks, truth, timings, notes, cue_images if inputs.cue is not None else None)


def hidden_probe_warnings(masks: dict[str, np.ndarray]) -> list[str]:
    """One line per probe and eye where the probe is off-screen or covered by material."""
    notes = []
    for eye, mask in masks.items():
        for index, name in enumerate(("red", "green"), start=1):
            pixels = mask[..., 0] == index
            if not np.any(pixels):
                notes.append(f"{name} probe is hidden in the {eye} eye (no pixel shows it)")
                continue
            visibility = float(mask[..., 1][pixels].max())
            if visibility < HIDDEN_PROBE_VISIBILITY:
                notes.append(f"{name} probe is hidden in the {eye} eye (best visibility {visibility:.2f})")
    return notes


def to_display_rgb(rgba: np.ndarray) -> np.ndarray:
    """Associated colour over a black background, clamped to [0, 1] (float32, H x W x 3).

    A float32 image drops its alpha by OpenCV's contiguous copy, clamped in place: one pass
    over each, where NumPy's clamp of the strided view and its cast took 5 times as long.
    """
    if rgba.dtype == np.float32 and rgba.ndim == 3 and rgba.shape[-1] == 4 and rgba.flags.c_contiguous and rgba.size:
        import cv2

        rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
        return np.clip(rgb, 0.0, 1.0, out=rgb)
    return np.clip(rgba[..., :3], 0.0, 1.0).astype(np.float32)
