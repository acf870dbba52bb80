"""Hostile inputs: names that would leave their folder, journals as export targets, damaged rows,
floats for integers, pipes and devices, values no machine holds, wrong successes, library noise.

Each test is one class of fault an adversarial user found; each ends in one line and exit 2
(or the documented success) with nothing written outside its folder and no input changed.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import threading

import nibabel as nib
import nrrd
import numpy as np
import pandas as pd
import pytest
from helpers import ROOT, assert_one_line_error, digest, run_cli, to_toml, write_protocol

from renderer.readers import load_volume
from renderer.scene import load_scene, scene_from_dict
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from thaumatrope.errors import InputError
from thaumatrope.output import write_atomically

SCENE = {"volume": {"phantom": "shells", "resolution": 8}, "render": {"width": 16, "height": 12}}


@pytest.fixture
def study(tmp_path):
    """A finished simulated study (2 participants x 4 trials) and its protocol."""
    protocol = write_protocol(tmp_path, participants=2)
    db = tmp_path / "s.db"
    assert run_cli("run", protocol, "--simulate-study", "--data", db)[0] == 0
    return protocol, db


def files_under(folder) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


# ----------------------------------------------------------------------------- names and folders


def test_a_study_name_that_is_a_path_never_becomes_a_file_outside_out(study, tmp_path):
    _, db = study
    deep = tmp_path / "a" / "b" / "c"
    deep.mkdir(parents=True)
    csv = deep / "t.csv"
    assert run_cli("export", db, "--csv", csv)[0] == 0
    before = files_under(tmp_path)
    for name in ("../../../ESCAPED", "a/b", "x" * 300):
        table = pd.read_csv(csv, dtype=object, keep_default_na=False)
        table["study"] = name
        edited = deep / "edited.csv"
        table.to_csv(edited, index=False)
        code, _, err = run_cli("analyze", edited, "--out", deep / "an")
        assert_one_line_error(code, err)
        assert "study" in err
        edited.unlink()
        assert files_under(tmp_path) - before <= {"a/b/c/an"}
        assert not any((deep / "an").iterdir()) if (deep / "an").exists() else True


def test_a_database_with_an_edited_study_name_or_slot_count_is_refused(study, tmp_path):
    _, db = study
    for table, column, value in (("study", "name", "../../ESCAPED"), ("study", "participants", 10**12),
                                 ("participants", "participant_id", None), ("participants", "slot", 7)):
        copy = tmp_path / f"{column}.db"
        copy.write_bytes(db.read_bytes())
        with sqlite3.connect(copy) as connection:
            connection.execute(f"UPDATE {table} SET {column} = ? WHERE rowid = 1", (value,))
        connection.close()
        for command in (
            ("slots", copy),
            ("analyze", copy, "--out", tmp_path / "an"),
            ("export", copy, "--csv", tmp_path / "e.csv"),
        ):
            code, out, err = run_cli(*command)
            assert_one_line_error(code, err)
            assert f"damaged {table} table" in err and len(out.splitlines()) <= 1
    assert not (tmp_path.parent / "ESCAPED").exists()


def test_file_in_and_the_writer_refuse_names_that_leave_the_folder(tmp_path):
    from thaumatrope.output import file_in

    for name in ("..", "../x", "a/b", "a\x00b", "é" * 200):
        with pytest.raises(InputError, match="refusing to write"):
            file_in(tmp_path, name)
    with pytest.raises(InputError):
        write_atomically(tmp_path / ("n" * 256), "x")
    with pytest.raises(InputError, match="NUL"):
        write_atomically(tmp_path / "a\x00b" / "c", "x")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- export targets and rows


def test_export_never_writes_onto_another_database_journal_or_a_protocol(study, tmp_path):
    protocol, db = study
    other = tmp_path / "b" / "b.db"
    other.parent.mkdir()
    assert run_cli("run", write_protocol(other.parent, participants=2), "--simulate-study", "--data", other)[0] == 0
    holder = sqlite3.connect(other)  # a live session: its -wal and -shm exist
    holder.execute("PRAGMA wal_autocheckpoint = 0")
    holder.execute("UPDATE sessions SET responder = responder")
    wal, shm = other.with_name("b.db-wal"), other.with_name("b.db-shm")
    assert wal.exists() and shm.exists()
    try:
        kept = {p: digest(p) for p in (wal, shm, protocol)}
        for target in (wal, shm, other.with_name("b.db-journal"), protocol):
            code, _, err = run_cli("export", db, "--csv", target)
            assert_one_line_error(code, err)
        for target in (wal, shm, other.with_name("b.db-journal")):  # never, even with --force
            code, _, err = run_cli("export", db, "--csv", target, "--force")
            assert_one_line_error(code, err)
            assert "journal" in err
        assert {p: digest(p) for p in kept} == kept and not other.with_name("b.db-journal").exists()
    finally:
        holder.close()
    store = StudyStore.open(other, read_only=True)
    assert len(store.trial_rows()) == 8
    store.close()


def damaged_copy(db, tmp_path, sql: str, name: str):
    copy = tmp_path / name
    copy.write_bytes(db.read_bytes())
    with sqlite3.connect(copy) as connection:
        connection.executescript(sql)
    connection.close()
    return copy


@pytest.mark.parametrize(
    "sql",
    [
        "UPDATE trials SET rating = 99 WHERE trial_id = 1;",
        "UPDATE trials SET correct = 2 WHERE trial_id = 2;",
        "UPDATE trials SET scene = x'00ff' WHERE trial_id = 3;",
        "DELETE FROM participants WHERE participant_id = 'sim-01';",
        # duplicate rows: the table rebuilt without its UNIQUE keys, one row copied
        (
            "CREATE TABLE t2 AS SELECT * FROM trials; DROP TABLE trials; CREATE TABLE trials AS SELECT * FROM t2; "
            "DROP TABLE t2; INSERT INTO trials SELECT * FROM trials LIMIT 1;"
        ),
    ],
    ids=["rating-99", "correct-2", "blob", "missing-participant", "duplicate"],
)
def test_export_refuses_a_damaged_row_and_keeps_the_earlier_csv(study, tmp_path, sql):
    _, db = study
    csv = tmp_path / "t.csv"
    assert run_cli("export", db, "--csv", csv)[0] == 0
    earlier = digest(csv)
    copy = damaged_copy(db, tmp_path, sql, "damaged.db")
    code, _, err = run_cli("export", copy, "--csv", csv, "--bids", tmp_path / "bids")
    if "trials table of another" in err:  # the rebuilt table: refused at the open already
        assert_one_line_error(code, err)
    else:
        assert_one_line_error(code, err)
        assert "not exported" in err
    assert digest(csv) == earlier and not (tmp_path / "bids").exists()


# ----------------------------------------------------------------------------- scene values


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"render": {"width": 64.0, "height": 12}}, "render.width: must be written as an integer"),
        ({"transfer_function": {"table_size": 256.0}}, "transfer_function.table_size: must be written as an integer"),
        ({"thaumatrope": {"period": 3.0}}, "thaumatrope.period: must be written as an integer"),
        ({"thaumatrope": {"mask_kernel": 7.0}}, "thaumatrope.mask_kernel: must be written as an integer"),
        ({"view": {"volume_width_mm": 1e300}}, "view.volume_width_mm"),
        ({"shading": {"blur_sigma": 1e300}}, "shading.blur_sigma"),
        ({"thaumatrope": {"white": 1e-300}}, "thaumatrope.white"),
        ({"thaumatrope": {"mask_kernel": 1000000001}}, "thaumatrope.mask_kernel"),
        ({"thaumatrope": {"period": 1000000000}}, "thaumatrope.period"),
        ({"transfer_function": {"points": [[0, 0, 0, 0, 0], [1, 2, 0, 0, 1]]}}, "transfer_function.points.1.1"),
        ({"transfer_function": {"points": [[0, 0, 0, 0, 0], [1, 1, 1, 1, 1.5]]}}, "transfer_function.points.1.4"),
        ({"dataset": "../x"}, "dataset"),
    ],
)
def test_scene_values_no_machine_holds_are_refused_in_the_schema(changes, field):
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        scene_from_dict({**SCENE, **changes})


def test_a_stand_in_larger_than_memory_is_refused_with_the_estimate(tmp_path, monkeypatch):
    from renderer import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 4 * 2**30)
    protocol = write_protocol(
        tmp_path,
        volumes={
            "Frog": 'path = "missing.raw"\nformat = "raw"\ndtype = "uint8"',
            "Part": 'phantom = "machined_part"\nresolution = 12',
        },
        datasets={"Frog": {"stand_in_shape": [1024, 1024, 1024]}},
    )
    code, _, err = run_cli("run", protocol, "--simulate-study", "--stand-in", "--data", tmp_path / "s.db")
    assert_one_line_error(code, err)
    assert "1024x1024x1024" in err and "48.00 GiB" in err and "4.00 GiB available" in err
    assert not (tmp_path / "s.db").exists()


# ----------------------------------------------------------------------------- files that are no files


def test_pipes_devices_deep_and_huge_toml_are_one_line(tmp_path):
    from renderer.inputs import load_toml

    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 1000 + "]" * 1000 + "\n")
    nested = tmp_path / "nested.toml"
    nested.write_text("x = " + "[" * 40 + "]" * 40 + "\n")
    huge = tmp_path / "huge.toml"
    huge.write_text("x = " + "9" * 5000 + "\n")
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (5 * 2**20))
    for path in (fifo, "/dev/zero", deep, nested, huge, big, tmp_path):
        with pytest.raises(InputError):
            load_toml(path, "scene file")
        for command in (("render", path, "--out", tmp_path / "out"), ("plan", path)):
            code, _, err = run_cli(*command)
            assert_one_line_error(code, err)
    with pytest.raises(InputError, match="not a regular file"):
        load_volume(fifo, format="raw", dtype="uint8", slice_shape=(2, 2))
    code, _, err = run_cli(
        "run", write_protocol(tmp_path), "--simulate", str(fifo), "--participant", "p1", "--data", tmp_path / "s.db"
    )
    assert_one_line_error(code, err)
    assert not (tmp_path / "out").exists() and not (tmp_path / "s.db").exists()


def test_nul_long_names_and_bad_delays_are_refused_before_a_database_exists(tmp_path):
    protocol = write_protocol(tmp_path)
    text = protocol.read_text()
    for scene in ("scenes/a\\u0000b.toml", "scenes/" + "s" * 300 + ".toml"):
        bad = tmp_path / "bad.toml"
        bad.write_text(text.replace('"scenes/shells_A.toml"', f'"{scene}"'))
        with pytest.raises(InputError):
            load_protocol(bad)
    long_volume = tmp_path / "long.toml"
    long_volume.write_text(to_toml({"volume": {"path": "v" * 300 + ".raw", "format": "raw"}}))
    code, _, err = run_cli("render", long_volume, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    for delay in ("nan", "inf", "-1"):
        code, _, err = run_cli(
            "run", protocol, "--simulate-study", "--data", tmp_path / "s.db", "--simulate-delay", delay
        )
        assert_one_line_error(code, err)
        assert "--simulate-delay" in err and not (tmp_path / "s.db").exists()


# ----------------------------------------------------------------------------- wrong successes


def test_zero_or_nan_spacings_in_volume_headers_are_refused(tmp_path):
    data = np.zeros((4, 4, 4), dtype=np.uint8)
    for spacings in ([0.0, 1.0, 1.0], [1.0, float("nan"), 1.0]):
        path = tmp_path / "v.nrrd"
        nrrd.write(str(path), data, {"spacings": spacings}, index_order="C")
        with pytest.raises(InputError, match="NRRD spacings must be positive"):
            load_volume(path)
        assert load_volume(path, spacing=(2.0, 2.0, 2.0)).spacing.tolist() == [2.0, 2.0, 2.0]
    image = nib.Nifti1Image(data, np.eye(4))
    image.header["pixdim"][1:4] = [1.0, 0.0, 1.0]
    nib.save(image, tmp_path / "v.nii")
    with pytest.raises(InputError, match="pixdim must be positive"):
        load_volume(tmp_path / "v.nii")


def test_an_observer_model_naming_an_absent_dataset_is_refused(tmp_path):
    model = tmp_path / "model.toml"
    model.write_text(
        to_toml(
            {
                "p_correct": {"traditional": 0.5, "thaumatrope": 0.7},
                "p_correct_by_dataset": {"Hed": {"thaumatrope": 0.6}},
                "rating": {"traditional": [0.1] * 5 + [0.5], "thaumatrope": [0.1] * 5 + [0.5]},
                "rt": {"rating_median_s": 4.0, "rating_sigma": 0.5, "judgment_median_s": 2.5, "judgment_sigma": 0.5},
            }
        )
    )
    code, _, err = run_cli(
        "run", write_protocol(tmp_path), "--simulate", model, "--participant", "p1", "--data", tmp_path / "s.db"
    )
    assert_one_line_error(code, err)
    assert "p_correct_by_dataset.Hed" in err and not (tmp_path / "s.db").exists()
    assert (
        run_cli(
            "run", write_protocol(tmp_path), "--simulate", "paper", "--participant", "p1", "--data", tmp_path / "s.db"
        )[0]
        == 0
    )


def test_two_simulated_studies_at_once_share_the_slots(tmp_path):
    protocol = write_protocol(tmp_path, participants=6)
    db = tmp_path / "s.db"
    assert run_cli("plan", protocol)[0] == 0
    command = [
        sys.executable,
        "-m",
        "thaumatrope",
        "run",
        str(protocol),
        "--simulate-study",
        "--data",
        str(db),
        "--simulate-delay",
        "0.02",
    ]
    first = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    threading.Event().wait(1.0)
    second = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = [p.communicate(timeout=300) for p in (first, second)]
    assert [first.returncode, second.returncode] == [0, 0], results
    store = StudyStore.open(db, read_only=True)
    rows = store.participant_rows()
    store.close()
    assert sorted(r["status"] for r in rows) == ["finished"] * 6 and sum(r["trials"] for r in rows) == 24


def test_render_refuses_a_link_in_its_output_folder(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(to_toml(SCENE))
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    (out / "left.png").symlink_to(victim)
    code, _, err = run_cli("render", scene, "--out", out)
    assert_one_line_error(code, err)
    assert "symbolic link" in err and victim.read_text() == "keep"


def test_analyze_never_overwrites_its_own_input(study, tmp_path):
    _, db = study
    out = tmp_path / "an"
    out.mkdir()
    csv = out / "table2.csv"
    assert run_cli("export", db, "--csv", csv)[0] == 0
    before = digest(csv)
    code, _, err = run_cli("analyze", csv, "--out", out)
    assert_one_line_error(code, err)
    assert "lies in the output folder" in err and digest(csv) == before


# ----------------------------------------------------------------------------- library noise


def test_library_warnings_stay_behind_the_one_error_line(tmp_path):
    data = np.zeros((4, 4, 4), dtype=np.uint8)
    image = nib.Nifti1Image(data, np.eye(4))
    image.header["pixdim"][1:4] = [0.0, 0.0, 0.0]
    path = tmp_path / "v.nii"
    nib.save(image, path)
    raw = bytearray(path.read_bytes())
    raw[0:4] = (100).to_bytes(4, "little")  # sizeof_hdr should be 348: nibabel complains
    path.write_bytes(bytes(raw))
    scene = tmp_path / "scene.toml"
    scene.write_text(to_toml({"volume": {"path": "v.nii"}, "render": {"width": 16, "height": 12}}))
    result = subprocess.run(
        [sys.executable, "-m", "thaumatrope", "render", str(scene), "--out", str(tmp_path / "out")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert_one_line_error(result.returncode, result.stderr)


def test_a_scene_file_reads_as_before(tmp_path):
    """The guarded reader changes nothing for an ordinary file."""
    path = tmp_path / "scene.toml"
    path.write_text(to_toml(SCENE))
    assert load_scene(path).camera.width_px == 16
