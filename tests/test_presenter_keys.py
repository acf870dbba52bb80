"""Psychtoolbox's keyboard queue against glfw's key callback, on the same xdotool keys, under Xvfb.

The window runs in a child process: PsychHID, once loaded, holds its X connection until its process exits,
and ends that process (exit 1) when the X server went first, as this test session's private Xvfb does.
"""

from __future__ import annotations

import json
import subprocess
import sys

from helpers import ROOT

from study.presentation.keys import KBQUEUE_BACKEND

#: Types each key with xdotool, reading glfw's clock before and after; then the flips until both backends have it.
TYPE_KEYS = """
import json, subprocess, sys, time
import glfw
from study.presentation.compose import Layout
from study.presentation.display import Window

window = Window(Layout("mono"), size=(64, 48), key_backend="psychtoolbox")  # InputError: psychtoolbox missing
subprocess.run(["xdotool", "search", "--sync", "--onlyvisible", "--name", "thaumatrope", "windowfocus", "--sync"],
               check=True, timeout=30, capture_output=True)
window.take_keys()
typed = []
for name in sys.argv[1:]:
    before = glfw.get_time()
    subprocess.run(["xdotool", "key", name], check=True, timeout=30)
    after = glfw.get_time()
    callback, queue = [], []
    deadline = time.monotonic() + 5
    while (not callback or not queue) and time.monotonic() < deadline:
        window.draw(None)
        window.flip()
        callback += window.keys  # the callback's, which take_keys drops where the queue serves
        queue += window.take_keys()
    typed.append({"before": before, "after": after, "queue": [(k.name, k.time_s) for k in queue],
                  "callback": [(k.name, k.time_s) for k in callback]})
print(json.dumps({"backend": window.key_backend, "typed": typed}))
window.close()
"""
KEYS = ("a", "3", "space", "Escape", "Return", "KP_Enter", "slash", "r")


def test_the_queue_names_keys_as_the_callback_does_and_stamps_them_while_the_x_server_had_them(xvfb):
    """Each key: one event from each backend, the same name; the queue's stamp (on the flips' clock) inside the
    xdotool call that sent it, and never after the callback's."""
    result = subprocess.run([sys.executable, "-c", TYPE_KEYS, *KEYS], capture_output=True, text=True, cwd=ROOT,
                            timeout=120)  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["backend"] == KBQUEUE_BACKEND
    names = {"a": "a", "3": "3", "space": "space", "Escape": "escape", "Return": "return", "KP_Enter": "return",
             "slash": "/", "r": "r"}  # fmt: skip
    for key, typed in zip(KEYS, report["typed"]):
        (queued,), (called,) = typed["queue"], typed["callback"]
        assert queued[0] == called[0] == names[key], (key, typed)
        assert typed["before"] <= queued[1] <= typed["after"] + 1e-3, (key, typed)
        assert queued[1] <= called[1] + 1e-3, (key, typed)
