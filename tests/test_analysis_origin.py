"""What the analysis's files say about their data: origin in every file, presentation, exclusions, blanks."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pandas as pd
import pytest
from helpers import ROOT, Person, run_cli, write_protocol

from analysis.data import load_trials
from analysis.tables import TABLES, comparison_frame
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.design.stimuli import StudyStimuli
from study.session.run import run_participant
from study.session.trial import TrialResponse, TrialStimulus


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory) -> tuple[Path, Path]:
    """Experiment 1 simulated with stand-in phantoms (Frog and Chest have no scan), and its analysis."""
    folder = tmp_path_factory.mktemp("origin")
    db = folder / "e1.db"
    assert (
        run_cli("run", ROOT / "protocols" / "experiment1.toml", "--simulate-study", "--stand-in", "--data", db)[0] == 0
    )
    assert run_cli("analyze", db, "--out", folder / "out")[0] == 0
    return db, folder / "out"


def test_every_file_analyze_writes_names_simulated_data_and_the_stand_ins(dry_run):
    _, out = dry_run
    files = sorted(p for p in out.iterdir() if p.is_file())
    assert {p.suffix for p in files} == {".csv", ".md", ".tex", ".png", ".svg", ".html"}
    # per table 5 table and 4 model files (per dataset, across datasets); RTs, presentation; 6 figures; report
    assert len(files) == 2 * 9 + 2 + 2 * 6 + 1
    for path in files:
        content = path.read_bytes()
        assert b"SIMULATED participants (observer model paper" in content, path.name
        assert b"stand-in phantoms replaced the volumes of Chest, Frog" in content, path.name
    for path in out.glob("table?.tex"):
        caption = next(line for line in path.read_text().splitlines() if line.startswith(r"\caption{"))
        assert "SIMULATED participants" in caption
        assert "Left out: 66 practice trials. Presentation: 33 simulated sessions, no display." in caption
        assert r"Frog (stand-in)" in path.read_text()
    for path in out.glob("*.csv"):
        table = pd.read_csv(path)
        assert table["data_origin"].str.startswith("Data: experiment1, SIMULATED participants").all(), path.name


def test_the_report_is_one_file_with_its_figures_embedded(dry_run):
    _, out = dry_run
    report = (out / "report.html").read_text()
    assert 'src="data:image/png;base64,' in report and 'src="fig' not in report
    assert report.count("<img ") == 2 * 2 + 2  # two tables x (paper figure, pooled) + ratings + speed-accuracy


class DisplayedPerson(Person):
    """A person at a display: the refresh and the dropped frames of each trial as given."""

    def __init__(self, refresh_hz: float, dropped: dict[int, int], display_check: str = "PASSED") -> None:
        super().__init__()
        self.refresh_hz, self.dropped, self.display_check = refresh_hz, dropped, display_check

    def present(self, trial: TrialStimulus) -> TrialResponse:
        return TrialResponse(
            "3",
            1.5,
            self.judgment_key,
            2.5,
            10.0 * trial.position,
            2.5,
            self.dropped.get(trial.position, 0),
            "row-interleaved",
            self.refresh_hz,
            dropped_keys=0,
            pauses=0,
            key_backend="scripted",
            key_clock="scripted",
        )


@pytest.fixture(scope="module")
def bad_presentation(tmp_path_factory) -> Path:
    """Four people; p1 at 15 Hz with vsync off, refresh overridden, display check skipped, trials 1 and
    3 with 5 dropped frames; p2 one trial with 3 dropped frames; the protocol excludes trials with more
    than 2 dropped frames and sessions whose display check did not pass."""
    folder = tmp_path_factory.mktemp("presentation")
    protocol = load_protocol(
        write_protocol(folder, participants=4, exclusions={"max_dropped_frames": 2, "failed_display_check": True})
    )
    stimuli = StudyStimuli(protocol, stand_in=False)
    store = StudyStore.create(folder / "s.db", protocol, simulated=False, software_version="test")
    people = {
        "p1": DisplayedPerson(15.0, {1: 5, 3: 5}, "skipped"),
        "p2": DisplayedPerson(120.0, {2: 3}),
        "p3": DisplayedPerson(120.0, {}),
        "p4": DisplayedPerson(120.0, {4: 2}),
    }
    for participant, person in people.items():
        run_participant(protocol, store, stimuli, participant, person, "test")
    store.create_presentation_tables()
    sessions = store.connection.execute("SELECT session_id, participant_id FROM sessions").fetchall()
    for session_id, participant in sessions:
        bad = participant == "p1"
        refresh = {
            "measured_hz": 15.0 if bad else 120.0,
            "nominal_hz": 60.0 if bad else 120.0,
            "vsync": not bad,
            "paced_hz": 15.0 if bad else None,
        }
        overrides = (
            {"refresh": "vsync is not in effect", "display_check": "skipped"}
            if bad
            else {"display_check": "2026-12-01T10:00:00.000Z"}
        )
        store.connection.execute(
            "INSERT INTO presentation_sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                session_id,
                participant,
                "row-interleaved",
                "lab",
                json.dumps(refresh),
                json.dumps(overrides),
                "finished",
                json.dumps({"frames": 125, "period_s": 1 / 120}),  # drops counted against 120 Hz
                "2026-12-01T10:00:00.000Z",
            ),
        )
    store.close()
    return folder / "s.db"


def test_a_session_with_bad_presentation_is_shown_and_excluded_by_the_protocols_rules(bad_presentation, tmp_path):
    data = load_trials(bad_presentation)
    with sqlite3.connect(bad_presentation) as db:
        rows = pd.read_sql("SELECT participant_id, dropped_frames FROM trials", db)
    # by hand: more than 2 dropped frames first (p1's two, p2's one), then p1's remaining two (check skipped)
    dropped = rows[rows["dropped_frames"] > 2]
    assert len(dropped) == 3
    assert data.excluded == {"more than 2 dropped frames": 3, "session's display check did not pass (skipped)": 2}
    assert len(data.frame) == len(rows) - 5 and "p1" not in set(data.frame["participant_id"])
    p1 = data.presentation.set_index("participant_id").loc["p1"]
    assert (p1["refresh_hz"], p1["vsync"], p1["display_check"], p1["dropped_frames"]) == (15.0, "NO", "skipped", 10)
    assert p1["required_hz"] == 120
    assert p1["overrides"] == "refresh: vsync is not in effect" and p1["dropped_percent"] == 100 * 10 / 125
    assert data.presentation.set_index("participant_id").loc["p3", "display_check"] == "PASSED"
    out = tmp_path / "out"
    assert run_cli("analyze", bad_presentation, "--out", out)[0] == 0
    report = (out / "report.html").read_text()
    assert "<h3>Presentation</h3>" in report and "refresh: vsync is not in effect" in report
    assert "<th>measured Hz</th>" in report and "<th>required Hz</th>" in report
    assert "3 trials: more than 2 dropped frames" in report
    assert "2 trials: session&#x27;s display check did not pass (skipped)" in report
    table = (out / "table2.md").read_text()
    assert (
        "Left out: 3 trials excluded by the protocol (more than 2 dropped frames); 2 trials excluded by the "
        "protocol (session's display check did not pass (skipped))."
    ) in table
    assert "Data: tiny, people (recorded sessions)." in table
    assert (
        "Presentation: 4 sessions, row-interleaved at 15-120 Hz measured (120 Hz required); 1 with vsync off; 1 with "
        "overrides; display check 3 PASSED, 1 skipped; 15 dropped frames (against the required refresh)."
    ) in table
    sessions = pd.read_csv(out / "presentation_tiny.csv")
    assert sessions.set_index("participant_id").loc["p1", "dropped_frames"] == 10


def test_an_unknown_exclusion_rule_is_refused_in_one_line(tmp_path):
    path = write_protocol(tmp_path, exclusions={"max_dropped": 2})
    code, _, err = run_cli("run", path, "--simulate-study", "--data", tmp_path / "s.db")
    assert code == 2 and "exclusions" in err and len(err.strip().splitlines()) == 1


def test_a_blank_rating_keeps_its_depth_judgment_and_a_blank_judgment_its_rating(dry_run, tmp_path):
    db, _ = dry_run
    csv = tmp_path / "t.csv"
    assert run_cli("export", db, "--csv", csv)[0] == 0
    table = pd.read_csv(csv, dtype=object, keep_default_na=False)
    table = table[table["practice"].str.lower() != "true"].reset_index(drop=True)  # practice is never analysed
    skipper, other = table["participant_id"].unique()[:2]
    table.loc[table["participant_id"] == skipper, ["rating_key", "rating", "rating_rt_s"]] = ""
    judged = table.index[table["participant_id"] == other][:3]
    table.loc[judged, ["judgment_key", "answer", "correct", "judgment_rt_s"]] = ""
    table.to_csv(csv, index=False)
    data = load_trials(csv)
    assert not data.bad_rows and len(data.frame) == len(table)
    skipped = int((table["participant_id"] == skipper).sum())
    assert data.blank_measures == {"rating": skipped, "correct": 3}
    for spec in TABLES[:2]:
        comparison = comparison_frame(data, spec)
        blank = skipped if spec.measure == "rating" else 3
        rows = table[table[spec.measure] != ""]
        assert int((comparison["n_x"] + comparison["n_y"]).sum()) == len(rows) == len(table) - blank
        kind = "rating" if spec.measure == "rating" else "depth judgment"
        assert comparison["left_out"].iloc[0] == (
            f"Left out: {blank} trials without a {kind} (blank). Presentation: 33 simulated sessions, no display."
        )
    # a row with both measures blank, or a bad value in the other measure, still fails the schema
    table.loc[0, ["judgment_key", "answer", "correct", "judgment_rt_s"]] = ""
    table.loc[table.index[-1], "rating"] = "7"
    table.to_csv(csv, index=False)
    assert len(load_trials(csv).bad_rows) == 2


def test_models_leave_out_only_the_blank_measure(dry_run, tmp_path):
    """With one participant's ratings blank, the depth-judgment models see every trial and the rating
    models the others: the paired test over participants has one pair fewer for ratings only."""
    from analysis.models import model_frame, model_inputs

    db, _ = dry_run
    csv = tmp_path / "t.csv"
    assert run_cli("export", db, "--csv", csv)[0] == 0
    table = pd.read_csv(csv, dtype=object, keep_default_na=False)
    skipper = table["participant_id"].iloc[0]
    table.loc[table["participant_id"] == skipper, ["rating_key", "rating", "rating_rt_s"]] = ""
    table.to_csv(csv, index=False)
    data, full = load_trials(csv), load_trials(db)
    rating, correct = TABLES[0], TABLES[1]
    frog = data.frame[data.frame["dataset"] == "Frog"]
    assert len(model_inputs(frog, rating)) == len(frog) - int((frog["participant_id"] == skipper).sum())
    assert len(model_inputs(frog, correct)) == len(frog)
    pd.testing.assert_frame_equal(
        model_frame(data, correct).drop(columns="student_p"), model_frame(full, correct).drop(columns="student_p")
    )
    assert (model_frame(data, rating)["paired_dof"] == model_frame(full, rating)["paired_dof"] - 1).all()


def test_a_csv_takes_its_exclusion_rules_from_a_protocol_file(bad_presentation, tmp_path):
    """A CSV holds no protocol or presentation records: --exclusions-from gives the rules, and the
    dropped-frames rule (on the rows) applies; a bad protocol file is one line."""
    csv = tmp_path / "t.csv"
    assert run_cli("export", bad_presentation, "--csv", csv)[0] == 0
    protocol = write_protocol(tmp_path / "p", exclusions={"max_dropped_frames": 2})
    code, out, _ = run_cli("analyze", csv, "--exclusions-from", protocol, "--out", tmp_path / "out")
    assert code == 0 and ": 13 trials," in out
    assert (
        "Left out: 3 trials excluded by the protocol (more than 2 dropped frames)."
        in (tmp_path / "out" / "table3.md").read_text()
    )
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    code, _, err = run_cli("analyze", csv, "--exclusions-from", bad, "--out", tmp_path / "out")
    assert code == 2 and len(err.strip().splitlines()) == 1
