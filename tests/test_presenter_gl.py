"""The presenter's window under Xvfb: GL composition against the NumPy reference, quad refusal, flip log, key names."""

from __future__ import annotations

import string
import subprocess
import time

import numpy as np
import pytest
from helpers import ROOT, THAUMATROPE

from study.presentation.compose import MODES, Layout, compose, frame_stats


@pytest.mark.parametrize(
    "layout",
    [Layout(m) for m in MODES if m != "quad"]
    + [Layout("rows", first_eye="right"), Layout("columns", first_eye="right"), Layout("mono", mono_eye="right")]
    + [Layout("anaglyph", red_gain=0.8, cyan_gain=0.6)],
    ids=lambda layout: layout.describe(),
)
def test_gl_composition_matches_the_numpy_reference_pixel_for_pixel(xvfb, layout):
    from study.presentation.display import Window

    rng = np.random.default_rng(1)
    left, right = (rng.integers(0, 256, (37, 45, 3), dtype=np.uint8) for _ in range(2))
    window = Window(layout, size=(97, 65))
    try:
        overlay = rng.integers(0, 256, (*window.view, 4), dtype=np.uint8)
        overlay[..., 3] = np.where(overlay[..., 3] > 200, 255, 0)  # sharp text: the blend is exact
        pair = (window.texture(left), window.texture(right))
        window.draw(pair, window.texture(overlay))
        got = window.read_back()
    finally:
        window.close()
    want = compose(left, right, layout, (65, 97), overlay)
    assert got.shape == want.shape
    if layout.mode == "anaglyph":  # products of gains round in the GPU's float: within one step
        assert np.abs(got.astype(int) - want).max() <= 1
    else:
        np.testing.assert_array_equal(got, want)


def test_quad_stops_with_one_clear_line_and_exit_code_2(xvfb, config):
    for command in (
        ["display-check", "--display", "quad"],
        [
            "run",
            str(ROOT / "protocols/demo.toml"),
            "--participant",
            "P01",
            "--data",
            str(config / "db.sqlite"),
            "--display",
            "quad",
        ],
    ):
        result = subprocess.run([THAUMATROPE, *command], capture_output=True, text=True, timeout=60)
        assert result.returncode == 2, result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "refuses a quad-buffered stereo context" in lines[0]
    assert not (config / "db.sqlite").exists()


def test_alternation_flip_log_counts_a_deliberately_slowed_frame(xvfb):
    from study.presentation.display import Window

    window = Window(Layout("mono"), size=(160, 120))
    try:
        refresh = window.pace(60.0)  # Xvfb has no vsync: a 60 Hz clock
        frames = [np.full((60, 80, 3), value, np.uint8) for value in (30, 220)]
        pairs = [(window.texture(f), window.texture(f)) for f in frames]
        flips, shown = [], []
        for index in range(90):
            window.draw(pairs[index % 2])
            shown.append(int(window.read_back()[60, 80, 0]))
            if index == 45:
                time.sleep(0.08)  # the slowed frame: about five refreshes late
            flips.append(window.flip())
    finally:
        window.close()
    assert shown == [30, 220] * 45  # a new frame on every flip
    stats = frame_stats(flips, 1.0 / 60.0)
    intervals = np.diff(flips)
    assert intervals[44] > 0.08  # flip 45 came after the sleep
    assert 1 <= stats.dropped <= 3  # the slowed frame, and at most a scheduler hiccup or two
    assert abs(refresh.measured_hz - 60.0) < 6 and stats.period_s == pytest.approx(1 / 60.0)


def test_the_key_names_the_window_reports_are_the_ones_a_protocol_may_use(xvfb):
    """Every key the window reports, with and without Shift: a protocol accepts exactly the names it reports,
    never Escape."""
    import glfw

    from study.design.protocol import ABORT_KEY, NAMED_KEYS, key_problem
    from study.presentation.display import KEY_NAMES, Window

    window = Window(Layout("mono"), size=(64, 48))
    try:
        for code in range(glfw.KEY_SPACE, glfw.KEY_LAST + 1):
            for mods in (0, glfw.MOD_SHIFT):
                window._on_key(window.window, code, glfw.get_key_scancode(code), glfw.PRESS, mods)
        names = {key.name for key in window.take_keys()}
        window._on_key(window.window, glfw.KEY_F1, glfw.get_key_scancode(glfw.KEY_F1), glfw.PRESS, 0)
        (f1,) = window.take_keys()
    finally:
        window.close()
    accepted = {name for name in names if key_problem(name) is None}
    assert set(string.ascii_lowercase + string.digits) | set(NAMED_KEYS) <= accepted
    assert ABORT_KEY in names and key_problem(ABORT_KEY) is not None
    assert set(KEY_NAMES.values()) == {ABORT_KEY, *NAMED_KEYS}
    # the rest are keys without a character (F1, Tab, arrows), reported as key<code>: no response key
    assert all(name.startswith("key") and name[3:].isdigit() for name in names - accepted - {ABORT_KEY})
    assert key_problem(f1.name) is not None and key_problem("F1") is not None
    assert all(name == name.lower() for name in names)


def test_ctrl_c_while_glfw_calls_back_into_python_is_not_lost(xvfb, monkeypatch):
    """A KeyboardInterrupt raised inside a ctypes callback (glfw's key callback) is dropped by ctypes; the window
    notes a Ctrl-C that arrives while glfw processes events and raises it when glfw returns."""
    import ctypes
    import os
    import signal

    from study.presentation import display

    def interrupted_in_a_callback() -> None:
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10_000):  # Python's handler runs at one of these steps, inside the callback
            pass

    callback = ctypes.CFUNCTYPE(None)(interrupted_in_a_callback)
    # Python's own Ctrl-C, as at a terminal, whatever this test run inherited (a background job ignores SIGINT)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    window = display.Window(Layout("mono"), size=(64, 48))
    try:
        monkeypatch.setattr(display.glfw, "poll_events", lambda: callback())
        with pytest.raises(KeyboardInterrupt):
            window.flip()
        monkeypatch.undo()
        window.flip()  # noted once: the next frame goes on
    finally:
        window.close()
        restored = signal.signal(signal.SIGINT, previous)
    assert restored is signal.default_int_handler


def test_without_psychtoolbox_the_window_falls_back_to_the_callback_and_says_why(xvfb, monkeypatch):
    import sys

    from study.presentation.display import Window
    from study.presentation.keys import GLFW_BACKEND
    from thaumatrope.errors import InputError

    monkeypatch.setitem(sys.modules, "psychtoolbox", None)  # import psychtoolbox: ImportError
    window = Window(Layout("mono"), size=(64, 48), key_backend="auto")
    try:
        assert window.key_backend == GLFW_BACKEND and window.key_queue is None
        assert "psychtoolbox does not load" in window.key_fallback and "thaumatrope[keys]" in window.key_fallback
    finally:
        window.close()
    with pytest.raises(InputError, match="--keys psychtoolbox: psychtoolbox does not load"):
        Window(Layout("mono"), size=(64, 48), key_backend="psychtoolbox")


def test_lsl_without_pylsl_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    """``run --lsl`` where pylsl does not load: one line among the refusals, no database."""
    import sys

    from helpers import PILOT_WINDOW, assert_one_line_error, run_cli

    monkeypatch.setitem(sys.modules, "pylsl", None)  # import pylsl: ImportError
    monkeypatch.delenv("DISPLAY", raising=False)  # no window either (and no PsychHID in this process)
    data = tmp_path / "s.db"
    code, _, err = run_cli("run", ROOT / "protocols/demo.toml", "--participant", "P01", "--data", data, "--lsl",
                           *PILOT_WINDOW, "--keys", "glfw")  # fmt: skip
    assert_one_line_error(code, err)
    assert "--lsl: pylsl does not load" in err and "thaumatrope[lsl]" in err and not data.exists()
