"""CPU time of one presented frame: compose prepared textures, swap, timestamp, poll (target < 1 ms).

Run under a display (``Xvfb :99 & DISPLAY=:99``): ``python -m benchmarks.frame_cost [--mode rows]``.
Prints the median per-frame times of the main thread: the bookkeeping and draw submission before
the swap, and the whole frame (with the swap, which on llvmpipe includes software rasterising
and the copy to the X server); wall time beside CPU time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from study.presentation.compose import Layout, frame_stats
from study.presentation.display import Window
from thaumatrope.errors import InputError


def main() -> None:
    """Alternate a prepared thaumatrope pair for ``--frames`` frames and report the costs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", default="mono")
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--size", default="1024x768", help="window size WxH")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    window = Window(Layout(args.mode), size=(width, height))
    try:
        rng = np.random.default_rng(0)
        frames = [
            rng.integers(
                0,
                256,
                (min(height, 768), min(width, 1024) // 2 * 2 // (2 if "side" in args.mode else 1), 3),
                dtype=np.uint8,
            )
            for _ in range(2)
        ]
        pairs = [(window.texture(f), window.texture(f)) for f in frames]
        overlay = window.texture(np.zeros((*window.view, 4), np.uint8))
        before, whole, wall, flips = [], [], [], []
        for index in range(args.frames):
            cpu0, wall0 = time.thread_time(), time.perf_counter()
            window.draw(pairs[index % 2], overlay)
            before.append(time.thread_time() - cpu0)
            flips.append(window.flip())
            whole.append(time.thread_time() - cpu0)
            wall.append(time.perf_counter() - wall0)
        stats = frame_stats(flips)
        print(f"{args.mode} {width}x{height} on {window.renderer()}, {args.frames} frames")
        print(f"  bookkeeping + draw submission (main-thread CPU): median {np.median(before) * 1e3:.3f} ms")
        print(f"  whole frame incl. swap + glFinish (main-thread CPU): median {np.median(whole) * 1e3:.3f} ms")
        print(f"  whole frame wall time: median {np.median(wall) * 1e3:.3f} ms; flip rate {1 / stats.period_s:.0f} Hz")
    finally:
        window.close()


if __name__ == "__main__":
    try:
        main()
    except InputError as error:  # no display: say so in one line (run it under xvfb-run -a)
        raise SystemExit(f"frame_cost: {error}") from None
