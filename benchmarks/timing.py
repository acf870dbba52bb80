"""What every benchmark times and prints the same way: round-robin timing, its command line, machine facts.

Kept free of GL, VTK and vispy imports, so that any benchmark (and its child processes) can use it.
"""

from __future__ import annotations

import csv
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

#: Where every benchmark writes its CSV files and charts (git-ignored).
RESULTS = Path(__file__).resolve().parent.parent / "results"


def time_round_robin(
    renderers: dict[str, Callable[[], np.ndarray]], repeats: int,
) -> tuple[dict[str, np.ndarray], dict[str, list[float]], dict[str, list[float]]]:
    """Each renderer's warm-up image, then ``repeats`` timed calls taken in turn (wall and CPU ms).

    Round-robin (ours, peer 1, peer 2, ours, ...) so that swings in the machine's load hit all
    renderers alike; CPU time is the process's, all threads.
    """
    images = {key: render() for key, render in renderers.items()}
    wall: dict[str, list[float]] = {key: [] for key in renderers}
    cpu: dict[str, list[float]] = {key: [] for key in renderers}
    for _ in range(repeats):
        for key, render in renderers.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            render()
            wall[key].append(1000.0 * (time.perf_counter() - start))
            cpu[key].append(1000.0 * (time.process_time() - start_cpu))
    return images, wall, cpu


def write_rows(path: Path, rows: list[dict]) -> Path:
    """``rows`` as a CSV file at ``path`` (a column per key, in first-seen order), its folder made."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(dict.fromkeys(key for row in rows for key in row)))
        writer.writeheader()
        writer.writerows(rows)
    return path


def command_line(module: str, argv: Sequence[str] | None) -> str:
    """The command that reruns ``python -m module`` with these arguments, as recorded with results."""
    arguments = sys.argv[1:] if argv is None else list(argv)
    return shlex.join([os.path.relpath(sys.executable), "-m", module, *arguments])


def print_facts(facts: dict[str, str]) -> None:
    """Machine facts, one per line, aligned."""
    for key, value in facts.items():
        print(f"{key:>17}: {value}", flush=True)


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def cpu_jiffies() -> np.ndarray | None:
    """Machine-wide CPU time so far (user, nice, system, idle, iowait, irq, softirq, steal)."""
    try:
        return np.array(Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9], dtype=np.int64)
    except (OSError, ValueError):
        return None


def steal_share(before: np.ndarray | None, after: np.ndarray | None) -> str:
    """Share of CPU time the hypervisor took between two :func:`cpu_jiffies` readings."""
    if before is None or after is None or (after - before).sum() <= 0:
        return "unknown"
    spent = after - before
    return f"{100.0 * spent[7] / spent.sum():.0f}%"
