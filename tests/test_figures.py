"""``thaumatrope figures`` and ``thaumatrope brightness`` end to end on a small phantom scene."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from data_schema import validate, validate_table
from renderer.scene import load_scene
from renderer.stimulus import build_stimulus
from renderer.thaumatrope import feature_mask
from thaumatrope.cli import main

WIDTH, HEIGHT = 48, 36
# One thin grey shell (the outer shell's crest, values above 0.85) with flat opacity, so that
# every pixel's colour is 0.8 times its opacity, and Eq. 2's beta lands well below clamping.
# No early termination: a pixel's opacity then never falls when the opacity scale grows.
SCENE = """\
[volume]
phantom = "shells"
resolution = 100
[window]
mode = "fixed"
low = 0.0
high = 1.0
[transfer_function]
points = [
    [0.0, 0.8, 0.8, 0.8, 0.0], [0.84, 0.8, 0.8, 0.8, 0.0], [0.86, 0.8, 0.8, 0.8, 0.05], [1.0, 0.8, 0.8, 0.8, 0.05],
]
[render]
width = 64
height = 48
early_termination = 1.0
[probes]
red = [0.42, 0.55, 0.5]
green = [0.45, 0.53, 0.52]
radius = 0.04
"""
PANELS = [
    "fig1a_content", "fig1b_cue", "fig1c_selected_feature", "fig1d_frame1", "fig1d_frame2",
    "fig3a_beta1", "fig3b_beta2", "fig3c_eta10", "fig3d_eta2",
    "fig4a_cue", "fig4b_gradient_magnitude", "fig4c_mask", "fig4d_selected_feature",
    "fig5a_key0.1", "fig5b_key0.6", "fig5c_key0.25",
    "fig6a_frame1", "fig6b_frame2",
]  # fmt: skip


@pytest.fixture(scope="module")
def scene_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "shell.toml"
    path.write_text(SCENE)
    return path


@pytest.fixture(scope="module")
def figures(scene_path, tmp_path_factory) -> Path:
    """The figures folder, rendered at 48x36 (the scene file says 64x48)."""
    out = tmp_path_factory.mktemp("figures")
    assert main(["figures", str(scene_path), "--out", str(out), "--width", str(WIDTH), "--height", str(HEIGHT)]) == 0
    return out


def panel(folder: Path, stem: str) -> np.ndarray:
    return np.asarray(Image.open(folder / f"{stem}.png")).astype(np.int16)


def test_every_panel_is_written_at_the_requested_size(figures):
    record = json.loads((figures / "figures.json").read_text())
    validate(record, "figures", "figures.json")  # data_schema/figures.schema.json
    assert sorted(record["files"]) == sorted(f"{stem}.png" for stem in PANELS)
    for stem in PANELS:
        width = 2 * WIDTH if stem.startswith("fig5") else WIDTH  # content beside selected feature
        assert panel(figures, stem).shape == (HEIGHT, width, 3), stem
    assert record["size_px"] == [WIDTH, HEIGHT]
    assert set(record["timings_s"]) >= {"render_s", "total_s"}


def test_fig3_opacity_grows_with_beta_and_falling_penetration(figures):
    beta = json.loads((figures / "figures.json").read_text())["beta"]
    assert beta["fig3a_beta1"] == 1.0 and beta["fig3b_beta2"] == 2.0
    assert 2.0 < beta["fig3c_eta10"] < beta["fig3d_eta2"] == beta["cue"]
    # Colour is 0.8 x opacity: no pixel may get darker as beta grows, and the mean must rise.
    order = ["fig3a_beta1", "fig3b_beta2", "fig3c_eta10", "fig3d_eta2"]
    for fainter, denser in itertools.pairwise(order):
        low, high = panel(figures, fainter), panel(figures, denser)
        assert (high >= low - 1).all(), (fainter, denser)
        assert high.mean() > low.mean(), (fainter, denser)
    np.testing.assert_array_equal(panel(figures, "fig3d_eta2"), panel(figures, "fig1b_cue"))


def test_fig4_gradient_and_mask(figures):
    gradient = panel(figures, "fig4b_gradient_magnitude")
    assert gradient.max() == 255  # normalised to its maximum
    mask = panel(figures, "fig4c_mask")
    assert (mask[..., 0] == mask[..., 1]).all() and (mask[..., 0] == mask[..., 2]).all()
    mask = mask[..., 0] / 255.0
    assert mask.min() == 0.0 and mask.max() == 1.0  # background is masked out, S_en = 10 saturates edges
    # The mask is Fig. 4(c) of the cue shown in Fig. 4(a): recomputed from the 8-bit cue it can
    # differ by S_en x the gradient of the rounding (10 x sqrt(2)/510) plus the mask's own rounding.
    recomputed = feature_mask(panel(figures, "fig4a_cue") / 255.0)
    assert np.abs(recomputed - mask).max() <= 10 * np.sqrt(2) / 510 + 0.5 / 255


def test_fig5_brightens_with_the_key(figures):
    means = [panel(figures, stem).mean() for stem in ("fig5a_key0.1", "fig5c_key0.25", "fig5b_key0.6")]
    assert means[0] < means[1] < means[2]


def test_fig6_frames_are_the_thaumatrope_stimulus(figures, scene_path, caster):
    scene = load_scene(scene_path)
    scene = dataclasses.replace(scene, camera=dataclasses.replace(scene.camera, width_px=WIDTH, height_px=HEIGHT))
    frames = build_stimulus(scene, "thaumatrope", caster).frames["left"]
    for stem, fig1_stem, frame in zip(("fig6a_frame1", "fig6b_frame2"), ("fig1d_frame1", "fig1d_frame2"), frames):
        expected = np.rint(np.clip(frame, 0, 1) * 255)
        assert np.abs(panel(figures, stem) - expected).max() <= 1, stem
        np.testing.assert_array_equal(panel(figures, stem), panel(figures, fig1_stem))


def test_brightness_table_has_a_row_per_scene_and_mode(scene_path, tmp_path, capsys):
    second = tmp_path / "second.toml"
    second.write_text(SCENE)
    missing = tmp_path / "missing.toml"
    missing.write_text(SCENE.replace('phantom = "shells"', f'path = "{tmp_path / "nowhere.npz"}"'))
    table, figure = tmp_path / "brightness.csv", tmp_path / "brightness.png"
    argv = [
        "brightness",
        str(scene_path),
        str(second),
        str(missing),
        "--csv",
        str(table),
        "--figure",
        str(figure),
        "--scene-figures",
        str(tmp_path / "per_scene"),
        "--width",
        str(WIDTH),
        "--height",
        str(HEIGHT),
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert f"skipped {missing}" in captured.err and "is missing" in captured.err
    markdown = [line for line in captured.out.splitlines() if line.startswith("|")]
    assert len(markdown) == (2 + 2) + (2 + 2 * 3)  # wide: a row per scene; long: a row per scene and mode
    rows = validate_table(table, "brightness")  # data_schema/brightness.schema.json
    assert [(row["scene"], row["mode"]) for row in rows] == [
        (s, m) for s in ("shell", "second") for m in ("paper", "linear", "perceptual")
    ]
    for row in rows:
        if row["mode"] == "paper":
            assert row["static_luminance"] > 1.0 and row["static_gain"] == 1.0  # the selected feature adds light
        if row["mode"] == "linear":
            assert abs(row["static_luminance"] - 1) <= 0.05 and abs(row["thaumatrope_luminance"] - 1) <= 0.05
        if row["mode"] == "perceptual":
            assert abs(row["static_lightness"] - 1) <= 0.02
        assert row["thaumatrope_modulation_share"] == pytest.approx(
            row["thaumatrope_modulation"] / row["thaumatrope_paper_modulation"], rel=1e-9
        )
        assert row["traditional_gain"] == 1.0 and row["static_strategy"] and row["thaumatrope_strategy"]
    assert Image.open(figure).size[0] > 500
    for scene in ("shell", "second"):  # one per scene
        assert Image.open(tmp_path / "per_scene" / f"{scene}_brightness.png").size[0] > 500


def test_bad_size_is_one_line_and_exit_2(scene_path, tmp_path, capsys):
    assert main(["figures", str(scene_path), "--out", str(tmp_path), "--width", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
