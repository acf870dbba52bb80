"""Seconds from ``thaumatrope run`` to the first instruction screen of a prepared study (goal: under 5 s).

Run under a display: ``xvfb-run -a -s "-screen 0 1280x1024x24" python -m benchmarks.time_to_first_screen``.
With a private stimulus cache and display-check record, it prepares ``protocols/demo.toml``
(``thaumatrope prepare``, timed too), then starts ``thaumatrope run`` for a new participant
``--repeats`` times: the first screen with text (the window's first frame, within 0.5 s) and the
instruction screen (the session recorded in the database, and more lit pixels on the X screen
than 1.5 times any waiting screen's text) are timed from the start of the process, with the
CPU time ``run`` used until then (all its threads): on a shared, loaded machine the wall time
is mostly waiting for a core, the CPU time is not.
The window: mono, 1024x768, ``--override-refresh --skip-display-check`` (Xvfb has no vsync).
Writes ``results/bench_time_to_first_screen.csv``.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.timing import RESULTS, command_line, print_facts, write_rows

ROOT = Path(__file__).resolve().parent.parent
THAUMATROPE = str(Path(sys.executable).with_name("thaumatrope"))
PROTOCOL = ROOT / "protocols" / "demo.toml"
DISPLAY_ARGUMENTS = ["--display", "mono", "--window-size", "1024x768"]
#: What the window shows before the instructions (study/cli.py).
WAITING_TEXTS = ("Checking the display", "Starting")


def lit_pixels() -> int:
    """Pixels of the X screen brighter than mid grey."""
    from PIL import ImageGrab

    return int(np.count_nonzero(np.asarray(ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).convert("L")) > 128))


def waiting_limit() -> int:
    """1.5 times the lit pixels of the largest waiting screen (as the window draws it: 1024x768, mono)."""
    from study.presentation.text import text_screen

    return int(1.5 * max(np.count_nonzero(text_screen(t, (768, 1024))[..., 3] > 128) for t in WAITING_TEXTS))


def session_recorded(data: Path) -> bool:
    """Whether the presenter has recorded its session (it does so just before it draws the instructions)."""
    if not data.exists():
        return False
    try:
        connection = sqlite3.connect(f"file:{data}?mode=ro", uri=True, timeout=0.1)
        try:
            return bool(connection.execute("SELECT COUNT(*) FROM presentation_sessions").fetchone()[0])
        finally:
            connection.close()
    except sqlite3.Error:  # not created yet, or being written
        return False


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a running process, all its threads (``/proc/PID/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def one_start(env: dict, data: Path, limit: int, timeout_s: float = 120.0) -> dict:
    """Start a session; the seconds to its first text and to its instructions.

    A screen grab costs tens of milliseconds of CPU the measured process could use: the
    benchmark grabs every 0.5 s until the first text, then only polls the database (every 50 ms)
    until the session is recorded, and grabs again until the instruction screen is there.
    """
    command = [THAUMATROPE, "run", str(PROTOCOL), "--participant", "P01", "--data", str(data), *DISPLAY_ARGUMENTS,
               "--override-refresh", "--skip-display-check"]  # fmt: skip
    start = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    first_text = instructions = None
    try:
        while instructions is None and time.perf_counter() - start < timeout_s and process.poll() is None:
            if first_text is None:
                if lit_pixels() > 0:
                    first_text = time.perf_counter() - start
                time.sleep(0.5)
            elif not session_recorded(data):
                time.sleep(0.05)
            elif lit_pixels() > limit:
                instructions = time.perf_counter() - start
                cpu = cpu_seconds(process.pid)
    finally:
        process.kill()
        process.communicate(timeout=30)
    if instructions is None:
        raise SystemExit(f"no instruction screen within {timeout_s:.0f} s (exit {process.returncode})")
    return {"first_text_s": round(first_text, 2), "instructions_s": round(instructions, 2), "cpu_s": round(cpu, 2)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.time_to_first_screen", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--repeats", type=int, default=5, help="session starts timed (default 5)")
    parser.add_argument("--quick", action="store_true", help="2 starts")
    args = parser.parse_args(argv)
    if "DISPLAY" not in os.environ:
        raise SystemExit("no DISPLAY: run under xvfb-run -a (see the docstring)")
    repeats = 2 if args.quick else args.repeats
    with tempfile.TemporaryDirectory() as folder:
        env = {**os.environ, "THAUMATROPE_CACHE": f"{folder}/cache", "THAUMATROPE_CONFIG": f"{folder}/config"}
        start = time.perf_counter()
        prepared = subprocess.run(
            [THAUMATROPE, "prepare", str(PROTOCOL), *DISPLAY_ARGUMENTS], env=env, capture_output=True, text=True
        )
        prepare_s = time.perf_counter() - start
        if prepared.returncode != 0:
            raise SystemExit(prepared.stderr)
        print(prepared.stdout.strip())
        limit = waiting_limit()
        rows = [{"start": n + 1, **one_start(env, Path(folder) / f"run{n}.sqlite", limit)} for n in range(repeats)]
    for row in rows:
        row.update({"prepare_s": round(prepare_s, 1), "command": command_line("benchmarks.time_to_first_screen", argv)})
    path = write_rows(RESULTS / "bench_time_to_first_screen.csv", rows)
    instructions = [r["instructions_s"] for r in rows]
    first = [r["first_text_s"] for r in rows]
    print(f"prepare (8 stimuli, demo): {prepare_s:.1f} s")
    print(
        f"first text in the window: median {statistics.median(first):.2f} s (min {min(first):.2f}, max "
        f"{max(first):.2f})"
    )
    cpu = [r["cpu_s"] for r in rows]
    print(
        f"CPU time of run until then: median {statistics.median(cpu):.2f} s (all threads; a free machine adds the X "
        "server's share and the paced flips' waits)"
    )
    print(
        f"first instruction screen: median {statistics.median(instructions):.2f} s (min {min(instructions):.2f}, "
        f"max {max(instructions):.2f}) over {repeats} starts; goal under 5 s: "
        f"{'met' if max(instructions) < 5 else 'NOT met'}"
    )
    print_facts({"command": command_line("benchmarks.time_to_first_screen", argv), "results": str(path)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
