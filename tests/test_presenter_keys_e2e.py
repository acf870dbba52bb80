"""End to end under Xvfb, keys typed by xdotool: Psychtoolbox's keyboard queue stamps them, every key is
logged with its screen and fate, the session's zero is stored on the monotonic clock and in UTC, LSL
markers reach an inlet in this process, and dropped frames count against the protocol's refresh.

Every time is checked against this process's own clocks: each xdotool call is bracketed by
``time.monotonic()`` (the machine's monotonic clock, as the database's ``monotonic_s``) and by
``pylsl.local_clock()`` (the inlet's clock), so a stamp must fall inside the bracket of its key.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
import subprocess
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, database_document, pilot_session, run_cli

from data_schema import validate, validate_table
from study.presentation.keys import KBQUEUE_BACKEND

#: Where the X server has an XTest key between xdotool's start and its exit; the queue's stamp may
#: trail by the offset's uncertainty (microseconds), the glfw fallback by a frame.
SLACK_S = 0.002
#: liblsl on the loopback only: no multicast or broadcast leaves the machine.
LSL_LOOPBACK = """[ports]
IPv6 = disable
[multicast]
ResolveScope = machine
MachineAddresses = {127.0.0.1}
LinkAddresses = {}
SiteAddresses = {}
OrganizationAddresses = {}
GlobalAddresses = {}
[lab]
KnownPeers = {127.0.0.1}
"""


def lsl():
    try:
        import pylsl
    except (ImportError, RuntimeError) as error:
        pytest.fail(f"pylsl does not load ({error}): pip install 'thaumatrope[lsl]' (make setup)", pytrace=False)
    return pylsl


class Typist:
    """Types keys with xdotool, each call bracketed on the monotonic clock and LSL's."""

    def __init__(self, local_clock) -> None:
        self.local_clock = local_clock
        self.typed: list[tuple[str, float, float, float, float]] = []  # key, monotonic and LSL brackets

    def key(self, name: str, pause_s: float = 0.0) -> None:
        time.sleep(pause_s)
        before, lsl_before = time.monotonic(), self.local_clock()
        subprocess.run(["xdotool", "key", name], check=True, timeout=20)
        self.typed.append((name, before, time.monotonic(), lsl_before, self.local_clock()))


def two_trials(folder: Path) -> Path:
    """``protocols/demo.toml`` with its two shells scenes only, requiring 120 Hz per eye (twice the paced 60 Hz)."""
    text = (ROOT / "protocols/demo.toml").read_text()
    text = re.sub(r"scenes = \[[^]]*\]", f'scenes = ["{ROOT}/protocols/scenes/shells_A.toml", '
                  f'"{ROOT}/protocols/scenes/shells_B.toml"]', text)  # fmt: skip
    path = folder / "two.toml"
    path.write_text(text.replace("[timing]\n", "[timing]\neye_hz = 120.0\n"))
    return path


def test_a_session_logs_every_key_on_the_monotonic_clock_and_sends_lsl_markers(xvfb, config, monkeypatch):
    pylsl = lsl()
    cfg = config / "lsl_api.cfg"
    cfg.write_text(LSL_LOOPBACK)
    monkeypatch.setenv("LSLAPICFG", str(cfg))  # this process's inlet, and the session's outlet
    protocol = two_trials(config)
    data = config / "keys.sqlite"
    env = {**os.environ, "THAUMATROPE_CACHE": str(config / "cache")}
    process = subprocess.Popen([*pilot_session(protocol, "P01", data), "--lsl"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip
    typist = Typist(pylsl.local_clock)
    try:
        line = process.stderr.readline()
        assert "trials 1-2 of 2" in line, line + process.stderr.read()
        streams = pylsl.resolve_byprop("name", "thaumatrope demo", timeout=10)
        assert streams, "no LSL stream 'thaumatrope tiny'"
        inlet = pylsl.StreamInlet(streams[0])
        inlet.open_stream(timeout=10)
        typist.key("x", 1.0)  # instructions: unmapped
        typist.key("space", 0.2)  # leaves them: the zero follows
        typist.key("g", 0.2)  # fixation (0.5 s): a judgment before its prompt
        typist.key("3", 1.0)  # the rating
        typist.key("g", 0.3)  # the judgment
        typist.key("4", 1.0)  # trial 2: a rating, then Escape: the trial restarts, the rating with it
        typist.key("Escape", 0.3)
        typist.key("n", 0.5)  # go on
        typist.key("5", 1.0)
        typist.key("r", 0.3)
        typist.key("space", 1.0)  # the end screen
        out, err = process.communicate(timeout=60)
        markers: list[tuple[dict, float]] = []
        while True:
            sample, stamp = inlet.pull_sample(timeout=0.5)
            if sample is None:
                break
            markers.append((json.loads(sample[0]), stamp))
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert "measured" in out and "120 Hz required" in out, out

    document = database_document(data)
    validate(document, "study_database", str(data))
    trials = sorted(document["trials"], key=lambda r: r["order_position"])
    assert {r["key_backend"] for r in trials} == {KBQUEUE_BACKEND}, "psychtoolbox did not load: make setup"
    (clock,) = document["session_clocks"]
    keys = document["key_events"]
    assert [(k["key"], k["fate"], k["screen"], k["order_position"]) for k in keys] == [
        ("x", "unmapped", "instructions", 1),
        ("space", "continue", "instructions", 1),
        ("g", "before_prompt", "fixation", 1),
        ("3", "rating", "stimulus+rating", 1),
        ("g", "judgment", "stimulus+judgment", 1),
        ("4", "rating_restarted", "stimulus+rating", 2),
        ("escape", "escape", "stimulus+judgment", 2),
        ("n", "resume", "dialog", 2),
        ("5", "rating", "stimulus+rating", 2),
        ("r", "judgment", "stimulus+judgment", 2),
        ("space", "continue", "end", None),
    ]
    # every stamp inside its xdotool call, on this process's monotonic clock
    for key, (name, before, after, _, _) in zip(keys, typist.typed):
        assert before <= key["monotonic_s"] <= after + SLACK_S, (name, before, key["monotonic_s"], after)
        assert key["onset_s"] == pytest.approx(key["monotonic_s"] - clock["zero_monotonic_s"], abs=2e-6)
    # the zero: after the space that left the instructions, within a few frames; its UTC the same instant
    assert 0 < clock["zero_monotonic_s"] - keys[1]["monotonic_s"] < 0.5
    wall_minus_monotonic = time.time() - time.monotonic()
    zero_wall = datetime.fromisoformat(clock["zero_utc"]).timestamp()
    assert zero_wall == pytest.approx(clock["zero_monotonic_s"] + wall_minus_monotonic, abs=0.005)
    assert clock["zero"] == "the first flip after the continue key left the instructions screen"
    # RTs as the key stamps make them: the judgment's stamp minus the onset, on the session clock
    assert trials[0]["judgment_rt_s"] == pytest.approx(keys[4]["onset_s"] - trials[0]["onset_s"], abs=1e-5)
    assert trials[1]["rating_rt_s"] == pytest.approx(keys[8]["onset_s"] - trials[1]["onset_s"], abs=1e-5)
    # drops against the 120 Hz required (an interval over 1.5 of its periods), not the 60 Hz measured
    shown = {t["order_position"]: t for t in document["presentation_trials"]}
    for row in trials:
        intervals = np.asarray(json.loads(shown[row["order_position"]]["flip_intervals"]))
        assert row["refresh_hz"] == pytest.approx(60, rel=0.2)
        assert row["dropped_frames"] == np.count_nonzero(intervals > 1.5 / 120)
        assert row["dropped_frames"] > np.count_nonzero(intervals > 1.5 / row["refresh_hz"])

    # LSL: the markers, stamped on the inlet's clock; a key's inside its xdotool call
    key_markers = [(m, t) for m, t in markers if m["event"] == "key"]
    live = {"rating_restarted": "rating"}  # sent as read: the dialog that voids the rating comes later
    assert [(m["key"], m["fate"]) for m, _ in key_markers] == [(k["key"], live.get(k["fate"], k["fate"])) for k in keys]
    for (_, stamp), (name, _, _, before, after) in zip(key_markers, typist.typed):
        assert before <= stamp <= after + SLACK_S, (name, before, stamp, after)
    (zero,) = [t for m, t in markers if m["event"] == "zero"]
    onsets = [(m, t) for m, t in markers if m["event"] == "onset"]
    assert [m["trial"] for m, _ in onsets] == [1, 2, 2]  # trial 2 shown again after the dialog
    assert onsets[0][1] - zero == pytest.approx(trials[0]["onset_s"], abs=1e-5)
    assert onsets[2][1] - zero == pytest.approx(trials[1]["onset_s"], abs=1e-5)
    screens = [m["screen"] for m, _ in markers if m["event"] == "screen"]
    # (the outlet opens with the instructions, which an inlet connecting meanwhile may miss)
    assert screens[screens.index("fixation"):][:3] == ["fixation", "stimulus+rating", "stimulus+judgment"]
    assert screens[-1] == "end"
    assert "dialog" in screens

    # the exports: every key in the keys TSV (checked against its schema) and in the BIDS events
    folder = config / "export"
    folder.mkdir()  # export makes no folder for its --csv
    code, _, err = run_cli("export", data, "--csv", folder / "trials.csv", "--bids", folder / "bids")
    assert code == 0, err
    keys_tsv = folder / "trials_keys.tsv"
    rows = validate_table(keys_tsv, "keys_tsv", "\t", ("n/a",))
    assert [(r["key"], r["fate"]) for r in rows] == [(k["key"], k["fate"]) for k in keys]
    code, out, err = run_cli("check", keys_tsv)
    assert code == 0 and "keys_tsv" in out, err
    (events,) = (folder / "bids").glob("sub-P01/beh/*_events.tsv")
    bids = validate_table(events, "bids_events", "\t", ("n/a",))
    key_rows = [r for r in bids if r["trial_type"] == "key"]
    assert [(r["key_name"], r["key_fate"]) for r in key_rows] == [(k["key"], k["fate"]) for k in keys]
    assert [r["onset"] for r in key_rows] == pytest.approx([k["onset_s"] for k in keys], abs=1e-6)
    connection = sqlite3.connect(data)
    try:
        assert connection.execute("SELECT COUNT(*) FROM key_events").fetchone()[0] == len(keys)
    finally:
        connection.close()
    onset = json.loads(events.with_suffix(".json").read_text())["onset"]["Description"]
    assert "the session's zero" in onset and f"at {clock['zero_utc']} (UTC)" in onset, onset
