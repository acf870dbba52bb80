"""The study database: layout, slots (atomic, given back), refusals, and malformed files (property-based)."""

from __future__ import annotations

import multiprocessing
import shutil
import sqlite3
import string

import pytest
from helpers import assert_one_line_error, digest, run_cli, write_protocol
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from study.data.store import STORE_FORMAT, TRIAL_COLUMNS, StudyStore, check_participant_id
from study.design.assignment import design
from study.design.protocol import load_protocol
from thaumatrope.errors import InputError


@pytest.fixture
def protocol(tmp_path):
    return load_protocol(write_protocol(tmp_path, participants=3))


def new_store(tmp_path, protocol, simulated=True) -> StudyStore:
    return StudyStore.create(tmp_path / "study.db", protocol, simulated=simulated, software_version="test")


def test_created_database_records_protocol_and_design_in_wal_mode(tmp_path, protocol):
    store = new_store(tmp_path, protocol)
    db = store.connection
    assert db.execute("PRAGMA journal_mode").fetchone() == ("wal",)
    text, sha, fmt = db.execute("SELECT protocol_text, protocol_sha256, store_format FROM study").fetchone()
    assert (text, sha, fmt) == (protocol.text, protocol.sha256, STORE_FORMAT)
    assert [store.plan(slot) for slot in range(3)] == design(protocol)
    assert tuple(r[1] for r in db.execute("PRAGMA table_info(trials)"))[1:] == TRIAL_COLUMNS
    assert not list(tmp_path.glob(".study.db.*"))  # the staging file is gone
    store.close()


@pytest.mark.parametrize("bad", ["", "a" * 33, "Jane Doe", "a/b", "é", "x\n", "p;DROP"])
def test_participant_ids_must_be_pseudonyms(bad):
    with pytest.raises(InputError, match="refused"):
        check_participant_id(bad)


def test_pseudonym_limits_are_accepted():
    assert check_participant_id("a" * 32) == "a" * 32 and check_participant_id("P_0-9") == "P_0-9"


def test_bad_participant_id_on_the_command_line(tmp_path):
    code, _, err = run_cli(
        "run", write_protocol(tmp_path), "--participant", "Jane Doe", "--simulate", "paper", "--data", tmp_path / "s.db"
    )
    assert_one_line_error(code, err)
    assert not (tmp_path / "s.db").exists()


def test_slots_lowest_free_first_resume_same_slot_and_give_back(tmp_path, protocol):
    store = new_store(tmp_path, protocol)
    assert [store.enrol(pid, "test", [], "test").slot for pid in ("a", "b", "c")] == [0, 1, 2]
    with pytest.raises(InputError, match="all 3 slots of study 'tiny' are taken"):
        store.enrol("d", "test", [], "test")
    again = store.enrol("b", "test", [], "test")
    assert again.slot == 1 and again.plan == design(protocol)[1]
    assert store.give_back("b") == 1
    with pytest.raises(InputError, match="was withdrawn"):
        store.enrol("b", "test", [], "test")
    with pytest.raises(InputError, match="already withdrawn"):
        store.give_back("b")
    taker = store.enrol("d", "test", [], "test")
    assert taker.slot == 1 and taker.plan == design(protocol)[1] and taker.done_positions == frozenset()
    statuses = {p["participant_id"]: p["status"] for p in store.participant_rows()}
    assert statuses == {"a": "active", "b": "withdrawn", "c": "active", "d": "active"}
    sessions = dict(
        store.connection.execute("SELECT session_id, outcome FROM sessions WHERE participant_id = 'b'").fetchall()
    )
    assert list(sessions.values()) == ["interrupted", "interrupted"]  # resumed once, then withdrawn
    store.close()


def test_slots_command_gives_back_and_lists(tmp_path):
    path = write_protocol(tmp_path, participants=2)
    db = tmp_path / "s.db"
    store = StudyStore.create(db, load_protocol(path), simulated=True, software_version="test")
    store.enrol("aborted", "test", [], "test")
    store.close()
    code, out, _ = run_cli("slots", db, "--give-back", "aborted")
    assert code == 0 and "slot 0 given back" in out
    assert run_cli("run", path, "--simulate-study", "--data", db)[0] == 0
    code, out, _ = run_cli("slots", db)
    assert code == 0
    assert "   0  sim-01  finished  4 trials" in out and "   1  sim-02  finished  4 trials" in out
    assert "aborted  withdrawn from slot 0  0 trials" in out
    code, _, err = run_cli("slots", db, "--give-back", "sim-01")
    assert_one_line_error(code, err)
    assert "a finished participant keeps their slot" in err


def _enrol(args) -> int:
    path, participant_id = args
    store = StudyStore.open(path)
    try:
        return store.enrol(participant_id, "test", [], "test").slot
    finally:
        store.close()


def test_slot_allocation_is_atomic_across_processes(tmp_path):
    protocol = load_protocol(write_protocol(tmp_path, participants=8))
    new_store(tmp_path, protocol).close()
    with multiprocessing.get_context("fork").Pool(8) as pool:
        slots = pool.map(_enrol, [(tmp_path / "study.db", f"p{i}") for i in range(8)])
    assert sorted(slots) == list(range(8))


def test_finished_participant_is_refused_and_never_overwritten(tmp_path):
    path = write_protocol(tmp_path)
    db = tmp_path / "s.db"
    assert run_cli("run", path, "--participant", "p1", "--simulate", "paper", "--data", db)[0] == 0
    before = digest(db)
    code, _, err = run_cli("run", path, "--participant", "p1", "--simulate", "paper", "--data", db)
    assert_one_line_error(code, err)
    assert "has finished" in err and digest(db) == before


def test_database_of_another_protocol_is_refused(tmp_path):
    path = write_protocol(tmp_path)
    db = tmp_path / "s.db"
    assert run_cli("run", path, "--participant", "p1", "--simulate", "paper", "--data", db)[0] == 0
    other = write_protocol(tmp_path / "other", participants=6)
    before = digest(db)
    code, _, err = run_cli("run", other, "--participant", "p2", "--simulate", "paper", "--data", db)
    assert_one_line_error(code, err)
    assert "of another protocol" in err and digest(db) == before


def test_simulated_participants_never_join_people(tmp_path, protocol):
    new_store(tmp_path, protocol, simulated=False).close()
    db = tmp_path / "study.db"
    before = digest(db)
    code, _, err = run_cli("run", protocol.path, "--participant", "p1", "--simulate", "paper", "--data", db)
    assert_one_line_error(code, err)
    assert "never share a database" in err and digest(db) == before


# ---------------------------------------------------------------- malformed databases


@pytest.fixture(scope="module")
def finished_study(tmp_path_factory):
    """A protocol and a database with two finished simulated participants (cleanly closed)."""
    folder = tmp_path_factory.mktemp("db")
    path = write_protocol(folder, participants=2)
    db = folder / "study.db"
    code, _, err = run_cli("run", path, "--simulate-study", "--data", db)
    assert code == 0, err
    assert not (folder / "study.db-wal").exists()
    return path, db


def refuses_every_command(protocol, db, scratch) -> None:
    """run, export and slots on ``db``: one-line error, exit 2, the file's bytes unchanged."""
    before = digest(db)
    for command in (
        ["run", protocol, "--participant", "p9", "--simulate", "paper", "--data", db],
        ["export", db, "--csv", scratch / "out.csv"],
        ["slots", db],
    ):
        code, _, err = run_cli(*command)
        assert_one_line_error(code, err)
        assert digest(db) == before
    assert not (scratch / "out.csv").exists()


MALFORMED = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@MALFORMED
@given(cut=st.floats(0, 1, exclude_max=True))
def test_truncated_database_is_refused_untouched(finished_study, tmp_path, cut):
    protocol, db = finished_study
    copy = tmp_path / f"cut{cut}.db"
    data = db.read_bytes()
    copy.write_bytes(data[: int(cut * len(data))])
    refuses_every_command(protocol, copy, tmp_path)


@MALFORMED
@given(garbage=st.binary(max_size=5000))
def test_garbage_database_is_refused_untouched(finished_study, tmp_path, garbage):
    protocol, _ = finished_study
    copy = tmp_path / "garbage.db"
    copy.write_bytes(garbage)
    refuses_every_command(protocol, copy, tmp_path)


@MALFORMED
@given(offset=st.integers(16, 99), junk=st.binary(min_size=1, max_size=8).filter(lambda b: any(b)))
def test_damaged_header_or_pages_are_refused_when_sqlite_sees_them(finished_study, tmp_path, offset, junk):
    """Junk in the header: either the command refuses (one line, untouched) or the file is still a valid study."""
    db = finished_study[1]
    copy = tmp_path / "junk.db"
    data = bytearray(db.read_bytes())
    data[offset : offset + len(junk)] = junk
    copy.write_bytes(bytes(data))
    before = digest(copy)
    code, out, err = run_cli("slots", copy)
    assert digest(copy) == before
    if code != 0:
        assert_one_line_error(code, err)
    else:  # the junk hit bytes the study does not depend on: it reads as the intact file does
        assert out.replace(str(copy), "DB") == run_cli("slots", db)[1].replace(str(db), "DB")


def test_invalid_rows_and_rows_of_finished_participants_are_never_written(finished_study, tmp_path):
    copy = tmp_path / "copy.db"
    shutil.copy(finished_study[1], copy)
    store = StudyStore.open(copy)
    rows = store.trial_rows()
    with pytest.raises(InputError, match="rating: 7 is greater than the maximum of 5"):
        store.record_trial({**rows[0], "rating": 7}, last=False)
    with pytest.raises(InputError, match="is no longer active .finished."):
        store.record_trial({**rows[0], "order_position": 5}, last=False)
    assert store.trial_rows() == rows
    store.close()


@pytest.mark.parametrize("damage", ["other application", "store format", "trials columns"])
def test_sqlite_file_that_is_not_this_study_layout(finished_study, tmp_path, damage):
    protocol, db = finished_study
    copy = tmp_path / "other.db"
    if damage == "other application":
        with sqlite3.connect(copy) as connection:
            connection.execute("CREATE TABLE notes (id INTEGER, text TEXT)")
    else:
        shutil.copy(db, copy)
        with sqlite3.connect(copy) as connection:
            if damage == "store format":
                connection.execute("UPDATE study SET store_format = 99")
            else:
                connection.execute("ALTER TABLE trials ADD COLUMN mood TEXT")
    connection.close()
    refuses_every_command(protocol, copy, tmp_path)


def test_missing_database_for_export_and_slots(tmp_path):
    for command in (["export", tmp_path / "none.db", "--csv", tmp_path / "x.csv"], ["slots", tmp_path / "none.db"]):
        code, _, err = run_cli(*command)
        assert_one_line_error(code, err)
        assert "no such study database" in err
    assert not (tmp_path / "none.db").exists()


def test_participant_ids_with_any_other_character_are_refused():
    """Every character outside [A-Za-z0-9_-] is refused, alone or inside an ID."""
    allowed = set(string.ascii_letters + string.digits + "_-")
    for code in range(32, 0x250):
        character = chr(code)
        if character not in allowed:
            with pytest.raises(InputError):
                check_participant_id(f"ab{character}cd")
