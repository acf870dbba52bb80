"""``thaumatrope edit``: the starting scene from a scan, the scene model with undo, picking along a
ray (against closed forms), and the window under Xvfb driven by xdotool: drag a transfer-function
point, turn the view, click two probes, save; the saved scene renders and passes the probe rules."""

from __future__ import annotations

import importlib.util
import math
import subprocess
import sys

import numpy as np
import pytest
import tomlkit
from helpers import ROOT, THAUMATROPE, assert_one_line_error, build, run_cli

from renderer.editor.model import SceneEditor
from renderer.editor.pick import pick, ray_through
from renderer.editor.session import resized
from renderer.editor.starter import TRANSLUCENT_TRANSMITTANCE, otsu_thresholds, two_materials
from renderer.probe_rules import MARCH_VOXELS, probe_view, scene_probe_problems
from renderer.render import march_inputs, prepare_volume, render_stereo
from renderer.scene import load_scene


def editor_screens():
    """``scripts/editor_screens.py`` as a module (its driver and phantom)."""
    spec = importlib.util.spec_from_file_location("editor_screens", ROOT / "scripts" / "editor_screens.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def within_class_squares(values: np.ndarray, low: float, high: float) -> float:
    """Summed squared deviations of the three classes from their means."""
    classes = (values[values < low], values[(values >= low) & (values < high)], values[values >= high])
    return sum(c.var() * c.size for c in classes if c.size)


def brute_otsu(values: np.ndarray, bins: int = 256) -> float:
    """The least summed within-class squares over every pair of thresholds on every fourth bin edge."""
    candidates = np.linspace(0, 1, bins + 1)[1:-1:4]
    return min(
        within_class_squares(values, low, high) for i, low in enumerate(candidates) for high in candidates[i + 1 :]
    )


# -- the starting scene ------------------------------------------------------------------
def test_otsu_thresholds_separate_three_noisy_levels_as_a_brute_force_search_does():
    rng = np.random.default_rng(1)
    values = np.concatenate([rng.normal(0.05, 0.02, 4000), rng.normal(0.4, 0.03, 2000), rng.normal(0.85, 0.03, 800)])
    values = np.clip(values, 0, 1)
    low, high = otsu_thresholds(values)
    assert 0.1 < low < 0.35 and 0.5 < high < 0.8  # the middle of the gaps between the levels
    assert within_class_squares(values, low, high) <= brute_otsu(values) * (1 + 1e-9)


def test_two_materials_translucent_opacity_leaves_the_stated_light_after_a_quarter_of_the_volume():
    values = np.r_[np.zeros(500), np.full(300, 0.4), np.ones(200)]
    points = np.array(two_materials(values, largest_extent_voxels=200))
    translucent = points[2, 4]
    assert points[0, 4] == 0 and points[1, 4] == 0  # air stays transparent
    assert (1 - translucent) ** (200 / 4) == pytest.approx(TRANSLUCENT_TRANSMITTANCE, abs=2e-3)  # rounded to 1e-4
    assert points[-1, 4] > 10 * translucent
    assert np.all(np.diff(points[:, 0]) >= 0)


def test_edit_new_writes_a_scene_that_validates_and_whose_probes_pass(tmp_path):
    screens = editor_screens()
    scan = screens.write_tooth(tmp_path / "tooth.nii.gz", size=48)
    code, _, err = run_cli("edit", "--new", str(scan), "--out", str(tmp_path / "tooth.toml"), "--no-window")
    assert code == 0, err
    scene = load_scene(tmp_path / "tooth.toml")
    assert scene.probes is not None and scene.volume["path"] == str(scan)
    assert scene_probe_problems(scene, prepare_volume(scene)) == []
    assert "# from place-probes" in (tmp_path / "tooth.toml").read_text()
    code, _, err = run_cli("edit", "--new", str(scan), "--out", str(tmp_path / "tooth.toml"), "--no-window")
    assert_one_line_error(code, err)
    assert "exists" in err
    code, _, err = run_cli("edit", "--new", str(tmp_path / "missing.nii"), "--out", str(tmp_path / "m.toml"))
    assert_one_line_error(code, err)
    assert not (tmp_path / "m.toml").exists()


def test_edit_refuses_a_file_that_is_not_a_valid_scene_in_one_line(tmp_path):
    for name, text in (("broken.toml", "x = [\n"), ("invalid.toml", "[volume]\nphantom = 'teapot'\n")):
        (tmp_path / name).write_text(text)
        code, _, err = run_cli("edit", str(tmp_path / name))
        assert_one_line_error(code, err)
        assert name in err


# -- the model -----------------------------------------------------------------------------
SCENE_TEXT = """# a comment that must survive
name = "s"

[volume]
phantom = "shells"
resolution = 24

[transfer_function]
points = [[0.0, 0, 0, 0, 0], [0.5, 1, 0.5, 0, 0.1], [1.0, 1, 1, 1, 0.5]]  # three points
"""


def test_edits_keep_comments_and_a_drag_is_one_undo_step():
    editor = SceneEditor(SCENE_TEXT, None)
    for alpha in (0.2, 0.3, 0.4):
        assert editor.move_point(1, 0.55, alpha) is None
    editor.end_gesture()
    assert editor.move_point(2, 1.0, 0.9) is None
    assert editor.points()[1][4] == 0.4 and editor.points()[2][4] == 0.9
    assert editor.undo() and editor.points()[2][4] == 0.5 and editor.points()[1][4] == 0.4
    assert editor.undo() and editor.points()[1] == [0.5, 1, 0.5, 0, 0.1]
    assert not editor.undo()
    assert editor.redo() and editor.points()[1][4] == 0.4
    assert "# a comment that must survive" in editor.text() and editor.modified


def test_an_edit_that_would_make_the_scene_invalid_is_refused_and_changes_nothing():
    editor = SceneEditor(SCENE_TEXT, None)
    before = editor.text()
    assert "low" in editor.set_window(90, 10)
    assert editor.set_point_colour(1, (2.0, -1, 0.5)) is None  # clamped, not refused
    assert editor.points()[1][1:4] == [1.0, 0.0, 0.5]
    editor.undo()
    assert editor.text() == before
    assert editor.move_point(1, 2.0, 0.3) is None and editor.points()[1][0] == 1.0  # kept below its neighbour
    assert editor.remove_point(0) is None and editor.remove_point(0) is None
    assert editor.remove_point(0) is not None  # the last point stays


def test_traditional_gain_is_set_within_the_schema_bounds():
    editor = SceneEditor(SCENE_TEXT, None)
    assert editor.set_traditional_gain(0.9) is None and editor.scene().pipeline.traditional_gain == 0.9
    assert editor.set_traditional_gain(1.5) is not None and editor.scene().pipeline.traditional_gain == 0.9


def test_rotation_wraps_and_cuts_and_probes_are_added_and_removed():
    editor = SceneEditor(SCENE_TEXT, None)
    editor.rotate(190, 100)
    assert editor.scene().azimuth == -170 and editor.scene().elevation == 90
    assert editor.add_cut() is None and len(editor.scene().cuts) == 1
    assert editor.set_cut(0, (0.5, 0.4, 0.5), (0, 1, 0)) is None
    assert editor.scene().cuts[0].normal == (0.0, 1.0, 0.0)
    assert editor.remove_cut(0) is None and editor.scene().cuts == ()
    assert "cuts" not in tomlkit.parse(editor.text())
    assert editor.set_probe("red", (0.5, 0.5, 0.6)) is None
    assert editor.scene().probes.red == editor.scene().probes.green == (0.5, 0.5, 0.6)


# -- picking ---------------------------------------------------------------------------------
def test_pick_finds_the_depth_where_opacity_passes_the_threshold_in_a_uniform_block():
    """A block of one value and per-step opacity a: the threshold t is passed at the k-th sample,
    k = ceil(log(1 - t) / log(1 - a)), the first sample half a step inside the block."""
    scene, prepared, inputs = build(
        {
            "volume": {"phantom": "marschner_lobb", "resolution": 8},
            "window": {"mode": "fixed", "low": -10.0, "high": 10.0},
            "transfer_function": {"points": [[0.0, 1, 1, 1, 0.05], [1.0, 1, 1, 1, 0.05]]},
            "render": {"width": 64, "height": 48},
        }
    )
    view = probe_view(scene, prepared)
    spacing = MARCH_VOXELS * view.voxel_mm
    alpha = 1 - (1 - 0.05) ** (spacing / view.reference_step_mm)
    camera = scene.camera
    origin, direction = ray_through(camera, "cyclopean", camera.width_px / 2, camera.height_px / 2)
    front = (inputs.texture_to_world @ [0.5, 0.5, 1.0, 1.0])[2]  # the block's face towards the viewer
    assert direction == pytest.approx([0, 0, -1])
    for threshold in (0.05, 0.1, 0.3):  # 16 samples of opacity 0.0253 along the block: 0.34 in all
        k = math.ceil(math.log(1 - threshold) / math.log(1 - alpha))
        centre = pick(view, origin, direction, threshold)
        world = inputs.texture_to_world @ np.append(centre, 1.0)
        assert world[2] == pytest.approx(front - (k - 0.5) * spacing, abs=1e-6)
    assert pick(view, origin, direction, 0.4) is None  # the block is not that opaque
    assert pick(view, origin, -direction, 0.1) is None  # away from the volume


# -- the window ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def window(xvfb, tmp_path_factory):
    """The editor on a starting scene from a phantom scan (``edit --new``)."""
    screens = editor_screens()
    folder = tmp_path_factory.mktemp("editor")
    scene = screens.start_scene(folder)
    driver = screens.EditorDriver(scene, folder)
    yield driver, scene
    driver.close()


def assert_saved_scene_renders_and_passes(path, caster) -> None:
    """The scene file as saved: valid, every probe rule passes, and it renders with both probes in both eyes."""
    scene = load_scene(path)
    prepared = prepare_volume(scene)
    assert scene_probe_problems(scene, prepared) == []
    small = resized(scene, (256, 192))
    result = render_stereo(small, march_inputs(small, prepared), caster)
    for eye in ("left", "right"):
        assert result.images[eye][..., 3].max() > 0.5  # the object
        assert {1, 2} <= set(np.unique(result.probe_masks[eye][..., 0]).astype(int))  # red and green shown


def test_dragging_a_transfer_function_point_lowers_its_opacity(window, caster):
    driver, scene = window
    layout = driver.settled()
    before = load_scene(scene).transfer.points
    pixels = np.array(layout["points"])
    per_unit = (pixels[0, 1] - pixels[-1, 1]) / (before[-1, 4] - before[0, 4])  # pixels per unit opacity
    driver.drag(driver.screen(pixels[4]), driver.screen(pixels[4]) + [0, 40])
    layout = driver.settled()
    assert layout["modified"]
    moved = np.array(layout["points"])[4]
    assert moved[1] == pytest.approx(pixels[4][1] + 40, abs=3)
    driver.key("ctrl+s", lambda layout: layout["status"].startswith("saved"))
    after = load_scene(scene).transfer.points
    assert after[4, 4] == pytest.approx(before[4, 4] - 40 / per_unit, abs=3 / per_unit)
    assert after[4, 0] == pytest.approx(before[4, 0], abs=0.01)
    assert_saved_scene_renders_and_passes(scene, caster)


def test_dragging_the_render_turns_the_view(window, caster):
    driver, scene = window
    driver.settled()
    driver.click(driver.centre("tool turn"))
    driver.drag(driver.centre("render"), driver.centre("render") + [50, -25])
    layout = driver.settled()
    assert layout["azimuth"] == pytest.approx(50 * 0.4, abs=1.5)
    assert layout["elevation"] == pytest.approx(25 * 0.4, abs=1.5)
    assert driver.key("ctrl+z", lambda layout: layout["azimuth"] == 0.0)["elevation"] == 0.0
    driver.key("ctrl+y", lambda layout: layout["azimuth"] != 0.0)
    driver.key("ctrl+s", lambda layout: layout["status"].startswith("saved") and not layout["modified"])
    assert load_scene(scene).azimuth == pytest.approx(layout["azimuth"])
    assert_saved_scene_renders_and_passes(scene, caster)


def test_clicked_probes_lie_on_the_clicked_rays_and_the_saved_scene_passes_and_renders(window, caster, tmp_path):
    driver, scene = window
    driver.settled()
    render = np.array(driver.layout()["rects"]["render"])
    targets = {"red": render[:2] + [256, 192], "green": render[:2] + [266, 192]}
    driver.place_probes(targets["red"], targets["green"])
    layout = driver.settled()
    assert layout["probe_verdict"] == [], layout["probe_verdict"]
    driver.key("ctrl+s", lambda layout: layout["status"].startswith("saved"))
    saved = load_scene(scene)
    prepared = prepare_volume(saved)
    inputs = march_inputs(saved, prepared)
    for index, colour in enumerate(("red", "green")):  # each probe projects to the pixel clicked, in the left eye
        centre = inputs.probes[index, :3]
        column, row = saved.camera.project(centre, "left")
        clicked = (targets[colour] - render[:2]) / [512, 384] * [saved.camera.width_px, saved.camera.height_px]
        assert np.hypot(column - clicked[0], row - clicked[1]) < 2.5
    assert_saved_scene_renders_and_passes(scene, caster)
    result = subprocess.run(
        [THAUMATROPE, "stimulus", str(scene), "--condition", "thaumatrope", "--out", str(tmp_path), "--no-cache"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "# from place-probes" in scene.read_text()  # the file's own comments are kept
