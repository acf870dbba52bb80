"""Bad input to the renderer's commands: one line naming the problem, exit code 2, nothing lost.

Each case here once gave a traceback, a native crash, or a silent wrong result (a review ran
every command with bad input).
"""

from __future__ import annotations

import json
from pathlib import Path

import moderngl
import numpy as np
import pytest

from data_schema import validate
from renderer.readers import load_volume
from thaumatrope.cli import main
from thaumatrope.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SHELLS = '[volume]\nphantom = "shells"\nresolution = 24\n[render]\nwidth = 24\nheight = 18\n'


def one_line_error(capsys, code: int) -> str:
    """The single error line of a command that exited ``code`` (must be 2)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("thaumatrope: error: "), err
    return err[0]


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ("[view]\nazimuth = nan\n", "view.azimuth"),
        ("[shading]\nenabled = true\nlight_direction = [nan, 0, 1]\n", "shading.light_direction.0"),
        ("[shading]\nblur_sigma = inf\n", "shading.blur_sigma"),
        ("[transfer_function]\nopacity_unit_distance = inf\n", "transfer_function.opacity_unit_distance"),
        ("[[cuts]]\npoint = [0.5, 0.5, 0.5]\nnormal = [nan, 0, 1]\n", "cuts.0.normal.0"),
        ("[probes]\nred = [0.5, 0.5, 0.5]\ngreen = [0.5, 0.5, 0.52]\nradius = nan\n", "probes.radius"),
        ("[stereo]\nviewing_distance_mm = inf\n", "stereo.viewing_distance_mm"),
    ],
)
def test_a_nan_or_infinity_anywhere_in_a_scene_is_refused_by_its_field(tmp_path, capsys, extra, field):
    scene = tmp_path / "scene.toml"
    scene.write_text(SHELLS + extra)
    line = one_line_error(capsys, main(["render", str(scene), "--out", str(tmp_path / "out")]))
    assert f"{field}: must be a finite number" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (SHELLS.replace("width = 24", "width = 16385"), "render.width: 16385 is greater than the maximum of 16384"),
        (SHELLS + "step = 0.001\n", "render.step: 0.001 is less than the minimum of 0.01"),
        (
            SHELLS.replace("resolution = 24", "resolution = 100000"),
            "volume.resolution: 100000 is greater than the maximum of 1024",
        ),
    ],
)
def test_sizes_no_machine_could_render_are_refused_at_load(tmp_path, capsys, text, message):
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    assert message in one_line_error(capsys, main(["render", str(scene), "--out", str(tmp_path / "out")]))


def test_a_render_target_the_gl_refuses_is_one_line(caster, monkeypatch):
    from renderer.render import march_inputs, prepare_volume
    from renderer.scene import scene_from_dict

    scene = scene_from_dict({"volume": {"phantom": "shells", "resolution": 16}, "render": {"width": 8, "height": 6}})
    inputs = march_inputs(scene, prepare_volume(scene))

    def refuse(*args, **kwargs):
        raise moderngl.Error("the framebuffer is not complete (INCOMPLETE_ATTACHMENT)")

    monkeypatch.setattr(caster.ctx, "framebuffer", refuse)
    with pytest.raises(InputError, match="image 8x6: this GL cannot make a render target that size"):
        caster.render(inputs, scene.camera, "left")


@pytest.mark.parametrize("flag", ["--out", "--cache"])
def test_stimulus_output_or_cache_that_is_a_file_is_refused_before_rendering(tmp_path, capsys, flag):
    scene = tmp_path / "scene.toml"
    scene.write_text(SHELLS)
    blocker = tmp_path / "afile"
    blocker.write_bytes(b"keep me")
    paths = {"--out": str(tmp_path / "out"), "--cache": str(tmp_path / "cache"), flag: str(blocker)}
    code = main(["stimulus", str(scene), "--condition", "static", *(x for kv in paths.items() for x in kv)])
    assert "must be a folder, and this is a file" in one_line_error(capsys, code)
    assert blocker.read_bytes() == b"keep me" and not (tmp_path / "cache").exists()


def stimulus(tmp_path: Path, condition: str, out: Path) -> int:
    scene = tmp_path / "scene.toml"
    text = SHELLS.replace("resolution = 24", "resolution = 64")  # 2% of 64 voxels: one step of Eq. 2
    text = text.replace("width = 24\nheight = 18", "width = 96\nheight = 72")  # pixels small enough to show the probes
    scene.write_text(text + "[probes]\nred = [0.68, 0.545, 0.873]\ngreen = [0.708, 0.573, 0.845]\n")
    return main(
        ["stimulus", str(scene), "--condition", condition, "--out", str(out), "--cache", str(tmp_path / "cache")]
    )


def test_a_folder_in_the_way_of_an_output_file_is_one_line_and_leaves_no_partial_file(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "preview.png").mkdir(parents=True)
    assert "preview.png: is a folder" in one_line_error(capsys, stimulus(tmp_path, "static", out))
    assert not [p for p in out.iterdir() if p.name.endswith(".partial")]


def test_a_stimulus_written_over_another_leaves_none_of_the_old_frames(tmp_path, capsys):
    out = tmp_path / "out"
    assert stimulus(tmp_path, "thaumatrope", out) == 0 and (out / "left_2.png").exists()
    assert stimulus(tmp_path, "static", out) == 0
    assert sorted(p.name for p in out.glob("*_*.png")) == ["left_1.png", "right_1.png"]
    assert json.loads((out / "stimulus.json").read_text())["condition"] == "static"


def test_a_damaged_cache_entry_is_built_again_not_shown(tmp_path, capsys):
    out = tmp_path / "out"
    assert stimulus(tmp_path, "static", out) == 0
    good = (out / "left_1.png").read_bytes()
    (entry,) = [p for p in (tmp_path / "cache").iterdir() if not p.name.startswith(".")]
    (entry / "left_1.png").write_bytes(np.random.default_rng(0).bytes(len(good)))
    capsys.readouterr()
    assert stimulus(tmp_path, "static", tmp_path / "again") == 0
    assert "from the cache" not in capsys.readouterr().err  # the damaged entry was not a hit
    assert (tmp_path / "again" / "left_1.png").read_bytes() == good
    assert stimulus(tmp_path, "static", tmp_path / "third") == 0
    assert "from the cache" in capsys.readouterr().err  # the rebuilt entry is


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--seed", "-1"], "--seed: must be a non-negative integer"),
        (["--min-visibility", "nan"], "--min-visibility: must be a number in (0, 1]"),
        (["--min-visibility", "2"], "--min-visibility: must be a number in (0, 1]"),
    ],
)
def test_place_probes_flags_are_checked(tmp_path, capsys, flags, message):
    scene = tmp_path / "scene.toml"
    scene.write_text(SHELLS)
    line = one_line_error(capsys, main(["place-probes", str(scene), "--red-nearer", *flags]))
    assert message in line


def test_figures_leave_out_a_panel_whose_penetration_eq2_cannot_serve(tmp_path, capsys):
    """Marschner-Lobb's 41 lattice: 2% of its width is under one step, so Fig. 3d has no beta."""
    out = tmp_path / "figures"
    out.mkdir()
    (out / "fig3d_eta2.png").write_bytes(b"an earlier run's panel")
    scene = ROOT / "protocols" / "scenes" / "marschner_lobb_A.toml"
    assert main(["figures", str(scene), "--out", str(out), "--width", "32", "--height", "24"]) == 0
    assert "fig3d_eta2 not written" in capsys.readouterr().err
    record = json.loads((out / "figures.json").read_text())
    validate(record, "figures", "figures.json")
    assert record["beta"]["fig3d_eta2"] is None and "fig3d_eta2.png" not in record["files"]
    assert (out / "fig3c_eta10.png").exists() and not (out / "fig3d_eta2.png").exists()


def test_a_slice_stack_with_a_gap_in_its_numbers_is_refused(tmp_path):
    stack = tmp_path / "stack"
    stack.mkdir()
    for number in (1, 2, 4):
        (stack / f"s.{number}").write_bytes(np.zeros((2, 3), np.uint8).tobytes())
    with pytest.raises(InputError, match="step by 1 up to s.2 and by 2 to s.4: a slice is missing"):
        load_volume(stack, format="slices", slice_shape=(2, 3), dtype="uint8")


def test_a_slice_stack_numbered_in_even_steps_loads(tmp_path):
    """0, 2, 4, ...: a regular numbering, not a gap."""
    for z, number in enumerate(range(0, 10, 2)):
        (tmp_path / f"slice_{number:03d}.raw").write_bytes(np.full((2, 3), z, np.uint8).tobytes())
    volume = load_volume(tmp_path, format="slices", slice_shape=(2, 3), dtype="uint8")
    assert volume.data[:, 0, 0].tolist() == [0, 1, 2, 3, 4]


def test_a_stimulus_of_a_bad_scene_creates_no_folder(tmp_path, capsys):
    code = main(
        [
            "stimulus",
            str(tmp_path / "missing.toml"),
            "--condition",
            "static",
            "--out",
            str(tmp_path / "a" / "b"),
            "--cache",
            str(tmp_path / "cache"),
        ]
    )
    assert "scene file not found" in one_line_error(capsys, code)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_copy_out_removes_only_earlier_frames_and_a_stray_file_keeps_the_entry_whole(tmp_path, capsys):
    out = tmp_path / "out"
    assert stimulus(tmp_path, "thaumatrope", out) == 0
    (out / "left_notes.png").write_bytes(b"mine")
    (out / "right_9.png").mkdir()
    (entry,) = [p for p in (tmp_path / "cache").iterdir() if not p.name.startswith(".")]
    (entry / ".DS_Store").write_bytes(b"stray")
    capsys.readouterr()
    assert stimulus(tmp_path, "static", out) == 0
    assert (out / "left_notes.png").read_bytes() == b"mine" and (out / "right_9.png").is_dir()
    assert not (out / "left_2.png").exists() and not (out / ".DS_Store").exists()
    assert stimulus(tmp_path, "thaumatrope", tmp_path / "again") == 0
    assert "from the cache" in capsys.readouterr().err  # the stray file does not spoil the entry


def test_eq2_failing_on_a_scene_names_the_scene_file(tmp_path, capsys):
    """A 24-voxel lattice has no reference step in 2% of its width: the error says which file to change."""
    scene = tmp_path / "small.toml"
    scene.write_text(SHELLS)
    code = main(
        [
            "stimulus",
            str(scene),
            "--condition",
            "thaumatrope",
            "--out",
            str(tmp_path / "out"),
            "--cache",
            str(tmp_path / "cache"),
        ]
    )
    assert f"{scene}: [thaumatrope]: penetration 0.02" in one_line_error(capsys, code)


@pytest.mark.parametrize("command", ["render", "stimulus"])
def test_an_empty_value_window_names_the_scene_file_and_table(tmp_path, capsys, command):
    scene = tmp_path / "window.toml"
    scene.write_text(SHELLS + '[window]\nmode = "fixed"\nlow = 0.5\nhigh = 0.5\n')
    argv = [command, str(scene), "--out", str(tmp_path / "out")]
    if command == "stimulus":
        argv += ["--condition", "traditional", "--cache", str(tmp_path / "cache")]
    line = one_line_error(capsys, main(argv))
    assert f"{scene}: [window]: shells: value window is empty (low 0.5 >= high 0.5)" in line
    assert not (tmp_path / "out").exists()


def test_nan_in_the_volume_is_the_volumes_fault_not_the_windows(tmp_path, capsys):
    data = np.zeros((6, 6, 6), dtype=np.float32)
    data[1, 2, 3] = np.nan
    np.save(tmp_path / "v.npy", data)
    scene = tmp_path / "nan.toml"
    scene.write_text(f'[volume]\npath = "{tmp_path / "v.npy"}"\n[render]\nwidth = 24\nheight = 18\n')
    line = one_line_error(capsys, main(["render", str(scene), "--out", str(tmp_path / "out")]))
    assert "data holds 1 NaN or infinite values" in line and "[window]" not in line
