"""The analysis's inputs and outputs: IDs that look missing, odd database paths, bad --out, interrupted writes."""

from __future__ import annotations

import os
import pathlib
import shutil
from pathlib import Path

import matplotlib.figure
import pandas as pd
import pytest
from helpers import PROTOCOLS, assert_one_line_error, digest, run_cli, write_protocol

from analysis.data import load_trials
from analysis.tables import comparison_frame, specs_for
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.observers.simulate import SimulatedObserver, load_model
from study.session.run import run_participant

LOOK_MISSING = ("NA", "nan", "null", "None")


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """A finished simulated study whose participants are named NA, nan, null and None."""
    folder = tmp_path_factory.mktemp("io")
    protocol = load_protocol(write_protocol(folder, participants=4))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(folder / "s.db", protocol, simulated=True, software_version="test")
    model = load_model("paper")
    for participant in LOOK_MISSING:
        run_participant(protocol, store, stimuli, participant, SimulatedObserver(model, protocol), "test")
    store.close()
    return folder / "s.db"


def test_ids_that_look_missing_survive_the_csv_export(study, tmp_path):
    csv = tmp_path / "t.csv"
    assert run_cli("export", study, "--csv", csv)[0] == 0
    from_db, from_csv = load_trials(study), load_trials(csv)
    assert not from_csv.bad_rows and not from_db.bad_rows
    for data in (from_db, from_csv):
        assert sorted(data.frame["participant_id"].unique()) == sorted(LOOK_MISSING)
        assert len(data.frame) == 16 and set(data.frame["participant_status"]) == {"finished"}
    key = ["participant_id", "order_position"]
    pd.testing.assert_frame_equal(
        from_db.frame.sort_values(key).reset_index(drop=True), from_csv.frame.sort_values(key).reset_index(drop=True)
    )
    for spec in specs_for(from_db):
        pd.testing.assert_frame_equal(comparison_frame(from_db, spec), comparison_frame(from_csv, spec))


def test_text_in_a_number_column_of_a_csv_is_named_not_taken_as_missing(study, tmp_path):
    """A cell that is no number fails the row's schema check (named, left out); a silent NaN
    would pass as a number and enter the statistics."""
    from analysis.data import TRIAL_SCHEMA
    from data_schema import column_types

    csv = tmp_path / "t.csv"
    assert run_cli("export", study, "--csv", csv)[0] == 0
    table = pd.read_csv(csv, dtype=object, keep_default_na=False)
    column = next(
        n
        for n, spec in TRIAL_SCHEMA["properties"].items()
        if set(column_types(spec)) - {"null"} == {"number"} and n in table.columns
    )
    table.loc[3, column] = "fast"
    table.to_csv(csv, index=False)
    data = load_trials(csv)
    assert len(data.bad_rows) == 1 and len(data.frame) == 15
    assert "fast" in str(data.bad_rows[0])


@pytest.mark.parametrize("folder", ["a#b", "p%41q", "x?y", "all #?%20 of them"])
def test_a_database_path_with_uri_characters_opens_that_file_read_only(study, tmp_path, folder):
    copy = tmp_path / folder / "s.db"
    copy.parent.mkdir()
    shutil.copy(study, copy)
    before = sorted(os.listdir(tmp_path))
    data = load_trials(copy)
    assert len(data.frame) == 16 and data.study == "tiny"
    assert sorted(os.listdir(tmp_path)) == before  # no stray (empty) database made beside it
    assert set(os.listdir(copy.parent)) <= {"s.db", "s.db-wal", "s.db-shm"}


def test_bad_outputs_are_one_line_errors(study, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("keep\n")
    for out in (afile, afile / "sub"):
        code, _, err = run_cli("analyze", study, "--out", out)
        assert_one_line_error(code, err)
        assert str(out) in err and afile.read_text() == "keep\n"
    if Path("/proc/self").is_dir():  # a folder nobody can create, even as root (FileNotFoundError)
        code, _, err = run_cli("analyze", study, "--out", "/proc/thaumatrope-test/out")
        assert_one_line_error(code, err)
        assert "/proc/thaumatrope-test/out: cannot create the output folder" in err


@pytest.mark.parametrize("seed", ["-1", "-5"])
def test_power_refuses_a_negative_seed(seed):
    code, _, err = run_cli("power", PROTOCOLS / "demo.toml", "--seed", seed, "--simulations", "2")
    assert_one_line_error(code, err)
    assert "--seed" in err


def snapshot(folder: Path) -> dict[str, str]:
    return {p.name: digest(p) for p in sorted(folder.iterdir())}


def full_disk(*_args, **_kwargs):
    raise OSError(28, "No space left on device")


def test_a_failed_rerun_leaves_the_earlier_outputs_intact(study, tmp_path, monkeypatch):
    out = tmp_path / "out"
    assert run_cli("analyze", study, "--out", out)[0] == 0
    before = snapshot(out)
    assert {"table2.csv", "table2.md", "fig8.png", "fig8.svg", "report.html"} <= set(before)
    original_write_text = pathlib.Path.write_text

    def half_then_full_disk(self, text, *args, **kwargs):
        original_write_text(self, text[: len(text) // 2], *args, **kwargs)
        full_disk()

    with monkeypatch.context() as patch:
        patch.setattr(pathlib.Path, "write_text", half_then_full_disk)
        code, _, err = run_cli("analyze", study, "--out", out)
    assert_one_line_error(code, err)
    assert "No space left on device" in err
    assert snapshot(out) == before  # every table, the report: as they were, no partial file beside them

    def garbage_then_full_disk(self, target, *args, **kwargs):
        Path(target).write_bytes(b"half a figure")
        full_disk()

    with monkeypatch.context() as patch:
        patch.setattr(matplotlib.figure.Figure, "savefig", garbage_then_full_disk)
        code, _, err = run_cli("analyze", study, "--out", out)
    assert_one_line_error(code, err)
    assert snapshot(out) == before


def test_a_damaged_boolean_cell_in_a_database_is_named_not_counted_true(study, tmp_path):
    """Only 0 and 1 are booleans: bool('no') would have counted a damaged cell as correct."""
    import sqlite3

    copy = tmp_path / "damaged.db"
    shutil.copy(study, copy)
    with sqlite3.connect(copy) as connection:
        connection.execute("UPDATE trials SET correct = 'no' WHERE order_position = 1 AND participant_id = 'NA'")
        connection.execute("UPDATE trials SET stand_in = 2 WHERE order_position = 2 AND participant_id = 'NA'")
    connection.close()
    data = load_trials(copy)
    assert len(data.frame) == 14 and len(data.bad_rows) == 2
    assert sorted(str(b).split(": ", 1)[1] for b in data.bad_rows) == [
        "correct: 'no' is not of type 'boolean'",
        "stand_in: 2 is not of type 'boolean'",
    ]


def test_number_text_beyond_what_a_number_holds_is_a_named_row_not_a_crash(study, tmp_path):
    csv = tmp_path / "t.csv"
    assert run_cli("export", study, "--csv", csv)[0] == 0
    table = pd.read_csv(csv, dtype=object, keep_default_na=False)
    table.loc[0, "order_position"] = "9" * 5000  # more digits than int() reads
    table.loc[1, "depth_difference_mm"] = "1" * 400  # overflows a float: not an infinity
    table.to_csv(csv, index=False)
    data = load_trials(csv)
    assert [b.row for b in data.bad_rows] == [1, 2] and len(data.frame) == 14
    assert "is not of type 'number'" in str(data.bad_rows[1])


def test_a_database_error_after_the_open_is_one_line(study, tmp_path, monkeypatch):
    import sqlite3

    def locked(self):
        raise sqlite3.OperationalError("database is locked")

    monkeypatch.setattr(StudyStore, "trial_rows", locked)
    code, _, err = run_cli("analyze", study, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert f"{study}: cannot read the study database (database is locked)" in err


def spreadsheet_csv(export: Path, path: Path) -> None:
    """``export`` as a spreadsheet in a decimal-comma locale saves it: semicolons, decimal commas, TRUE/FALSE."""
    table = pd.read_csv(export, dtype=object, keep_default_na=False)
    for column in table.columns:
        table[column] = [{"True": "TRUE", "False": "FALSE"}.get(v, v) for v in table[column]]
        if all(v == "" or v.replace(".", "", 1).lstrip("-").isdigit() for v in table[column]):
            table[column] = [v.replace(".", ",") for v in table[column]]
    table.to_csv(path, sep=";", index=False)


def test_a_spreadsheets_semicolon_csv_reads_as_its_export(study, tmp_path):
    export, saved = tmp_path / "t.csv", tmp_path / "saved.csv"
    assert run_cli("export", study, "--csv", export)[0] == 0
    spreadsheet_csv(export, saved)
    text = saved.read_text()
    assert ";TRUE;" in text or ";FALSE;" in text
    assert any("," in cell for cell in text.splitlines()[1].split(";"))  # a decimal comma
    key = ["participant_id", "order_position"]
    original, spreadsheet = load_trials(export), load_trials(saved)
    assert not spreadsheet.bad_rows
    pd.testing.assert_frame_equal(
        original.frame.sort_values(key).reset_index(drop=True),
        spreadsheet.frame.sort_values(key).reset_index(drop=True),
    )


def test_a_csv_without_the_trial_columns_is_refused_naming_its_delimiter(tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("participant;scene;method\np1;frog_A;ours\n")
    code, _, err = run_cli("analyze", path, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert "semicolon (';')" in err and "participant_id" in err


def test_the_csv_export_round_trips_through_pandas_unchanged(study, tmp_path):
    """Read with pandas' defaults and written back, the export is the same text (IDs that look
    missing aside: this study's are NA, nan, null and None, which pandas reads as missing)."""
    export = tmp_path / "t.csv"
    assert run_cli("export", study, "--csv", export)[0] == 0
    table = pd.read_csv(export, keep_default_na=False, na_values=[""])
    again = tmp_path / "again.csv"
    table.to_csv(again, index=False)
    assert again.read_text() == export.read_text()
    assert table["correct"].dtype == bool and table["rating"].dtype.kind == "i"
