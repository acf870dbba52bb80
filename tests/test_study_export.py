"""Exports: the CSV (one row per trial) and the BIDS dataset (events, sidecars, participants)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from helpers import Interrupting, Person, assert_one_line_error, database_document, run_cli, write_protocol

from data_schema import validate, validate_table
from study.data.export import bids_label, export_bids
from study.data.store import TRIAL_COLUMNS, StudyStore
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.session.run import run_participant
from thaumatrope.errors import InputError


@pytest.fixture(scope="module")
def simulated_db(tmp_path_factory):
    """Three slots: two finished simulated participants, and one aborted whose slot was given back and refilled."""
    folder = tmp_path_factory.mktemp("export")
    path = write_protocol(folder, participants=2)
    db = folder / "s.db"
    protocol = load_protocol(path)
    store = StudyStore.create(db, protocol, simulated=True, software_version="test")
    store.enrol("quitter", "test", [], "test")
    store.give_back("quitter")
    store.close()
    assert run_cli("run", path, "--simulate-study", "--data", db)[0] == 0
    return db


def test_csv_has_one_row_per_trial_with_every_column(simulated_db, tmp_path):
    code, out, _ = run_cli("export", simulated_db, "--csv", tmp_path / "t.csv")
    assert code == 0 and "8 trials" in out
    frame = pd.read_csv(tmp_path / "t.csv")
    assert list(frame.columns) == [*TRIAL_COLUMNS, "participant_status"]
    store = StudyStore.open(simulated_db)
    rows = store.trial_rows()
    store.close()
    assert len(frame) == len(rows) == 8
    assert frame["rating"].tolist() == [r["rating"] for r in rows]
    assert frame["judgment_rt_s"].tolist() == pytest.approx([r["judgment_rt_s"] for r in rows])
    assert frame["simulated"].all() and not frame["stand_in"].any()
    assert set(frame["participant_status"]) == {"finished"}
    document = database_document(simulated_db)  # a withdrawn participant, a refilled slot
    validate(document, "study_database", str(simulated_db))
    assert [p["status"] for p in document["participants"]] == ["withdrawn", "finished", "finished"]


def test_bids_dataset(simulated_db, tmp_path):
    code, _, _ = run_cli("export", simulated_db, "--bids", tmp_path / "bids")
    assert code == 0
    root = tmp_path / "bids"
    description = json.loads((root / "dataset_description.json").read_text())
    assert description["BIDSVersion"] and "SIMULATED" in description["Name"] and description["Simulated"] is True
    participants = pd.read_csv(root / "participants.tsv", sep="\t")
    assert participants["participant_id"].tolist() == ["sub-quitter", "sub-sim01", "sub-sim02"]
    assert participants["status"].tolist() == ["withdrawn", "finished", "finished"]
    assert not (root / "sub-quitter").exists()  # no trials, no events file
    events_path = root / "sub-sim01" / "beh" / "sub-sim01_task-depth_run-1_events.tsv"
    events = pd.read_csv(events_path, sep="\t", na_values="n/a")
    assert list(events.columns[:3]) == ["onset", "duration", "trial_type"] and len(events) == 4
    assert "onset_s" not in events.columns and "condition" not in events.columns
    assert (events["onset"] >= 0).all() and (events["duration"] > 0).all()
    assert set(events["trial_type"]) == {"traditional", "thaumatrope"}
    sidecar = json.loads(events_path.with_suffix(".json").read_text())
    for column in events.columns:
        assert sidecar[column]["Description"], column
    assert sidecar["onset"]["Units"] == sidecar["rating_rt_s"]["Units"] == "s"
    assert set(sidecar["trial_type"]["Levels"]) == {
        *(f"{p}{c}" for p in ("", "practice_") for c in ("traditional", "static", "thaumatrope")), "pause", "key"}
    presentation = sidecar["StimulusPresentation"]
    assert presentation["Simulated"] is True and presentation["DisplayMode"] == ["simulated"]
    assert presentation["RefreshRate"] is None and "not applicable" in presentation["FrameStatistics"]


def test_bids_frame_statistics_of_a_display(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path))
    store = StudyStore.create(tmp_path / "people.db", protocol, simulated=False, software_version="test")
    run_participant(protocol, store, StudyStimuli(protocol, stand_in=False), "P01", Person(), "test")
    export_bids(store, tmp_path / "bids")
    store.close()
    sidecar = json.loads((tmp_path / "bids" / "sub-P01" / "beh" / "sub-P01_task-depth_run-1_events.json").read_text())
    presentation = sidecar["StimulusPresentation"]
    assert presentation["Simulated"] is False and presentation["DisplayMode"] == ["quad-buffer"]
    assert presentation["RefreshRate"] == {"Units": "Hz", "Mean": 119.8, "Min": 119.8, "Max": 119.8}
    statistics = presentation["FrameStatistics"]
    # Person: 2.5 s per stimulus at 119.8 Hz; trial k drops k % 2 frames.
    assert statistics["ExpectedFrames"] == round(4 * 2.5 * 119.8) and statistics["DroppedFrames"] == 2
    assert statistics["TrialsWithDroppedFrames"] == 2 and statistics["MaxDroppedFramesInATrial"] == 1
    validate(sidecar, "bids_sidecar", "events sidecar")  # the shown-on-a-display branch of data_schema/
    description = json.loads((tmp_path / "bids" / "dataset_description.json").read_text())
    validate(description, "bids_dataset_description", "dataset_description.json")
    assert "SIMULATED" not in description["Name"] and "DRY RUN" not in description["Name"]


def test_bids_labels_are_alphanumeric_and_must_not_collide(tmp_path):
    assert bids_label("sim-01") == "sim01" and bids_label("a_b-C9") == "abC9"
    protocol = load_protocol(write_protocol(tmp_path))
    store = StudyStore.create(tmp_path / "s.db", protocol, simulated=True, software_version="test")
    store.enrol("a-1", "test", [], "test")
    store.enrol("a_1", "test", [], "test")
    with pytest.raises(InputError, match="a-1 and a_1 both become BIDS subject sub-a1"):
        export_bids(store, tmp_path / "bids")
    store.close()


def test_export_needs_a_target(simulated_db):
    code, _, err = run_cli("export", simulated_db)
    assert_one_line_error(code, err)
    assert "--csv FILE, --bids DIR" in err


@pytest.fixture(scope="module")
def practice_export(tmp_path_factory):
    """Two practice trials; p-1 interrupted at trial 3 and resumed (two sessions), p-2 in one session;
    exported as CSV and BIDS."""
    from study.data.export import export_csv
    from study.observers.simulate import SimulatedObserver, load_model

    folder = tmp_path_factory.mktemp("practice_export")
    protocol = load_protocol(write_protocol(folder, participants=2, practice={"trials": 2}))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(folder / "s.db", protocol, simulated=True, software_version="test")
    observer = SimulatedObserver(load_model("paper"), protocol)
    with pytest.raises(KeyboardInterrupt):
        run_participant(protocol, store, stimuli, "p-1", Interrupting(observer, 3), "test")
    run_participant(protocol, store, stimuli, "p-2", observer, "test")
    run_participant(protocol, store, stimuli, "p-1", observer, "test")
    raw = store.trial_rows()
    (folder / "out").mkdir()
    export_csv(store, folder / "out" / "trials.csv")
    export_bids(store, folder / "out" / "bids")
    store.close()
    return folder / "out", raw


def test_rows_are_in_presentation_order_with_practice_first_in_each_session(practice_export):
    out, raw = practice_export
    frame = pd.read_csv(out / "trials.csv")
    shown = list(zip(frame["participant_id"], frame["practice"], frame["order_position"]))
    practice = [(p, True, k) for p in ("p-1", "p-2") for k in (1, 2)]
    main = {p: [(p, False, k) for k in (1, 2, 3, 4)] for p in ("p-1", "p-2")}
    # p-1's first session: its practice, trials 1-2; its second: trials 3-4 (no practice again)
    assert shown == [*practice[:2], *main["p-1"], *practice[2:], *main["p-2"]]
    sessions = frame["session_id"].tolist()
    assert sessions[:4] == [sessions[0]] * 4 and sessions[4:6] == [sessions[4]] * 2 and sessions[4] > sessions[0]
    assert len(raw) == len(frame) == 12


def test_depth_differences_are_rounded_to_a_hundredth_of_a_millimetre(practice_export):
    """0.01 mm: the depth step of one pixel of disparity, pitch x z^2 / (interocular x distance), is 3.2 mm for
    the default camera (projected here, not taken from the formula); a hundredth of a millimetre is under a
    hundredth of a pixel of disparity."""
    from renderer.camera import StereoCamera

    out, raw = practice_export
    frame = pd.read_csv(out / "trials.csv")
    truth = {(r["participant_id"], r["practice"], r["order_position"]): r["depth_difference_mm"] for r in raw}
    for row in frame.itertuples():
        value = row.depth_difference_mm
        assert value == round(value, 2) and abs(value - truth[(row.participant_id, row.practice,
                                                               row.order_position)]) <= 0.005  # fmt: skip
    camera = StereoCamera()
    disparity = lambda z: camera.project([0, 0, z], "right")[0] - camera.project([0, 0, z], "left")[0]
    step = 1.0 / abs(disparity(1.0) - disparity(0.0))  # mm of depth per pixel of disparity, at the screen
    assert step == pytest.approx(345 / 1024 * 600 / 63, rel=0.01)  # 3.2 mm
    assert abs(disparity(0.01) - disparity(0.0)) < 0.01


def test_bids_practice_trials_have_their_own_trial_type_and_every_run_is_named(practice_export):
    out, _ = practice_export
    beh = {p: sorted((out / "bids" / f"sub-{p}" / "beh").glob("*_events.tsv")) for p in ("p1", "p2")}
    assert [f.name for f in beh["p1"]] == ["sub-p1_task-depth_run-1_events.tsv", "sub-p1_task-depth_run-2_events.tsv"]
    assert [f.name for f in beh["p2"]] == ["sub-p2_task-depth_run-1_events.tsv"]  # one session: run 1 all the same
    for path in (*beh["p1"], *beh["p2"]):
        events = validate_table(path, "bids_events", "\t", ("n/a",))
        for event in events:
            condition = event["trial_type"].removeprefix("practice_")
            assert condition in ("traditional", "thaumatrope")
            assert event["trial_type"].startswith("practice_") == event["practice"]
        sidecar = json.loads(path.with_suffix(".json").read_text())
        assert {"practice_traditional", "practice_thaumatrope"} <= set(sidecar["trial_type"]["Levels"])
    first = validate_table(beh["p1"][0], "bids_events", "\t", ("n/a",))
    assert [e["trial_type"].startswith("practice_") for e in first] == [True, True, False, False]


def test_every_file_export_writes_passes_check_by_its_name(practice_export):
    """``thaumatrope check`` on every file of the CSV and BIDS exports, the schema inferred from the name
    (or a CSV's header): none is left unchecked."""
    from analysis.check import infer_schema

    out, _ = practice_export
    files = sorted(p for p in out.rglob("*") if p.is_file())
    code, stdout, err = run_cli("check", *files)
    assert code == 0, err
    assert len(stdout.strip().splitlines()) == len(files)
    assert {p.name: infer_schema(p) for p in files if p.suffix == ".csv" or p.name == "README.md"} == {
        "trials.csv": "trials_csv",
        "trials_pauses.csv": "pauses_csv",
        "README.md": "bids_readme",
    }
