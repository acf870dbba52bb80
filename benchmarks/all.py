"""Every benchmark, one after another: ``python -m benchmarks.all [--quick]`` (``make bench``).

Each benchmark runs in its own process (``python -m benchmarks.<name>``), so that the GL
contexts, EGL displays and peak memory of one cannot disturb the next; the presenter's frame
cost runs under ``xvfb-run``. Every one writes its CSV (and charts) to ``results/``; this
command prints their output as it comes and, at the end, which succeeded and how long each
took. A benchmark that fails does not stop the others; the exit code is 1 if any failed.

Only the benchmarks that answer the paper and the users run here; the GL-tuning tools of
``benchmarks.dev`` (throughput, control flow, samples, efficiency, revisions) measure the
caster's shader against this machine's GL, matter only to whoever changes that shader, and are
run by hand (``python -m benchmarks.dev.<name>``).
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
import time

#: (module, takes --quick, needs a display) in the order they run.
BENCHMARKS = (
    ("run", True, False),          # ours beside VTK FP, VTK GPU and vispy on the four scans
    ("accuracy", True, False),     # speed against accuracy to a float64 reference
    ("stimulus_cost", True, False),  # the whole thaumatrope stimulus against two peer eyes
    ("table1", True, False),       # the paper's Table 1 on the shipped scenes
    ("tuning", True, False),       # tuned sampling against the sampling before tuning, shipped scenes
    ("scale", True, False),        # volumes 64^3..512^3, images 256x192..1920x1080
    ("failures", True, False),     # where methods fail
    ("frame_cost", False, True),   # one presented frame
    ("key_latency", True, True),   # how late each key backend stamps a key
    ("clocks", True, False),       # GetSecs, the wall, monotonic and LSL clocks against the flips'
)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks named (all by default) and summarise."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.all", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="each benchmark's quick variant (minutes in all)")
    parser.add_argument("--only", nargs="+", choices=[name for name, _, _ in BENCHMARKS], help="run these only")
    args = parser.parse_args(argv)
    summary = []
    for name, has_quick, needs_display in BENCHMARKS:
        if args.only and name not in args.only:
            continue
        command = [sys.executable, "-m", f"benchmarks.{name}"] + (["--quick"] if args.quick and has_quick else [])
        if needs_display:
            if shutil.which("xvfb-run") is None:
                summary.append((name, "skipped: xvfb-run is not installed (apt-get install xvfb)", 0.0))
                continue
            command = ["xvfb-run", "-a", *command]
        print(f"\n=== {shlex.join(command)}", flush=True)
        start = time.perf_counter()
        code = subprocess.call(command)
        summary.append((name, "ok" if code == 0 else f"failed (exit {code})", time.perf_counter() - start))
    print("\nbenchmark        result   seconds")
    for name, result, seconds in summary:
        print(f"{name:15}  {result:7}  {seconds:7.0f}")
    return 0 if all(result in ("ok",) or result.startswith("skipped") for _, result, _ in summary) else 1


if __name__ == "__main__":
    raise SystemExit(main())
