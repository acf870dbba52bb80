"""Exports: the CSV (one row per trial) and the BIDS dataset (events, sidecars, participants)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from helpers import Person, assert_one_line_error, database_document, run_cli, write_protocol

from data_schema import validate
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
    events_path = root / "sub-sim01" / "beh" / "sub-sim01_task-depth_events.tsv"
    events = pd.read_csv(events_path, sep="\t", na_values="n/a")
    assert list(events.columns[:3]) == ["onset", "duration", "trial_type"] and len(events) == 4
    assert "onset_s" not in events.columns and "condition" not in events.columns
    assert (events["onset"] >= 0).all() and (events["duration"] > 0).all()
    assert set(events["trial_type"]) == {"traditional", "thaumatrope"}
    sidecar = json.loads(events_path.with_suffix(".json").read_text())
    for column in events.columns:
        assert sidecar[column]["Description"], column
    assert sidecar["onset"]["Units"] == sidecar["rating_rt_s"]["Units"] == "s"
    assert set(sidecar["trial_type"]["Levels"]) == {"traditional", "static", "thaumatrope", "pause", "key"}
    presentation = sidecar["StimulusPresentation"]
    assert presentation["Simulated"] is True and presentation["DisplayMode"] == ["simulated"]
    assert presentation["RefreshRate"] is None and "not applicable" in presentation["FrameStatistics"]


def test_bids_frame_statistics_of_a_display(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path))
    store = StudyStore.create(tmp_path / "people.db", protocol, simulated=False, software_version="test")
    run_participant(protocol, store, StudyStimuli(protocol, stand_in=False), "P01", Person(), "test")
    export_bids(store, tmp_path / "bids")
    store.close()
    sidecar = json.loads((tmp_path / "bids" / "sub-P01" / "beh" / "sub-P01_task-depth_events.json").read_text())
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
