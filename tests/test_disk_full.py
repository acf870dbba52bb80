"""A full disk without root: ``PRAGMA max_page_count`` fills the study database, ``RLIMIT_FSIZE``
(with SIGXFSZ ignored, so that a write fails with EFBIG) every file of a child process, each at
random moments. Nothing finished is lost, the run ends with one line, no staging file stays,
and once space is back the same command resumes to the study an uninterrupted run gives.
The store's size check is also run beside a writer that checkpoints after every commit.
"""

from __future__ import annotations

import random
import sqlite3
import subprocess
import sys
import textwrap

import pytest
from helpers import ROOT, assert_one_line_error, digest, run_cli, write_protocol

from study.data.store import StudyStore, _check_file
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.observers.simulate import SimulatedObserver, load_model
from study.session.run import run_simulated_study
from thaumatrope.errors import InputError

ANSWERS = "participant_id, order_position, scene, condition, rating, rating_rt_s, answer, correct, judgment_rt_s"


def answers(db) -> list[tuple]:
    with sqlite3.connect(db) as connection:
        rows = connection.execute(f"SELECT {ANSWERS} FROM trials ORDER BY participant_id, order_position").fetchall()
    connection.close()
    return rows


def limited(command: list[str], file_size: int) -> subprocess.CompletedProcess:
    """``command`` (thaumatrope arguments) in a child whose files cannot grow past ``file_size`` bytes."""
    code = textwrap.dedent(
        f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({file_size}, {file_size}))
        from thaumatrope.cli import main
        sys.exit(main({[str(c) for c in command]!r}))
        """
    )
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.fixture
def protocol(tmp_path):
    return write_protocol(tmp_path, participants=6)


@pytest.fixture
def reference(protocol, tmp_path):
    """The uninterrupted study's answers."""
    db = tmp_path / "reference.db"
    assert run_cli("run", protocol, "--simulate-study", "--data", db)[0] == 0
    return answers(db)


def test_a_full_database_at_random_moments_loses_nothing_and_resumes(protocol, reference, tmp_path):
    loaded = load_protocol(protocol)
    stimuli = StudyStimuli(loaded, stand_in=False)
    model = load_model("paper")
    rng = random.Random(7)
    for attempt in range(4):
        db = tmp_path / f"s{attempt}.db"
        StudyStore.create(db, loaded, simulated=True, software_version="test").close()
        for _ in range(3):  # fill up, resume, fill up again
            store = StudyStore.open(db)
            pages = store.connection.execute("PRAGMA page_count").fetchone()[0]
            store.connection.execute(f"PRAGMA max_page_count = {pages + rng.randint(0, 2)}")
            before = answers(db)
            try:
                run_simulated_study(loaded, store, stimuli, lambda: SimulatedObserver(model, loaded), "test")
            except InputError as error:
                assert "every trial finished before is kept" in str(error)
            finally:
                store.close()
            after = answers(db)
            assert after[: len(before)] == before or set(before) <= set(after)  # nothing finished lost
        store = StudyStore.open(db)  # space is back
        run_simulated_study(loaded, store, stimuli, lambda: SimulatedObserver(model, loaded), "test")
        store.close()
        assert answers(db) == reference


CHECKPOINT_ON_A_FULL_DISK = textwrap.dedent(
    """
    import os, resource, signal, sys
    from study.design.protocol import load_protocol
    from study.session.run import run_simulated_study
    from study.observers.simulate import SimulatedObserver, load_model
    from study.design.stimuli import StudyStimuli
    from study.data.store import StudyStore
    protocol = load_protocol(sys.argv[1])
    store = StudyStore.open(sys.argv[2])
    store.connection.execute("PRAGMA wal_autocheckpoint = 0")  # every new trial stays in the WAL
    model = load_model("paper")
    run_simulated_study(
        protocol, store, StudyStimuli(protocol, False), lambda: SimulatedObserver(model, protocol), "test"
    )
    size = os.path.getsize(sys.argv[2])
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))  # the disk is full now
    try:
        store.connection.execute("PRAGMA wal_checkpoint(PASSIVE)")
    except Exception as error:
        print(error, flush=True)  # disk I/O error: EFBIG
    os._exit(0)  # the session dies: nothing closes the database
    """
)


def test_a_checkpoint_stopped_by_a_full_disk_leaves_a_database_every_command_reads(protocol, reference, tmp_path):
    """The checkpoint writes page 1 (the new page count) and fails to extend the file: the
    pages stay in the WAL, SQLite reads them all, and so must every command."""
    db = tmp_path / "s.db"
    assert run_cli("run", protocol, "--simulate", "paper", "--participant", "sim-01", "--data", db)[0] == 0
    result = subprocess.run(
        [sys.executable, "-c", CHECKPOINT_ON_A_FULL_DISK, str(protocol), str(db)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    size = db.stat().st_size
    header = db.read_bytes()[:100]
    assert int.from_bytes(header[28:32], "big") * int.from_bytes(header[16:18], "big") > size  # looks truncated
    assert db.with_name("s.db-wal").stat().st_size > 32
    code, out, err = run_cli("slots", db)
    assert code == 0, err
    assert out.count("finished") == 6
    assert run_cli("export", db, "--csv", tmp_path / "t.csv")[0] == 0
    assert len((tmp_path / "t.csv").read_text().splitlines()) == 1 + len(reference)
    assert run_cli("run", protocol, "--simulate-study", "--data", db)[0] == 0  # space is back: the study goes on
    assert answers(db) == reference
    with sqlite3.connect(db) as connection:
        assert connection.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    connection.close()


@pytest.mark.parametrize("seed", range(3))
def test_runs_and_exports_under_a_file_size_limit_end_in_one_line_and_resume(protocol, reference, tmp_path, seed):
    rng = random.Random(seed)
    db = tmp_path / "s.db"
    for _ in range(4):
        result = limited(["run", protocol, "--simulate-study", "--data", db], rng.randint(4096, 80_000))
        if result.returncode != 0:
            assert_one_line_error(result.returncode, result.stderr.splitlines()[-1] + "\n")
            assert "Traceback" not in result.stderr
        assert not list(tmp_path.glob(".*.creating*"))
    csv = tmp_path / "t.csv"
    assert run_cli("run", protocol, "--simulate-study", "--data", db)[0] == 0
    assert answers(db) == reference
    assert run_cli("export", db, "--csv", csv)[0] == 0
    earlier = digest(csv)
    result = limited(
        ["export", db, "--csv", csv, "--bids", tmp_path / "bids"], rng.randint(100, csv.stat().st_size - 1)
    )
    assert_one_line_error(result.returncode, result.stderr)
    assert digest(csv) == earlier and not list(tmp_path.rglob(".*.partial"))


def test_a_full_disk_while_creating_leaves_no_staging_files(protocol, tmp_path):
    db = tmp_path / "s.db"
    result = limited(["run", protocol, "--simulate-study", "--data", db], 2048)
    assert_one_line_error(result.returncode, result.stderr)
    assert "cannot create the study database" in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == [] and not db.exists()


WRITER = textwrap.dedent(
    """
    import sqlite3, sys
    connection = sqlite3.connect(sys.argv[1], isolation_level=None)
    connection.execute("PRAGMA wal_autocheckpoint = 1")  # a checkpoint after every commit
    connection.execute("CREATE TABLE IF NOT EXISTS padding (bytes BLOB)")
    print("ready", flush=True)
    for _ in range(int(sys.argv[2])):
        connection.execute("INSERT INTO padding VALUES (randomblob(20000))")  # new pages: the file grows
    connection.close()
    """
)


def test_the_size_check_holds_beside_checkpoints_that_grow_the_file(protocol, tmp_path):
    db = tmp_path / "s.db"
    assert run_cli("run", protocol, "--simulate", "paper", "--participant", "p1", "--data", db)[0] == 0
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(db), "1500"], stdout=subprocess.PIPE, text=True)
    assert writer.stdout.readline().strip() == "ready"
    checks = refusals = 0
    try:
        while writer.poll() is None:
            checks += 1
            try:
                _check_file(db)
            except InputError:
                refusals += 1
    finally:
        writer.wait(timeout=300)
    assert writer.returncode == 0 and checks > 100
    assert refusals == 0, f"{refusals} of {checks} checks refused a healthy database"
