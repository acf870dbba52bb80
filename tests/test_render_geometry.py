"""render.json says which direction matrix and spacing the renderer applied to the volume file."""

from __future__ import annotations

import json
from pathlib import Path

import nrrd
import numpy as np
from helpers import save_volume

from data_schema import validate
from thaumatrope.cli import main


def rendered_geometry(tmp_path: Path, volume: str) -> dict:
    scene = tmp_path / "scene.toml"
    scene.write_text(
        f'[volume]\n{volume}\n[window]\nmode = "fixed"\nlow = 0.0\nhigh = 1.0\n[render]\nwidth = 24\nheight = 18\n'
    )
    out = tmp_path / "out"
    assert main(["render", str(scene), "--out", str(out)]) == 0
    record = json.loads((out / "render.json").read_text())
    validate(record, "render", "render.json")
    return record["volume"]


def test_a_flipped_tilted_nrrd_reports_its_direction_spacing_and_mirroring(tmp_path):
    angle = np.radians(30)
    steps = np.array(
        [  # row i: the step along file axis i (x flipped, y and z turned about x)
            [-0.5, 0.0, 0.0],
            [0.0, 2.0 * np.cos(angle), 2.0 * np.sin(angle)],
            [0.0, -1.5 * np.sin(angle), 1.5 * np.cos(angle)],
        ]
    )
    data = np.random.default_rng(0).random((6, 7, 8)).astype(np.float32)  # (z, y, x)
    path = tmp_path / "tilted.nrrd"
    nrrd.write(
        str(path),
        data,
        {"space": "left-posterior-superior", "space directions": steps, "space origin": [10.0, -4.0, 2.5]},
        index_order="C",
    )
    geometry = rendered_geometry(tmp_path, f'path = "{path}"')
    lengths = np.sqrt((steps**2).sum(axis=1))
    np.testing.assert_allclose(geometry["spacing_mm"], lengths, rtol=1e-12)
    # columns: axis directions
    np.testing.assert_allclose(geometry["direction"], (steps / lengths[:, None]).T, atol=1e-12)
    assert geometry["mirrored"] is True and geometry["spacing_from"] == "file"
    np.testing.assert_allclose(geometry["origin_mm"], [10.0, -4.0, 2.5])
    assert geometry["shape_xyz"] == [8, 7, 6]


def test_an_npz_is_axis_aligned_with_its_spacing_unless_the_scene_overrides_it(tmp_path):
    path = save_volume(
        tmp_path / "v.npz",
        np.zeros((4, 5, 6), np.float32) + np.linspace(0, 1, 6, dtype=np.float32),
        spacing=(0.5, 1.0, 2.0),
    )
    geometry = rendered_geometry(tmp_path, f'path = "{path}"')
    assert geometry["shape_xyz"] == [6, 5, 4]  # the array is (z, y, x)
    assert geometry["spacing_mm"] == [0.5, 1.0, 2.0] and geometry["spacing_from"] == "file"
    assert geometry["direction"] == np.eye(3).tolist() and geometry["mirrored"] is False
    overridden = rendered_geometry(tmp_path, f'path = "{path}"\nspacing = [3.0, 3.0, 1.0]')
    assert overridden["spacing_mm"] == [3.0, 3.0, 1.0] and overridden["spacing_from"] == "scene"
