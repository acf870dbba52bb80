"""Scene files: validation messages, the shipped examples, and the real scans' proportions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import SHARED_VOLUMES, build

from renderer.probe_rules import MAX_SEPARATION, scene_probe_problems
from renderer.render import hidden_probe_warnings, march_inputs, prepare_volume
from renderer.scene import load_scene, volumes_root
from thaumatrope.errors import InputError

ALL_SCENES = sorted((Path(__file__).resolve().parents[1] / "protocols" / "scenes").glob("*.toml"))
#: The paper's Frog and Chest are not on this machine: the experimenter supplies their files.
SUPPLIED_BY_EXPERIMENTER = ("frog", "chest")
SCENES = [p for p in ALL_SCENES if not p.stem.startswith(SUPPLIED_BY_EXPERIMENTER)]


@pytest.mark.parametrize("path", [p for p in ALL_SCENES if p not in SCENES], ids=lambda p: p.stem)
def test_scenes_of_missing_datasets_say_which_file_to_supply(path):
    scene = load_scene(path)
    with pytest.raises(InputError) as caught:
        prepare_volume(scene)
    assert scene.volume["path"] in str(caught.value) and "\n" not in str(caught.value)
    assert "THAUMATROPE_VOLUMES" in str(caught.value)  # and how to supply it


def test_shared_volumes_are_present():
    assert SHARED_VOLUMES.is_dir(), (
        f"the real scans are expected in {SHARED_VOLUMES} (../shared/volumes, or set THAUMATROPE_VOLUMES)"
    )


@pytest.mark.parametrize(
    "text, message",
    [
        ("[volume]\nphantom = 'shells'\n[render]\nwidth = 0\n", "render.width: 0 is less than the minimum of 1"),
        (
            "[volume]\nphantom = 'shells'\n[view]\nzoom = 2\n",
            "view: Additional properties are not allowed ('zoom' was unexpected)",
        ),
        ("[volume]\n", "volume:"),
        (
            "[volume]\nphantom = 'shells'\n[[cuts]]\npoint = [0.5, 0.5, 0.5]\nnormal = [0, 0, 0]\n",
            "cuts.0.normal: must not be zero",
        ),
        (
            "[volume]\nphantom = 'shells'\n[transfer_function]\npoints = [[0.5, 0, 0, 0, 0], [0.1, 0, 0, 0, 0]]\n",
            "transfer_function.points: values must be ascending",
        ),
        ("[volume\n", "not valid TOML"),
    ],
)
def test_bad_scene_names_file_and_field(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError) as caught:
        load_scene(path)
    assert str(path) in str(caught.value) and message in str(caught.value)
    assert "\n" not in str(caught.value)


def test_missing_scene_file(tmp_path):
    with pytest.raises(InputError, match="scene file not found"):
        load_scene(tmp_path / "nope.toml")


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_shipped_scene_places_probes_as_the_paper_did(caster, path):
    """Inside the volume, under 5% of the width apart, both visible in both eyes."""
    scene = load_scene(path)
    assert scene.dataset and scene.setting in ("A", "B")
    small = scene.__class__(
        **{
            **scene.__dict__,
            "camera": scene.camera.__class__(**{**scene.camera.__dict__, "width_px": 256, "height_px": 192}),
        }
    )
    prepared = prepare_volume(small)
    inputs = march_inputs(small, prepared)
    red, green = np.array(scene.probes.red), np.array(scene.probes.green)
    assert np.all((red > 0) & (red < 1) & (green > 0) & (green < 1))
    extent = prepared.volume.extent_mm
    separation = np.linalg.norm((red - green) * extent) / extent.max()
    assert separation < MAX_SEPARATION
    masks = {eye: caster.render(inputs, small.camera, eye)[1] for eye in ("left", "right")}
    assert hidden_probe_warnings(masks) == []
    assert scene_probe_problems(scene, prepared) == []  # at the scene's own display size


def test_experiment_scenes_shade_and_cut_as_the_paper():
    """Sec. 4: the system shades with gradient-free lighting; Sec. 4.1 names the cut scenes."""
    import tomllib

    protocol = Path(__file__).resolve().parents[1] / "protocols" / "experiment1.toml"
    paths = [protocol.parent / name for name in tomllib.loads(protocol.read_text())["scenes"]]
    scenes = {f"{s.dataset}_{s.setting}": s for s in map(load_scene, paths)}
    assert len(scenes) == 12
    assert [name for name, s in scenes.items() if not s.shading.enabled] == []
    assert sorted(name for name, s in scenes.items() if len(s.cuts)) == [
        "Brain_A",
        "Brain_B",
        "Chest_A",
        "Frog_B",
        "Head_A",
    ]


def test_red_probe_is_nearer_about_half_the_time():
    from renderer.camera import probe_depth_truth

    nearer = []
    for path in SCENES:
        scene = load_scene(path)
        inputs = march_inputs(scene, prepare_volume(scene))
        nearer.append(probe_depth_truth(scene.camera, inputs.probes[0, :3], inputs.probes[1, :3])["nearer"])
    assert "tie" not in nearer
    assert abs(nearer.count("red") - len(nearer) / 2) <= 1


SCANS = {
    "engine": ({"path": "{volumes}/engine_256x256x128_uint8.raw.gz"}, (256, 256, 128)),
    "bonsai": ({"path": "{volumes}/bonsai.nrrd"}, (256, 256, 256)),
    "head": (
        {
            "path": "{volumes}/CThead",
            "format": "slices",
            "slice_shape": [256, 256],
            "dtype": "uint16",
            "byte_order": "big",
            "spacing": [1.0, 1.0, 2.0],
        },
        (256, 256, 226),
    ),
    "brain": ({"path": "{volumes}/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"}, (197, 233, 189)),
}


@pytest.mark.parametrize("name", sorted(SCANS))
def test_real_scans_render_with_correct_proportions(caster, name):
    """Classify every value as visible: the silhouette is the box; its sides keep the mm ratios."""
    volume, extent = SCANS[name]
    ratios = {}
    for view, axes in (({"azimuth": 0}, (0, 1)), ({"azimuth": 90}, (2, 1))):
        document = {
            "volume": volume,
            "window": {"mode": "percentile", "low": 0, "high": 100},
            "transfer_function": {"points": [[0, 1, 1, 1, 0.2], [1, 1, 1, 1, 0.2]]},
            "render": {"width": 301, "height": 301},
            "stereo": {"interocular_mm": 0, "viewing_distance_mm": 100000},  # nearly orthographic
            "view": {**view, "volume_width_mm": 250},
        }
        scene, _, inputs = build(document)
        alpha = caster.render(inputs, scene.camera, "left")[0][..., 3]
        rows, cols = np.nonzero(alpha > 0.5)
        width, height = cols.max() - cols.min() + 1, rows.max() - rows.min() + 1
        ratios[view["azimuth"]] = (width / height, extent[axes[0]] / extent[axes[1]])
        pixels_per_mm = 301 / scene.camera.screen_width_mm * 250 / max(extent)
        assert abs(max(width, height) - max(extent[axes[0]], extent[axes[1]]) * pixels_per_mm) <= 2
    for measured, expected in ratios.values():
        assert measured == pytest.approx(expected, abs=0.02)


def test_volumes_default_to_the_scans_beside_the_working_folder_not_the_package(tmp_path, monkeypatch):
    """``{volumes}`` without ``THAUMATROPE_VOLUMES``: ``../shared/volumes`` from where the command runs."""
    monkeypatch.delenv("THAUMATROPE_VOLUMES", raising=False)
    (tmp_path / "project").mkdir()
    monkeypatch.chdir(tmp_path / "project")
    assert volumes_root() == tmp_path / "shared" / "volumes"
    monkeypatch.setenv("THAUMATROPE_VOLUMES", str(tmp_path / "elsewhere"))
    assert volumes_root() == tmp_path / "elsewhere"
