"""The simulated search for participants against the analytic answer, its bisection, and the command."""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis.power import analytic_participants, rejection_rates, search_participants, simulate_studies
from study.design.protocol import load_protocol
from study.observers.simulate import load_model
from thaumatrope.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENT1 = load_protocol(ROOT / "protocols" / "experiment1.toml")
SIMULATIONS = 1000


@pytest.fixture(scope="module")
def found():
    """The search on experiment 1 with the paper's observer model, 80..200 participants, power 0.8."""
    return search_participants(EXPERIMENT1, load_model("paper"), 0.8, 80, 200, SIMULATIONS, seed=0).set_index(
        ["table", "dataset"])


def test_simulated_participants_are_close_to_the_analytic_answer(found):
    """Five datasets answer 70% vs 55% correct (Head differs): the trial-level t test on 0/1 values has
    about the power of the normal test of two proportions, so the counts should meet the analytic
    128 (Cohen's h). With 1000 studies per count the power estimate has an SE of about 0.013, i.e.
    about 5 participants near 128; each count must lie within 15% (about 4 SE), their median within 5%."""
    analytic = analytic_participants(0.8, 0.05, "greater", rates=(0.70, 0.55))
    assert analytic == 128
    depth = found.loc["table3"].drop(index="Head")
    assert depth["reached"].all()
    assert ((depth["participants"] - analytic).abs() <= 0.15 * analytic).all()
    assert abs(depth["participants"].median() - analytic) <= 0.05 * analytic
    assert ((depth["CI95_low"] < 0.8) & (0.8 <= depth["power"]) & (depth["power"] < depth["CI95_high"])).all()


def test_bisection_finds_the_first_count_that_reaches_the_target(found):
    """On the same simulated studies (their first n participants), one participant fewer falls short."""
    studies = simulate_studies(EXPERIMENT1, load_model("paper"), 200, SIMULATIONS, seed=0)
    for (table, dataset), row in found[found["reached"]].iterrows():
        def power(participants: int) -> float:
            rates = rejection_rates(EXPERIMENT1, studies, participants).set_index(["table", "dataset"])
            return rates.loc[(table, dataset), "rejection_rate"]

        assert power(row["participants"] - 1) < 0.8 <= power(row["participants"]) == row["power"]


def test_an_exhausted_range_is_said(found):
    """Head (65% vs 60%) needs about 1200 participants, the ratings of table 2 differ not at all."""
    exhausted = found[~found["reached"]]
    assert sorted(exhausted.index) == sorted([("table3", "Head")] + [("table2", d) for d in found.loc["table2"].index])
    assert (exhausted["participants"] == 200).all() and (exhausted["CI95_high"] < 0.8).all()
    assert (found.loc["table2", "CI95_low"] < 0.1).all()


def test_search_range_edges():
    small = search_participants(EXPERIMENT1, load_model("paper"), 0.5, 2, 2, 50, seed=0)
    assert (small["participants"] == 2).all() and not small["reached"].any()
    easy = search_participants(EXPERIMENT1, load_model("paper"), 0.01, 5, 40, 50, seed=0)
    assert (easy["participants"] == 5).all() and easy["reached"].all()
    with pytest.raises(ValueError, match="2 <= low <= high"):
        search_participants(EXPERIMENT1, load_model("paper"), 0.8, 10, 9)


def test_power_command_searches_and_rejects_a_bad_range(capsys):
    protocol = str(ROOT / "protocols" / "experiment1.toml")
    assert main(["power", protocol, "--search", "100", "160", "--simulations", "300"]) == 0
    out = capsys.readouterr().out
    assert "search: bisection over 100..160 participants for power >= 0.8" in out
    assert "table3  Head     not reached by 160 (range exhausted): power" in out
    assert "rejection rate" not in out
    assert main(["power", protocol, "--search", "30", "3"]) == 2
    assert capsys.readouterr().err.strip() == "thaumatrope: error: --search 30 3: needs 2 <= LOW <= HIGH"


def test_power_of_a_condition_pair_no_table_compares_is_one_line(tmp_path, capsys):
    text = (ROOT / "protocols" / "demo.toml").read_text().replace('"thaumatrope"]', '"static"]')
    text = text.replace('"scenes/', f'"{ROOT / "protocols" / "scenes"}/')
    assert '"static"]' in text
    protocol = tmp_path / "pair.toml"
    protocol.write_text(text)
    assert main(["power", str(protocol), "--simulate", "paper", "--search", "4", "8", "--simulations", "10"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"thaumatrope: error: {protocol}: no table of the paper compares static and traditional "
        "(Tables 2-3: traditional vs thaumatrope; 4-5: static vs thaumatrope)")
