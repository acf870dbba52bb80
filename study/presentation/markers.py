"""Trial markers on a Lab Streaming Layer outlet (``run --lsl``), for recordings made alongside (EEG, eye tracking).

:class:`LslMarkers` opens one irregular-rate string stream of type ``Markers`` (PyPI ``pylsl``,
whose wheel ships ``liblsl``), named ``thaumatrope <study>`` with the source ID
``thaumatrope/<study>/<participant>/<session>``. Each marker is one JSON object, stamped with
the time of what it marks (a flip, a key's stamp) on LSL's clock (``pylsl.local_clock``, the
monotonic clock; its offset from the flips' clock is measured when the outlet opens, and
recorded in ``session_clocks.lsl_offset_s``):

- ``{"event": "zero"}``: the session clock's zero (``onset_s`` 0);
- ``{"event": "screen", "screen": "fixation", "trial": 3, "practice": false}``: a screen's onset flip;
- ``{"event": "onset", "trial": 3, "practice": false, "scene": ..., "condition": ...}``: the stimulus onset flip;
- ``{"event": "key", "key": "r", "fate": "judgment", "screen": ..., "trial": 3, "practice": false}``: every key
  press, with what became of it (:data:`study.presentation.presenter.KEY_FATES`) when it was read: a rating
  that an Escape dialog voids later is sent as ``rating``, and the trial's next ``onset`` marker follows.

An inlet's timestamps then lie on the recorder's LSL clock (``time_correction`` where it runs
on another machine).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable

from study.presentation.clock import clock_offset
from thaumatrope.errors import InputError

INSTALL_HINT = "pip install 'thaumatrope[lsl]'"


def lsl_problem() -> str | None:
    """Why ``--lsl`` cannot send markers here (None: pylsl and its liblsl load)."""
    try:
        import pylsl  # noqa: F401
    except (ImportError, RuntimeError) as error:  # pylsl raises RuntimeError when liblsl is missing
        return f"--lsl: pylsl does not load ({error}; {INSTALL_HINT})"
    return None


class LslMarkers:
    """An LSL marker outlet for one session; :meth:`send` pushes a marker stamped on the flips' clock."""

    def __init__(self, study: str, participant_id: str, session_id: int, flip_clock: Callable[[], float]) -> None:
        if problem := lsl_problem():
            raise InputError(problem)
        import pylsl

        self.source_id = f"thaumatrope/{study}/{participant_id}/{session_id}"
        info = pylsl.StreamInfo(
            f"thaumatrope {study}", "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string, self.source_id
        )
        self.outlet = pylsl.StreamOutlet(info)
        #: LSL's clock minus the flips' clock (s).
        self.offset_s, _ = clock_offset(flip_clock, pylsl.local_clock)

    def send(self, marker: dict, flip_clock_s: float) -> None:
        """Push ``marker`` (JSON) stamped at ``flip_clock_s`` (the flips' clock) on LSL's clock."""
        self.outlet.push_sample([json.dumps(marker, separators=(",", ":"))], flip_clock_s + self.offset_s)

    def close(self, linger_s: float = 0.5) -> None:
        """Close the outlet (inlets see the stream end), ``linger_s`` after the last marker where an inlet is
        connected: liblsl has no flush, and an outlet destroyed at once may never send its last markers."""
        if self.outlet.have_consumers():
            time.sleep(linger_s)
        del self.outlet
