"""The ring metric (renderer/rings.py) on synthetic images with known rings and none, and on
the shaded phantoms' stimuli: static and thaumatrope show no more rings than the traditional."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from renderer.camera import EYES
from renderer.render import prepare_volume
from renderer.rings import RING_MARGIN, ring_density, ring_excess
from renderer.scene import load_scene, scene_from_dict
from renderer.stimulus import build_stimulus, render_intermediates
from renderer.thaumatrope import time_averaged
from renderer.tune import Sampling, reference_sampling, sampling_warning

SCENES = Path(__file__).resolve().parent.parent / "protocols" / "scenes"
H, W = 120, 160


def smooth_surface() -> np.ndarray:
    """A shaded-looking smooth image: a slow gradient and one broad bump, grey."""
    y, x = np.mgrid[0:H, 0:W] / np.array([H, W])[:, None, None]
    value = 0.3 + 0.3 * x + 0.2 * np.exp(-((x - 0.6) ** 2 + (y - 0.4) ** 2) / 0.08)
    return np.repeat(value[..., None], 3, axis=-1)


@pytest.mark.parametrize("period", [6, 10, 16])
def test_stripes_of_known_period_give_their_count(period):
    """Vertical stripes of amplitude 2% (5 codes): 200 / period extrema per 100 pixels along
    every row, none along the columns; the density pools both, so half that."""
    columns = np.arange(W)
    stripes = 0.02 * np.sin(2 * np.pi * columns / period)
    image = np.clip(smooth_surface() * 0 + 0.5 + stripes[None, :, None], 0, 1)
    region = np.ones((H, W), bool)
    rows_only = 200.0 / period  # per 100 pixels of a row
    assert ring_density(image, region) == pytest.approx(rows_only / 2, rel=0.15)


def test_concentric_rings_count_and_smooth_shading_does_not():
    y, x = np.mgrid[0:H, 0:W]
    radius = np.hypot(x - W / 2, y - H / 2)
    region = radius < 55
    base = smooth_surface()
    smooth = ring_density(base, region)
    assert smooth < 1.0  # one bump: at most its one maximum per line of about 100 pixels
    ringed = np.clip(base + 0.015 * np.sin(2 * np.pi * radius / 8)[..., None], 0, 1)
    assert ring_density(ringed, region) > 10  # period 8: 25 per 100 pixels straight across, fewer obliquely
    faint = np.clip(base + 0.003 * np.sin(2 * np.pi * radius / 8)[..., None], 0, 1)
    assert ring_density(faint, region) == pytest.approx(smooth, abs=0.2)  # below the prominence: not counted
    assert ring_density(ringed, np.zeros((H, W), bool)) == 0.0


def frames_of(scene, caster) -> tuple[dict, dict]:
    """Per condition and eye the displayed image (the thaumatrope's fused), and each eye's object."""
    prepared = prepare_volume(scene)
    parts = render_intermediates(scene, caster, prepared)
    built = {c: build_stimulus(scene, c, caster, prepared).frames for c in ("traditional", "static", "thaumatrope")}
    images = {
        "traditional": {eye: built["traditional"][eye][0] for eye in EYES},
        "static": {eye: built["static"][eye][0] for eye in EYES},
        "thaumatrope": {eye: time_averaged(built["thaumatrope"][eye]) for eye in EYES},
    }
    regions = {eye: parts.object_foreground[eye] & (parts.probe_ids[eye] == 0) for eye in EYES}
    return images, regions


SIZE = (192, 144)
#: Converged for ring counts: tune's reference sampling (pre-integrated, 1/8 voxel, 512 entries), on the caster.
#: Post-classified, the dense cue still shows wood grain at 1/4 voxel and speckle at 1/16 on Shepp-Logan.
CONVERGED = reference_sampling()


@pytest.fixture(scope="module")
def shaded(caster):
    """Per shaded phantom (at SIZE): the scene, and its converged images."""
    out = {}
    for name in ("shells_B", "shepp_logan_B"):
        scene = load_scene(SCENES / f"{name}.toml")
        camera = dataclasses.replace(scene.camera, width_px=SIZE[0], height_px=SIZE[1])
        scene = dataclasses.replace(scene, camera=camera)
        out[name] = scene, frames_of(CONVERGED.applied(scene), caster)[0]
    return out


def excess_of(images: dict, converged: dict, regions: dict) -> dict[str, float]:
    """Per condition, the ring excess pooled over both eyes (their mean)."""
    return {
        condition: float(np.mean([ring_excess(images[condition][eye], converged[condition][eye], regions[eye])
                                  for eye in EYES]))
        for condition in images
    }


@pytest.mark.parametrize("name", ["shells_B", "shepp_logan_B"])
def test_shaded_phantoms_static_and_thaumatrope_show_no_more_rings_than_the_traditional(name, shaded, caster):
    """At each shaded phantom's shipped sampling: the ripples sampling adds to the static and
    fused thaumatrope images (against the same condition at a converged sampling) at most the
    traditional's plus RING_MARGIN, both eyes pooled."""
    scene, converged = shaded[name]
    assert scene.shading.enabled
    images, regions = frames_of(scene, caster)
    excess = excess_of(images, converged, regions)
    assert excess["static"] <= excess["traditional"] + RING_MARGIN, excess
    assert excess["thaumatrope"] <= excess["traditional"] + RING_MARGIN, excess


def test_coarse_post_classified_cue_shows_as_rings(shaded, caster):
    """The metric sees what sampling does on a rendering: Shells B at post-classified step 4
    draws wood grain in every condition, a ring excess many times the margin."""
    scene, converged = shaded["shells_B"]
    images, regions = frames_of(Sampling(4.0, False, 4096, 0.99).applied(scene), caster)
    excess = excess_of(images, converged, regions)
    assert min(excess.values()) > 5 * RING_MARGIN, excess


def anisotropic_head(folder: Path) -> Path:
    """A head-sized phantom sampled at 4 x 4 x 5 mm with tilted axes (a NIfTI, 12 degrees about
    x): a skull-like shell and a brain-like core with smooth folds, defined in mm, so that only
    the sampling of the field is anisotropic."""
    import nibabel as nib

    shape = (48, 48, 38)  # x, y, z voxels: 192 x 192 x 190 mm
    spacing = np.array([4.0, 4.0, 5.0])
    axes = [(np.arange(n) - (n - 1) / 2) * s for n, s in zip(shape, spacing)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt((x / 80) ** 2 + (y / 90) ** 2 + (z / 75) ** 2)
    folds = 0.5 + 0.5 * np.sin(x / 9.0) * np.sin(y / 11.0) * np.cos(z / 10.0)
    data = 0.9 * np.exp(-((r - 0.95) ** 2) / (2 * 0.05**2)) + 0.55 * folds * (r < 0.8)
    c, s = np.cos(np.radians(12.0)), np.sin(np.radians(12.0))
    affine = np.eye(4)
    affine[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.diag(spacing)
    path = folder / "head_445.nii.gz"
    nib.save(nib.Nifti1Image(data.astype(np.float32), affine), str(path))
    return path


def test_anisotropic_voxels_do_not_streak_at_the_default_step_or_warn(tmp_path, caster):
    """4 x 4 x 5 mm voxels with tilted axes, shaded. Pre-integrated at its default step (one
    voxel of the smallest spacing): every condition's ring excess over a 1/16-voxel rendering
    within RING_MARGIN. Post-classified at its default (half a voxel) the static stimulus
    streaks (the dense cue's wood grain, which the mask amplifies): ``stimulus`` warns."""
    document = {
        "volume": {"path": str(anisotropic_head(tmp_path))},
        "window": {"mode": "fixed", "low": 0.0, "high": 1.0},
        "transfer_function": {
            "points": [[0.0, 0, 0, 0, 0], [0.3, 0.6, 0.4, 0.4, 0.0], [0.5, 0.8, 0.7, 0.6, 0.02], [1.0, 1, 1, 0.9, 0.3]],
            "preintegrated": True,
        },
        "shading": {"enabled": True},
        "render": {"width": SIZE[0], "height": SIZE[1]},
        "view": {"azimuth": 25, "elevation": 15},
        "thaumatrope": {"penetration": 0.1},  # 2% of 192 mm is under one 4 mm reference step: Eq. 2 refuses it
    }
    scene = scene_from_dict(document, source=tmp_path / "head.toml")
    assert np.allclose(prepare_volume(scene).volume.spacing, (4.0, 4.0, 5.0)) and scene.step == 1.0
    images, regions = frames_of(scene, caster)
    converged, _ = frames_of(CONVERGED.applied(scene), caster)
    excess = excess_of(images, converged, regions)
    assert max(excess.values()) <= RING_MARGIN, excess
    document["transfer_function"]["preintegrated"] = False
    post = scene_from_dict(document, source=tmp_path / "head.toml")
    assert post.step == 0.5
    streaked = excess_of(frames_of(post, caster)[0], converged, regions)
    assert streaked["static"] > streaked["traditional"] + RING_MARGIN, streaked
    note = sampling_warning(post, lambda: caster)
    assert note is not None and "untuned sampling step 0.5 post-classified" in note and "static" in note
