"""End to end: protocols/demo.toml for one participant in a real window under Xvfb, keys typed by xdotool."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import time

import pytest
from helpers import ROOT, THAUMATROPE, database_document, digest, pilot_session

from data_schema import validate
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.presentation.keys import GLFW_BACKEND, KBQUEUE_BACKEND

#: Per trial: the rating and the judgment typed. Trial 1 also gets an early judgment key and an unmapped key.
ANSWERS = [("3", "g"), ("5", "r"), ("0", "r"), ("2", "g")]


def xdotool(*keys: str) -> None:
    """Type ``keys`` into the focused window."""
    subprocess.run(["xdotool", "key", *keys], check=True, timeout=20)


def test_demo_participant_in_a_window_with_typed_keys(xvfb, config):
    if shutil.which("xdotool") is None:
        pytest.fail("xdotool is missing: apt-get install -y xvfb xdotool", pytrace=False)
    data = config / "demo.sqlite"
    env = {**os.environ, "THAUMATROPE_CACHE": str(config / "cache")}
    command = pilot_session(ROOT / "protocols/demo.toml", "P01", data)
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert "trials 1-4 of 4" in process.stderr.readline()  # stimuli ready: the instructions come next
        time.sleep(1.0)
        xdotool("space")
        for index, (rating, judgment) in enumerate(ANSWERS):
            time.sleep(1.0)  # the fixation (0.5 s) is over
            if index == 0:
                xdotool("g", "x")  # before its prompt; outside the mapping
            xdotool(rating)
            time.sleep(0.3)
            xdotool(judgment)
        time.sleep(1.0)
        xdotool("space")  # the end screen
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert "4 trials written" in out
    store = StudyStore.open(data)
    try:
        rows = store.trial_rows()
        assert [r["participant_id"] for r in rows] == ["P01"] * 4
        by_position = sorted(rows, key=lambda r: r["order_position"])
        for row, (rating, judgment) in zip(by_position, ANSWERS):
            validate(row, "trial", "trial row")
            assert (row["rating_key"], row["judgment_key"]) == (rating, judgment)
            assert row["rating"] == int(rating) and row["answer"] == {"r": "red", "g": "green"}[judgment]
            assert 0.05 < row["rating_rt_s"] < 5.0 and row["rating_rt_s"] + 0.1 < row["judgment_rt_s"] < 6.0
            assert row["duration_s"] == pytest.approx(row["judgment_rt_s"], abs=0.1)
            assert row["simulated"] is False and row["observer_model"] is None
            # paced at 60 Hz on llvmpipe
            assert row["display_mode"] == "mono (left eye)" and 20 < row["refresh_hz"] <= 66
            assert row["dropped_frames"] is not None
        assert store.participant_status("P01") == "finished"
        connection = sqlite3.connect(data)
        session = connection.execute(
            "SELECT outcome, overrides, frame_stats, refresh FROM presentation_sessions"
        ).fetchone()
        assert session[0] == "finished"
        overrides = json.loads(session[1])
        assert (
            "refresh" in overrides and overrides["display_check"] == "skipped" and overrides["stimulus_size"] == "96x72"
        )
        assert json.loads(session[2])["frames"] > 4 * 30 and json.loads(session[3])["paced_hz"] == 60
        ignored = connection.execute(
            "SELECT order_position, ignored_early, ignored_unmapped FROM presentation_trials ORDER BY order_position"
        ).fetchall()
        connection.close()
        first = next(r for r in ignored if r[0] == 1)
        assert first[1] >= 1 and first[2] == 1
        validate(database_document(data), "study_database", str(data))  # the presentation tables too
    finally:
        store.close()


def test_escape_confirmed_keeps_finished_trials_and_the_same_command_resumes(xvfb, config):
    """Escape then Y mid-session: exit 3, trial 1 kept; the same command resumes at trial 2."""
    data = config / "abort.sqlite"
    env = {**os.environ, "THAUMATROPE_CACHE": str(config / "cache")}
    command = pilot_session(ROOT / "protocols/demo.toml", "P02", data)

    def session(answers: list[tuple[str, str]], abort: bool) -> subprocess.CompletedProcess:
        keys = ["--keys", "glfw"] if abort else []  # the first session on glfw's callback, the resumed on the queue
        process = subprocess.Popen([*command, *keys], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   env=env)  # fmt: skip
        try:
            first_line = process.stderr.readline()
            time.sleep(1.0)
            xdotool("space")
            for rating, judgment in answers:
                time.sleep(1.0)
                xdotool(rating)
                time.sleep(0.3)
                xdotool(judgment)
            if abort:
                time.sleep(1.0)
                xdotool("Escape")
                time.sleep(0.5)
                xdotool("y")
            else:
                time.sleep(1.0)
                xdotool("space")  # the end screen
            out, err = process.communicate(timeout=60)
        finally:
            process.kill()
        return subprocess.CompletedProcess(command, process.returncode, out, first_line + err)

    aborted = session(ANSWERS[:1], abort=True)
    assert aborted.returncode == 3, aborted.stderr
    assert "session aborted" in aborted.stderr
    store = StudyStore.open(data)
    try:
        assert [r["order_position"] for r in store.trial_rows()] == [1]
        assert store.participant_status("P02") != "finished"
    finally:
        store.close()
    resumed = session(ANSWERS[1:], abort=False)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming at trial 2" in resumed.stderr
    store = StudyStore.open(data)
    try:
        rows = sorted(store.trial_rows(), key=lambda r: r["order_position"])
        assert [r["order_position"] for r in rows] == [1, 2, 3, 4]
        assert [(r["rating_key"], r["judgment_key"]) for r in rows] == ANSWERS
        assert [r["key_backend"] for r in rows] == [GLFW_BACKEND] + [KBQUEUE_BACKEND] * 3
        assert store.participant_status("P02") == "finished"
    finally:
        store.close()
    document = database_document(data)
    validate(document, "study_database", str(data))
    assert [s["outcome"] for s in document["presentation_sessions"]] == ["aborted", "finished"]
    # each session's zero, the resumed one's after the resume screen, later on both clocks
    first, resumed = document["session_clocks"]
    assert first["zero"].endswith("left the instructions screen") and resumed["zero"].endswith("left the resume screen")
    assert resumed["zero_utc"] > first["zero_utc"] and resumed["zero_monotonic_s"] > first["zero_monotonic_s"]
    assert (first["key_backend"], resumed["key_backend"]) == (GLFW_BACKEND, KBQUEUE_BACKEND)


def test_display_check_pass_is_what_lets_run_start_without_skipping(xvfb, config):
    """No check: run refuses the mode; a check answered Y is recorded; then run starts."""
    env = {**os.environ, "THAUMATROPE_CACHE": str(config / "cache")}
    window = ["--display", "top-bottom", "--override-refresh", "--window-size", "320x240"]
    run = [
        THAUMATROPE,
        "run",
        str(ROOT / "protocols/demo.toml"),
        "--participant",
        "P03",
        "--data",
        str(config / "c.sqlite"),
        *window,
        "--stimulus-size",
        "96x72",
        "--override-brightness",
    ]
    refused = subprocess.run(run, capture_output=True, text=True, env=env, timeout=120)
    assert refused.returncode == 2 and "no passed display check" in refused.stderr
    assert "Traceback" not in refused.stderr
    check = subprocess.Popen([THAUMATROPE, "display-check", *window, "--seconds", "1"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    try:
        # L and R are where they should be: Y, once the window is mapped (focus on an unmapped one is BadMatch)
        # and focused.
        subprocess.run(
            ["xdotool", "search", "--sync", "--onlyvisible", "--name", "thaumatrope", "windowfocus", "--sync"],
            check=True,
            timeout=60,
        )
        deadline = time.monotonic() + 60  # Y until the check goes on: a Y before the L/R question is dropped
        while check.poll() is None and time.monotonic() < deadline:
            xdotool("y")
            time.sleep(1.0)
        out, err = check.communicate(timeout=60)
    finally:
        check.kill()
    checks = config / "config" / "display-checks.json"
    records = json.loads(checks.read_text())
    validate(records, "display_checks", "display-checks.json")  # data_schema/display_checks.schema.json
    ((key, record),) = [(key, value) for key, value in records.items() if "top-bottom" in key]
    if check.returncode == 1:  # a loaded machine dropped frames: the check fails, recorded, and run still refuses
        assert not record["passed"] and record["eyes_confirmed"] and "FAILED" in out + err
        again = subprocess.run(run, capture_output=True, text=True, env=env, timeout=120)
        assert again.returncode == 2 and "no passed display check" in again.stderr
        checks.write_text(json.dumps({**records, key: {**record, "passed": True}}))  # as a pass would have recorded it
    else:
        assert check.returncode == 0 and record["passed"], err
    started = subprocess.Popen(run, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert "trials 1-4 of 4" in started.stderr.readline()  # past the check: stimuli ready
    finally:
        started.kill()
        started.communicate(timeout=30)


def test_a_stimulus_larger_than_the_view_is_refused_before_anything_is_written(xvfb, config):
    """640x480 frames in a 320x240 window: one line, exit 2; no database made, an existing one left byte for byte."""
    data = config / "fit.sqlite"
    env = {**os.environ, "THAUMATROPE_CACHE": str(config / "cache")}
    command = [THAUMATROPE, "run", str(ROOT / "protocols/demo.toml"), "--participant", "P01", "--data", str(data),
               "--display", "mono", "--override-refresh", "--skip-display-check", "--stimulus-size", "640x480",
               "--window-size", "320x240"]  # fmt: skip

    def refused() -> None:
        result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1, result.stderr
        assert lines[0] == (
            "thaumatrope: error: stimulus 640x480 does not fit the mono view of 320x240 pixels: use --fullscreen, "
            "a larger screen, a larger --window-size, or --stimulus-size"
        )

    refused()
    assert not data.exists()
    StudyStore.create(
        data, load_protocol(ROOT / "protocols/demo.toml"), simulated=False, software_version="test"
    ).close()
    before = digest(data)
    refused()
    assert digest(data) == before
    connection = sqlite3.connect(data)
    assert connection.execute("SELECT COUNT(*) FROM participants").fetchone() == (0,)
    assert connection.execute("SELECT COUNT(*) FROM sessions").fetchone() == (0,)
    connection.close()


def test_a_crash_mid_session_ends_both_session_records_interrupted(xvfb, config):
    """The cached frames vanish after trial 1 began: one line, exit 2, trial 1 kept, no session without an outcome."""
    data = config / "crash.sqlite"
    cache = config / "cache"
    env = {**os.environ, "THAUMATROPE_CACHE": str(cache)}
    command = pilot_session(ROOT / "protocols/demo.toml", "P04", data)
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert "trials 1-4 of 4" in process.stderr.readline()
        time.sleep(1.0)  # trial 1's frames are loaded: the instructions are up
        for frame in [*cache.rglob("left_*.png"), *cache.rglob("right_*.png")]:
            frame.unlink()
        rating, judgment = ANSWERS[0]
        xdotool("space")
        time.sleep(1.0)
        xdotool(rating)
        time.sleep(0.3)
        xdotool(judgment)
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    lines = err.strip().splitlines()
    assert process.returncode == 2 and len(lines) == 1 and "cached stimulus has no left frames" in lines[0], err
    store = StudyStore.open(data)
    try:
        assert [r["order_position"] for r in store.trial_rows()] == [1]
        assert store.participant_status("P04") == "active"
        sessions = store.connection.execute("SELECT outcome, ended_utc FROM sessions").fetchall()
        assert [s[0] for s in sessions] == ["interrupted"] and sessions[0][1] is not None
        presented = store.connection.execute("SELECT outcome FROM presentation_sessions").fetchall()
        assert presented == [("interrupted",)]
    finally:
        store.close()
