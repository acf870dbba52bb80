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
from renderer.scene import load_scene
from renderer.stimulus import build_stimulus, render_intermediates
from renderer.thaumatrope import time_averaged
from renderer.tune import Sampling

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
CONVERGED = Sampling(0.25, False, 4096, 0.999)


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
