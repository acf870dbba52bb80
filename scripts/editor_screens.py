"""Drive ``thaumatrope edit`` under Xvfb with xdotool, as a person would, and take screenshots of
each panel in use: a starting scene from a scan (``edit --new``), a transfer-function point
dragged, the view turned, two probes clicked, a cut plane added (and undone), the three
conditions, saved.

    .venv/bin/python scripts/editor_screens.py [--out docs/screens]

The scan is a phantom this script writes (NIfTI, 0.5 x 0.5 x 0.6 mm voxels: a translucent shell
around an opaque core, in noise), not one of the shared scans. The window finds its controls by
the layout file it writes (``THAUMATROPE_EDITOR_LAYOUT``); ``EditorDriver`` is also what the
editor's tests drive it with.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
THAUMATROPE = str(Path(sys.executable).with_name("thaumatrope"))


def xdotool(*args: str) -> str:
    """Run xdotool; its output."""
    return subprocess.run(["xdotool", *args], check=True, timeout=60, capture_output=True, text=True).stdout


def write_tooth(path: Path, size: int = 96) -> Path:
    """A two-material phantom as NIfTI: values 400 (shell, radius 0.8) and 1200 (core, radius 0.45) in
    unit noise, anisotropic voxels 0.5 x 0.5 x 0.6 mm."""
    import nibabel

    axis = np.linspace(-1.0, 1.0, size)
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    radius = np.sqrt(x**2 + y**2 + z**2)
    values = np.random.default_rng(0).standard_normal((size, size, size)).astype(np.float32)
    values[radius < 0.8] += 400.0
    values[radius < 0.45] += 800.0
    nibabel.save(nibabel.Nifti1Image(values.transpose(2, 1, 0), np.diag([0.5, 0.5, 0.6, 1.0])), str(path))
    return path


class EditorDriver:
    """One ``thaumatrope edit`` window, started on ``scene`` and driven through its layout file."""

    def __init__(self, scene: Path, folder: Path, env: dict | None = None) -> None:
        self.layout_path = folder / "editor-layout.json"
        self.layout_path.unlink(missing_ok=True)
        self.process = subprocess.Popen(
            [THAUMATROPE, "edit", str(scene)],
            env={**(env or os.environ), "THAUMATROPE_EDITOR_LAYOUT": str(self.layout_path)},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.wait(lambda layout: layout["full_resolution"] and layout["conditions"], 180)
        self.window = xdotool("search", "--sync", "--onlyvisible", "--name", "thaumatrope edit").split()[0]
        shell = dict(re.findall(r"(\w+)=(\d+)", xdotool("getwindowgeometry", "--shell", self.window)))
        self.origin = np.array([int(shell["X"]), int(shell["Y"])])
        # The keyboard focus, given once (no window manager hands it over): a focus change clears ImGui's
        # key state, and one arriving with a key press would swallow it.
        xdotool("windowfocus", "--sync", self.window)
        time.sleep(0.5)
        self.size = (int(shell["WIDTH"]), int(shell["HEIGHT"]))

    def layout(self) -> dict:
        """What the window last wrote: where its controls are, and what the scene holds."""
        if self.process.poll() is not None:
            raise RuntimeError(f"the editor exited ({self.process.returncode}): {self.process.stderr.read()}")
        try:
            return json.loads(self.layout_path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {"full_resolution": False, "conditions": [], "rects": {}}

    def wait(self, until: Callable[[dict], object], timeout: float = 60) -> dict:
        """Poll the layout until ``until`` holds (or fail after ``timeout`` seconds)."""
        deadline = time.monotonic() + timeout
        while True:
            layout = self.layout()
            if until(layout):
                return layout
            if time.monotonic() > deadline:
                raise TimeoutError(f"the editor never reached the state asked for; last layout: {layout}")
            time.sleep(0.2)

    def settled(self, timeout: float = 120) -> dict:
        """Wait until the scene is shown at full resolution with its conditions and probe verdict."""
        return self.wait(
            lambda layout: layout["full_resolution"] and layout["conditions"] and layout["probe_verdict"] is not None,
            timeout,
        )

    def centre(self, name: str) -> np.ndarray:
        """Screen position of the middle of control ``name``."""
        x0, y0, x1, y1 = self.layout()["rects"][name]
        return self.origin + np.array([(x0 + x1) / 2, (y0 + y1) / 2])

    def screen(self, window_xy) -> np.ndarray:
        """A point of the window (its own pixels) on the screen."""
        return self.origin + np.asarray(window_xy, dtype=float)

    def click(self, xy) -> None:
        xdotool("mousemove", str(int(xy[0])), str(int(xy[1])))
        time.sleep(0.3)
        xdotool("click", "1")
        time.sleep(0.3)

    def drag(self, start, end, steps: int = 6) -> None:
        """Press at ``start``, move to ``end`` in ``steps`` (a frame each), release."""
        xdotool("mousemove", str(int(start[0])), str(int(start[1])))
        time.sleep(0.3)
        xdotool("mousedown", "1")
        time.sleep(0.3)
        for k in range(1, steps + 1):
            point = np.asarray(start) + (np.asarray(end) - np.asarray(start)) * k / steps
            xdotool("mousemove", str(int(round(point[0]))), str(int(round(point[1]))))
            time.sleep(0.4)
        xdotool("mouseup", "1")
        time.sleep(0.4)

    def key(self, chord: str, until: Callable[[dict], object] | None = None, presses: int = 3) -> dict:
        """Type ``chord`` into the editor; with ``until``, press again (at most ``presses`` times, 10 s apart)
        until the layout shows its effect. Under heavy load an XTEST key press now and then never reaches the
        window (seen in about one run of the editor's tests in six on two shared cores), so a test that
        waits for a key's effect presses again rather than fail on the harness."""
        for _ in range(presses if until else 1):
            xdotool("key", chord)
            time.sleep(0.4)
            if until is None:
                return self.layout()
            try:
                return self.wait(until, 10)
            except TimeoutError:
                continue
        return self.wait(until, 1)

    def set_pick_depth(self, value: float) -> None:
        """Type ``value`` into the pick-depth slider (Ctrl+click makes an ImGui slider a text field)."""
        centre = self.centre("pick depth")
        xdotool("mousemove", str(int(centre[0])), str(int(centre[1])))
        xdotool("keydown", "ctrl", "click", "1", "keyup", "ctrl")
        xdotool("key", "ctrl+a")
        xdotool("type", f"{value:.2f}")
        xdotool("key", "Return")
        self.wait(lambda layout: abs(layout.get("pick_opacity", -1) - value) < 1e-6)

    def place_probes(self, red, green, depths: tuple[float, float] = (0.3, 0.4)) -> None:
        """Click the red probe at window point ``red`` and the green one at ``green``, each picked where
        the opacity in front of it reaches its depth (the green one deeper: the red is nearer)."""
        for colour, point, depth in (("red", red, depths[0]), ("green", green, depths[1])):
            self.click(self.centre(f"tool {colour}"))
            self.set_pick_depth(depth)
            self.click(self.screen(point))
            self.wait(lambda layout, colour=colour: layout["status"].startswith(f"{colour} probe placed"))

    def grab(self):
        """The window as the X server shows it (PIL image), two frames after the layout last written."""
        from PIL import ImageGrab

        shown = self.layout()["frame"]
        self.wait(lambda layout: layout["frame"] >= shown + 2)

        x, y = self.origin
        return ImageGrab.grab(bbox=(x, y, x + self.size[0], y + self.size[1]), xdisplay=os.environ["DISPLAY"])

    def close(self) -> tuple[str, str]:
        """Close the window (as its close button does); its stdout and stderr."""
        if self.process.poll() is None:
            xdotool("windowclose", self.window)
            try:
                return self.process.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
        return self.process.communicate()


def start_scene(folder: Path) -> Path:
    """``edit --new`` on a phantom scan written into ``folder``; the scene file."""
    scan = write_tooth(folder / "tooth.nii.gz")
    scene = folder / "tooth.toml"
    subprocess.run([THAUMATROPE, "edit", "--new", str(scan), "--out", str(scene), "--no-window"], check=True)
    return scene


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "screens")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    server = subprocess.Popen(["Xvfb", ":57", "-screen", "0", "1280x900x24", "-nolisten", "tcp", "-noreset"])
    os.environ["DISPLAY"] = ":57"
    time.sleep(1.0)
    try:
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            driver = EditorDriver(start_scene(folder), folder)
            driver.grab().save(args.out / "editor-start.png")
            points = driver.layout()["points"]
            driver.drag(driver.screen(points[4]), driver.screen(points[4]) + [0, 60])
            driver.settled()
            driver.grab().save(args.out / "editor-transfer-function.png")
            driver.drag(driver.centre("render"), driver.centre("render") + [60, -20])
            driver.settled()
            driver.grab().save(args.out / "editor-view.png")
            render = np.array(driver.layout()["rects"]["render"])
            driver.place_probes(render[:2] + [256, 192], render[:2] + [266, 192])
            driver.settled()
            driver.grab().save(args.out / "editor-probes.png")
            driver.click(driver.centre("add cut"))
            driver.settled()
            driver.grab().save(args.out / "editor-cut.png")
            driver.key("ctrl+z", lambda layout: layout["status"] == "undone")
            driver.key("ctrl+s", lambda layout: layout["status"].startswith(("saved", "not saved")))
            driver.grab().save(args.out / "editor-saved.png")
            driver.close()
    finally:
        server.terminate()
    for name in ("start", "transfer-function", "view", "probes", "cut", "saved"):
        print(args.out / f"editor-{name}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
