"""How the clocks a session can be aligned by relate to the flips' clock (``glfw.get_time``).

``python -m benchmarks.clocks [--seconds 10] [--quick]`` (``--quick``: 1 s; needs no display).
Every 50 ms for ``--seconds``, each clock is read between two reads of glfw's clock, five times,
and the narrowest bracket gives its offset from glfw's clock and the offset's uncertainty
(half the bracket; :func:`study.presentation.clock.clock_offset`). Printed per clock: the
median offset, how far the offset moved over the run (max - min: a drift or a step), and the
median uncertainty. The clocks: Psychtoolbox's ``GetSecs`` (its keyboard queue's stamps),
``time.time`` (the wall clock, UTC), ``time.monotonic``, ``time.perf_counter`` and LSL's
``local_clock``. A clock whose offset does not move is the same clock as glfw's, shifted.
"""

from __future__ import annotations

import argparse
import time

import glfw
import numpy as np

from study.presentation.clock import clock_offset


def clocks() -> dict[str, object]:
    """The clocks to compare, by name (those whose package loads)."""
    found: dict[str, object] = {}
    try:
        from psychtoolbox import GetSecs

        found["psychtoolbox GetSecs"] = GetSecs
    except (ImportError, OSError) as error:
        print(f"psychtoolbox GetSecs: not compared ({error})")
    found["time.time"] = time.time
    found["time.monotonic"] = time.monotonic
    found["time.perf_counter"] = time.perf_counter
    try:
        import pylsl

        found["pylsl.local_clock"] = pylsl.local_clock
    except (ImportError, RuntimeError) as error:
        print(f"pylsl.local_clock: not compared ({error})")
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to sample (default 10 s)")
    parser.add_argument("--quick", action="store_true", help="1 s")
    args = parser.parse_args()
    seconds = 1.0 if args.quick else args.seconds
    glfw.ERROR_REPORTING = "ignore"
    glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_NULL)  # the timer, no display
    if not glfw.init():
        raise SystemExit(f"clocks: glfw does not start ({glfw.get_error()[1]})")
    try:
        found = clocks()
        samples: dict[str, list[tuple[float, float]]] = {name: [] for name in found}
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for name, clock in found.items():
                samples[name].append(clock_offset(glfw.get_time, clock))
            time.sleep(0.05)
    finally:
        glfw.terminate()
    print(f"clock minus glfw.get_time, {len(next(iter(samples.values())))} samples over {seconds:g} s")
    for name, values in samples.items():
        offsets, uncertainties = np.asarray(values).T
        print(f"  {name:21s} median {np.median(offsets):+.6f} s, moved {np.ptp(offsets) * 1e6:7.2f} us, "
              f"uncertainty median {np.median(uncertainties) * 1e6:.2f} us")  # fmt: skip


if __name__ == "__main__":
    main()
