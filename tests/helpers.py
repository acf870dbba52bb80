"""Plain helpers the test modules share (the shared pytest fixtures are in ``conftest.py``).

Paths (``ROOT``, ``PROTOCOLS``, the ``thaumatrope`` executable, the volumes folder), scenes and volumes
built in a test's folder, small protocols written as TOML, the CLI run in this process, a study
database read back as its schema describes it, the one-line error check, private X servers and the
window read back from one, keys typed into it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import math
import os
import re
import shutil
import sqlite3
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from data_schema import schema, typed_cell
from renderer.render import march_inputs, prepare_volume
from renderer.scene import scene_from_dict, volumes_root
from study.session.trial import TrialResponse, TrialStimulus
from thaumatrope.cli import main

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = ROOT / "protocols"
THAUMATROPE = str(Path(sys.executable).with_name("thaumatrope"))
SHARED_VOLUMES = volumes_root()  # where the scenes' {volumes} points: THAUMATROPE_VOLUMES honoured


#: A person's session of the window tests: mono in a 320x240 window paced by software (no vsync on Xvfb), no
#: display check, pilot-size stimuli (whose brightness cannot match at that size: overridden).
PILOT_WINDOW = ("--display", "mono", "--override-refresh", "--skip-display-check", "--override-brightness",
                "--stimulus-size", "96x72", "--window-size", "320x240")  # fmt: skip


def pilot_session(protocol: Path, participant: str, data: Path) -> list[str]:
    """``thaumatrope run PROTOCOL --participant ID --data DB`` in the :data:`PILOT_WINDOW`."""
    return [THAUMATROPE, "run", str(protocol), "--participant", participant, "--data", str(data), *PILOT_WINDOW]


def build(document: dict, source: Path | None = None):
    """Scene, prepared volume and march inputs from a scene dict."""
    scene = scene_from_dict(document, source=source)
    prepared = prepare_volume(scene)
    return scene, prepared, march_inputs(scene, prepared)


def save_volume(path: Path, data: np.ndarray, spacing=(1.0, 1.0, 1.0)) -> Path:
    """An .npz volume file the loaders read (data as (nz, ny, nx))."""
    np.savez(path, data=data, spacing=np.asarray(spacing, dtype=np.float64))
    return path


def write_scene(folder: Path, name: str, dataset: str, setting: str, volume: str, red_nearer: bool) -> str:
    """A scene file with an axis-aligned view (larger z is nearer); returns its path relative to ``folder``."""
    near, far = [0.815, 0.292, 0.542], [0.815, 0.326, 0.508]  # pass the probe rules on these phantoms (place-probes)
    red, green = (near, far) if red_nearer else (far, near)
    (folder / "scenes").mkdir(parents=True, exist_ok=True)
    (folder / "scenes" / f"{name}.toml").write_text(
        f'dataset = "{dataset}"\nsetting = "{setting}"\n\n[volume]\n{volume}\n\n'
        f"[render]\nwidth = 32\nheight = 24\n\n[probes]\nred = {red}\ngreen = {green}\n"
    )
    return f"scenes/{name}.toml"


def toml_value(value) -> str:
    """A TOML inline value (strings, numbers, booleans, arrays, inline tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value))


def to_toml(document: dict) -> str:
    """A TOML document: top-level values first, then one ``[table]`` per top-level table."""
    lines = [f"{json.dumps(k)} = {toml_value(v)}" for k, v in document.items() if not isinstance(v, dict)]
    for key, table in document.items():
        if isinstance(table, dict):
            lines.append(f"\n[{json.dumps(key)}]")
            lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def protocol_document(scenes: list[str], participants: int = 4, **changes) -> dict:
    """A valid protocol as a dict, with ``changes`` applied on top."""
    document = {
        "name": "tiny",
        "seed": 5,
        "participants": participants,
        "conditions": ["traditional", "thaumatrope"],
        "scenes": scenes,
        "instructions": "Rate, then judge.",
        "responses": {"rating_keys": ["0", "1", "2", "3", "4", "5"], "red_key": "r", "green_key": "g"},
        "timing": {"fixation_s": 0.5, "max_viewing_s": 10.0},
    }
    document.update(changes)
    return document


def write_protocol(folder: Path, volumes: dict[str, str] | None = None, participants: int = 4, **changes) -> Path:
    """A protocol with two scenes (A: red nearer, B: green nearer) per dataset; ``volumes`` maps dataset ->
    [volume] body."""
    volumes = volumes or {
        "Shells": 'phantom = "shells"\nresolution = 12',
        "Part": 'phantom = "machined_part"\nresolution = 12',
    }
    scenes = []
    for label, volume in volumes.items():
        stem = label.lower().replace(" ", "_")
        scenes.append(write_scene(folder, f"{stem}_A", label, "A", volume, red_nearer=True))
        scenes.append(write_scene(folder, f"{stem}_B", label, "B", volume, red_nearer=False))
    path = folder / "protocol.toml"
    path.write_text(to_toml(protocol_document(scenes, participants, **changes)))
    return path


class Person:
    """A scripted responder that reports a display, as the window presenter will."""

    simulated = False
    observer_model = None
    display_check = "PASSED (refresh overridden at 4.9 Hz)"

    def __init__(self, judgment_key: str = "g") -> None:
        self.judgment_key = judgment_key

    def present(self, trial: TrialStimulus) -> TrialResponse:
        return TrialResponse(
            "3", 1.5, self.judgment_key, 2.5, 10.0 * trial.position, 2.5, trial.position % 2, "quad-buffer", 119.8,
            dropped_keys=0, pauses=0, key_backend="scripted", key_clock="scripted",
        )  # fmt: skip


class Interrupting:
    """A simulated observer that is interrupted (Ctrl-C, or ``error``) on trial ``at``."""

    def __init__(self, inner, at: int, error: BaseException | None = None) -> None:
        self.inner, self.at, self.error = inner, at, error
        self.simulated, self.observer_model = inner.simulated, inner.observer_model

    def present(self, trial: TrialStimulus) -> TrialResponse:
        if trial.position == self.at:
            raise self.error or KeyboardInterrupt()
        return self.inner.present(trial)


def run_cli(*args: str) -> tuple[int, str, str]:
    """``thaumatrope ARGS`` in this process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


def database_document(path: Path) -> dict[str, list[dict]]:
    """A study database as ``data_schema/study_database.schema.json`` describes it: every table's
    rows as stored, the trials' without ``trial_id`` and typed as the trial schema states."""
    trial_columns = schema("trial")["properties"]
    connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        document = {}
        for (table,) in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name"):
            cursor = connection.execute(f"SELECT * FROM {table}")
            columns = [d[0] for d in cursor.description]
            document[table] = [dict(zip(columns, row)) for row in cursor.fetchall()]
    finally:
        connection.close()
    document["trials"] = [
        {c: typed_cell(v, trial_columns[c]) for c, v in row.items() if c != "trial_id"} for row in document["trials"]
    ]
    return document


def assert_one_line_error(code: int, stderr: str) -> None:
    """Exit code 2 and exactly one line ``thaumatrope: error: ...`` (no traceback)."""
    lines = stderr.strip().splitlines()
    assert code == 2, stderr
    assert len(lines) == 1 and lines[0].startswith("thaumatrope: error: "), stderr
    assert "Traceback" not in stderr


def digest(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def kill_resume_script():
    """``scripts/kill_resume.py`` as a module."""
    spec = importlib.util.spec_from_file_location("kill_resume", ROOT / "scripts" / "kill_resume.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def x_server_accepts(number: int) -> bool:
    """Whether X server ``:number`` opens a display for a client (its socket file appears, and takes a
    connection, before the server answers one)."""
    probe = subprocess.run(["xdotool", "getdisplaygeometry"], env={**os.environ, "DISPLAY": f":{number}"},
                           capture_output=True, timeout=10, check=False)  # fmt: skip
    return probe.returncode == 0


def private_x_server(size: tuple[int, int], first: int):
    """A private ``Xvfb`` of ``size`` on the first free display from ``:first``, DISPLAY set to it until the
    generator is closed (for a fixture to yield from)."""
    if shutil.which("Xvfb") is None or shutil.which("xdotool") is None:
        pytest.fail(
            "Xvfb or xdotool is missing: apt-get install -y xvfb xdotool (the presenter tests open real windows)",
            pytrace=False,
        )
    number = next(n for n in range(first, first + 100)
                  if not Path(f"/tmp/.X{n}-lock").exists() and not Path(f"/tmp/.X11-unix/X{n}").exists())  # fmt: skip
    server = subprocess.Popen(
        # -noreset: an X server resets when its last client leaves, and a client connecting meanwhile (the
        # first window after the probe above) is refused
        ["Xvfb", f":{number}", "-screen", "0", f"{size[0]}x{size[1]}x24", "-nolisten", "tcp", "-noreset"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 10
    while not x_server_accepts(number):
        if server.poll() is not None or time.monotonic() > deadline:
            server.kill()
            pytest.fail(f"Xvfb :{number} did not start", pytrace=False)
        time.sleep(0.05)
    previous = os.environ.get("DISPLAY")
    os.environ["DISPLAY"] = f":{number}"
    try:
        yield f":{number}"
    finally:
        if previous is None:
            os.environ.pop("DISPLAY", None)
        else:
            os.environ["DISPLAY"] = previous
        server.terminate()
        server.wait(timeout=10)


def xdotool(*args: str) -> str:
    return subprocess.run(["xdotool", *args], check=True, timeout=60, capture_output=True, text=True).stdout


def grab() -> np.ndarray:
    """The thaumatrope window as the X server shows it: ``(rows, columns, 3)`` uint8."""
    from PIL import ImageGrab

    window = xdotool("search", "--sync", "--onlyvisible", "--name", "thaumatrope").split()[0]
    shell = dict(re.findall(r"(\w+)=(\d+)", xdotool("getwindowgeometry", "--shell", window)))
    x, y, w, h = (int(shell[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))
    return np.asarray(ImageGrab.grab(bbox=(x, y, x + w, y + h), xdisplay=os.environ["DISPLAY"]).convert("RGB"))


def coloured(image: np.ndarray) -> int:
    """Pixels that are not grey: the stimulus (text and the fixation cross are white on black)."""
    return int(((image.max(axis=2).astype(int) - image.min(axis=2)) > 40).sum())


def answer(rating: str, judgment: str) -> None:
    time.sleep(1.0)  # the fixation (0.5 s) is over
    xdotool("key", rating)
    time.sleep(0.3)
    xdotool("key", judgment)
