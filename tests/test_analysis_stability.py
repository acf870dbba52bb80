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
from study.design.protocol import load_protocol
from study.observers.simulate import load_model
from thaumatrope.cli import main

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
    assert (
        math.isnan(table.loc[0, "T"])
        and table.loc[0, "note"].startswith("not testable")
        and reason in table.loc[0, "note"]
    )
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
    assert (
        math.isclose(difference["effect_size"], 2 / 3)
        and difference["effect_CI95_low"] < 2 / 3 < difference["effect_CI95_high"]
    )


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


def test_paper_check_counts_each_cell_under_its_true_verdict(capsys):
    checks = paper_check()
    assert len(checks) == 24
    verdicts = {(c.table, c.dataset): c for c in checks}
    # Table 5 Head: p(1.32 +- 0.005, 58) lies in [0.095, 0.097]: it rounds to 0.10 and only truncation gives 0.09,
    # while Table 3 Chest (p 0.0153, printed 0.02; truncated 0.01) shows the paper rounds.
    assert 0.095 <= stats.t.sf(1.325, 58) and stats.t.sf(1.315, 58) < 0.0975
    assert round(stats.t.sf(2.215, 64), 2) == round(stats.t.sf(2.205, 64), 2) == 0.02
    head = verdicts.pop(("table5", "Head"))
    assert head.verdict == "not explained" and "prove the paper rounds" in head.reason
    # Table 5 Brain: Student's df 58 gives 0.00049-0.0005; Welch's df 45 would give 0.0006, a hypothesis only.
    assert round(stats.t.sf(3.47, 45), 4) == 0.0006 and round(stats.t.sf(3.465, 58), 4) == 0.0005
    brain = verdicts.pop(("table5", "Brain"))
    assert brain.verdict == "not explained" and "hypothesis" in brain.reason
    # Table 4 Brain: t = 1.39 gives 0.0849 (prints 0.08); t = 1.386 (prints 1.39) gives 0.0855 (prints 0.09).
    assert round(stats.t.sf(1.39, 58), 2) == 0.08 and round(stats.t.sf(1.386, 58), 2) == 0.09
    assert verdicts.pop(("table4", "Brain")).verdict == "agrees at the edge of t's rounding"
    assert {c.verdict for c in verdicts.values()} == {"agrees"}
    chest = next(c for c in checks if (c.table, c.dataset) == ("table3", "Chest"))
    assert round(chest.computed_p, 3) == 0.015 and chest.printed_p == "0.02"
    assert main(["analyze", "--paper-check"]) == 1  # cells the check cannot explain
    assert (
        "24 printed p values, with Student's df (64, 58): 21 agree; 1 agree only at the edge of t's rounding "
        "(table4 Brain); 2 not explained (table5 Head, table5 Brain)"
    ) in capsys.readouterr().out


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
