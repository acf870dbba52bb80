"""Practice trials, breaks and screens in a protocol: loaded and checked; practice rows flagged, run once, never
analysed."""

from __future__ import annotations

import pytest
from helpers import Person, run_cli, write_protocol

from analysis.data import load_trials
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.observers.simulate import SimulatedObserver, load_model
from study.session.run import run_participant, run_simulated_study
from thaumatrope.errors import InputError

SCREENS = {"continue_key": "return", "break": "Rest.", "end": "Done."}


def test_the_protocol_fields_are_loaded():
    protocol = load_protocol("protocols/experiment1.toml")
    assert (protocol.practice_trials, protocol.break_every, protocol.continue_key) == (2, 4, "space")
    assert protocol.screens["end"] == "The session is over. Thank you for taking part!"
    assert load_protocol("protocols/demo.toml").practice_trials == 0


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"screens": {"continue_key": "Space"}}, "screens.continue_key: 'Space' is not a key name the window produces"),
        ({"screens": {"continue_key": "escape"}}, "screens.continue_key: 'escape' is reserved"),
        ({"practice": {"trials": 2.0}}, "practice.trials: must be written as an integer"),
        ({"breaks": {"every": 0}}, "breaks.every"),
        ({"screens": {"pause": "x"}}, "screens"),
    ],
)
def test_bad_fields_are_one_line_naming_them(tmp_path, changes, message):
    path = write_protocol(tmp_path, **changes)
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_protocol(path)
    code, _, err = run_cli("plan", path)
    assert code == 2 and len(err.strip().splitlines()) == 1 and message.split(":")[0] in err


class Interrupting(Person):
    """A scripted person whose session is cut off (Ctrl-C) at the ``stop``-th trial shown."""

    def __init__(self, stop: int) -> None:
        super().__init__()
        self.stop, self.shown = stop, []

    def present(self, trial):
        self.shown.append((trial.practice, trial.position, trial.scene, trial.condition))
        if len(self.shown) == self.stop:
            raise KeyboardInterrupt
        return super().present(trial)


def test_practice_rows_come_first_are_flagged_and_run_once(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path, practice={"trials": 3}, screens=SCREENS))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(tmp_path / "p.db", protocol, simulated=False, software_version="test")
    first = Interrupting(stop=3)  # two practice trials done, the third cut off
    with pytest.raises(KeyboardInterrupt):
        run_participant(protocol, store, stimuli, "P01", first, "test")
    scenes = [s.name for s in protocol.scenes]
    assert first.shown == [(True, 1, scenes[0], "traditional"), (True, 2, scenes[1], "thaumatrope"),
                           (True, 3, scenes[2], "traditional")]  # fmt: skip
    second = Interrupting(stop=3)  # practice 3, trial 1, then cut off at trial 2
    with pytest.raises(KeyboardInterrupt):
        run_participant(protocol, store, stimuli, "P01", second, "test")
    assert [(p, k) for p, k, _, _ in second.shown] == [(True, 3), (False, 1), (False, 2)]
    third = Interrupting(stop=0)
    run_participant(protocol, store, stimuli, "P01", third, "test")
    assert [(p, k) for p, k, _, _ in third.shown] == [
        (False, 2),
        (False, 3),
        (False, 4),
    ]  # no practice once a trial is done
    rows = store.trial_rows()
    assert sorted((r["practice"], r["order_position"]) for r in rows) == [(False, k) for k in (1, 2, 3, 4)] + [
        (True, k) for k in (1, 2, 3)
    ]
    assert store.participant_status("P01") == "finished" and [p["trials"] for p in store.participant_rows()] == [4]
    store.close()


def test_practice_is_never_analysed(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path, practice={"trials": 2}))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(tmp_path / "sim.db", protocol, simulated=True, software_version="test")
    run_simulated_study(protocol, store, stimuli, lambda: SimulatedObserver(load_model("paper"), protocol), "test")
    rows = store.trial_rows()
    store.close()
    assert sum(r["practice"] for r in rows) == 2 * 4 and len(rows) == 6 * 4
    for source in (tmp_path / "sim.db", tmp_path / "trials.csv"):
        if source.suffix == ".csv":
            assert run_cli("export", tmp_path / "sim.db", "--csv", source)[0] == 0
        frame = load_trials(source).frame
        assert len(frame) == 4 * 4 and not frame["practice"].astype(str).str.lower().eq("true").any()
