"""Stations and ``thaumatrope merge``: blocks balanced on their own, station databases that keep to
their block, concurrent stations (one killed with SIGKILL and resumed) merged into a study equal to a
single-database run, the refusals, idempotence and incrementality.

The checks are the test's own: condition counts and slots counted from :func:`study.design.assign`
and the rows read with plain sqlite3, never merge's output compared with itself.
"""

from __future__ import annotations

import dataclasses
import json
import random
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest
from helpers import assert_one_line_error, database_document, digest, kill_resume_script, run_cli

from data_schema import validate
from study.data.store import StudyStore
from study.design.assignment import assign, station_blocks
from study.design.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[1]
#: Trial columns that say when and in which session a trial ran: they differ between stations and one database.
WHEN_COLUMNS = ("session_id", "started_utc", "finished_utc", "onset_s")


def trial_rows(db: Path, skip: tuple[str, ...] = WHEN_COLUMNS) -> list[tuple]:
    """Every trial row without ``trial_id`` and ``skip``, sorted, read with plain sqlite3."""
    connection = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        columns = [c[1] for c in connection.execute("PRAGMA table_info(trials)") if c[1] not in ("trial_id", *skip)]
        rows = connection.execute(f"SELECT {', '.join(columns)} FROM trials").fetchall()
    finally:
        connection.close()
    return sorted(rows, key=repr)


def query(db: Path, sql: str) -> list[tuple]:
    connection = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return connection.execute(sql).fetchall()
    finally:
        connection.close()


def files_beside(db: Path) -> dict[str, str]:
    """Digest of the database and of every file beside it that shares its name (``-wal``, ``-shm``)."""
    return {p.name: digest(p) for p in sorted(db.parent.glob(db.name + "*"))}


@pytest.fixture
def quick(tmp_path) -> Path:
    return kill_resume_script().write_quick_protocol(tmp_path, participants=12)


def station_run(protocol: Path, name: str, block: tuple[int, int], db: Path, *extra: str) -> tuple[int, str, str]:
    return run_cli("run", protocol, "--station", name, "--slots", f"{block[0]}-{block[1]}", "--data", db, *extra)


# ---------------------------------------------------------------------------- blocks


@pytest.mark.parametrize("participants", [2, 7, 12, 33, 40])
def test_every_station_block_is_whole_pairs_and_balanced_on_its_own(participants):
    protocol = dataclasses.replace(load_protocol(ROOT / "protocols" / "demo.toml"), participants=participants)
    pairs = (participants + 1) // 2
    for stations in range(1, pairs + 1):
        blocks = station_blocks(participants, stations)
        slots = [s for first, last in blocks for s in range(first, last + 1)]
        assert slots == list(range(participants))  # disjoint, in order, the whole design
        pair_counts = [(last - first + 2) // 2 for first, last in blocks]  # a half-filled last pair counts as one
        assert max(pair_counts) - min(pair_counts) <= 1  # as equal as whole pairs allow
        for first, last in blocks:
            assert first % 2 == 0 and (last % 2 == 1 or last == participants - 1)
            counts: dict[str, Counter] = {}
            for slot in range(first, last + 1):  # computed here from the design, slot by slot
                for trial in assign(protocol, slot):
                    counts.setdefault(trial.scene, Counter())[trial.condition] += 1
            for scene_counts in counts.values():
                assert abs(scene_counts["traditional"] - scene_counts["thaumatrope"]) <= (last - first + 1) % 2


def test_stations_added_later_leave_the_blocks_handed_out_alone():
    handed_out = station_blocks(33, 3)[:2]  # two laptops took the first two blocks of three
    later = station_blocks(33, 2, first_slot=handed_out[-1][1] + 1)
    assert later == [(24, 29), (30, 32)]
    assert [s for first, last in handed_out + later for s in range(first, last + 1)] == list(range(33))


def test_plan_prints_each_block_and_refuses_too_many_stations(tmp_path):
    # the scenes' own resolution: plan judges the probes on the volumes shown, and at 20 voxels a side some
    # probes placed for the full phantoms lie outside their material
    quick = kill_resume_script().write_quick_protocol(tmp_path, participants=12, resolution=None)
    code, out, _ = run_cli("plan", quick, "--stations", "3")
    assert code == 0
    assert "station 1: slots 0-3" in out and "station 3: slots 8-11" in out and out.count("balanced: yes") == 4
    assert "union: slots 0-11, each in one block: the full design" in out
    code, out, _ = run_cli("plan", quick, "--stations", "2", "--first-slot", "4")  # two laptops join later
    assert code == 0 and "station s4: slots 4-7" in out and "station s8: slots 8-11" in out and "station 1:" not in out
    assert_one_line_error(*run_cli("plan", quick, "--stations", "2", "--first-slot", "5")[::2])
    code, out, err = run_cli("plan", quick, "--stations", "7")
    assert_one_line_error(code, err)
    assert out == ""  # refused before the design is printed
    protocol = tmp_path / "stations.toml"
    protocol.write_text(quick.read_text().replace("seed = 11\n", "seed = 11\nstations = 2\n"))
    code, out, _ = run_cli("plan", protocol)
    assert code == 0 and "station 2: slots 6-11" in out
    protocol.write_text(quick.read_text().replace("seed = 11\n", "seed = 11\nstations = 7\n"))
    assert_one_line_error(*run_cli("plan", protocol)[::2])


# ---------------------------------------------------------------------------- a station's database


def test_a_station_database_keeps_to_its_block(tmp_path, quick):
    db = tmp_path / "b.db"
    assert station_run(quick, "b", (4, 7), db, "--simulate-study")[0] == 0
    assert sorted(s for (s,) in query(db, "SELECT slot FROM participants")) == [4, 5, 6, 7]
    assert query(db, "SELECT MIN(session_id) FROM sessions")[0][0] == 4 * 1_000_000 + 1
    validate(database_document(db), "study_database", str(db))
    out = run_cli("slots", db)[1]
    assert "station b: slots 4-7" in out and "   0  another station's" in out
    connection = sqlite3.connect(db)
    with pytest.raises(sqlite3.IntegrityError, match="outside this station"):
        connection.execute(
            "INSERT INTO participants (participant_id, slot, status, simulated, enrolled_utc) "
            "VALUES ('x', 0, 'active', 1, '2026-01-01T00:00:00.000Z')"
        )
    connection.close()
    before = digest(db)
    for args in (
        ("--station", "c", "--slots", "4-7"),  # another station's name on this file
        ("--station", "b", "--slots", "4-9"),  # another block
        ("--station", "b", "--slots", "5-8"),  # splits two pairs
        ("--slots", "4-7"),  # a block without a station
    ):
        assert_one_line_error(*run_cli("run", quick, "--data", db, "--simulate-study", *args)[::2])
    assert digest(db) == before
    assert_one_line_error(*run_cli("run", quick, "--data", db, "--participant", "late", "--simulate", "paper")[::2])


# ---------------------------------------------------------------------------- three stations, one killed


def test_three_concurrent_stations_one_killed_merge_into_the_single_database_study(tmp_path, quick):
    protocol = load_protocol(quick)
    blocks = station_blocks(protocol.participants, 3)
    dbs = [tmp_path / f"station-{n}.db" for n in (1, 2, 3)]

    def command(n: int, delay: float) -> list[str]:
        first, last = blocks[n]
        return [sys.executable, "-m", "thaumatrope", "run", str(quick), "--simulate-study", "--station", str(n + 1),
                "--slots", f"{first}-{last}", "--data", str(dbs[n]), "--simulate-delay", str(delay)]

    processes = [
        subprocess.Popen(
            command(n, 0.05 if n == 1 else 0.01), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        for n in range(3)
    ]
    victim = processes[1]
    while (line := victim.stderr.readline()) and ": slot " not in line:
        pass  # station 2's first session has started
    time.sleep(random.Random(5).uniform(0.1, 0.4))
    victim.send_signal(signal.SIGKILL)
    for process in processes:
        process.wait()
        process.stderr.close()
    assert victim.returncode == -signal.SIGKILL
    assert [processes[0].returncode, processes[2].returncode] == [0, 0]
    written = len(trial_rows(dbs[1]))
    assert written < 4 * len(protocol.scenes)  # killed inside its block
    open_sessions = query(dbs[1], "SELECT COUNT(*) FROM sessions WHERE outcome IS NULL")[0][0]
    assert open_sessions <= 1  # the killed session, left open until resumed (none if killed between two participants)

    # merged while station 2 is half done (its -wal file too), then again after it resumed
    study = tmp_path / "study.db"
    sources_before = [files_beside(db) for db in dbs]
    code, out, err = run_cli("merge", *dbs, "--out", study)
    assert code == 0, err
    assert [files_beside(db) for db in dbs] == sources_before  # the station files untouched
    assert len(trial_rows(study)) == 2 * 4 * len(protocol.scenes) + written
    assert query(study, "SELECT COUNT(*) FROM sessions WHERE outcome IS NULL")[0][0] == open_sessions

    assert run_cli(*command(1, 0.0)[3:])[0] == 0  # station 2 resumes and finishes
    assert query(dbs[1], "SELECT COUNT(*) FROM sessions WHERE outcome = 'interrupted'")[0][0] == open_sessions
    code, out, _ = run_cli("merge", *dbs, "--out", study)
    assert code == 0
    assert (
        "station 1 " in out
        and out.count("nothing new") == 2
        and f"(+{4 * len(protocol.scenes) - written} trials)" in out
    )

    reference = tmp_path / "reference.db"
    assert run_cli("run", quick, "--simulate-study", "--data", reference)[0] == 0
    assert trial_rows(study) == trial_rows(reference)  # row for row, the times and sessions aside
    assert query(study, "SELECT participant_id, slot, status FROM participants ORDER BY slot") == query(
        reference, "SELECT participant_id, slot, status FROM participants ORDER BY slot"
    )
    balance = (
        "SELECT scene, dataset, condition, COUNT(*) FROM trials GROUP BY scene, dataset, condition ORDER BY 1, 2, 3"
    )
    assert query(study, balance) == query(reference, balance)
    counts: dict[str, Counter] = {}
    for slot in range(protocol.participants):
        for trial in assign(protocol, slot):
            counts.setdefault(trial.scene, Counter())[trial.condition] += 1
    assert {(s, c): n for s, _, c, n in query(study, balance)} == {
        (s, c): n for s, cc in counts.items() for c, n in cc.items()
    }
    # every session and presentation-free session row kept, session IDs unique across stations
    sessions = sorted(query(study, "SELECT * FROM sessions"))
    # as the stations wrote them
    assert sessions == sorted(row for db in dbs for row in query(db, "SELECT * FROM sessions"))
    assert len({row[0] for row in sessions}) == len(sessions) == protocol.participants + open_sessions
    assert sum(row[4] == "interrupted" for row in sessions) == open_sessions
    validate(database_document(study), "study_database", str(study))

    # analyze, export and slots read it as one database
    code, out, _ = run_cli("slots", study)
    assert code == 0 and out.count(" finished ") == protocol.participants and "station 3: slots 8-11" in out
    for db, folder in ((study, "merged"), (reference, "single")):
        assert run_cli("export", db, "--csv", tmp_path / f"{folder}.csv")[0] == 0
        assert run_cli("analyze", db, "--out", tmp_path / folder)[0] == 0
    tables = sorted(p.name for p in (tmp_path / "single").glob("*.csv"))
    assert "table2.csv" in tables
    for table in tables:
        merged, single = (tmp_path / "merged" / table), (tmp_path / "single" / table)
        if table.startswith("presentation_"):  # one row per session: a station's IDs, and the killed one resumed
            per_participant = [pd.read_csv(f).groupby("participant_id")["trials"].sum() for f in (merged, single)]
            assert per_participant[0].equals(per_participant[1]), table
            continue
        sessions = re.compile(r"Presentation: \d+ simulated sessions")  # the killed session, resumed, is one more
        assert sessions.sub("", merged.read_text()) == sessions.sub("", single.read_text()), table
    report = (tmp_path / "merged" / "report.html").read_text()
    assert "stations: 1 (slots 0-3), 2 (slots 4-7), 3 (slots 8-11)" in report


# ---------------------------------------------------------------------------- refusals


def two_stations(tmp_path: Path, protocol: Path) -> tuple[Path, Path]:
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    assert station_run(protocol, "a", (0, 5), a, "--simulate-study")[0] == 0
    assert station_run(protocol, "b", (6, 11), b, "--simulate-study")[0] == 0
    return a, b


def assert_refused(tmp_path: Path, *args, match: str) -> None:
    out = tmp_path / "study.db"
    existed = out.exists()
    before = digest(out) if existed else None
    code, _, err = run_cli("merge", *args, "--out", out)
    assert_one_line_error(code, err)
    assert match in err, err
    assert (digest(out) if existed else out.exists()) == (before if existed else False)
    assert not list(tmp_path.glob(".study.db.*"))  # no staging file left


def test_merge_refuses_another_protocol_and_another_study(tmp_path, quick):
    a, b = two_stations(tmp_path, quick)
    other = tmp_path / "other.toml"
    other.write_text(quick.read_text().replace("seed = 11", "seed = 12"))
    c = tmp_path / "c.db"
    assert station_run(other, "c", (6, 11), c, "--simulate-study")[0] == 0
    assert_refused(tmp_path, a, c, match="of another protocol")
    plain = tmp_path / "plain.db"
    assert run_cli("run", quick, "--simulate-study", "--data", plain)[0] == 0
    assert_refused(tmp_path, a, plain, match="not a station's database")
    assert run_cli("merge", a, b, "--out", tmp_path / "study.db")[0] == 0
    pilot = tmp_path / "pilot" / "a.db"  # a station a of another run of the same protocol
    pilot.parent.mkdir()
    assert station_run(quick, "a", (0, 5), pilot, "--participant", "p1", "--simulate", "paper")[0] == 0
    assert_refused(tmp_path, pilot, match="was merged from another database")
    overlapping = tmp_path / "d.db"
    assert station_run(quick, "d", (4, 7), overlapping, "--participant", "q1", "--simulate", "paper")[0] == 0
    assert_refused(tmp_path, overlapping, match="overlap")
    assert_refused(tmp_path, a, a, match="listed twice")


def test_merge_lists_every_participant_id_used_at_two_stations(tmp_path, quick):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    for db, name, block in ((a, "a", (0, 5)), (b, "b", (6, 11))):
        for participant in ("P01", "P02", f"only-{name}"):
            assert station_run(quick, name, block, db, "--participant", participant, "--simulate", "paper")[0] == 0
    assert_refused(
        tmp_path, a, b, match="2 participant ID(s) at more than one station: P01 (stations a, b); P02 (stations a, b)"
    )


def test_merge_refuses_a_slot_held_twice_and_a_one_sided_reassignment(tmp_path, quick):
    a, b = two_stations(tmp_path, quick)
    assert run_cli("slots", b, "--take-over", "0", "--from", "a")[0] == 0  # a never handed slot 0 over
    connection = sqlite3.connect(b)  # b runs slot 0 as if it had been handed over
    connection.execute("UPDATE participants SET slot = 0 WHERE slot = 6")
    connection.commit()
    connection.close()
    assert_refused(tmp_path, a, b, match="slot(s) held twice: slot 0: sim-01 at station a, sim-07 at station b")
    connection = sqlite3.connect(a)
    for table in ("trials", "sessions", "participants"):  # a no longer holds it, still never handed it over
        connection.execute(f"DELETE FROM {table} WHERE participant_id = 'sim-01'")
    connection.commit()
    connection.close()
    assert_refused(tmp_path, a, b, match="without the reassignment recorded at station a (slots --hand-over)")


@pytest.mark.parametrize("damage", ["truncated", "overwritten", "empty", "not sqlite"])
def test_merge_refuses_a_damaged_station_file_and_names_it(tmp_path, quick, damage):
    a, b = two_stations(tmp_path, quick)
    data = b.read_bytes()
    broken = {
        "truncated": data[: len(data) - 4096 - 100],
        "overwritten": data[:4096] + b"\x5a" * 4096 + data[8192:],
        "empty": b"",
        "not sqlite": b"participant_id,slot\nP01,0\n",
    }[damage]
    b.write_bytes(broken)
    before = digest(b)
    out = tmp_path / "study.db"
    code, _, err = run_cli("merge", a, b, "--out", out)
    assert_one_line_error(code, err)
    assert str(b) in err and "thaumatrope-merge-" not in err, err  # the station's path, not the copy's
    assert not out.exists() and digest(b) == before


# ---------------------------------------------------------------------------- idempotent, incremental


def test_merge_is_idempotent_and_incremental(tmp_path, quick):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    study = tmp_path / "study.db"
    run_a = ("--simulate", "paper")
    assert station_run(quick, "a", (0, 5), a, "--participant", "A1", *run_a)[0] == 0
    assert station_run(quick, "b", (6, 11), b, "--simulate-study")[0] == 0
    assert run_cli("merge", a, b, "--out", study)[0] == 0
    merged_first = trial_rows(study, skip=())
    once = digest(study)
    code, out, _ = run_cli("merge", a, b, "--out", study)
    assert code == 0 and "unchanged" in out and digest(study) == once  # the same stations again: nothing changes

    yesterday = tmp_path / "a-yesterday.db"
    shutil.copyfile(a, yesterday)
    assert station_run(quick, "a", (0, 5), a, "--participant", "A2", *run_a)[0] == 0
    code, out, _ = run_cli("merge", a, "--out", study)  # only station a, a day later
    assert code == 0 and "(+8 trials)" in out
    now = trial_rows(study, skip=())
    assert set(merged_first) <= set(now) and len(now) == len(merged_first) + 8  # only the new trials added
    assert trial_rows(study) == sorted(trial_rows(a) + trial_rows(b), key=repr)  # station b kept, not listed
    assert sorted(query(study, "SELECT participant_id, station FROM station_participants")) == sorted(
        [("A1", "a"), ("A2", "a")] + [(f"sim-{n:02d}", "b") for n in range(7, 13)]
    )
    assert_refused(tmp_path, yesterday, match="lacks 1 participant(s) and 8 trial(s) merged from station a")


def test_a_slot_given_back_runs_at_another_station_through_an_explicit_reassignment(tmp_path, quick):
    a, b = tmp_path / "a.db", tmp_path / "b.db"
    study = tmp_path / "study.db"
    sim = ("--simulate", "paper")
    assert station_run(quick, "a", (0, 5), a, "--participant", "A1", *sim)[0] == 0
    store = StudyStore.open(a)  # A2 enrols at slot 1 and withdraws before a trial
    store.enrol("A2", "simulated: paper", [], "test")
    store.close()
    assert run_cli("slots", a, "--give-back", "A2")[0] == 0
    assert station_run(quick, "b", (6, 11), b, "--participant", "B1", *sim)[0] == 0  # slot 6
    assert_one_line_error(*run_cli("slots", a, "--hand-over", "0", "--to", "b")[::2])  # A1 holds it
    assert_one_line_error(*run_cli("slots", a, "--hand-over", "7", "--to", "b")[::2])  # not a's block
    assert_one_line_error(*run_cli("slots", a, "--hand-over", "1")[::2])  # no --to
    assert run_cli("slots", a, "--hand-over", "1", "--to", "b")[0] == 0
    assert run_cli("slots", b, "--take-over", "1", "--from", "a")[0] == 0
    assert station_run(quick, "b", (6, 11), b, "--participant", "B2", *sim)[0] == 0  # the lowest free slot: 1
    assert station_run(quick, "a", (0, 5), a, "--participant", "A3", *sim)[0] == 0  # a skips slot 1: 2
    assert query(a, "SELECT participant_id, slot, status FROM participants ORDER BY participant_id") == [
        ("A1", 0, "finished"),
        ("A2", 1, "withdrawn"),
        ("A3", 2, "finished"),
    ]
    assert query(b, "SELECT participant_id, slot FROM participants ORDER BY participant_id") == [("B1", 6), ("B2", 1)]
    assert run_cli("merge", a, b, "--out", study)[0] == 0
    assert query(study, "SELECT participant_id, status FROM participants WHERE slot = 1 ORDER BY 1") == [
        ("A2", "withdrawn"),
        ("B2", "finished"),
    ]
    assert sorted(query(study, "SELECT slot, from_station, to_station, recorded_by FROM slot_transfers")) == [
        (1, "a", "b", "a"),
        (1, "a", "b", "b"),
    ]
    assert_one_line_error(*run_cli("slots", study, "--give-back", "A3")[::2])  # a merged study is only read
    assert_one_line_error(*run_cli("run", quick, "--data", study, "--participant", "X", *sim)[::2])


def test_merge_carries_every_table_of_a_station_generically(tmp_path, quick):
    """The presenter's tables, and tables the store does not know yet (one by participant, one by session only)."""
    a, b = two_stations(tmp_path, quick)
    for db, station in ((a, "a"), (b, "b")):
        store = StudyStore.open(db)
        store.create_presentation_tables()
        store.close()
        connection = sqlite3.connect(db)
        sessions = connection.execute("SELECT session_id, participant_id FROM sessions").fetchall()
        connection.execute(
            "CREATE TABLE observer_marks (mark_id INTEGER PRIMARY KEY, participant_id TEXT NOT NULL, "
            "session_id INTEGER NOT NULL, seconds REAL NOT NULL)"
        )
        connection.execute("CREATE INDEX mark_by_session ON observer_marks (session_id)")
        connection.execute("CREATE TABLE session_notes (session_id INTEGER NOT NULL, note TEXT NOT NULL)")
        connection.executemany(
            "INSERT INTO observer_marks (participant_id, session_id, seconds) VALUES (?, ?, ?)",
            [(p, s, 1.5) for s, p in sessions],
        )
        connection.executemany("INSERT INTO session_notes VALUES (?, ?)", [(s, f"at {station}") for s, _ in sessions])
        stats = '{"frames": 0, "period_s": 0.01, "mean_s": 0, "sd_s": 0, "min_s": 0, "max_s": 0, "dropped": 0}'
        connection.executemany(
            "INSERT INTO presentation_trials VALUES (?, 1, 0, ?, 0, 0, 0, ?, '[]')",
            [(p, s, stats) for s, p in sessions],
        )
        connection.commit()
        connection.close()
    study = tmp_path / "study.db"
    assert run_cli("merge", a, b, "--out", study)[0] == 0
    for table, columns in (
        ("observer_marks", "participant_id, session_id, seconds"),
        ("session_notes", "session_id, note"),
        ("presentation_trials", "participant_id, session_id"),
    ):
        expected = sorted(query(a, f"SELECT {columns} FROM {table}") + query(b, f"SELECT {columns} FROM {table}"))
        assert sorted(query(study, f"SELECT {columns} FROM {table}")) == expected and len(expected) == 12, table
    assert len({p for (p,) in query(study, "SELECT mark_id FROM observer_marks")}) == 12  # its own row numbers
    assert query(study, "SELECT name FROM sqlite_master WHERE name = 'mark_by_session'") == [("mark_by_session",)]
    code, out, _ = run_cli("merge", a, b, "--out", study)
    assert code == 0 and "unchanged" in out


def test_run_takes_a_stations_block_from_the_protocol(tmp_path, quick):
    protocol = tmp_path / "stations.toml"
    protocol.write_text(quick.read_text().replace("seed = 11\n", "seed = 11\nstations = 2\n"))
    db = tmp_path / "two.db"
    assert run_cli("run", protocol, "--station", "2", "--simulate-study", "--data", db)[0] == 0
    assert sorted(s for (s,) in query(db, "SELECT slot FROM participants")) == list(range(6, 12))
    assert_one_line_error(
        *run_cli("run", protocol, "--station", "3", "--simulate-study", "--data", tmp_path / "x.db")[::2]
    )
    assert not (tmp_path / "x.db").exists()


def test_a_merge_that_fails_midway_leaves_the_merged_study_as_it_was(tmp_path, quick, monkeypatch):
    import study.data.merge

    a, b = two_stations(tmp_path, quick)
    study_db = tmp_path / "study.db"
    assert run_cli("merge", a, "--out", study_db)[0] == 0
    before = digest(study_db)
    replace = study.data.merge._replace_station

    def fail_after_copying(connection, source, *args):
        replace(connection, source, *args)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(study.data.merge, "_replace_station", fail_after_copying)
    code, _, err = run_cli("merge", a, b, "--out", study_db)
    assert_one_line_error(code, err)
    assert "No space left on device" in err
    assert digest(study_db) == before and not list(tmp_path.glob(".study.db.*"))
    monkeypatch.undo()
    assert run_cli("merge", a, b, "--out", study_db)[0] == 0 and len(trial_rows(study_db)) == 12 * 8


def test_a_station_added_later_merges_beside_the_blocks_handed_out(tmp_path, quick):
    a, b, late = tmp_path / "a.db", tmp_path / "b.db", tmp_path / "late.db"
    study = tmp_path / "study.db"
    assert station_run(quick, "a", (0, 3), a, "--simulate-study")[0] == 0
    assert station_run(quick, "b", (4, 7), b, "--simulate-study")[0] == 0
    assert run_cli("merge", a, b, "--out", study)[0] == 0
    merged_before = trial_rows(study, skip=())
    (block,) = station_blocks(12, 1, first_slot=8)
    assert block == (8, 11)
    assert station_run(quick, "s8", block, late, "--simulate-study")[0] == 0
    code, out, _ = run_cli("merge", late, "--out", study)
    assert code == 0 and "(+32 trials)" in out
    assert set(merged_before) <= set(trial_rows(study, skip=()))
    assert query(study, "SELECT station, first_slot, last_slot FROM stations ORDER BY first_slot") == [
        ("a", 0, 3),
        ("b", 4, 7),
        ("s8", 8, 11),
    ]
    reference = tmp_path / "reference.db"
    assert run_cli("run", quick, "--simulate-study", "--data", reference)[0] == 0
    assert trial_rows(study) == trial_rows(reference)


def test_a_single_database_study_that_outgrows_its_laptop_becomes_the_first_station(tmp_path, quick):
    single, late = tmp_path / "single.db", tmp_path / "late.db"
    sim = ("--simulate", "paper")
    for number in (1, 2, 3):  # three participants on one laptop: slots 0, 1, 2
        assert run_cli("run", quick, "--participant", f"sim-{number:02d}", *sim, "--data", single)[0] == 0
    assert_refused(tmp_path, single, match="not a station's database")
    before = digest(single)
    for refused in (("1", "0-1"), ("1", "2-5"), ("1", "0-2")):  # slot 2 outside; not from slot 0; splits a pair
        assert_one_line_error(*run_cli("slots", single, "--as-station", refused[0], "--slots", refused[1])[::2])
    assert_one_line_error(*run_cli("slots", single, "--as-station", "1")[::2])
    assert digest(single) == before
    code, out, _ = run_cli("slots", single, "--as-station", "1", "--slots", "0-3")
    assert code == 0 and "first-slot 4" in out
    assert_one_line_error(*run_cli("slots", single, "--as-station", "1", "--slots", "0-3")[::2])  # a station already
    assert run_cli("run", quick, "--simulate-study", "--data", single)[0] == 0  # fills its block only
    assert sorted(s for (s,) in query(single, "SELECT slot FROM participants")) == [0, 1, 2, 3]
    (block,) = station_blocks(12, 1, first_slot=4)
    assert station_run(quick, "s4", block, late, "--simulate-study")[0] == 0
    study = tmp_path / "study.db"
    assert run_cli("merge", single, late, "--out", study)[0] == 0
    reference = tmp_path / "reference.db"
    assert run_cli("run", quick, "--simulate-study", "--data", reference)[0] == 0
    assert trial_rows(study) == trial_rows(reference)
    validate(database_document(study), "study_database", str(study))


# ---------------------------------------------------------------------------- the presenter's records

ZEROS = ("the first flip after the continue key left the instructions screen",
         "the first flip after the continue key left the resume screen")  # fmt: skip


def add_presentation_records(db: Path) -> int:
    """Through the store's own methods, as the presenter writes them: per session a zero, key presses (one
    before the zero, one on the end screen) and Escape dialogs (one before the first fixation, with no onset);
    return how many key presses."""
    store = StudyStore.open(db)
    store.create_presentation_tables()
    sessions = store.connection.execute("SELECT session_id, participant_id FROM sessions ORDER BY 1").fetchall()
    keys = 0
    for number, (session_id, participant) in enumerate(sessions):
        zero_utc = f"2026-12-2{number % 9}T10:00:00.{number:06d}Z"
        store.write_session_clock(session_id, participant, ZEROS[number % 2], zero_utc, 1000.0 + number, 2.5 + number,
                                  "glfw", "glfw_event", None, None)  # fmt: skip
        events = [
            {"order_position": 1, "practice": True, "screen": "instructions", "key": "space", "onset_s": -0.25,
             "monotonic_s": 999.75 + number, "fate": "continue"},
            {"order_position": 1, "practice": False, "screen": "stimulus+rating", "key": str(number % 6),
             "onset_s": 1.5 + number, "monotonic_s": 1001.5 + 2 * number, "fate": "rating"},
            {"order_position": 1, "practice": False, "screen": "fixation", "key": "r", "onset_s": 1.0,
             "monotonic_s": 1001.0 + number, "fate": "before_prompt"},
            {"order_position": None, "practice": None, "screen": "end", "key": "escape", "onset_s": 90.0 + number,
             "monotonic_s": 1090.0 + 2 * number, "fate": "unmapped"},
        ]
        store.write_key_events(participant, session_id, events)
        keys += len(events)
        store.write_pause_event(participant, session_id, None, None, "instructions", None, 3.0, 4.0, "resumed")
        store.write_pause_event(participant, session_id, 2, False, "stimulus", 5.5 + number, 0.5, 2.0, "resumed")
    store.close()
    return keys


def export_tables(db: Path, folder: Path) -> tuple[list[list[str]], list[list[str]], dict[str, list[list[str]]], dict]:
    """``export`` of ``db``: the keys TSV's rows, the pauses CSV's rows (study column left out: the merged
    study's name is the stations'), and per BIDS events file its key and pause rows and its sidecar's onset."""
    assert run_cli("export", db, "--csv", folder / "trials.csv", "--bids", folder / "bids", "--force")[0] == 0
    keys = [line.split("\t") for line in (folder / "trials_keys.tsv").read_text().splitlines()]
    pauses = [line.split(",") for line in (folder / "trials_pauses.csv").read_text().splitlines()]
    events, onsets = {}, {}
    for path in sorted((folder / "bids").glob("sub-*/beh/*_events.tsv")):
        lines = [line.split("\t") for line in path.read_text().splitlines()]
        kind = lines[0].index("trial_type")
        events[path.name] = [lines[0]] + [row for row in lines[1:] if row[kind] in ("key", "pause")]
        onsets[path.name] = json.loads(path.with_suffix(".json").read_text())["onset"]["Description"]
    return keys, pauses, events, onsets


def test_merge_carries_key_presses_pauses_and_session_clocks_as_exported(tmp_path, quick):
    """The merged study's ``export`` holds the stations' key presses (keys TSV, BIDS ``key`` rows), Escape
    dialogs (pauses CSV, BIDS ``pause`` rows) and session zeros (events sidecars), each row once; a merge
    again changes nothing; a station row that names no participant or session of its file, an older copy
    that lacks key presses merged before, or a session ID another station holds is refused before anything
    is written."""
    a, b = two_stations(tmp_path, quick)
    presses = add_presentation_records(a) + add_presentation_records(b)
    study = tmp_path / "study.db"
    assert run_cli("merge", a, b, "--out", study)[0] == 0
    validate(database_document(study), "study_database", str(study))

    (tmp_path / "ea").mkdir(), (tmp_path / "eb").mkdir(), (tmp_path / "em").mkdir()
    keys_a, pauses_a, events_a, onsets_a = export_tables(a, tmp_path / "ea")
    keys_b, pauses_b, events_b, onsets_b = export_tables(b, tmp_path / "eb")
    keys, pauses, events, onsets = export_tables(study, tmp_path / "em")
    assert keys[0] == keys_a[0] == keys_b[0] and len(keys) == 1 + presses  # each key press once
    assert keys[1:] == keys_a[1:] + keys_b[1:]  # in the order pressed, station a's sessions first
    assert pauses[0] == pauses_a[0] and pauses[1:] == pauses_a[1:] + pauses_b[1:] and len(pauses) == 1 + 24
    assert events == {**events_a, **events_b} and len(events) == 12 and not set(events_a) & set(events_b)
    kinds = [Counter(row[rows[0].index("trial_type")] for row in rows[1:]) for rows in events.values()]
    assert kinds == [{"key": 4, "pause": 1}] * 12  # the dialog before the first fixation: in the CSV only
    assert onsets == {**onsets_a, **onsets_b}
    assert all("This session's zero: the first flip" in text for text in onsets.values())

    once = digest(study)
    code, out, _ = run_cli("merge", a, b, "--out", study)
    assert code == 0 and "unchanged" in out and digest(study) == once

    older = tmp_path / "b-older.db"
    shutil.copyfile(b, older)
    connection = sqlite3.connect(older)
    connection.execute("DELETE FROM key_events WHERE fate = 'unmapped'")
    connection.commit()
    connection.close()
    assert_refused(tmp_path, older, match="lacks 0 participant(s), 0 trial(s) and 6 key press(es) merged from station")

    for damage, match in (
        ("INSERT INTO key_events VALUES ('nobody', {s}, 1, 0, 'end', 'q', 1.0, 2.0, 'unmapped')",
         "key_events row 25: participant 'nobody' is not in the participants table"),
        ("INSERT INTO pause_events SELECT participant_id, {s} + 999, order_position, practice, screen, onset_s, "
         + "shown_s, dialog_s, outcome, recorded_utc FROM pause_events LIMIT 1",
         "pause_events row 13: session {t} is not in the sessions table"),
        ("UPDATE key_events SET fate = 'lost' WHERE rowid = 2", "key_events row 2: fate: 'lost' is not one of"),
        ("UPDATE session_clocks SET zero_utc = 'noon'", "session_clocks row 1: zero_utc: 'noon' does not match"),
    ):
        damaged = tmp_path / "b-damaged.db"
        shutil.copyfile(b, damaged)
        connection = sqlite3.connect(damaged)
        (session,) = connection.execute("SELECT min(session_id) FROM sessions").fetchone()
        connection.execute(damage.format(s=session))
        connection.commit()
        connection.close()
        assert_refused(tmp_path, damaged, match=match.format(t=session + 999))
        damaged.unlink()

    clash = tmp_path / "b-clash.db"
    shutil.copyfile(b, clash)
    (taken,) = query(a, "SELECT min(session_id) FROM sessions")[0]
    connection = sqlite3.connect(clash)
    (mine,) = connection.execute("SELECT min(session_id) FROM sessions").fetchone()
    for table in ("sessions", "trials", "key_events", "pause_events", "session_clocks"):
        connection.execute(f"UPDATE {table} SET session_id = ? WHERE session_id = ?", (taken, mine))
    connection.commit()
    connection.close()
    assert_refused(tmp_path, clash, match=f"merge: 1 session ID(s) at more than one station: {taken} (stations a, b)")
