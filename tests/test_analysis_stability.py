"""Where the tests cannot run: every cell says "not testable" and why, never NaN without a word, never a crash."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
from scipy import stats

from analysis.data import TrialData, load_trials
from analysis.models import model_frame
from analysis.paper import paper_check
from analysis.power import analytic_participants, simulate_power
from analysis.stats import odds_ratio, paired_t, risk_difference, student_t, welch_t
from analysis.tables import TABLES, comparison_frame, paper_layout
from renderer.cli import main
from study.protocol import load_protocol
from study.simulate import load_model

ROOT = Path(__file__).resolve().parents[1]
TABLE2, TABLE3 = (next(s for s in TABLES if s.name == name) for name in ("table2", "table3"))


def trial_data(rows: list[dict]) -> TrialData:
    """Minimal trial data (only the columns the tests read)."""
    frame = pd.DataFrame(rows, columns=["participant_id", "dataset", "setting", "scene", "condition", "rating",
                                        "correct", "rating_rt_s", "judgment_rt_s"])
    return TrialData(Path("memory"), frame, "unit", ("traditional", "thaumatrope"), [], [], True, [])


def rows_for(values: dict[str, list[bool]]) -> list[dict]:
    rows = []
    for condition, outcomes in values.items():
        for i, correct in enumerate(outcomes):
            setting = "AB"[i % 2]
            rows.append({"participant_id": f"p{i}", "dataset": "Frog", "setting": setting, "scene": f"frog_{setting}",
                         "condition": condition, "rating": 3, "correct": correct, "rating_rt_s": 2.0,
                         "judgment_rt_s": 3.0 + i})
    return rows


@pytest.mark.parametrize(
    "outcomes, reason",
    [
        ({"traditional": [True] * 4, "thaumatrope": [True] * 4}, "no variance"),
        ({"traditional": [True, False, True], "thaumatrope": []}, "no trials in thaumatrope"),
        ({"traditional": [True], "thaumatrope": [False]}, "2 trials in all"),
    ],
)
def test_untestable_cells_say_why(outcomes, reason):
    data = trial_data(rows_for(outcomes))
    table = comparison_frame(data, TABLE3)
    assert math.isnan(table.loc[0, "T"]) and table.loc[0, "note"].startswith("not testable") and reason in table.loc[0, "note"]
    layout = paper_layout(table, TABLE3)
    assert layout.loc["t-value", "Frog"].startswith("not testable") and reason in layout.loc["p-value", "Frog"]
    models = model_frame(data, TABLE3)
    assert models.loc[0, "paired_note"].startswith("not testable")
    assert models.loc[0, "gee_note"].startswith("not testable")
    ratings = model_frame(data, TABLE2)  # every rating is 3
    for key in ("lmm", "ordinal"):
        assert math.isnan(ratings.loc[0, f"{key}_p"]) and ratings.loc[0, f"{key}_note"].startswith("not testable")


def test_single_participant_and_unequal_groups():
    single = student_t([1.0], [0.0, 1.0, 1.0], "greater")
    expected = stats.ttest_ind([1.0], [0.0, 1.0, 1.0], alternative="greater")
    assert math.isclose(single["T"], expected.statistic) and math.isclose(single["p"], expected.pvalue)
    assert welch_t([1.0], [0.0, 1.0, 1.0])["note"].startswith("not testable")
    assert paired_t([1.0], [0.0])["note"] == "not testable: only 1 pair"


def test_missing_values_are_left_out_and_said():
    row = student_t([1.0, None, 3.0, 2.0], [2.0, 2.5, float("nan")])
    expected = stats.ttest_ind([1.0, 3.0, 2.0], [2.0, 2.5])
    assert math.isclose(row["T"], expected.statistic) and row["note"] == "2 missing values left out"
    assert paired_t([1.0, 2.0, None, 4.0], [0.0, 0.5, 1.0, 1.0])["note"] == "1 incomplete pair left out"


def test_effect_sizes_with_empty_cells():
    ratio = odds_ratio([True] * 5, [True, False, False])
    assert ratio["effect_size"] > 1 and "Haldane" in ratio["note"] and math.isfinite(ratio["effect_CI95_high"])
    difference = risk_difference([True, True, False], [False, False])
    assert math.isclose(difference["effect_size"], 2 / 3) and difference["effect_CI95_low"] < 2 / 3 < difference["effect_CI95_high"]


def test_bad_rows_are_named_and_left_out(tmp_path):
    db = tmp_path / "demo.db"
    assert main(["run", str(ROOT / "protocols" / "demo.toml"), "--simulate-study", "--data", str(db)]) == 0
    csv = tmp_path / "demo.csv"
    assert main(["export", str(db), "--csv", str(csv)]) == 0
    frame = pd.read_csv(csv)
    frame.loc[2, "rating"] = 7
    frame.loc[5, "answer"] = None
    frame.to_csv(csv, index=False)
    data = load_trials(csv)
    assert [b.row for b in data.bad_rows] == [3, 6] and len(data.frame) == 14
    assert "rating: 7 is greater than the maximum of 5" in str(data.bad_rows[0])
    assert "answer" in str(data.bad_rows[1]) and data.bad_rows[1].participant_id == frame.loc[5, "participant_id"]


def test_demo_study_analyzes_without_a_crash(tmp_path, capsys):
    db = tmp_path / "demo.db"
    assert main(["run", str(ROOT / "protocols" / "demo.toml"), "--simulate-study", "--data", str(db)]) == 0
    assert main(["analyze", str(db), "--out", str(tmp_path / "out")]) == 0
    assert "nan" not in (tmp_path / "out" / "table3.md").read_text().lower()
    assert main(["analyze", str(tmp_path / "missing.db"), "--out", str(tmp_path / "x")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_paper_check_names_what_does_not_reproduce(capsys):
    checks = paper_check()
    assert len(checks) == 24
    verdicts = {(c.table, c.dataset): c.verdict for c in checks}
    assert verdicts.pop(("table5", "Head")) == "agrees if truncated"
    assert verdicts.pop(("table5", "Brain")) == "agrees with Welch's df"
    assert set(verdicts.values()) == {"agrees"}
    chest = next(c for c in checks if (c.table, c.dataset) == ("table3", "Chest"))
    assert round(chest.computed_p, 3) == 0.015 and chest.printed_p == "0.02"
    # Table 5 prints no df; Welch's df for two groups of 30 (29..58) includes 45, which gives the printed p.
    assert round(stats.t.sf(3.47, 45), 4) == 0.0006 and round(stats.t.sf(3.47, 58), 4) == 0.0005
    assert main(["analyze", "--paper-check"]) == 0
    assert ("22 of 24 printed p values agree to the printed digits with Student's df; 1 with a df Welch's test "
            "can have (where the paper prints none); 1 only if the paper truncated; 0 not") in capsys.readouterr().out


def test_power_null_type_one_error_is_nominal_and_analytic_matches():
    protocol = load_protocol(ROOT / "protocols" / "experiment1.toml")
    null = simulate_power(protocol, load_model("null"), 33, simulations=2000, seed=1)
    rejected = (null["rejection_rate"] * null["simulations"]).sum()
    low, high = stats.binomtest(int(round(rejected)), int(null["simulations"].sum())).proportion_ci()
    assert low <= 0.05 <= high
    paper = simulate_power(protocol, load_model("paper"), 33, simulations=500, seed=1)
    depth = paper[(paper["table"] == "table3") & (paper["dataset"] != "Head")]
    assert (depth["rejection_rate"] > 0.2).all()
    assert analytic_participants(cohen_d=0.5, alternative="greater") == 51
    assert analytic_participants(rates=(0.70, 0.55), alternative="greater") > 51
