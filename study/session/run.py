"""Running participants: enrol or resume, then one trial after another, one row each.

:func:`run_participant` is the session loop. It takes any :class:`~study.session.trial.Responder`
(the simulated observer or the window presenter), asks it to present each remaining
trial of the participant's recorded plan, maps the keys to a rating and an answer, scores
the answer against the geometry, and writes the row in its own transaction. A participant
whose session was interrupted resumes at the first unwritten trial of the same order. A
protocol's practice trials (:func:`study.design.practice_plan`) come first, flagged in their
rows, while the participant has no trial written; a resumed session runs only those not done.
:func:`run_simulated_study` fills every slot of a study with simulated participants.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass

from study.data.store import Enrolment, NotNew, StudyStore, utc_now
from study.design.assignment import Assignment, practice_plan
from study.design.protocol import Protocol
from study.design.stimuli import StudyStimuli
from study.session.trial import Responder, TrialResponse, TrialStimulus
from thaumatrope.errors import InputError


@dataclass(frozen=True)
class SessionResult:
    """What one session did: the participant, their slot, trials written, and the position it began at."""

    participant_id: str
    slot: int
    written: int
    first_position: int


def trial_stimulus(
    protocol: Protocol, stimuli: StudyStimuli, enrolment: Enrolment, assignment: Assignment, practice: bool = False
) -> TrialStimulus:
    """The prepared trial for one planned (or ``practice``) assignment of an enrolled participant's session."""
    prepared = stimuli.scenes[assignment.scene]
    return TrialStimulus(
        protocol=protocol,
        participant_id=enrolment.participant_id,
        session_id=enrolment.session_id,
        slot=assignment.slot,
        position=assignment.position,
        trials=len(protocol.scenes),
        scene=assignment.scene,
        scene_index=[s.name for s in protocol.scenes].index(assignment.scene),
        dataset=assignment.dataset,
        setting=assignment.setting,
        condition=assignment.condition,
        stimulus_hash=stimuli.stimulus_hash(assignment.scene, assignment.condition),
        nearer_probe=prepared.nearer_probe,
        depth_difference_mm=prepared.depth_difference_mm,
        stand_in=prepared.stand_in,
        volume_source=prepared.volume_source,
        practice=practice,
        brightness_override=stimuli.brightness_override,
    )


def trial_row(
    trial: TrialStimulus,
    response: TrialResponse,
    responder: Responder,
    started_utc: str,
    software_version: str,
) -> dict:
    """The trial row (``data_schema/trial.schema.json``) of one answered trial."""
    protocol = trial.protocol
    if response.rating_key not in protocol.rating_keys:
        raise InputError(
            f"trial {trial.position} of {trial.participant_id}: "
            f"rating key {response.rating_key!r} is none of {list(protocol.rating_keys)}"
        )
    answers = {protocol.red_key: "red", protocol.green_key: "green"}
    if response.judgment_key not in answers:
        raise InputError(
            f"trial {trial.position} of {trial.participant_id}: "
            f"judgment key {response.judgment_key!r} is neither {protocol.red_key!r} nor {protocol.green_key!r}"
        )
    answer = answers[response.judgment_key]
    return {
        "study": protocol.name,
        "protocol_sha256": protocol.sha256,
        "participant_id": trial.participant_id,
        "slot": trial.slot,
        "session_id": trial.session_id,
        "order_position": trial.position,
        "scene": trial.scene,
        "dataset": trial.dataset,
        "setting": trial.setting,
        "condition": trial.condition,
        "stimulus_hash": trial.stimulus_hash,
        "nearer_probe": trial.nearer_probe,
        "depth_difference_mm": trial.depth_difference_mm,
        "rating_key": response.rating_key,
        "rating": protocol.rating_keys.index(response.rating_key),
        "rating_rt_s": response.rating_rt_s,
        "judgment_key": response.judgment_key,
        "answer": answer,
        "correct": answer == trial.nearer_probe,
        "judgment_rt_s": response.judgment_rt_s,
        "onset_s": response.onset_s,
        "duration_s": response.duration_s,
        "dropped_frames": response.dropped_frames,
        "display_mode": response.display_mode,
        "refresh_hz": response.refresh_hz,
        "display_check": getattr(responder, "display_check", None),  # a responder without a display has none
        "software_version": software_version,
        "started_utc": started_utc,
        "finished_utc": utc_now(),
        "simulated": responder.simulated,
        "observer_model": responder.observer_model,
        "stand_in": trial.stand_in,
        "volume_source": trial.volume_source,
        "practice": trial.practice,
        "dropped_keys": response.dropped_keys,
        "pauses": response.pauses,
        "key_backend": response.key_backend,
        "key_clock": response.key_clock,
        "brightness_override": trial.brightness_override,
    }


def run_participant(
    protocol: Protocol,
    store: StudyStore,
    stimuli: StudyStimuli,
    participant_id: str,
    responder: Responder,
    software_version: str,
    new: bool = False,
) -> SessionResult:
    """Run (or resume) one participant's session to the end; one transaction per trial. With
    ``new`` the ID must be new to the study (:class:`~study.data.store.NotNew` otherwise)."""
    store.check_simulated(responder.simulated)
    label = f"simulated: {responder.observer_model}" if responder.simulated else "person"
    enrolment = store.enrol(participant_id, label, stimuli.stand_in_datasets(), software_version, new=new)
    remaining = enrolment.remaining
    total = len(enrolment.plan)
    first = remaining[0].position if remaining else total + 1
    resumed = f", resuming at trial {first}" if enrolment.done_positions else ""
    print(
        f"thaumatrope: {participant_id}: slot {enrolment.slot}, trials {first}-{total} of {total}{resumed}",
        file=sys.stderr,
        flush=True,
    )
    practice = [] if enrolment.done_positions else practice_plan(protocol, enrolment.slot)
    practice = [a for a in practice if a.position not in store.practice_done(participant_id)]
    try:
        for assignment in practice:  # before the first trial only; a resumed session skips what is done
            trial = trial_stimulus(protocol, stimuli, enrolment, assignment, practice=True)
            started = utc_now()
            row = trial_row(trial, responder.present(trial), responder, started, software_version)
            store.record_trial(row, last=False)
        for assignment in remaining:
            trial = trial_stimulus(protocol, stimuli, enrolment, assignment)
            started = utc_now()
            response = responder.present(trial)
            row = trial_row(trial, response, responder, started, software_version)
            store.record_trial(row, last=assignment is remaining[-1])
    except BaseException as error:  # Ctrl-C, an abort, a crash: the session never stays without an outcome
        try:
            store.end_session(enrolment.session_id, "interrupted")
        except Exception as ending:
            error.add_note(f"the session could not be marked interrupted either: {ending}")
        raise
    return SessionResult(participant_id, enrolment.slot, len(remaining), first)


def simulated_id(number: int, participants: int) -> str:
    """``sim-01``, ``sim-02``, ... (as many digits as the slot count needs, at least two)."""
    return f"sim-{number:0{max(2, len(str(participants)))}d}"


def run_simulated_study(
    protocol: Protocol,
    store: StudyStore,
    stimuli: StudyStimuli,
    make_observer: Callable[[], Responder],
    software_version: str,
) -> list[SessionResult]:
    """Resume every unfinished participant, then fill every free slot with new simulated ones (``sim-NN``).

    Another run on the same database at the same time takes IDs too: a new ID is enrolled only
    if it is still new when its transaction runs (else the next number is tried).
    """
    results = []
    known = {p["participant_id"]: p["status"] for p in store.participant_rows()}
    for participant_id, status in known.items():
        if status == "active":
            results.append(run_participant(protocol, store, stimuli, participant_id, make_observer(), software_version))
    number = store.station.first_slot if store.station else 0  # a station's IDs start at its block: sim-13 for slot 12
    while store.free_slots():
        number += 1
        participant_id = simulated_id(number, protocol.participants)
        if participant_id in known:
            continue
        try:
            results.append(
                run_participant(protocol, store, stimuli, participant_id, make_observer(), software_version, new=True)
            )
        except NotNew:
            continue
    return results
