"""What a trial shows and what comes back: the interface between the session loop and a responder.

A :class:`Responder` is whatever answers trials: the simulated observer
(:class:`study.observers.simulate.SimulatedObserver`) or the window presenter
(:class:`study.presentation.presenter.WindowPresenter`). It gets a
:class:`TrialStimulus` (prepared before the trial) and returns a :class:`TrialResponse`: the
keys pressed, their response times from the stimulus onset flip, the onset itself and what
the display did. The session loop maps the keys to a rating and an answer with the
protocol's keys, scores the answer against the geometry and writes the row.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol as Interface

from study.design.protocol import Protocol


@dataclass(frozen=True)
class TrialStimulus:
    """One trial, ready to show: who, in which session, where in the sequence, which stimulus, and the truth.

    ``session_id`` is the session the session loop enrolled (:meth:`study.data.store.StudyStore.enrol`):
    a responder that keeps records of its own (the window presenter) files them under it.
    """

    protocol: Protocol
    participant_id: str
    session_id: int
    slot: int
    position: int
    trials: int
    scene: str
    scene_index: int
    dataset: str
    setting: str
    condition: str
    stimulus_hash: str
    nearer_probe: str
    depth_difference_mm: float
    stand_in: bool
    volume_source: str
    practice: bool = False
    brightness_override: bool = False


@dataclass(frozen=True)
class TrialResponse:
    """What a responder reports for one trial (times in seconds; RTs from the onset flip).

    ``dropped_keys``, ``pauses``, ``key_backend`` and ``key_clock`` are a keyboard's: None for a simulated observer.
    """

    rating_key: str
    rating_rt_s: float
    judgment_key: str
    judgment_rt_s: float
    onset_s: float
    duration_s: float
    dropped_frames: int | None
    display_mode: str
    refresh_hz: float | None
    dropped_keys: int | None = None
    pauses: int | None = None
    key_backend: str | None = None
    key_clock: str | None = None


class Responder(Interface):
    """Answers trials. ``simulated`` marks every row it produces; ``observer_model`` names the
    model (None for a person).

    A responder is handed its session, never looks it up: every :class:`TrialStimulus` carries the
    ``session_id`` the session loop enrolled (the simulated observer ignores it; the window
    presenter writes its presentation records under it).
    """

    simulated: bool
    observer_model: str | None

    def present(self, trial: TrialStimulus) -> TrialResponse:
        """Show ``trial`` (fixation, stimulus, the two questions) and return the responses."""
        ...
