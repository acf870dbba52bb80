"""End to end under Xvfb: a session whose stimuli `run` renders itself, after its window opened, shows them.

The same session on a cache `thaumatrope prepare` filled in a process of its own is the reference:
during trial 1 both windows show the stimulus with its red and green probe marks.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
from helpers import ROOT, THAUMATROPE, answer, coloured, grab, xdotool

ANSWERS = [("3", "g"), ("5", "r"), ("0", "r"), ("2", "g")]
DISPLAY_ARGS = ["--display", "mono", "--window-size", "320x240", "--stimulus-size", "160x120", "--override-refresh"]


def probe_pixels(image: np.ndarray) -> tuple[int, int]:
    """Pixels of the red and of the green probe colour (pure red, pure green) in ``image``."""
    r, g, b = (image[..., channel].astype(int) for channel in range(3))
    return int(((r > 150) & (g < 80) & (b < 80)).sum()), int(((g > 150) & (r < 80) & (b < 80)).sum())


def session_trial_one(folder: Path, cache: Path) -> np.ndarray:
    """``thaumatrope run`` of the demo for P01 on ``cache``, answered to the end; the window during trial 1's
    stimulus."""
    env = {**os.environ, "THAUMATROPE_CACHE": str(cache), "THAUMATROPE_CONFIG": str(folder / "config")}
    folder.mkdir(parents=True, exist_ok=True)  # run makes no folder for its --data
    command = [
        THAUMATROPE,
        "run",
        str(ROOT / "protocols/demo.toml"),
        "--participant",
        "P01",
        "--data",
        str(folder / "data.sqlite"),
        *DISPLAY_ARGS,
        "--skip-display-check",
        "--override-brightness",
    ]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = process.stderr.readline()
        assert "trials 1-4 of 4" in line, line + process.stderr.read()
        time.sleep(1.0)
        xdotool("key", "space")
        time.sleep(1.5)  # past the fixation (0.5 s): the stimulus is up with the rating prompt
        shown = grab()
        for rating, judgment in ANSWERS:
            answer(rating, judgment)
        time.sleep(1.0)
        xdotool("key", "space")  # the end screen
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert "4 trials written" in out
    return shown


def test_stimuli_rendered_after_the_window_opened_are_shown(tmp_path, xvfb):
    prepared_cache = tmp_path / "prepared" / "cache"
    env = {
        **os.environ,
        "THAUMATROPE_CACHE": str(prepared_cache),
        "THAUMATROPE_CONFIG": str(tmp_path / "prepared" / "config"),
    }
    subprocess.run(
        [THAUMATROPE, "prepare", str(ROOT / "protocols/demo.toml"), *DISPLAY_ARGS],
        check=True,
        timeout=600,
        env=env,
        capture_output=True,
    )
    prepared = session_trial_one(tmp_path / "prepared", prepared_cache)
    # empty: run renders them
    unprepared = session_trial_one(tmp_path / "unprepared", tmp_path / "unprepared" / "cache")
    red, green = probe_pixels(prepared)
    assert red > 0 and green > 0, "the reference session shows no probe marks"
    assert probe_pixels(unprepared) == (red, green)
    assert 0.9 * coloured(prepared) < coloured(unprepared) < 1.1 * coloured(prepared)  # the stimulus, not a stale frame
