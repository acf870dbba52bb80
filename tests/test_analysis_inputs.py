"""analyze is right and clear on every input: a database and its CSV agree, valid data never
crashes it, a wrong or odd input is named for what it is, and what is missing says so."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import PROTOCOLS, Person, assert_one_line_error, run_cli, write_protocol
from test_analysis_values import TABLE2, TABLE3, trial, trial_data

from analysis.cli import exclusions_text, type_one_lines
from analysis.data import load_trials
from analysis.figures import error_bars, mean_response_times, speed_accuracy_figure
from analysis.models import condition_model
from analysis.presentation import exclusion_rules, presentation_line
from analysis.tables import TABLES, comparison_frame, paper_layout
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.session.run import run_participant

RULES = {"max_dropped_frames": 2, "failed_display_check": True, "refresh_override": True}


class CheckedPerson(Person):
    """A person whose rows carry the display-check verdict given."""

    def __init__(self, display_check: str) -> None:
        super().__init__()
        self.display_check = display_check


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> tuple[Path, Path, Path]:
    """Four people; p1's session ran with --override-refresh (its rows' verdict says so, and its
    presentation record); the protocol excludes such sessions. The database, its CSV export and
    the protocol file."""
    folder = tmp_path_factory.mktemp("inputs")
    protocol_file = write_protocol(folder, participants=4, exclusions=RULES)
    protocol = load_protocol(protocol_file)
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(folder / "s.db", protocol, simulated=False, software_version="test")
    people = {"p1": CheckedPerson("PASSED (refresh overridden at 52.7 Hz)"), "p2": CheckedPerson("PASSED"),
              "p3": CheckedPerson("PASSED"), "p4": CheckedPerson("PASSED")}
    for participant, person in people.items():
        run_participant(protocol, store, stimuli, participant, person, "test")
    store.create_presentation_tables()
    for session_id, participant in store.connection.execute("SELECT session_id, participant_id FROM sessions"):
        overrides = {"display_check": "2026-12-01T10:00:00.000Z"}
        if participant == "p1":
            overrides["refresh"] = "52.7 Hz is not a multiple of the alternation"
        store.connection.execute(
            "INSERT INTO presentation_sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (session_id, participant, "quad-buffer", "lab", json.dumps({"measured_hz": 119.8, "vsync": True}),
             json.dumps(overrides), "finished", json.dumps({"frames": 600}), "2026-12-01T10:00:00.000Z"))
    store.close()
    csv = folder / "s.csv"
    assert run_cli("export", folder / "s.db", "--csv", csv)[0] == 0
    return folder / "s.db", csv, protocol_file


def export_table(csv: Path) -> pd.DataFrame:
    return pd.read_csv(csv, dtype=object, keep_default_na=False)


def test_a_database_and_its_csv_export_give_the_same_tables(study):
    """refresh_override reads the verdict every row carries (never plain PASSED after an override), so
    it removes p1 from both, though the CSV holds no presentation records."""
    db, csv, protocol = study
    from_db, from_csv = load_trials(db), load_trials(csv, protocol.read_text())
    assert from_db.excluded == from_csv.excluded == {"session ran with --override-refresh": 4}
    assert "p1" not in set(from_db.frame["participant_id"]) | set(from_csv.frame["participant_id"])
    for spec in TABLES[:2]:
        pd.testing.assert_frame_equal(comparison_frame(from_db, spec).drop(columns="left_out"),
                                      comparison_frame(from_csv, spec).drop(columns="left_out"))
    assert not from_csv.warnings


def test_a_speed_accuracy_bin_that_is_all_correct_draws(tmp_path):
    """A 100% bin's Wilson upper bound is 0.9999999999999999: its error bar is 0, not negative."""
    from analysis.stats import rate_interval

    low, high = rate_interval(12, 12)
    assert high < 1.0 and np.all(error_bars(np.array([100.0]), np.array([100 * low]), np.array([100 * high])) >= 0)
    rows = [trial(f"p{i}", "Frog", "AB"[i % 2], c, judgment_rt=3.0 + i / 10) for i in range(12)
            for c in ("traditional", "thaumatrope")]
    assert speed_accuracy_figure(trial_data(rows), tmp_path)[0].is_file()


def test_a_participant_repeated_under_a_new_id_is_warned(study, tmp_path):
    _, csv, _ = study
    table = export_table(csv)
    copy = table[table["participant_id"] == "p2"].assign(participant_id="p34")
    path = tmp_path / "t.csv"
    pd.concat([table, copy]).to_csv(path, index=False)
    code, out, _ = run_cli("analyze", path, "--out", tmp_path / "out")
    assert code == 0
    assert "warning: participants p2, p34 have the same slot, session, trial times and answers" in out
    report = (tmp_path / "out" / "report.html").read_text()
    assert "one person entered 2 times?" in report
    assert not load_trials(csv).warnings  # distinct people are not flagged
    speed = report[report.index("<h3>Speed and accuracy</h3>"):]  # one header row (no stray index-name row)
    head = speed[speed.index("<thead>"):speed.index("</thead>")]
    assert head.count("<tr") == 1 and "<th>condition</th>" in head


def test_an_unknown_practice_value_is_named_not_taken_for_repeated_rows(study, tmp_path):
    _, csv, _ = study
    table = export_table(csv)
    table["practice"] = table["practice"].map({"True": "WAHR", "False": "FALSCH"})
    path = tmp_path / "t.csv"
    table.to_csv(path, index=False)
    code, _, err = run_cli("analyze", path, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert "practice: 'FALSCH' is not of type 'boolean'" in err and "repeated" not in err


def test_two_studies_in_one_file_are_named_by_the_study_column(study, tmp_path):
    _, csv, _ = study
    table = export_table(csv)
    other = table.assign(study="other")
    path = tmp_path / "t.csv"
    pd.concat([table, other]).to_csv(path, index=False)
    code, _, err = run_cli("analyze", path, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert "rows of 2 studies (column study: other, tiny)" in err and "repeated" not in err


def test_a_dataset_whose_trials_are_all_left_out_reads_no_trials(study, tmp_path):
    """Every Part trial has 5 dropped frames: the tables keep Part's column as 'no trials', Holm's
    family is the one dataset left, and the report's counts show Part's scenes with 0."""
    _, csv, protocol = study
    table = export_table(csv)
    table.loc[table["dataset"] == "Part", "dropped_frames"] = "5"
    path = tmp_path / "t.csv"
    table.to_csv(path, index=False)
    data = load_trials(path, protocol.read_text())
    assert "Part" not in set(data.frame["dataset"]) and data.datasets == ["Part", "Shells"]
    comparison = comparison_frame(data, TABLE3).set_index("dataset")
    assert list(comparison.index) == ["Part", "Shells"] and (comparison["holm_family"] == 1).all()
    assert comparison.loc["Part", "note"].startswith("not testable: no trials")
    layout = paper_layout(comparison.reset_index(), TABLE3)
    assert layout.loc["trad, M (SD) correct rate", "Part"] == "no trials" and layout.loc["trad, n", "Part"] == "0"
    assert layout.loc["p-value", "Part"].startswith("not testable: no trials")
    out = tmp_path / "out"
    assert run_cli("analyze", path, "--exclusions-from", protocol, "--out", out)[0] == 0
    report = (out / "report.html").read_text()
    assert "<th>part_A</th>" in report and "No trials: Part" in report


def test_the_linear_mixed_model_with_one_observation_per_participant_is_not_testable():
    rows = [trial(f"p{i}", "Frog", "A", c, rating=i % 6) for i, c in enumerate(["traditional", "thaumatrope"] * 5)]
    result = condition_model(trial_data(rows).frame, TABLE2, "lmm")
    assert math.isnan(result["p"]) and "one observation per participant" in result["note"]


def test_a_cell_with_one_trial_says_why_it_has_no_sd():
    rows = [trial("p0", "Frog", "A", "traditional", correct=True)] + [
        trial(f"p{i}", "Frog", "B", "thaumatrope", correct=bool(i % 2)) for i in range(4)]
    layout = paper_layout(comparison_frame(trial_data(rows), TABLE3), TABLE3)
    assert layout.loc["trad, M (SD) correct rate", "Frog"] == "1.00 (no SD: n = 1)"


def test_exclusions_from_reads_only_the_exclusions_table(study, tmp_path):
    _, csv, _ = study
    rules = tmp_path / "rules.toml"
    rules.write_text("[exclusions]\nmax_dropped_frames = 0\n")  # no scenes, no protocol around it
    data = load_trials(csv, exclusions_text(rules))  # what analyze --exclusions-from does, without the figures
    dropped = export_table(csv).query("practice == 'False' and dropped_frames != '0'")
    assert data.excluded == {"more than 0 dropped frames": len(dropped)} and len(dropped) > 0
    rules.write_text("[exclusions]\nmax_dropped = 0\n")
    code, _, err = run_cli("analyze", csv, "--exclusions-from", rules, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert "--exclusions-from" in err and "max_dropped" in err


def test_a_reformatted_date_column_costs_no_row(study, tmp_path):
    _, csv, _ = study
    table = export_table(csv)
    table["started_utc"] = "01.12.2026 10:00"  # as a German spreadsheet shows a date
    path = tmp_path / "t.csv"
    table.to_csv(path, index=False)
    data, original = load_trials(path), load_trials(csv)
    assert not data.bad_rows and len(data.frame) == len(original.frame)
    assert any(w.startswith(f"started_utc of {len(table)} rows not in the export's form") for w in data.warnings)


def test_a_csv_without_the_correct_column_is_refused(study, tmp_path):
    _, csv, _ = study
    path = tmp_path / "t.csv"
    export_table(csv).drop(columns="correct").to_csv(path, index=False)
    code, _, err = run_cli("analyze", path, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    assert "no column correct" in err and "not a column of blank cells" in err


@pytest.mark.parametrize("name", ["experiment1.toml", "experiment2.toml"])
def test_the_experiments_ship_a_careful_labs_exclusions(name):
    assert exclusion_rules((PROTOCOLS / name).read_text(), name) == RULES
    assert "max_dropped_frames = 2" in Path("docs/analysis.md").read_text()


def test_type_one_output_is_per_table_and_explains_the_discrete_test():
    rates = pd.DataFrame({"table": ["table4", "table4", "table5", "table5"], "dataset": ["Frog", "Head"] * 2,
                          "rejection_rate": [0.05, 0.051, 0.03, 0.031], "simulations": [2000] * 4})
    lines = type_one_lines(rates, 0.05)
    assert [line.split(" over")[0] for line in lines] == ["type-I error rate of table4", "type-I error rate of table5"]
    assert "inside" in lines[0] and "expected" not in lines[0]
    assert "OUTSIDE" in lines[1] and "discrete" in lines[1]


def test_cosmetics_of_the_notes_and_the_response_time_table():
    presentation = pd.DataFrame({"display_mode": ["quad-buffer"] * 2, "refresh_hz": [120.0, 120.0],
                                 "required_hz": [120.0, 120.0], "vsync": ["yes", "yes"], "overrides": ["none"] * 2,
                                 "dropped_frames": [0, 0],
                                 "display_check": ["PASSED", "skipped; refresh overridden in this run at 52.7 Hz"]})
    line = presentation_line(presentation)
    assert "at 120 Hz measured (120 Hz required)" in line and "120-120" not in line
    assert 'display check 1 PASSED, 1 "skipped; refresh overridden in this run at 52.7 Hz"' in line
    rows = [trial(f"p{i}", "Frog", "AB"[i % 2], c, rating=None if i == 0 else 3) for i in range(4)
            for c in ("traditional", "thaumatrope")]
    table = mean_response_times(trial_data(rows)).loc["trad"]
    assert (table["trials"], table["rated_trials"], table["judged_trials"]) == (4, 4, 4)
    rows[0]["rating_rt_s"] = math.nan
    table = mean_response_times(trial_data(rows)).loc["trad"]
    assert (table["trials"], table["rated_trials"], table["timed_judgments"]) == (4, 3, 3)


@pytest.mark.parametrize(("column", "value"), [("dataset", "0"), ("dataset", "Part"), ("setting", "0")])
def test_a_scene_with_a_row_of_another_dataset_or_setting_is_refused_naming_both_rows(study, tmp_path, column, value):
    """A cell edited by hand: the scene's rows no longer agree on its dataset (or setting), which every
    per-scene table and figure groups it under."""
    _, csv, _ = study
    table = export_table(csv)
    rows = table.index[(table["scene"] == "shells_B") & (table[column] != value)]
    table.loc[rows[1], column] = value
    path = tmp_path / "t.csv"
    table.to_csv(path, index=False)
    code, _, err = run_cli("analyze", path, "--out", tmp_path / "out")
    assert_one_line_error(code, err)
    before = table.loc[rows[0], column]
    assert (f"rows {rows[0] + 1} and {rows[1] + 1} show scene shells_B with {column} {before!r} and {value!r}"
            in err), err
    assert not (tmp_path / "out").exists()


def test_a_dataset_named_0_is_a_dataset_like_any_other(study, tmp_path):
    """Every row of Shells renamed 0 (a label pandas could take for a position): the same comparison,
    under the new name, and the whole analysis runs."""
    _, csv, protocol = study
    table = export_table(csv)
    table["dataset"] = table["dataset"].replace("Shells", "0")
    path = tmp_path / "t.csv"
    table.to_csv(path, index=False)
    renamed, original = load_trials(path, protocol.read_text()), load_trials(csv, protocol.read_text())
    assert renamed.datasets == ["0", "Part"] and original.datasets == ["Part", "Shells"]
    for spec in TABLES[:2]:
        ours = comparison_frame(renamed, spec).set_index("dataset").drop(columns="left_out")
        theirs = comparison_frame(original, spec).set_index("dataset").drop(columns="left_out")
        theirs = theirs.rename(index={"Shells": "0"})
        pd.testing.assert_frame_equal(ours.sort_index(), theirs.sort_index())
    code, _, err = run_cli("analyze", path, "--exclusions-from", protocol, "--out", tmp_path / "out")
    assert code == 0, err
    assert "0" in pd.read_csv(tmp_path / "out" / "table2.csv").columns


@pytest.mark.parametrize("value", ["1e+300", "9223372036854775808", "9" * 400])
def test_an_integer_beyond_64_bits_leaves_its_row_out_named(study, tmp_path, value):
    """The trial schema bounds few integers from above: such a session_id typed as an integer, and the
    exclusion rules' integer arrays raised OverflowError."""
    _, csv, protocol = study
    table = export_table(csv)
    row = table.index[table["participant_id"] == "p3"][0]
    table.loc[row, "session_id"] = value
    path = tmp_path / "t.csv"
    table.to_csv(path, index=False)
    data = load_trials(path, protocol.read_text())
    assert [b.row for b in data.bad_rows] == [row + 1] and len(data.frame) == len(table) - 1 - 4  # and p1's 4
    assert "session_id:" in data.bad_rows[0].problem and "beyond the 64-bit integers" in data.bad_rows[0].problem
