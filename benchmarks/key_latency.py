"""How late a key's stamp is, for each key backend: synthetic X key events (XTest, as xdotool sends them)
against the stamps the window gives them.

Run under a display (``xvfb-run -a .venv/bin/python -m benchmarks.key_latency [--keys 40]``; ``--quick``:
5 keys). A 320x240 mono window flips at a software-paced 60 Hz (Xvfb has no vsync), as ``run
--override-refresh`` does. A second thread sends ``--keys`` presses of ``a`` at random
intervals (50-200 ms) with the XTest extension (``XTestFakeKeyEvent``, the request ``xdotool
key`` makes) on its own X connection, reading ``glfw.get_time()`` just before the request (t0)
and just after ``XSync`` returned (t1): the X server had the event between the two (t1 - t0 is
printed). The window stamps each key on the flips' clock; the stamp minus t1 is a lower bound
of its lateness, the stamp minus t0 an upper bound. One flip loop per backend
(:mod:`study.presentation.keys`), as the presenter runs them:

- ``psychtoolbox KbQueue``: PsychHID's keyboard queue, the X server's time of each event;
- ``glfw key callback``: stamped when glfw hands the event over (events polled before and after
  each swap, and waited for during the paced wait).

Prints the median and maximum of each bound per backend and the difference of the medians. The
latency from a keyboard to the X server (USB polling, the kernel) is not measurable here.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import os
import subprocess
import threading
import time

import glfw
import numpy as np

from study.presentation.compose import Layout
from study.presentation.display import Window
from thaumatrope.errors import InputError


class KeySender:
    """Key presses through XTest on a connection of its own (libX11, libXtst through ctypes)."""

    def __init__(self, display: str) -> None:
        self.x11 = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
        self.xtst = ctypes.CDLL(ctypes.util.find_library("Xtst") or "libXtst.so.6")
        self.x11.XOpenDisplay.restype = ctypes.c_void_p
        self.x11.XStringToKeysym.restype = ctypes.c_ulong
        for function in (
            self.x11.XKeysymToKeycode,
            self.x11.XSync,
            self.x11.XCloseDisplay,
            self.xtst.XTestFakeKeyEvent,
        ):
            function.argtypes = None
        self.connection = ctypes.c_void_p(self.x11.XOpenDisplay(display.encode()))
        if not self.connection:
            raise SystemExit(f"key_latency: cannot open display {display}")
        self.code = self.x11.XKeysymToKeycode(self.connection, ctypes.c_ulong(self.x11.XStringToKeysym(b"a")))

    def press(self) -> tuple[float, float]:
        """Press and release ``a``; glfw's time before the request and after the server has it."""
        before = glfw.get_time()
        self.xtst.XTestFakeKeyEvent(self.connection, self.code, 1, ctypes.c_ulong(0))
        self.x11.XSync(self.connection, 0)
        after = glfw.get_time()
        self.xtst.XTestFakeKeyEvent(self.connection, self.code, 0, ctypes.c_ulong(0))
        self.x11.XSync(self.connection, 0)
        return before, after

    def close(self) -> None:
        self.x11.XCloseDisplay(self.connection)


def measure(window: Window, keys: int, seed: int) -> np.ndarray:
    """``(keys, 3)``: each key's stamp minus t1, its stamp minus t0, and t1 - t0, seconds."""
    window.pace(60.0)
    sent: list[tuple[float, float]] = []
    rng = np.random.default_rng(seed)
    sender = KeySender(os.environ["DISPLAY"])

    def send() -> None:
        for pause in rng.uniform(0.05, 0.2, keys):
            time.sleep(pause)
            sent.append(sender.press())

    thread = threading.Thread(target=send)
    window.take_keys()
    thread.start()
    stamps: list[float] = []
    deadline = time.monotonic() + keys * 1.0 + 10
    try:
        while (thread.is_alive() or len(stamps) < len(sent)) and time.monotonic() < deadline:
            window.draw(None)
            window.flip()
            stamps += [k.time_s for k in window.take_keys() if k.name == "a" and not k.repeat]
        thread.join()
    finally:
        sender.close()
    if len(stamps) != len(sent):
        raise SystemExit(f"key_latency: {len(sent)} keys sent, {len(stamps)} stamped: is the window focused?")
    times, stamped = np.asarray(sent), np.asarray(stamps)
    return np.stack([stamped - times[:, 1], stamped - times[:, 0], times[:, 1] - times[:, 0]], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--keys", type=int, default=40, help="key presses per backend (default 40)")
    parser.add_argument("--quick", action="store_true", help="5 key presses per backend")
    args = parser.parse_args()
    keys = 5 if args.quick else args.keys
    results = {}
    for name, backend in (("psychtoolbox KbQueue", "psychtoolbox"), ("glfw key callback", "glfw")):
        window = Window(Layout("mono"), size=(320, 240), key_backend=backend)
        try:
            subprocess.run(
                ["xdotool", "search", "--sync", "--onlyvisible", "--name", "thaumatrope", "windowfocus", "--sync"],
                check=True,
                timeout=30,
                capture_output=True,
            )
            renderer = window.renderer()
            results[name] = measure(window, keys, seed=1)
        finally:
            window.close()
    print(f"key stamp lateness, {keys} XTest keys per backend, 60 Hz paced mono window on {renderer}")
    for name, late in results.items():
        low, high, sending = late[:, 0] * 1e3, late[:, 1] * 1e3, late[:, 2] * 1e3
        print(f"  {name:21s} stamp - t1: median {np.median(low):6.2f} ms, max {low.max():6.2f} ms; "
              f"stamp - t0: median {np.median(high):6.2f} ms, max {high.max():6.2f} ms (t1 - t0: median "
              f"{np.median(sending):.2f} ms)")  # fmt: skip
    queue, callback = (np.median(r[:, 0]) for r in results.values())
    print(f"  median stamp - t1, glfw key callback minus psychtoolbox KbQueue: {(callback - queue) * 1e3:.2f} ms")


if __name__ == "__main__":
    try:
        main()
    except InputError as error:  # no display: say so in one line (run it under xvfb-run -a)
        raise SystemExit(f"key_latency: {error}") from None
