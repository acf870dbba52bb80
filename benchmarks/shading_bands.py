"""Contour bands in the shaded cue: a smooth dense object against a converged light, before and after the bias.

``python -m benchmarks.shading_bands [--out DIR]``. The object is a smooth ellipsoid (a tanh
edge of three voxels) tilted against the volume axes, classified so that Eq. 2 makes its cue
fully opaque, shaded with the scene defaults and lit along the volume's ``-z`` axis, viewed
from 30 degrees azimuth and 25 elevation (so the view sees lit and unlit surface). Three
renderings of the cue (left eye):

- ``unbiased``: each sample reads the light volume where it is (no receiver bias),
- ``biased``: as the renderer reads it (``renderer.render.light_receiver_offset``),
- ``converged``: the same light model (the same receiver offset, a bleed of the same variance
  per unit length along the light) swept in float64 on a grid ``FINE`` times finer per axis
  than the volume (``2 * FINE`` times finer than the renderer's light grid), from the volume's
  trilinear field classified at the fine spacing; an implementation of its own
  (:func:`converged_light`), rendered with ``renderer.reference``.

The band metric (:func:`band_density`) counts contour bands per unit length: along every row
and every column of the cue's interior (opacity above 0.99, three pixels in from the
silhouette), the local extrema of the luminance (display values, Rec. 709) whose prominence is
at least ``BAND_PROMINENCE`` (1%, about 2.5 of 255 grey levels), per 100 pixels of line. A
smooth surface has few (its own shading rises and falls once or twice across it); each band
adds two. A smooth difference from the converged light (the coarser light's shadow edge falls
a little differently) adds none, so the mean absolute difference to the converged rendering
is reported beside it.

Writes ``DIR/shading_bands.png`` (the three renderings and the two residuals) and prints the
metric; with the shipped Engine scan present, also ``DIR/shading_bands_engine.png``: a crop of
``protocols/scenes/engine_A.toml``'s cue (left eye, GPU) unbiased and biased, where the flat
plates showed diagonal stripes (the same bands: the contour lines of a plane are straight).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_erosion, gaussian_filter, map_coordinates
from scipy.signal import find_peaks

from renderer.march import MarchInputs
from renderer.reference import render_reference
from renderer.render import (
    LIGHT_DOWNSAMPLE,
    PreparedVolume,
    march_inputs,
    prepare_volume,
    volume_file_present,
)
from renderer.scene import Scene, load_scene, scene_from_dict
from renderer.stimulus import cue_opacity_scale
from renderer.transfer import TransferFunction

#: The converged light's grid is this many times finer per axis than the volume.
FINE = 4
#: Least prominence of a luminance extremum that counts as a band edge (display values).
BAND_PROMINENCE = 0.01
#: A cue passes with fewer band extrema than this per 100 pixels of line (the converged light has about 0.3).
BAND_LIMIT = 1.0
REC709 = np.array([0.2126, 0.7152, 0.0722])


def tilted_ellipsoid(resolution: int = 40) -> np.ndarray:
    """A smooth ellipsoid (semi-axes 0.8, 0.55, 0.45 of the half width), rotated 25 degrees
    about z and 35 about x, as a ``(nz, ny, nx)`` float32 field in [0, 1] with a tanh edge of
    three voxels (0.5 on the surface)."""
    axis = np.linspace(-1.0, 1.0, resolution)
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    a, b = np.deg2rad(25.0), np.deg2rad(35.0)
    about_z = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    about_x = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    body = np.stack([x, y, z], axis=-1) @ (about_z @ about_x)
    radius = np.sqrt((body[..., 0] / 0.8) ** 2 + (body[..., 1] / 0.55) ** 2 + (body[..., 2] / 0.45) ** 2)
    edge = 3.0 * 2.0 / (resolution - 1)  # three voxels
    return (0.5 * (1.0 - np.tanh((radius - 1.0) * 0.5 / edge))).astype(np.float32)


def ellipsoid_scene(path: Path, width: int = 200, height: int = 150) -> Scene:
    """The scene of the ellipsoid saved at ``path`` (an ``.npz``), lit along the volume's ``-z`` axis."""
    document = {
        "volume": {"path": str(path)},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "preintegrated": True,
            "points": [[0, 1, 1, 1, 0], [0.2, 1, 1, 1, 0], [0.5, 1, 0.9, 0.8, 0.02], [1, 1, 0.9, 0.8, 0.02]],
        },
        "view": {"azimuth": 30, "elevation": 25},
        "render": {"width": width, "height": height},
        "shading": {"enabled": True},
        "thaumatrope": {"penetration": 0.15},  # Eq. 2 needs eta w of at least one step on 40 voxels
    }
    scene = scene_from_dict(document)
    light = -march_inputs(scene, prepare_volume(scene)).texture_to_world[:3, 2]
    document["shading"]["light_direction"] = [float(v) for v in light / np.linalg.norm(light)]
    return scene_from_dict(document)


def cue_inputs(scene: Scene, prepared: PreparedVolume) -> tuple[MarchInputs, TransferFunction]:
    """The cue's march inputs (Eq. 2's opacity, no probes) and its transfer function."""
    cue_transfer = scene.transfer.scaled_opacity(cue_opacity_scale(scene, prepared).beta)
    return dataclasses.replace(march_inputs(scene, prepared, cue_transfer), probes=np.zeros((0, 4))), cue_transfer


def converged_light(scene: Scene, prepared: PreparedVolume, transfer: TransferFunction, fine: int = FINE) -> np.ndarray:
    """The light volume for a light travelling along ``-z`` (index space), in float64 on a grid ``fine`` times finer.

    Each fine cell takes the opacity of the volume's trilinear field at its centre for its own
    thickness; the sweep carries the occlusion arriving at each slice and bleeds it with the
    renderer's variance per unit length (``blur_sigma**2 / LIGHT_DOWNSAMPLE`` voxels² per voxel
    of depth).
    """
    nz, ny, nx = prepared.values.shape
    centres = [(np.arange(n * fine) + 0.5) / fine - 0.5 for n in (nz, ny, nx)]
    grid = np.meshgrid(*centres, indexing="ij", sparse=True)
    values = map_coordinates(prepared.values.astype(np.float64), np.broadcast_arrays(*grid), order=1, mode="nearest")
    alpha = np.minimum(transfer.opacity(values), 1.0)
    transmitted = np.power(1.0 - alpha, 1.0 / (scene.opacity_unit_distance * fine))  # per fine cell
    bleed = scene.shading.blur_sigma * np.sqrt(fine / LIGHT_DOWNSAMPLE)  # in fine cells, per fine slice
    occlusion = np.empty_like(values)
    carried = np.zeros(values.shape[1:])
    for k in range(values.shape[0] - 1, -1, -1):  # the light enters at the highest z
        occlusion[k] = carried
        carried = 1.0 - (1.0 - carried) * transmitted[k]
        if bleed > 0:
            carried = gaussian_filter(carried, bleed, mode="nearest", truncate=3.0)
    return occlusion


def cue_interior(image: np.ndarray) -> np.ndarray:
    """Pixels of an RGBA image (H x W x 4) more than three pixels inside its opaque part."""
    return binary_erosion(image[..., 3] > 0.99, iterations=3)


def band_density(image: np.ndarray, interior: np.ndarray) -> float:
    """Luminance extrema of prominence >= ``BAND_PROMINENCE`` per 100 pixels of the rows and
    columns of ``interior`` (runs without a gap only), for an RGBA image (H x W x 4)."""
    luminance = image[..., :3] @ REC709
    extrema, length = 0, 0
    for lines, inside in ((luminance, interior), (luminance.T, interior.T)):
        for line, row in zip(lines, inside):
            where = np.flatnonzero(row)
            if where.size < 10 or not row[where[0] : where[-1] + 1].all():
                continue
            run = line[where[0] : where[-1] + 1]
            extrema += find_peaks(run, prominence=BAND_PROMINENCE)[0].size
            extrema += find_peaks(-run, prominence=BAND_PROMINENCE)[0].size
            length += run.size
    return 100.0 * extrema / max(length, 1)


def mean_difference(image: np.ndarray, converged: np.ndarray, interior: np.ndarray) -> float:
    """Mean absolute luminance difference over ``interior``."""
    return float(np.abs((image[..., :3] - converged[..., :3]) @ REC709)[interior].mean())


def cue_renderings(scene: Scene, render=None) -> dict[str, np.ndarray]:
    """The cue rendered unbiased, biased and converged (left eye); ``render(inputs, camera, eye)``
    draws the first two (default: ``renderer.reference``)."""
    render = render or (lambda inputs, camera, eye: render_reference(inputs, camera, eye)[0])
    prepared = prepare_volume(scene)
    cue, transfer = cue_inputs(scene, prepared)
    converged = dataclasses.replace(cue, light_occlusion=converged_light(scene, prepared, transfer).astype(np.float32))
    return {
        "unbiased": render(dataclasses.replace(cue, light_offset=np.zeros(3)), scene.camera, "left"),
        "biased": render(cue, scene.camera, "left"),
        "converged": render_reference(converged, scene.camera, "left")[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args()
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "ellipsoid.npz"
        np.savez(path, data=tilted_ellipsoid(), spacing=np.ones(3))
        images = cue_renderings(ellipsoid_scene(path))
    interior = cue_interior(images["converged"])
    rows = {
        name: (band_density(image, interior), mean_difference(image, images["converged"], interior))
        for name, image in images.items()
    }
    for name, (density, difference) in rows.items():
        verdict = "pass" if density < BAND_LIMIT else "FAIL"
        print(
            f"{name}: {density:.2f} band extrema per 100 px ({verdict} below {BAND_LIMIT}), mean |difference| to "
            f"converged {difference:.4f}"
        )
    figure, axes = plt.subplots(1, 5, figsize=(15, 3.2))
    for axis, name in zip(axes, ("unbiased", "biased", "converged")):
        axis.imshow(np.clip(images[name][..., :3], 0, 1))
        axis.set_title(f"{name}\n{rows[name][0]:.2f} bands / 100 px")
    for axis, name in zip(axes[3:], ("unbiased", "biased")):
        residual = (images[name][..., :3] - images["converged"][..., :3]) @ REC709
        axis.imshow(residual, cmap="RdBu", vmin=-0.3, vmax=0.3)
        axis.set_title(f"{name} - converged (luminance)\nmean |difference| {rows[name][1]:.3f}")
    for axis in axes:
        axis.set_axis_off()
    figure.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out / "shading_bands.png", dpi=90)
    print(args.out / "shading_bands.png")
    engine = Path(__file__).resolve().parent.parent / "protocols" / "scenes" / "engine_A.toml"
    if volume_file_present(load_scene(engine)):
        crops = engine_cue_crops(engine)
        figure, axes = plt.subplots(1, 2, figsize=(8, 4.2))
        for axis, (name, crop) in zip(axes, crops.items()):
            axis.imshow(crop)
            axis.set_title(f"engine_A cue, {name}")
            axis.set_axis_off()
        figure.tight_layout()
        figure.savefig(args.out / "shading_bands_engine.png", dpi=90)
        print(args.out / "shading_bands_engine.png")


def engine_cue_crops(scene_file: Path) -> dict[str, np.ndarray]:
    """The cue of a shipped scene (left eye, GPU) over the Engine's front plate, unbiased and biased."""
    from renderer.raycast import GpuRayCaster

    scene = load_scene(scene_file)
    prepared = prepare_volume(scene)
    cue, _ = cue_inputs(scene, prepared)
    caster = GpuRayCaster()
    crops = {}
    for name, offset in (("unbiased", np.zeros(3)), ("biased", cue.light_offset)):
        image = caster.render(dataclasses.replace(cue, light_offset=offset), scene.camera, "left")[0]
        crops[name] = np.clip(image[250:550, 440:740, :3], 0, 1)
    return crops


if __name__ == "__main__":
    main()
