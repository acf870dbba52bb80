"""The output guard and the writers of ``thaumatrope/output.py``, and the commands that rely on them:
journal names, links, missing folders, two writers of one output, leftovers of killed writers,
files changed in place (tune --write), and bounded messages."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import assert_one_line_error, run_cli, to_toml, write_protocol

from thaumatrope.errors import InputError
from thaumatrope.output import check_target, output_lock, remove_stale, write_atomically, write_in_place

ROOT = Path(__file__).resolve().parent.parent


def dead_pid() -> int:
    """The ID of a process that has ended (and so no longer runs)."""
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


@pytest.mark.parametrize("name", ["s.db-journal", "s.db-wal", "s.db-shm", "anything-wal"])
def test_a_journal_name_is_refused_for_every_output(tmp_path, name):
    with pytest.raises(InputError, match="named as an SQLite journal"):
        check_target(tmp_path / name)
    with pytest.raises(InputError, match="named as an SQLite journal"):
        write_atomically(tmp_path / name, "x")
    assert not (tmp_path / name).exists()


def test_links_missing_folders_and_empty_names_are_refused(tmp_path):
    outside = tmp_path / "outside"
    (tmp_path / "dangling").symlink_to(outside)
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    for name, match in (("dangling", "symbolic link \\(dangling\\)"), ("loop", "symbolic link")):
        with pytest.raises(InputError, match=match):
            write_atomically(tmp_path / name, "x")
    assert not outside.exists()
    with pytest.raises(InputError, match="does not exist"):
        check_target(tmp_path / "no" / "t.csv", create_folder=False)
    assert not (tmp_path / "no").exists()
    with pytest.raises(InputError, match="names no file"):
        check_target(Path(""))


def test_a_second_writer_waits_for_the_first_and_refuses_after_its_wait(tmp_path):
    target = tmp_path / "t.csv"
    with output_lock(target):
        assert (tmp_path / ".t.csv.lock").read_text().strip() == str(os.getpid())
        with pytest.raises(InputError, match=r"another process \(pid \d+\) has been writing it"), output_lock(
            target, wait_s=0.2
        ):
            pass
    assert not (tmp_path / ".t.csv.lock").exists()  # removed on release
    with output_lock(target, wait_s=0.2):  # free again
        pass


def test_what_a_dead_writer_staged_is_removed_and_a_live_ones_kept(tmp_path):
    dead, alive = dead_pid(), os.getpid()
    (tmp_path / f".s.db.{dead}.creating").write_bytes(b"x")
    (tmp_path / f".s.db.{dead}.creating-journal").write_bytes(b"x")
    (tmp_path / f".s.db.{dead}.staging").mkdir()
    (tmp_path / f".s.db.{dead}.staging" / "copy.db").write_bytes(b"x")
    (tmp_path / f".s.db.{alive}.merging").write_bytes(b"x")
    (tmp_path / f".other.db.{dead}.merging").write_bytes(b"x")
    removed = remove_stale(tmp_path / "s.db")
    assert sorted(p.name for p in removed) == sorted(
        [f".s.db.{dead}.creating", f".s.db.{dead}.creating-journal", f".s.db.{dead}.staging"]
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f".s.db.{alive}.merging", f".other.db.{dead}.merging"])


@pytest.fixture(scope="module")
def stations(tmp_path_factory) -> tuple[Path, Path, Path]:
    """Two finished stations of one 4-slot study, and its protocol."""
    folder = tmp_path_factory.mktemp("stations")
    protocol = write_protocol(folder, participants=4)
    for name, block in (("a", "0-1"), ("b", "2-3")):
        command = ("run", protocol, "--simulate-study", "--station", name, "--slots", block, "--data")
        assert run_cli(*command, folder / f"{name}.db")[0] == 0
    return folder / "a.db", folder / "b.db", protocol


def trials(path: Path) -> int:
    connection = sqlite3.connect(path)
    try:
        return connection.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
    finally:
        connection.close()


def test_two_merges_into_one_output_at_once_lose_nothing(stations, tmp_path):
    """Each merge adds its own station: the second waits for the first and merges into its result."""
    a, b, _ = stations
    expected = trials(a) + trials(b)
    environment = {**os.environ, "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    out = tmp_path / "m.db"
    processes = [
        subprocess.Popen(
            [sys.executable, "-m", "thaumatrope", "merge", str(station), "--out", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=environment, cwd=ROOT,
        )
        for station in (a, b)
    ]
    results = [p.communicate(timeout=300) for p in processes]
    assert [p.returncode for p in processes] == [0, 0], results
    assert trials(out) == expected
    code, listing, _ = run_cli("slots", out)
    assert code == 0 and "station a: slots 0-1" in listing and "station b: slots 2-3" in listing, listing
    assert not list((tmp_path / "tmp").iterdir())  # no staging copy in the system's temporary folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.db", "tmp"]  # and none left beside


def test_a_killed_runs_and_merges_leftovers_are_removed_by_the_next(stations, tmp_path):
    a, b, protocol = stations
    dead = dead_pid()
    for name in (f".s.db.{dead}.creating", f".s.db.{dead}.creating-journal", f".m.db.{dead}.merging"):
        (tmp_path / name).write_bytes(b"participant data")
    (tmp_path / f".m.db.{dead}.staging").mkdir()
    (tmp_path / f".m.db.{dead}.staging" / "a.db").write_bytes(b"participant data")
    assert run_cli("run", protocol, "--simulate-study", "--data", tmp_path / "s.db")[0] == 0
    assert run_cli("merge", a, b, "--out", tmp_path / "m.db")[0] == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.db", "s.db"]


def test_merge_names_the_station_and_row_of_a_damaged_trial(stations, tmp_path):
    a, b, _ = stations
    damaged = tmp_path / "b.db"
    damaged.write_bytes(b.read_bytes())
    connection = sqlite3.connect(damaged)
    connection.execute("UPDATE trials SET rating = 99 WHERE rowid = 2")
    connection.commit()
    connection.close()
    code, _, err = run_cli("merge", a, damaged, "--out", tmp_path / "m.db")
    assert_one_line_error(code, err)
    assert f"{damaged} (station b (slots 2-3)): trial row 2" in err and "rating" in err and "not merged" in err, err
    assert not (tmp_path / "m.db").exists()


def test_write_in_place_keeps_mode_and_hard_links_and_refuses_a_read_only_file(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text("a = 1\n")
    scene.chmod(0o640)
    other = tmp_path / "other.toml"
    os.link(scene, other)
    inode = scene.stat().st_ino
    write_in_place(scene, "a = 2\n")
    assert other.read_text() == "a = 2\n" and scene.stat().st_ino == inode and scene.stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.toml", "scene.toml"]
    scene.chmod(0o444)  # refused for root too, who could write it
    with pytest.raises(InputError, match="is read-only"):
        write_in_place(scene, "a = 3\n")
    assert scene.read_text() == "a = 2\n" and scene.stat().st_mode & 0o777 == 0o444


def test_tune_write_refuses_a_linked_scene_before_measuring(tmp_path, monkeypatch):
    import renderer.cli

    scene = ROOT / "protocols" / "scenes" / "shells_A.toml"
    (tmp_path / "real.toml").write_bytes(scene.read_bytes())
    (tmp_path / "scene.toml").symlink_to(tmp_path / "real.toml")

    def never(*args, **kwargs):
        raise AssertionError("measured before the scene was checked")

    monkeypatch.setattr(renderer.cli, "tune", never)
    code, _, err = run_cli("tune", tmp_path / "scene.toml", "--out", tmp_path / "t", "--write")
    assert_one_line_error(code, err)
    assert "symbolic link" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["real.toml", "scene.toml"]


def test_an_error_quoting_a_huge_value_is_bounded(tmp_path):
    import tomllib

    document = tomllib.loads((ROOT / "protocols" / "scenes" / "shells_A.toml").read_text())
    document["transfer_function"]["points"] = [[0.0, 0.0, 0.0, 0.0, 0.0]] * 4999 + [[0.5, 0.0, 0.0, 0.0]]
    scene = tmp_path / "scene.toml"
    scene.write_text(to_toml(document))
    code, _, err = run_cli("render", scene, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert "transfer_function" in err and len(err) < 1200, err


def test_a_full_disk_while_copying_a_station_is_named_as_such(stations, tmp_path, monkeypatch):
    """The copy beside --out fails to write: the message says the disk is full, not that the station is unreadable."""
    import builtins
    import errno

    import study.data.merge

    a, b, _ = stations

    class FullDisk:
        def __init__(self, handle):
            self.handle = handle

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.handle.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def flush(self):
            pass

    def opening(path, mode="r", *args, **kwargs):
        handle = builtins.open(path, mode, *args, **kwargs)  # noqa: SIM115 (closed by the caller)
        return FullDisk(handle) if "w" in mode else handle

    monkeypatch.setattr(study.data.merge, "open", opening, raising=False)
    code, _, err = run_cli("merge", a, b, "--out", tmp_path / "m.db")
    assert_one_line_error(code, err)
    assert f"{a}: cannot copy the station database beside the merged study" in err and "No space left" in err, err
    assert "cannot read" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_stimulus_frames_are_built_in_the_cache_and_a_killed_builders_removed(tmp_path):
    from renderer import cache

    dead = dead_pid()
    for kind in ("partial", "staging"):
        (tmp_path / f".k1.{dead}.{kind}").mkdir()
        (tmp_path / f".k1.{dead}.{kind}" / "left_0.png").write_bytes(b"frame")
    with cache.staging(tmp_path, "k1") as folder:
        assert folder.parent == tmp_path and folder.name == f".k1.{os.getpid()}.partial"
        assert sorted(p.name for p in tmp_path.iterdir()) == [folder.name]
    assert not list(tmp_path.iterdir())
