"""Export targets: the database is never overwritten, bad targets are one-line errors, resumed participants'
BIDS runs."""

from __future__ import annotations

import json
import os

import pandas as pd
import pytest
from helpers import Interrupting, assert_one_line_error, digest, run_cli, write_protocol

from study.data.export import export_bids
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.observers.simulate import SimulatedObserver, load_model
from study.session.run import run_participant
from thaumatrope.errors import InputError
from thaumatrope.output import write_atomically


@pytest.fixture
def db(tmp_path):
    """A small finished simulated study (2 participants x 4 trials)."""
    path = tmp_path / "s.db"
    assert run_cli("run", write_protocol(tmp_path, participants=2), "--simulate-study", "--data", path)[0] == 0
    return path


def test_csv_onto_the_database_itself_is_refused(db, tmp_path):
    (tmp_path / "link.db").symlink_to(db)
    before = digest(db)
    for target in (db, tmp_path / "link.db", tmp_path / "s.db-wal"):
        code, _, err = run_cli("export", db, "--csv", target)
        assert_one_line_error(code, err)
        assert "study database" in err
        assert digest(db) == before
    assert not list(tmp_path.glob(".*.partial"))
    code, _, err = run_cli("export", db, "--csv", db, "--bids", tmp_path / "bids")  # nothing else written either
    assert_one_line_error(code, err)
    assert not (tmp_path / "bids").exists()


def test_csv_onto_another_sqlite_file_is_refused_but_a_csv_is_replaced(db, tmp_path):
    other = tmp_path / "other.db"
    other.write_bytes(db.read_bytes())
    before = digest(other)
    code, _, err = run_cli("export", db, "--csv", other)
    assert_one_line_error(code, err)
    assert "is an SQLite database; refusing to overwrite" in err and digest(other) == before
    csv = tmp_path / "t.csv"
    csv.write_text("old\n")
    code, _, err = run_cli("export", db, "--csv", csv)  # not an export: kept unless --force
    assert_one_line_error(code, err)
    assert "not a thaumatrope CSV export" in err and csv.read_text() == "old\n"
    assert run_cli("export", db, "--csv", csv, "--force")[0] == 0
    assert len(pd.read_csv(csv)) == 8
    assert run_cli("export", db, "--csv", csv)[0] == 0  # an earlier export is replaced
    code, _, err = run_cli("export", db, "--csv", other, "--force")  # never a database
    assert_one_line_error(code, err)
    assert digest(other) == before


def test_csv_onto_a_folder_and_bids_onto_a_file_are_one_line_errors(db, tmp_path):
    (tmp_path / "adir").mkdir()
    code, _, err = run_cli("export", db, "--csv", tmp_path / "adir")
    assert_one_line_error(code, err)
    assert "adir: is a folder" in err
    assert not list(tmp_path.glob(".*.partial")) and not any((tmp_path / "adir").iterdir())
    afile = tmp_path / "afile"
    afile.write_text("keep\n")
    code, _, err = run_cli("export", db, "--bids", afile)
    assert_one_line_error(code, err)
    assert "afile: is a file" in err and afile.read_text() == "keep\n"
    code, _, err = run_cli("export", db, "--csv", afile / "t.csv")  # a file where a folder should be
    assert_one_line_error(code, err)
    assert "t.csv: cannot write" in err and afile.read_text() == "keep\n"


def test_a_failed_write_keeps_the_earlier_file_and_removes_the_partial(tmp_path):
    path = tmp_path / "t.csv"
    write_atomically(path, "good\n")

    def half_then_full_disk(temporary):
        temporary.write_text("go")
        raise OSError(28, "No space left on device")

    with pytest.raises(InputError, match=r"t\.csv: cannot write \(No space left on device\)"):
        write_atomically(path, half_then_full_disk)
    assert path.read_text() == "good\n" and sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]

    def bug(temporary):
        temporary.write_text("go")
        raise RuntimeError("a bug keeps its traceback")

    with pytest.raises(RuntimeError):
        write_atomically(path, bug)
    assert path.read_text() == "good\n" and sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]


def events(path):
    return pd.read_csv(path, sep="\t", na_values="n/a")


def test_bids_gives_a_resumed_participant_one_events_file_per_session(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path))
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(tmp_path / "s.db", protocol, simulated=True, software_version="test")
    model = load_model("paper")
    with pytest.raises(KeyboardInterrupt):
        run_participant(protocol, store, stimuli, "p-1", Interrupting(SimulatedObserver(model, protocol), 3), "test")
    run_participant(protocol, store, stimuli, "p-2", SimulatedObserver(model, protocol), "test")
    bids = tmp_path / "bids"
    export_bids(store, bids)  # before the resume: one session, run 1 (every participant has the run entity)
    beh = bids / "sub-p1" / "beh"
    assert sorted(p.name for p in beh.iterdir()) == ["sub-p1_task-depth_run-1_events.json",
                                                     "sub-p1_task-depth_run-1_events.tsv"]  # fmt: skip
    (beh / "sub-p1_task-depth_events.tsv").write_text("onset\n")  # an export named without the run entity

    run_participant(protocol, store, stimuli, "p-1", SimulatedObserver(model, protocol), "test")
    written = export_bids(store, bids)
    store.close()
    runs = [beh / "sub-p1_task-depth_run-1_events.tsv", beh / "sub-p1_task-depth_run-2_events.tsv"]
    assert written == {"p-1": runs, "p-2": [bids / "sub-p2" / "beh" / "sub-p2_task-depth_run-1_events.tsv"]}
    # the earlier export's single file is gone: no trial is in the dataset twice
    assert sorted(p.name for p in beh.iterdir()) == sorted(
        [*(p.name for p in runs), *(p.with_suffix(".json").name for p in runs)]
    )
    tables = [events(p) for p in runs]
    assert [len(t) for t in tables] == [2, 2]
    assert tables[0]["session_id"].nunique() == tables[1]["session_id"].nunique() == 1
    assert tables[0]["session_id"].iloc[0] < tables[1]["session_id"].iloc[0]
    for table in tables:  # onsets increase within every events file
        assert table["onset"].is_monotonic_increasing and table["onset"].is_unique
    assert pd.concat(tables)["order_position"].tolist() == [1, 2, 3, 4]
    for path in runs:
        sidecar = json.loads(path.with_suffix(".json").read_text())
        assert sidecar["onset"]["Units"] == "s" and sidecar["StimulusPresentation"]["Simulated"] is True
    code, out, _ = run_cli("export", tmp_path / "s.db", "--bids", tmp_path / "bids2")
    assert code == 0 and "2 participants with trials" in out


def test_a_pipe_and_a_link_are_refused_without_being_read_or_followed(db, tmp_path):
    """Reading a pipe's first bytes (the SQLite check) would block forever: it is refused
    first. A link is never written through (the file it names may lie anywhere), a link to
    itself neither (the export's database check, which resolves links, gave a traceback on it)."""
    pipe = tmp_path / "pipe"
    os.mkfifo(pipe)
    with pytest.raises(InputError, match="not a regular file"):
        write_atomically(pipe, "x")
    real, link = tmp_path / "real.csv", tmp_path / "link.csv"
    real.write_text("old")
    link.symlink_to(real)
    with pytest.raises(InputError, match="symbolic link"):
        write_atomically(link, "new")
    assert link.is_symlink() and real.read_text() == "old"
    loop = tmp_path / "loop.csv"
    loop.symlink_to(loop)
    code, _, err = run_cli("export", db, "--csv", loop)
    assert_one_line_error(code, err)
    assert loop.is_symlink() and "symbolic link" in err
