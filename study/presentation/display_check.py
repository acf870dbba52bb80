"""The display check: which eye sees what, the alternation on every refresh, and the record of passed checks.

:func:`display_check` shows a large L to the left eye and R to the right (the experimenter
answers Y, or N if they are swapped or both seen), then alternates a thaumatrope test pattern
(:func:`test_pattern`) on every refresh and returns its flip statistics; :func:`check_verdict`
judges them. Passed display checks are recorded in ``display-checks.json`` under
``$THAUMATROPE_CONFIG`` (default ``~/.config/thaumatrope``), keyed by mode and machine (host,
monitor, GL renderer); ``run`` refuses a person's session in a mode without one
(:func:`passed_check`), and every trial row carries the verdict it relied on
(:func:`display_check_verdict`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from data_schema import validate
from renderer.thaumatrope import interleave
from study.presentation.compose import FrameStats, Layout, eye_lines, frame_stats, retarget_scanlines
from study.presentation.display import Window
from study.presentation.text import glued, text_screen
from thaumatrope.errors import InputError, one_line
from thaumatrope.output import write_atomically

#: The question under the eye letters; each answer one phrase, never split across lines.
EYES_QUESTION = (
    f"{glued('Left eye: L only.')} {glued('Right eye: R only.')}\n"
    f"Experimenter: {glued('Y = right,')} {glued('N = wrong (swapped or both)')}"
)


def eye_letters(size: tuple[int, int]) -> dict[str, np.ndarray]:
    """A large ``L`` for the left eye and ``R`` for the right (uint8 RGB, ``size`` rows x columns)."""
    letters = {}
    for eye, letter in (("left", "L"), ("right", "R")):
        screen = text_screen(letter, size, font_px=max(24, size[0] // 2))
        letters[eye] = np.ascontiguousarray(screen[..., :3] * (screen[..., 3:] / 255.0)).astype(np.uint8)
    return letters


def test_pattern(size: tuple[int, int], period: int = 3, feature_rows: int = 1) -> list[np.ndarray]:
    """A thaumatrope pair on a grey ramp: frame 1 has white lines on the pattern's rows, frame 2 the rest."""
    rows, columns = size
    ramp = np.broadcast_to(np.linspace(0.2, 0.6, columns)[None, :, None], (rows, columns, 3))
    feature = np.ones((rows, columns, 3))
    return [np.rint(f * 255).astype(np.uint8) for f in interleave(ramp, feature, period, feature_rows)]


def display_check(window: Window, seconds: float) -> tuple[bool, FrameStats]:
    """Which eye sees what (the experimenter answers Y or N), then ``seconds`` of alternation; its flip statistics."""
    view = window.view
    letters = eye_letters(view)
    pair = (window.texture(letters["left"]), window.texture(letters["right"]))
    ask = window.texture(text_screen(EYES_QUESTION, view, "bottom"))
    confirmed = None
    window.draw(pair, ask)
    onset = window.flip()
    while confirmed is None:
        window.draw(pair, ask)
        window.flip()
        for key in window.take_keys():
            # never a key queued before the question
            if key.time_s >= onset and not key.repeat and key.name in ("y", "n", "escape"):
                confirmed = key.name == "y"
    size = (min(view[0], 480), min(view[1], 640))
    lines = eye_lines(window.layout, window.framebuffer, size[0])
    frames = {eye: retarget_scanlines(test_pattern(size), lines[eye], 3, 1) for eye in ("left", "right")}
    pairs = [(window.texture(frames["left"][i]), window.texture(frames["right"][i])) for i in range(2)]
    flips = [window.flip()]
    while flips[-1] < flips[0] + seconds:
        window.draw(pairs[len(flips) % 2])
        flips.append(window.flip())
    window.take_keys()
    return confirmed, frame_stats(flips, float(np.median(np.diff(flips))))


def check_verdict(
    eyes_confirmed: bool,
    frames: int,
    dropped: int,
    refresh_issue: str | None,
    override_refresh: bool,
    refresh_hz: float,
) -> tuple[bool, str]:
    """The display check's verdict and its words: eyes confirmed, at most 1% of the frames dropped
    (at least one allowed), and a refresh fit for the alternation.

    A FAILED verdict names every criterion that failed. A refresh the experimenter overrode never
    reads plain PASSED: it reads ``PASSED (refresh overridden at 52.7 Hz)``, and that verdict is
    what the trial rows of a session that relies on the check carry.

    >>> check_verdict(True, 600, 0, "vsync is not in effect", True, 52.7)
    (True, 'PASSED (refresh overridden at 52.7 Hz)')
    >>> check_verdict(False, 600, 9, None, False, 60.0)[1]
    'FAILED: eyes not confirmed (N or Escape: swapped or both); 9 dropped frames of 600, over the 6 allowed (1%)'
    """
    allowed = max(1, frames // 100)
    failed = []
    if not eyes_confirmed:
        failed.append("eyes not confirmed (N or Escape: swapped or both)")
    if dropped > allowed:
        failed.append(f"{dropped} dropped frames of {frames}, over the {allowed} allowed (1%)")
    if refresh_issue is not None and not override_refresh:
        failed.append(f"refresh: {refresh_issue}")
    if failed:
        return False, "FAILED: " + "; ".join(failed)
    if refresh_issue is not None:
        return True, f"PASSED (refresh overridden at {refresh_hz:.1f} Hz)"
    return True, "PASSED"


def display_check_verdict(check: dict | None, refresh_override: str | None, refresh) -> str:
    """What every trial row of a session says of its display check: the check's verdict (``PASSED``,
    ``PASSED (refresh overridden at 52.7 Hz)``), ``skipped``; never plain ``PASSED`` when this run
    overrode the refresh."""
    if check is None:
        verdict = "skipped"
    elif "verdict" in check:
        verdict = check["verdict"]
    elif check["overrides"].get("refresh"):  # a record without its verdict: read from what it holds
        verdict = f"PASSED (refresh overridden at {check['refresh']['measured_hz']:.1f} Hz)"
    else:
        verdict = "PASSED"
    if refresh_override is not None and "overridden" not in verdict:
        verdict += f"; refresh overridden in this run at {refresh.measured_hz:.1f} Hz"
    return verdict


def checks_path() -> Path:
    """``$THAUMATROPE_CONFIG/display-checks.json`` (default ``~/.config/thaumatrope``)."""
    root = Path(os.environ.get("THAUMATROPE_CONFIG", Path.home() / ".config" / "thaumatrope"))
    return root / "display-checks.json"


def load_checks() -> dict:
    """Every recorded check, keyed ``"MODE @ MACHINE"``; InputError naming the file when it is not such a record."""
    path = checks_path()
    if not path.is_file():
        return {}
    advice = "delete it and rerun display-check"
    try:
        checks = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as error:  # ValueError: not UTF-8, not JSON
        raise InputError(one_line(f"{path}: unreadable display-check record ({error}); {advice}")) from None
    try:
        validate(
            checks, "display_checks", f"{path}: unreadable display-check record"
        )  # data_schema/display_checks.schema.json
    except InputError as error:
        raise InputError(one_line(f"{error}; {advice}")) from None
    return checks


def record_check(layout: Layout, machine: str, result: dict) -> Path:
    """Store a display check's result (replacing the previous one of this mode and machine), atomically."""
    checks = load_checks()
    checks[f"{layout.describe()} @ {machine}"] = result
    return write_atomically(checks_path(), json.dumps(checks, indent=2, sort_keys=True) + "\n")


def passed_check(layout: Layout, machine: str) -> dict | None:
    """The recorded check of this mode on this machine, if it passed."""
    result = load_checks().get(f"{layout.describe()} @ {machine}")
    return result if result and result.get("passed") else None
