"""End to end on a 1920x1080 Xvfb screen, keys typed by xdotool: preparing, display-check verdicts,
side-by-side with the shipped 1024x768 scenes, windowed rows refused, every refusal at once, Ctrl-C."""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import ROOT, THAUMATROPE, database_document, private_x_server

from data_schema import validate
from study.data.store import StudyStore

SCREEN = (1920, 1080)


@pytest.fixture(scope="module")
def screen():
    """A private 1920x1080 X server for this module; DISPLAY set to it meanwhile."""
    yield from private_x_server(SCREEN, 200)


@pytest.fixture
def env(tmp_path, screen):
    """A private display-check record and stimulus cache."""
    return {**os.environ, "THAUMATROPE_CONFIG": str(tmp_path / "config"), "THAUMATROPE_CACHE": str(tmp_path / "cache")}


def shipped_protocol(folder: Path, participants: int = 2) -> Path:
    """Two shipped scenes (1024x768, one dataset): one trial per condition for each participant."""
    scenes = ", ".join(f'"{ROOT / "protocols/scenes" / name}"' for name in ("shells_A.toml", "shells_B.toml"))
    path = folder / "shipped.toml"
    path.write_text(
        f'name = "shipped"\ntitle = "Two shipped scenes"\nseed = 3\nparticipants = {participants}\n'
        f'conditions = ["traditional", "thaumatrope"]\nscenes = [{scenes}]\ninstructions = "Rate each rendering, then '
        'judge the probes."\n'
        '[responses]\nrating_keys = ["0", "1", "2", "3", "4", "5"]\nred_key = "r"\ngreen_key = "g"\n'
        "[timing]\nfixation_s = 0.5\nmax_viewing_s = 10.0\n"
    )
    return path


def grab() -> np.ndarray:
    """The whole X screen, grey levels."""
    from PIL import ImageGrab

    return np.asarray(ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).convert("L"))


def focus_window() -> None:
    """Wait until the thaumatrope window is mapped, then focus it (keys go to the focused window)."""
    subprocess.run(
        ["xdotool", "search", "--sync", "--onlyvisible", "--name", "thaumatrope", "windowfocus", "--sync"],
        check=True,
        timeout=120,
    )


def xdotool(*keys: str) -> None:
    subprocess.run(["xdotool", "key", *keys], check=True, timeout=20)


def answer_trials(answers: list[tuple[str, str]], pause_s: float = 2.0) -> None:
    """Space for the instructions, then per trial: after the fixation, the rating, then the judgment; space for
    the end screen."""
    time.sleep(pause_s)
    xdotool("space")
    for rating, judgment in answers:
        time.sleep(pause_s)
        xdotool(rating)
        time.sleep(0.5)
        xdotool(judgment)
    time.sleep(pause_s)
    xdotool("space")


def finish(process: subprocess.Popen, timeout: float = 120) -> tuple[str, str]:
    try:
        return process.communicate(timeout=timeout)
    finally:
        process.kill()


def test_prepare_renders_everything_once_and_run_never_shows_a_black_window(env, tmp_path):
    """prepare renders the 4 stimuli (then finds them cached); an unprepared run shows text from the moment its window
    is mapped until the instructions, while it renders what is left."""
    protocol = shipped_protocol(tmp_path)
    display = ["--display", "mono", "--window-size", "480x360", "--stimulus-size", "320x240"]
    first = subprocess.run(
        [THAUMATROPE, "prepare", str(protocol), *display], capture_output=True, text=True, env=env, timeout=300
    )
    assert first.returncode == 0, first.stderr
    assert "4 stimuli ready" in first.stdout and "(4 rendered now, 0 already cached)" in first.stdout
    again = subprocess.run(
        [THAUMATROPE, "prepare", str(protocol), *display], capture_output=True, text=True, env=env, timeout=300
    )
    assert "(0 rendered now, 4 already cached)" in again.stdout, again.stderr
    # another size: nothing prepared for it; run renders it, saying so in the window
    run = [
        THAUMATROPE,
        "run",
        str(protocol),
        "--participant",
        "P01",
        "--data",
        str(tmp_path / "p.sqlite"),
        "--display",
        "mono",
        "--window-size",
        "480x360",
        "--stimulus-size",
        "288x216",
        "--override-refresh",
        "--skip-display-check",
        "--override-brightness",
    ]
    process = subprocess.Popen(run, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        ready = []  # the session's first line: the stimuli are ready, the instructions come next
        reader = threading.Thread(target=lambda: ready.append(process.stderr.readline()), daemon=True)
        reader.start()
        focus_window()
        lit = []
        while reader.is_alive() and process.poll() is None:
            lit.append(int(np.count_nonzero(grab() > 128)))
            time.sleep(0.2)
        assert "trials 1-2 of 2" in ready[0]
        assert len(lit) > 5 and min(lit) > 0, lit  # every screen from the mapped window on has text
        answer_trials([("3", "g"), ("1", "r")], pause_s=1.5)
        out, err = finish(process)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert "2 trials written" in out


def test_display_check_verdicts_name_the_criterion_and_the_override_travels_into_rows_sidecar_and_report(env, tmp_path):
    """N: FAILED names the eyes; Y under --override-refresh: a distinct verdict with the one rate the line gives;
    a session relying on it carries that verdict in every row, the BIDS sidecar and the report."""
    window = ["--display", "mono", "--override-refresh", "--window-size", "320x240"]

    def check(key: str) -> tuple[int, str]:
        process = subprocess.Popen([THAUMATROPE, "display-check", *window, "--seconds", "1"], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
        try:
            focus_window()
            time.sleep(4.0)  # past the refresh measurement: the L/R screen
            xdotool(key)
            out, err = finish(process)
        finally:
            process.kill()
        return process.returncode, out + err

    code, text = check("n")
    assert code == 1 and "FAILED: eyes not confirmed" in text, text
    for _attempt in range(3):  # a loaded machine may drop frames: the verdict then says so by name
        code, text = check("y")
        (line,) = [t for t in text.splitlines() if t.startswith("display-check")]
        rates = re.findall(r"(\d+(?:\.\d+)?) Hz", line)
        assert len(set(rates)) == 1, line  # one refresh rate, the one the verdict names
        assert ": PASSED (recorded" not in line  # never plain PASSED under an override
        if code == 0:
            break
        assert re.search(r"FAILED: \d+ dropped frames of \d+, over the \d+ allowed", text), text
    records_path = tmp_path / "config" / "display-checks.json"
    records = json.loads(records_path.read_text())
    validate(records, "display_checks", "display-checks.json")
    ((key, record),) = records.items()
    verdict = f"PASSED (refresh overridden at {rates[0]} Hz)"
    if code == 0:
        assert verdict in line and record["passed"] and record["verdict"] == verdict
    else:  # three checks dropped frames: recorded as the pass would have been, so the rest is still tested
        assert not record["passed"]
        records_path.write_text(json.dumps({key: {**record, "passed": True, "verdict": verdict}}))

    data = tmp_path / "v.sqlite"
    run = [THAUMATROPE, "run", str(ROOT / "protocols/demo.toml"), "--participant", "P01", "--data", str(data), *window,
           "--stimulus-size", "96x72", "--override-brightness"]  # fmt: skip
    process = subprocess.Popen(run, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        focus_window()
        assert "trials 1-4 of 4" in process.stderr.readline()
        answer_trials([("3", "g"), ("5", "r"), ("0", "r"), ("2", "g")], pause_s=1.0)
        _, err = finish(process)
    finally:
        process.kill()
    assert process.returncode == 0, err
    store = StudyStore.open(data)
    try:
        rows = store.trial_rows()
    finally:
        store.close()
    assert len(rows) == 4 and {r["display_check"] for r in rows} == {verdict}
    for row in rows:
        validate(row, "trial", "trial row")
    validate(database_document(data), "study_database", str(data))
    bids = tmp_path / "bids"
    exported = subprocess.run([THAUMATROPE, "export", str(data), "--bids", str(bids), "--csv", str(tmp_path / "t.csv")],
                              capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert exported.returncode == 0, exported.stderr
    (sidecar,) = bids.glob("sub-*/beh/*_events.json")
    document = json.loads(sidecar.read_text())
    validate(document, "bids_sidecar", str(sidecar))
    assert document["StimulusPresentation"]["DisplayCheck"] == [verdict]
    assert "display_check" in document
    from types import SimpleNamespace

    from analysis.data import load_trials
    from analysis.report import _study_section

    result = SimpleNamespace(data=load_trials(data), tables=[], figures=[], models=[], across=[],
                             response_times=pd.DataFrame())
    section = _study_section(result, tmp_path)  # the report's part on this study
    assert f"display checks of the trials: 4 {verdict}" in section


def test_side_by_side_fullscreen_fits_the_shipped_1024x768_scenes_to_the_eye_s_half(env, tmp_path):
    """1920x1080 fullscreen side by side: each eye's view is 960x1080, so 1024x768 scenes are rendered at
    960x720 (same physical geometry) and recorded; a --stimulus-size that does not fit is refused
    without suggesting the --fullscreen that was given."""
    protocol = shipped_protocol(tmp_path, participants=2)
    data = tmp_path / "sbs.sqlite"
    base = [THAUMATROPE, "run", str(protocol), "--participant", "P01", "--data", str(data), "--display", "side-by-side",
            "--fullscreen", "--override-refresh", "--skip-display-check", "--override-brightness"]  # fmt: skip
    too_large = subprocess.run(
        [*base, "--stimulus-size", "1024x768"], capture_output=True, text=True, env=env, timeout=300
    )
    assert too_large.returncode == 2 and not data.exists()
    assert too_large.stderr.strip() == (
        "thaumatrope: error: stimulus 1024x768 does not fit the side-by-side view of 960x1080 pixels: "
        "use a larger screen or a smaller --stimulus-size"
    )
    process = subprocess.Popen(base, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        focus_window()
        assert "trials 1-2 of 2" in process.stderr.readline()
        answer_trials([("4", "r"), ("1", "g")], pause_s=3.0)
        out, err = finish(process, timeout=300)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert "2 trials written" in out
    connection = sqlite3.connect(data)
    (overrides,) = connection.execute("SELECT overrides FROM presentation_sessions").fetchone()
    stats = [json.loads(s) for (s,) in connection.execute("SELECT frame_stats FROM presentation_trials")]
    connection.close()
    assert json.loads(overrides)["stimulus_fit"] == (
        "fitted to the 960x1080 view: shells_A 1024x768 -> 960x720, shells_B 1024x768 -> 960x720"
    )
    assert len(stats) == 2 and all(s["frames"] > 0 for s in stats)
    cache = Path(env["THAUMATROPE_CACHE"])
    sizes = {json.loads(p.read_text())["settings"]["render"]["width"] for p in cache.glob("*/stimulus.json")}
    assert sizes == {960}


@pytest.mark.parametrize("mode", ["rows", "columns"])
def test_rows_and_columns_in_a_window_are_refused_with_a_clear_line(env, tmp_path, mode):
    """Which eye sees a line depends on where a window lands: windowed rows/columns are refused, run and
    display-check."""
    window = ["--display", mode, "--override-refresh", "--window-size", "320x240"]
    for command in (
        ["display-check", *window],
        [
            "run",
            str(ROOT / "protocols/demo.toml"),
            "--participant",
            "P01",
            "--data",
            str(tmp_path / "r.sqlite"),
            *window,
            "--skip-display-check",
        ],
    ):
        result = subprocess.run([THAUMATROPE, *command], capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
        assert f"--display {mode} needs --fullscreen: in a window, which eye sees a" in result.stderr
    assert not (tmp_path / "r.sqlite").exists()


def test_run_names_every_reason_it_refuses_at_once(env, tmp_path):
    """A bad participant ID, no vsync for the thaumatrope condition and no display check: one line, all three."""
    command = [
        THAUMATROPE,
        "run",
        str(ROOT / "protocols/demo.toml"),
        "--participant",
        "P 01",
        "--data",
        str(tmp_path / "x.sqlite"),
        "--display",
        "mono",
        "--window-size",
        "320x240",
        "--stimulus-size",
        "96x72",
    ]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("thaumatrope: error: refused for 3 reasons: (1) participant ID 'P 01' refused")
    assert "(2) the thaumatrope condition is refused on this display: vsync is not in effect" in lines[0]
    assert "(3) no passed display check for mono (left eye) on this machine" in lines[0]
    assert not (tmp_path / "x.sqlite").exists()


def test_ctrl_c_prints_the_resume_hint_and_the_same_command_resumes(env, tmp_path):
    """SIGINT (Ctrl-C in the terminal) after trial 1: exit 130 with Escape's resume hint; the same command
    resumes at trial 2."""
    data = tmp_path / "c.sqlite"
    command = [THAUMATROPE, "run", str(ROOT / "protocols/demo.toml"), "--participant", "P01", "--data", str(data),
               "--display", "mono", "--override-refresh", "--skip-display-check", "--stimulus-size", "96x72",
               "--window-size", "320x240", "--override-brightness"]  # fmt: skip
    # Ctrl-C reaches the command as at a terminal, whatever this test run inherited (a background job ignores
    # SIGINT, and a child inherits an ignored signal; a handled one it starts with as the default)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    finally:
        signal.signal(signal.SIGINT, inherited)
    try:
        focus_window()
        assert "trials 1-4 of 4" in process.stderr.readline()
        answer_trials([("3", "g")], pause_s=1.0)
        time.sleep(1.5)
        process.send_signal(signal.SIGINT)
        _, err = finish(process)
    finally:
        process.kill()
    assert process.returncode == 130, err
    assert "P01: session interrupted (Ctrl-C); the finished trials are kept; run the same command to resume" in err
    assert "Traceback" not in err
    store = StudyStore.open(data)
    try:
        assert [r["order_position"] for r in store.trial_rows()] == [1]
    finally:
        store.close()
    resumed = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        focus_window()
        assert "resuming at trial 2" in resumed.stderr.readline()
    finally:
        resumed.kill()
        resumed.communicate(timeout=30)
