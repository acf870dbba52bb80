"""Memory estimated before a large allocation: a request the machine cannot hold is refused in one line.

The estimates are peak bytes per voxel and per pixel measured with ``tracemalloc``, rounded
up: a phantom takes at most 37 bytes per voxel while it is computed (machined part at 64^3;
float64 fields) and its windowed copy 8 more; a stimulus (``build_stimulus``, the difference
between 256x192 and 768x576 pixels) 134 bytes per pixel in the thaumatrope condition (both
eyes, every intermediate image), 84 in the traditional one.

>>> require_memory(1024, "a test")  # a kilobyte fits anywhere
"""

from __future__ import annotations

import os

from thaumatrope.errors import InputError

#: Peak bytes per voxel of a phantom volume, computed and windowed.
PHANTOM_BYTES_PER_VOXEL = 48
#: Peak bytes per pixel of a stimulus (the thaumatrope condition's, the largest), both eyes.
STIMULUS_BYTES_PER_PIXEL = 160


def available_bytes() -> int | None:
    """Memory this machine can give now (Linux ``MemAvailable``; else free physical pages), or None if unknown."""
    try:
        with open("/proc/meminfo") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def gib(nbytes: float) -> str:
    """``nbytes`` as GiB with two decimals."""
    return f"{nbytes / 2**30:.2f} GiB"


def require_memory(nbytes: int, what: str) -> None:
    """Refuse ``what`` (e.g. "scene.toml: a 1024x1024x1024 phantom") when its estimated
    ``nbytes`` exceed the memory available, naming both."""
    available = available_bytes()
    if available is not None and nbytes > available:
        raise InputError(f"{what} needs about {gib(nbytes)} of memory; this machine has {gib(available)} available")
