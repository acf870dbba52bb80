"""Bad input to the study and analysis commands: one line, exit code 2, nothing written or lost."""

from __future__ import annotations

import math
import os
import shutil
import sqlite3
import subprocess
from pathlib import Path

import pandas as pd
import pytest
from helpers import PROTOCOLS, assert_one_line_error, digest, run_cli, write_protocol

from analysis.data import load_trials
from study.presentation.display_check import passed_check
from thaumatrope.cli import main
from thaumatrope.errors import InputError

MODEL = (
    "[p_correct]\ntraditional = 0.5\nthaumatrope = 0.7\n"
    "[rating]\ntraditional = [0, 0, 0, 0.5, 0.5, 0]\nthaumatrope = [0, 0, 0, 0.5, 0.5, 0]\n[rt]\n"
)


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """A finished simulated study: 2 participants x 4 scenes, traditional vs thaumatrope."""
    folder = tmp_path_factory.mktemp("refusals")
    db = folder / "s.db"
    code, _, err = run_cli("run", write_protocol(folder, participants=2), "--simulate-study", "--data", db)
    assert code == 0, err
    return db


def copy_of(study: Path, folder: Path, sql: str | None = None) -> Path:
    """A copy of the study database, with ``sql`` run on it."""
    folder.mkdir(exist_ok=True)
    copy = Path(shutil.copy(study, folder / "s.db"))
    if sql:
        with sqlite3.connect(copy) as connection:
            connection.execute(sql)
        connection.close()
    return copy


@pytest.mark.parametrize(
    ("sql", "found"),
    [
        ("DELETE FROM trials", "the data has 0 (no valid rows)"),
        ("UPDATE trials SET rating = 99", "the data has 0 (no valid rows); 8 rows failed"),
        ("DELETE FROM trials WHERE condition = 'thaumatrope'", "the data has 1 (traditional)"),
    ],
)
def test_a_database_without_both_conditions_is_refused_as_its_csv_export(study, tmp_path, sql, found):
    db = copy_of(study, tmp_path / "db", sql)
    csv = tmp_path / "t.csv"
    code, _, err = run_cli("export", db, "--csv", csv)
    if "99" in sql:  # damaged rows are never exported
        assert_one_line_error(code, err)
        assert "trial row 1" in err and "not exported" in err and not csv.exists()
    else:
        assert code == 0, err
    for data in (db, csv) if csv.exists() else (db,):
        code, _, err = run_cli("analyze", data, "--out", tmp_path / "out")
        assert_one_line_error(code, err)
        assert f"{data}: the analysis compares two conditions; {found}" in err
        assert not (tmp_path / "out").exists()


def test_a_csv_with_a_trial_twice_is_refused_and_an_infinite_time_is_named(study, tmp_path):
    csv = tmp_path / "t.csv"
    assert run_cli("export", study, "--csv", csv)[0] == 0
    table = pd.read_csv(csv, dtype=object, keep_default_na=False)
    twice = tmp_path / "twice.csv"
    pd.concat([table, table.iloc[[2]]]).to_csv(twice, index=False)
    code, _, err = run_cli("analyze", twice, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert f"rows 3 and 9 are both participant {table.loc[2, 'participant_id']}'s scene {table.loc[2, 'scene']}" in err
    assert not (tmp_path / "out").exists()
    again = table.iloc[[2]].assign(scene="another", order_position=table.loc[2, "order_position"] + ".0")
    pd.concat([table, again]).to_csv(twice, index=False)  # the same position, written otherwise
    code, _, err = run_cli("analyze", twice, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert f"rows 3 and 9 are both participant {table.loc[2, 'participant_id']}'s order_position" in err
    table.loc[3, "judgment_rt_s"] = "inf"
    table.to_csv(csv, index=False)
    data = load_trials(csv)
    assert len(data.frame) == 7 and [str(b) for b in data.bad_rows] == [
        (
            f"row 4 (participant {table.loc[3, 'participant_id']}, scene {table.loc[3, 'scene']}): "
            "judgment_rt_s: must be a finite number, got inf"
        )
    ]


@pytest.mark.parametrize(
    "content", [b"\xff\xfe{}", b"[1, 2]", b'{"rows @ here": [1]}', b'{"rows @ here": {"passed": "false"}}']
)
def test_a_damaged_display_check_record_is_one_line_before_any_window(tmp_path, monkeypatch, content):
    monkeypatch.setenv("THAUMATROPE_CONFIG", str(tmp_path))
    record = tmp_path / "display-checks.json"
    record.write_bytes(content)
    code, _, err = run_cli("display-check", "--display", "rows", "--seconds", "1")
    assert_one_line_error(code, err)
    assert f"{record}: unreadable display-check record" in err and record.read_bytes() == content
    with pytest.raises(InputError, match="unreadable display-check record"):  # what `run` asks for a person
        passed_check(None, "here")


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--cohen-d", "0"], "--cohen-d 0.0: an effect of 0"),
        (["--cohen-d", "nan"], "--cohen-d nan: the effect must be a finite number"),
        (["--cohen-d", "inf"], "--cohen-d inf: the effect must be a finite number"),
        (["--rates", "0.7", "0.7"], "--rates 0.7 0.7: an effect of 0"),
        (["--rates", "nan", "0.5"], "--rates nan 0.5: must be probabilities"),
    ],
)
def test_power_refuses_effects_it_cannot_solve_for(flags, named):
    code, _, err = run_cli("power", PROTOCOLS / "demo.toml", *flags, "--simulations", "2")
    assert_one_line_error(code, err)
    assert named in err


def test_power_answers_the_least_count_for_an_effect_too_large_for_the_solver():
    code, out, err = run_cli(
        "power", PROTOCOLS / "demo.toml", "--rates", "1", "0", "--cohen-d", "100", "--simulations", "2"
    )
    assert code == 0 and not err.strip(), err
    assert "d = 100.0 needs 2 participants" in out and "rates 1.0 vs 0.0 need 2 participants" in out


@pytest.mark.parametrize("seconds", ["0", "-1", "nan", "inf", "0.5", "601"])
def test_display_check_needs_a_sensible_duration(seconds, capsys):
    from study.cli import check_seconds

    code = main(["display-check", "--display", "rows", "--seconds", seconds])
    err = capsys.readouterr().err
    assert_one_line_error(code, err)
    assert f"display-check: argument --seconds: {seconds!r}: give 1 to 600 seconds" in err
    assert check_seconds("1") == 1.0 and check_seconds("600") == 600.0


@pytest.mark.parametrize(
    ("changes", "field"),
    [({"timing": {"fixation_s": math.nan, "max_viewing_s": 10.0}}, "timing.fixation_s"),
     ({"timing": {"fixation_s": 0.5, "max_viewing_s": math.nan}}, "timing.max_viewing_s"),
     ({"timing": {"fixation_s": -math.inf, "max_viewing_s": 10.0}}, "timing.fixation_s")],
)  # fmt: skip
def test_a_protocol_number_that_is_not_finite_is_refused_before_the_database(tmp_path, changes, field):
    protocol = write_protocol(tmp_path, **changes)
    for command in (["plan", protocol], ["run", protocol, "--simulate-study", "--data", tmp_path / "s.db"]):
        code, _, err = run_cli(*command)
        assert_one_line_error(code, err)
        assert f"{protocol}: {field}: " in err
    assert not (tmp_path / "s.db").exists()


@pytest.mark.parametrize(
    ("rt", "field"),
    [
        ("rating_median_s = 4\nrating_sigma = 9999\njudgment_median_s = 2\njudgment_sigma = 0.5", "rt.rating_sigma"),
        (
            "rating_median_s = 4\nrating_sigma = 0.5\njudgment_median_s = 9999\njudgment_sigma = 0.5",
            "rt.judgment_median_s",
        ),
        (
            "rating_median_s = 1e-300\nrating_sigma = 0.5\njudgment_median_s = 2\njudgment_sigma = 0.5",
            "rt.rating_median_s",
        ),
        ("rating_median_s = 4\nrating_sigma = 0.5\njudgment_median_s = 2\njudgment_sigma = nan", "rt.judgment_sigma"),
    ],
)
def test_observer_model_times_outside_their_bounds_are_refused_before_the_database(tmp_path, rt, field):
    model = tmp_path / "model.toml"
    model.write_text(MODEL + rt + "\n")
    code, _, err = run_cli(
        "run", write_protocol(tmp_path), "--simulate", model, "--simulate-study", "--data", tmp_path / "s.db"
    )
    assert_one_line_error(code, err)
    assert f"{model}: {field}: must be a number from" in err
    assert not (tmp_path / "s.db").exists()


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): digest(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def test_bids_refuses_a_folder_of_another_export_and_refreshes_its_own(study, tmp_path):
    bids = tmp_path / "bids"
    assert run_cli("export", study, "--bids", bids)[0] == 0
    assert run_cli("export", study, "--bids", bids)[0] == 0  # the same study database: brought up to date
    before = snapshot(bids)
    other = tmp_path / "other.db"  # the same protocol, another database
    assert run_cli("run", write_protocol(tmp_path / "p", participants=2), "--simulate-study", "--data", other)[0] == 0
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "notes.txt").write_text("keep\n")
    for target in (bids, notes):
        code, _, err = run_cli("export", other, "--csv", tmp_path / "t.csv", "--bids", target)
        assert_one_line_error(code, err)
        assert f"{target}: not empty, and not an earlier BIDS export of this study database" in err
        assert not (tmp_path / "t.csv").exists()  # refused before the CSV is written
    assert snapshot(bids) == before and (notes / "notes.txt").read_text() == "keep\n"
    assert run_cli("export", other, "--bids", tmp_path / "empty")[0] == 0


def test_bids_export_with_its_csv_inside_and_into_folders_made_for_it(study, tmp_path):
    """The CSV written into the BIDS folder in the same command; a folder holding only a .git
    (a dataset made for the export); an export written before the source named the database's
    creation time."""
    import json

    both = tmp_path / "both"
    code, _, err = run_cli("export", study, "--csv", both / "trials.csv", "--bids", both)
    assert code == 0, err
    assert run_cli("export", study, "--csv", both / "trials.csv", "--bids", both)[0] == 0
    dataset = tmp_path / "dataset"
    (dataset / ".git").mkdir(parents=True)
    assert run_cli("export", study, "--bids", dataset)[0] == 0
    description = both / "dataset_description.json"
    old = json.loads(description.read_text())
    source = old["GeneratedBy"][0]["Description"]
    old["GeneratedBy"][0]["Description"] = (
        source[: source.index(" (database created")] + source[source.index(")") + 1 :]
    )
    assert old["GeneratedBy"][0]["Description"].count(",") == 1  # "study NAME, protocol sha256 HASH", as before
    description.write_text(json.dumps(old))
    assert run_cli("export", study, "--bids", both)[0] == 0


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder nobody can create files in (chmod for a user, the immutable attribute for root)."""
    folder = tmp_path / "ro"
    folder.mkdir()

    def protect(on: bool) -> bool:
        if os.geteuid() != 0:
            folder.chmod(0o555 if on else 0o755)
            return True
        return subprocess.run(["chattr", "+i" if on else "-i", folder], capture_output=True).returncode == 0

    yield folder, protect
    protect(False)


def test_a_database_in_a_read_only_folder_is_read_and_a_write_names_the_folder(
    study, tmp_path, read_only_folder, monkeypatch
):
    folder, protect = read_only_folder
    db = Path(shutil.copy(study, folder / "s.db"))
    if not protect(True):  # root without the immutable attribute (a container): the folder reads as read-only
        real_access = os.access
        monkeypatch.setattr(
            os,
            "access",
            lambda p, mode: (
                real_access(p, mode) and not (mode & os.W_OK and Path(p).resolve() in (folder.resolve(), db.resolve()))
            ),
        )
    assert run_cli("analyze", db, "--out", tmp_path / "out")[0] == 0
    code, out, err = run_cli("export", db, "--csv", tmp_path / "t.csv")
    assert code == 0 and "8 trials" in out, err
    code, out, err = run_cli("slots", db)
    assert code == 0 and "sim-01  finished  4 trials" in out, err
    for command in (
        ["slots", db, "--give-back", "sim-01"],
        ["run", PROTOCOLS / "demo.toml", "--simulate-study", "--data", db],
    ):
        code, _, err = run_cli(*command)
        assert_one_line_error(code, err)
        assert f"its folder {folder} is read-only" in err
    assert sorted(p.name for p in folder.iterdir()) == ["s.db"] and digest(db) == digest(study)


@pytest.mark.parametrize("flag", ["--window-size", "--stimulus-size"])
def test_window_and_stimulus_sizes_are_bounded_by_the_largest_render_target(flag, capsys):
    """100000x100000 gave an X BadValue error (several lines) instead of one line."""
    from thaumatrope.cli import main

    code = main(
        ["run", str(PROTOCOLS / "demo.toml"), "--participant", "P01", "--display", "mono", flag, "100000x100000"]
    )
    err = capsys.readouterr().err
    assert_one_line_error(code, err)
    assert "width and height must be 1 to 16384" in err


def test_an_unreadable_database_in_a_read_only_folder_with_a_wal_file_says_so(tmp_path, monkeypatch):
    from study.data.store import read_only_hint

    db = tmp_path / "s.db"
    db.write_bytes(b"")
    assert read_only_hint(db) == ""  # a writable folder: nothing to add
    (tmp_path / "s.db-wal").write_bytes(b"")
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: real_access(p, mode) and not (mode & os.W_OK and Path(p) == tmp_path)
    )
    assert "read-only and a -wal file lies beside it" in read_only_hint(db)


def test_power_refuses_rates_on_the_side_a_one_sided_test_never_looks_at():
    """Table 3 asks whether thaumatrope's correct rate is larger: 0.5 against 0.9 is never detected."""
    code, _, err = run_cli("power", PROTOCOLS / "demo.toml", "--rates", "0.5", "0.9", "--simulations", "2")
    assert_one_line_error(code, err)
    assert "rates the other way round are never detected" in err
    assert run_cli("power", PROTOCOLS / "demo.toml", "--rates", "0.9", "0.5", "--simulations", "2")[0] == 0


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["bogus"], "invalid choice: 'bogus'"),
        (["render"], "render: the following arguments are required: scene, --out"),
        (
            ["stimulus", "s.toml", "--out", "o", "--condition", "plain"],
            "stimulus: argument --condition: invalid choice",
        ),
        (
            ["power", str(PROTOCOLS / "demo.toml"), "--seed", "-1"],
            "power: argument --seed: must be a non-negative integer",
        ),
        (
            ["power", str(PROTOCOLS / "demo.toml"), "--simulations", "many"],
            "power: argument --simulations: invalid int value",
        ),
        (["analyze", "--bogus"], "unrecognized arguments: --bogus"),
        (["run", str(PROTOCOLS / "demo.toml"), "--display", "holo"], "run: argument --display: invalid choice"),
    ],
)
def test_a_usage_error_of_any_command_is_one_line_naming_the_command(argv, named):
    """argparse printed its usage block before the error; every other bad input is one line."""
    code, _, err = run_cli(*argv)
    assert_one_line_error(code, err)
    assert named in err and "--help" in err


def test_help_and_version_still_exit_0(capsys):
    from thaumatrope.cli import main

    assert main(["--version"]) == 0 and capsys.readouterr().out.strip()
    assert main(["render", "--help"]) == 0 and "usage: thaumatrope render" in capsys.readouterr().out


def test_a_file_that_is_no_csv_is_one_line_even_where_pandas_says_more(tmp_path):
    """pandas' tokenizer error ends with a newline; main() makes every InputError one line."""
    text = tmp_path / "notes.csv"
    text.write_text("participant_id,scene,condition\n1,2,3\n1,2,3,4\n")
    code, _, err = run_cli("analyze", text, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert f"{text}: not a readable CSV of trials" in err and not (tmp_path / "out").exists()
