"""The session clock: the flips' clock (``glfw.get_time``) related to the monotonic clock, UTC and LSL.

Every time a session records (flips, key stamps, ``onset_s``) is on glfw's clock, which on Linux
is ``CLOCK_MONOTONIC`` less the time glfw started: ``time.monotonic`` and ``time.perf_counter``
read the same clock. A session's zero (:class:`SessionZero`) is the onset flip of its first
screen after the instructions or the resume screen; it is stored in UTC and on the monotonic
clock, so that a session can be aligned with other recordings of the same machine (EEG, eye
tracking; Lab Streaming Layer's ``local_clock`` is the monotonic clock too).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime


def clock_offset(reference: Callable[[], float], other: Callable[[], float], samples: int = 5) -> tuple[float, float]:
    """``other() - reference()`` at the same instant, and its uncertainty (s): ``other`` read between two
    reads of ``reference``, the narrowest of ``samples`` brackets kept, the offset taken at its middle.

    >>> offset, uncertainty = clock_offset(time.monotonic, lambda: time.monotonic() + 2.0)
    >>> abs(offset - 2.0) <= uncertainty + 1e-9
    True
    """
    best = (float("inf"), 0.0)
    for _ in range(samples):
        before = reference()
        value = other()
        after = reference()
        if after - before < best[0]:
            best = (after - before, value - (before + after) / 2)
    return best[1], best[0] / 2


@dataclass(frozen=True)
class SessionZero:
    """The zero of a session's clock (its ``onset_s`` 0) on the flips' clock, the monotonic clock and in UTC."""

    flip_clock_s: float
    monotonic_s: float
    utc: str

    @classmethod
    def at(cls, flip_s: float, to_monotonic_s: float, flip_clock: Callable[[], float]) -> SessionZero:
        """The zero at the flip ``flip_s`` of ``flip_clock``: on the monotonic clock by ``to_monotonic_s``
        (monotonic minus flip clock), in UTC by the wall clock's offset now."""
        to_wall, _ = clock_offset(flip_clock, time.time)
        utc = datetime.fromtimestamp(flip_s + to_wall, UTC).isoformat(timespec="microseconds").replace("+00:00", "Z")
        return cls(flip_s, flip_s + to_monotonic_s, utc)
