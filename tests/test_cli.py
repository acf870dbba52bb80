"""The command line: what it writes, and one clear line with exit code 2 for bad input."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from data_schema import validate
from thaumatrope.cli import main

ROOT = Path(__file__).resolve().parents[1]


def scene_file(tmp_path: Path, volume: str, extra: str = "") -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(f"[volume]\n{volume}\n[render]\nwidth = 40\nheight = 30\n{extra}")
    return path


def test_render_writes_pngs_json_and_floats(tmp_path):
    scene = scene_file(
        tmp_path,
        'phantom = "shells"\nresolution = 32',
        "[probes]\nred = [0.393, 0.372, 0.873]\ngreen = [0.365, 0.344, 0.845]\n",
    )
    out = tmp_path / "out"
    assert main(["render", str(scene), "--out", str(out), "--float"]) == 0
    left = np.asarray(Image.open(out / "left.png"))
    assert left.shape == (30, 40, 3) and left.max() > 0
    floats = np.load(out / "left.npy")
    assert floats.shape == (30, 40, 4) and floats.dtype == np.float32
    # The PNG is the float image over black, rounded to 8 bits.
    np.testing.assert_array_equal(left, np.rint(np.clip(floats[..., :3], 0, 1) * 255).astype(np.uint8))
    record = json.loads((out / "render.json").read_text())
    assert record["probe_truth"]["nearer"] == "red"
    assert set(record["timings_s"]) >= {"left_s", "right_s", "load_and_window"}
    assert record["settings"]["render"]["step"] == 0.5
    validate(record, "render", "render.json")  # raises on any mismatch with data_schema/


def write_raw(path: Path, nbytes: int) -> Path:
    path.write_bytes(bytes(nbytes))
    return path


BAD_INPUTS = {
    "truncated raw": lambda d: f'path = "{write_raw(d / "v_8x8x8_uint8.raw", 500)}"',
    "dims larger than the data": lambda d: f'path = "{write_raw(d / "v_8x8x9_uint8.raw", 512)}"',
    "unknown type": lambda d: f'path = "{write_raw(d / "v_8x8x8_complex7.raw", 512)}"',
    "missing file": lambda d: f'path = "{d / "nope_8x8x8_uint8.raw"}"',
    "NaN in data": lambda d: f'path = "{_npy(d / "nan.npy", np.full((4, 4, 4), np.nan, np.float32))}"',
    "empty volume": lambda d: f'path = "{_npy(d / "empty.npy", np.zeros((0, 4, 4), np.float32))}"',
    "constant volume": lambda d: f'path = "{_npy(d / "flat.npy", np.ones((4, 4, 4), np.float32))}"',
}


def _npy(path: Path, array: np.ndarray) -> Path:
    np.save(path, array)
    return path


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_volume_is_one_line_and_exit_2(tmp_path, capsys, case):
    scene = scene_file(tmp_path, BAD_INPUTS[case](tmp_path))
    out = tmp_path / "out"
    out.mkdir()
    (out / "left.png").write_bytes(b"earlier result")
    assert main(["render", str(scene), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    message = [line for line in err if line.startswith("thaumatrope: error:")]
    assert len(message) == 1 and "Traceback" not in "\n".join(err)
    assert (out / "left.png").read_bytes() == b"earlier result"  # nothing already written is lost


def test_zero_size_image_is_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "scene.toml"
    path.write_text('[volume]\nphantom = "shells"\n[render]\nwidth = 0\n')
    assert main(["render", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "render.width" in capsys.readouterr().err


def test_console_script_runs_without_traceback(tmp_path):
    """The installed command, in its own process: bad flag and bad file, exit 2, no traceback."""
    exe = Path(sys.executable).with_name("thaumatrope")
    bad_flag = subprocess.run([str(exe), "render", "--bogus"], capture_output=True, text=True)
    assert bad_flag.returncode == 2 and "Traceback" not in bad_flag.stderr
    gz = tmp_path / "cut_4x4x4_uint8.raw.gz"
    gz.write_bytes(gzip.compress(bytes(10)))
    scene = scene_file(tmp_path, f'path = "{gz}"')
    bad_file = subprocess.run(
        [str(exe), "render", str(scene), "--out", str(tmp_path / "o")], capture_output=True, text=True
    )
    assert bad_file.returncode == 2 and "Traceback" not in bad_file.stderr
    assert str(gz) in bad_file.stderr
    assert subprocess.run([str(exe), "render", "--help"], capture_output=True).returncode == 0


def test_missing_gl_stack_fails_with_install_hint():
    """Without EGL the caster refuses with the apt-get line (a test run then fails, not skips)."""
    code = (
        "import moderngl\n"
        "def refuse(**kw):\n"
        "    raise Exception('libEGL.so.1: cannot open shared object file')\n"
        "moderngl.create_standalone_context = refuse\n"
        "from thaumatrope.gl import standalone_context, GLUnavailable\n"
        "try:\n"
        "    standalone_context()\n"
        "except GLUnavailable as e:\n"
        "    print(e)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env={**os.environ})
    assert "apt-get install -y --no-install-recommends libegl1 libgl1" in result.stdout
