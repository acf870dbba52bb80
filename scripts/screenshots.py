"""Screenshots of every screen a participant sees, taken under Xvfb from a real session driven by xdotool.

    .venv/bin/python scripts/screenshots.py [--out docs/screens]

Starts a private Xvfb, runs ``thaumatrope run`` on ``protocols/demo.toml`` with one practice trial
(with feedback) and a break after every two trials (a copy in a temporary folder), types the keys a
participant and the experimenter would, and saves each screen of the window as a PNG: instructions,
the practice trial (labelled) and its feedback, the end of practice, fixation, stimulus with the
rating prompt, the Escape dialog, the depth prompt, the break, the end screen, and the resume screen
of a second session; then the instructions and the rating prompt of ``protocols/demo_zh.toml``
(Chinese) and ``protocols/demo_ar.toml`` (Arabic). The window is 480x360 in ``mono`` mode
(``--override-refresh --skip-display-check``: Xvfb has no vsync).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from PIL import ImageGrab

ROOT = Path(__file__).resolve().parents[1]
THAUMATROPE = str(Path(sys.executable).with_name("thaumatrope"))
WINDOW = "480x360"


def xdotool(*args: str) -> str:
    """Run xdotool; its output."""
    return subprocess.run(["xdotool", *args], check=True, timeout=60, capture_output=True, text=True).stdout


def grab_window():
    """The thaumatrope window's pixels as the X server shows them (PIL image)."""
    window = xdotool("search", "--sync", "--onlyvisible", "--name", "thaumatrope").split()[0]
    shell = dict(re.findall(r"(\w+)=(\d+)", xdotool("getwindowgeometry", "--shell", window)))
    x, y, w, h = (int(shell[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))
    return ImageGrab.grab(bbox=(x, y, x + w, y + h), xdisplay=os.environ["DISPLAY"])


def study_protocol(folder: Path, extra: str, base: str = "demo") -> Path:
    """``protocols/<base>.toml`` with ``extra`` TOML appended, its scene paths absolute, written into ``folder``."""
    text = (ROOT / f"protocols/{base}.toml").read_text().replace('"scenes/', f'"{ROOT / "protocols"}/scenes/')
    path = folder / f"{base}.toml"
    path.write_text(text + "\n" + extra)
    return path


def start(protocol: Path, participant: str, data: Path, env: dict, window: str = WINDOW) -> subprocess.Popen:
    """``thaumatrope run`` in a mono window, stimuli at 96x72; returns once the stimuli are ready."""
    command = [
        THAUMATROPE,
        "run",
        str(protocol),
        "--participant",
        participant,
        "--data",
        str(data),
        "--display",
        "mono",
        "--override-refresh",
        "--skip-display-check",
        "--stimulus-size",
        "96x72",
        "--window-size",
        window,
        "--override-brightness",
    ]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = process.stderr.readline()
    if "trials" not in line:
        process.kill()
        raise RuntimeError(f"thaumatrope run did not start: {line}{process.stderr.read()}")
    return process


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "screens")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    number = next(n for n in range(90, 200) if not Path(f"/tmp/.X{n}-lock").exists())
    server = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    os.environ["DISPLAY"] = f":{number}"
    time.sleep(1.0)
    try:
        with tempfile.TemporaryDirectory() as temporary:
            folder = Path(temporary)
            env = {
                **os.environ,
                "THAUMATROPE_CACHE": str(folder / "cache"),
                "THAUMATROPE_CONFIG": str(folder / "config"),
            }
            protocol = study_protocol(folder, "[practice]\ntrials = 1\nfeedback = true\n\n[breaks]\nevery = 2\n")
            data = folder / "study.sqlite"

            def shot(name: str, wait: float = 0.6) -> None:
                time.sleep(wait)
                grab_window().save(args.out / f"{name}.png", optimize=True)

            # A first session fills the stimulus cache and is aborted: a window whose process has rendered
            # offscreen (EGL) after opening it stays black under Xvfb, the stimuli ready or not.
            warm = start(protocol, "P00", folder / "warm.sqlite", env)
            time.sleep(1.0)
            xdotool("key", "Escape")
            time.sleep(0.5)
            xdotool("key", "y")
            warm.communicate(timeout=60)
            process = start(protocol, "P01", data, env)
            shot("instructions", 1.0)
            xdotool("key", "space")
            shot("practice", 1.0)  # the practice trial's stimulus and rating prompt, labelled
            xdotool("key", "3")
            time.sleep(0.3)
            xdotool("key", "r")
            shot("practice-feedback", 0.3)
            shot("practice-done", 1.2)
            xdotool("key", "space")
            shot("fixation", 0.15)
            shot("rating", 0.8)
            xdotool("key", "Escape")
            shot("escape-dialog", 0.5)
            xdotool("key", "n")  # go on: trial 1 again from its fixation
            time.sleep(1.0)
            xdotool("key", "3")
            shot("judgment", 0.4)
            xdotool("key", "g")
            time.sleep(1.0)
            xdotool("key", "2")
            time.sleep(0.3)
            xdotool("key", "r")
            shot("break")
            xdotool("key", "Escape")
            time.sleep(0.5)
            xdotool("key", "y")  # abort: the next session resumes at trial 3
            process.communicate(timeout=60)
            process = start(protocol, "P01", data, env)
            shot("resume", 1.0)
            xdotool("key", "space")
            for rating, judgment in [("1", "r"), ("5", "g")]:
                time.sleep(1.0)
                xdotool("key", rating)
                time.sleep(0.3)
                xdotool("key", judgment)
            shot("end")
            xdotool("key", "space")
            process.communicate(timeout=60)
            for language in ("zh", "ar"):  # the same study, its screens in Chinese and in Arabic
                process = start(study_protocol(folder, "", f"demo_{language}"), "P01", folder / f"{language}.db", env)
                shot(f"instructions-{language}", 1.0)
                xdotool("key", "space")
                shot(f"rating-{language}", 1.0)
                xdotool("key", "Escape")
                time.sleep(0.5)
                xdotool("key", "y")
                process.communicate(timeout=60)
    finally:
        server.terminate()
        server.wait(timeout=10)
    shown = lambda path: path.relative_to(ROOT) if path.is_relative_to(ROOT) else path  # --out may lie elsewhere
    print("\n".join(str(shown(path.resolve())) for path in sorted(args.out.glob("*.png"))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
