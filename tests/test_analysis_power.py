"""The simulated search for participants against the analytic answer, its bisection, and the command."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import special, stats

from analysis.power import (
    analytic_participants,
    rejection_rates,
    search_participants,
    sensitivity,
    simulate_power,
    simulate_studies,
)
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


def independent_power(participant_sd: float, scene_sd: float, rating_sd: float, simulations: int, seed: int,
                      dataset: str = "Frog", effect: float | None = None) -> tuple[float, float, float]:
    """Power of Table 3's and Table 2's test in one dataset of experiment 1 with 33 participants, simulated in
    plain NumPy/scipy from the protocol's design: each participant and scene a normal intercept on the
    log odds of correct (and on the cumulative logit of the rating), each trial a Bernoulli draw (and a
    rating from the shifted cumulative probabilities), Student's t (scipy) per simulated study. Returns
    (Table 3 power, Table 2 rejection rate, mean thaumatrope rating). ``effect``: thaumatrope's log odds
    above traditional's 0.55 instead of the model's 0.70."""
    from study.design.assignment import design

    trials = [t for slot in design(EXPERIMENT1) for t in slot if t.dataset == dataset]
    names = [s.name for s in EXPERIMENT1.scenes]
    slot = np.array([t.slot for t in trials])
    scene = np.array([names.index(t.scene) for t in trials])
    tha = np.array([t.condition == "thaumatrope" for t in trials])
    rng = np.random.default_rng(seed)
    log_odds = np.where(tha, special.logit(0.70) if effect is None else special.logit(0.55) + effect,
                        special.logit(0.55))
    person = rng.normal(0.0, 1.0, (simulations, 33, 2))
    scenes = rng.normal(0.0, 1.0, (simulations, len(names), 2))
    eta = log_odds + participant_sd * person[:, slot, 0] + scene_sd * scenes[:, scene, 0]
    correct = (rng.random(eta.shape) < special.expit(eta)).astype(float)
    cumulative = np.cumsum(load_model("paper").rating["traditional"])[:5]  # the same in both conditions
    latent = rating_sd * person[:, slot, 1]
    thresholds = special.expit(special.logit(cumulative)[None, None, :] - latent[..., None])
    rating = (rng.random(eta.shape)[..., None] > thresholds).sum(axis=-1).astype(float)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a study whose trials are all alike: p is NaN, no rejection
        p_correct = stats.ttest_ind(correct[:, tha], correct[:, ~tha], axis=1, alternative="greater").pvalue
        p_rating = stats.ttest_ind(rating[:, tha], rating[:, ~tha], axis=1).pvalue
    return float(np.mean(p_correct < 0.05)), float(np.mean(p_rating < 0.05)), float(rating[:, tha].mean())


def with_variance(**sds: float):
    return replace(EXPERIMENT1, variance=replace(EXPERIMENT1.variance, **sds))


def test_power_with_participant_variance_is_lower_as_an_independent_simulation_says():
    """A participant intercept of logit SD 1 costs the paper's t test power at n = 33: about 0.26, not 0.35."""
    independent = independent_power(1.0, 0.0, 0.0, 4000, seed=11)[0]
    assert 0.23 < independent < 0.29
    rates = simulate_power(with_variance(participant_sd_logit=1.0), load_model("paper"), 33, 4000, seed=3)
    frog = rates.set_index(["table", "dataset"]).loc[("table3", "Frog")]
    se = math.sqrt(2 * independent * (1 - independent) / 4000)
    assert abs(frog["rejection_rate"] - independent) < 4 * se
    plain = simulate_power(EXPERIMENT1, load_model("paper"), 33, 4000, seed=3).set_index(["table", "dataset"])
    assert plain.loc[("table3", "Frog"), "rejection_rate"] > frog["CI95_high"]


def test_power_with_participant_and_scene_variance_equals_an_independent_simulation():
    """Participant SD 1 and scene SD 0.8 (log odds), participant SD 1.5 on the rating's cumulative logit:
    Table 3's power, Table 2's rejection rate (no difference: below alpha, the participant effect
    correlates a person's two trials) and the mean rating agree with the NumPy simulation."""
    sds = {"participant_sd_logit": 1.0, "scene_sd_logit": 0.8, "participant_sd_rating": 1.5}
    simulations = 3000
    power, type_one, _ = independent_power(1.0, 0.8, 1.5, simulations, seed=12)
    protocol = with_variance(**sds)
    rates = simulate_power(protocol, load_model("paper"), 33, simulations, seed=4).set_index(["table", "dataset"])
    for rate, reference in ((rates.loc[("table3", "Frog"), "rejection_rate"], power),
                            (rates.loc[("table2", "Frog"), "rejection_rate"], type_one)):
        assert abs(rate - reference) < 4 * math.sqrt(2 * reference * (1 - reference) / simulations)
    assert type_one < 0.04
    studies = simulate_studies(protocol, load_model("paper"), 33, 500, seed=5)
    in_frog = (studies.design.dataset == "Frog") & (studies.design.condition == "thaumatrope")
    ours = studies.rating[:, in_frog].mean()
    reference = independent_power(1.0, 0.8, 1.5, 500, seed=13)[2]
    assert abs(ours - reference) < 0.1  # per study the mean's SD is about 0.3 (participants), over 500 about 0.015


def test_sensitivity_finds_the_effect_with_the_target_power():
    """The smallest effect for power 0.8 at n = 33 with participant SD 1: the independent simulation at that
    effect has power 0.8, and at 0.15 log odds less clearly less."""
    found = sensitivity(with_variance(participant_sd_logit=1.0), load_model("paper"), 33, 0.8, 2000, seed=6)
    frog = found.set_index(["table", "dataset"]).loc[("table3", "Frog")]
    assert frog["reached"] and frog["y_value"] == 0.55
    assert math.isclose(frog["x_at_effect"], special.expit(special.logit(0.55) + frog["effect_logit"]))
    at_effect = independent_power(1.0, 0.0, 0.0, 4000, seed=14, effect=frog["effect_logit"])[0]
    assert abs(at_effect - 0.8) < 4 * math.sqrt(0.8 * 0.2 / 4000) + 4 * math.sqrt(0.8 * 0.2 / 2000)
    below = independent_power(1.0, 0.0, 0.0, 4000, seed=14, effect=frog["effect_logit"] - 0.15)[0]
    assert below < 0.77
    table2 = found[found["table"] == "table2"]
    assert table2["reached"].all() and (table2["x_at_effect"] > table2["y_value"]).all()


def test_power_command_takes_variance_and_sensitivity(capsys):
    protocol = str(ROOT / "protocols" / "experiment1.toml")
    assert main(["power", protocol, "--variance", "participant_sd_logit=1", "--participants", "33",
                 "--simulations", "100", "--sensitivity"]) == 0
    out = capsys.readouterr().out
    assert "participant SD 1 and scene SD 0 (log odds of correct)" in out
    assert "sensitivity: the smallest effect with power >= 0.8 at 33 participants" in out
    assert main(["power", protocol, "--variance", "scene_sd=1"]) == 2
    assert "thaumatrope: error: --variance scene_sd=1: unknown name 'scene_sd'" in capsys.readouterr().err


def test_variance_from_a_pilot(tmp_path, capsys):
    """A pilot of simulated observers with participant SD 2 (log odds) and 1.5 (rating's cumulative logit)
    and no scene variance: --from-pilot prints the SDs of the models across datasets (checked against
    lme4 in test_analysis_mixed), which find the participant variance and no scene variance, and
    simulates with them. (With 6 binary trials per person the Laplace estimate of an SD of 2 runs
    low, here about 1.2, as glmer's does.)"""
    from helpers import run_cli, write_protocol

    from analysis.data import load_trials
    from analysis.models import across_datasets_frame
    from analysis.tables import TABLES

    volumes = {name: 'phantom = "shells"\nresolution = 8' for name in ("Frog", "Engine", "Head")}
    pilot = write_protocol(tmp_path, volumes, participants=60,
                           variance={"participant_sd_logit": 2.0, "participant_sd_rating": 1.5})
    assert run_cli("run", pilot, "--simulate-study", "--data", tmp_path / "pilot.db")[0] == 0
    protocol = str(ROOT / "protocols" / "experiment1.toml")
    assert main(["power", protocol, "--from-pilot", str(tmp_path / "pilot.db"), "--participants", "33",
                 "--simulations", "50"]) == 0
    out = capsys.readouterr().out
    data = load_trials(tmp_path / "pilot.db")
    assert data.observer_models == ["paper (seed 0; participant_sd_logit 2; participant_sd_rating 1.5)"]
    correct = across_datasets_frame(data, TABLES[1]).iloc[0]
    rating = across_datasets_frame(data, TABLES[0]).iloc[0]
    assert correct["participant_sd"] > 0.8 and correct["scene_sd"] < 0.3
    assert rating["participant_sd"] > 0.4 and rating["scene_sd"] < 0.2
    assert (f"correct (binomial GLMM (Laplace)): participant SD {correct['participant_sd']:.3f}, "
            f"scene SD {correct['scene_sd']:.3f} (log odds)") in out
    latent = rating["participant_sd"] / rating["residual_sd"] * math.pi / math.sqrt(3)
    assert f"on the cumulative-logit scale {latent:.3f} and" in out
    assert f"participant SD {correct['participant_sd']:.3g} and scene SD" in out
    assert main(["power", protocol, "--from-pilot", str(tmp_path / "missing.db")]) == 2


def test_observer_intercepts_have_the_protocols_sds():
    """The per-participant draws of the simulated observers: normal with the stated SDs, mean 0."""
    from study.observers.simulate import PARTICIPANT_EFFECT, random_intercepts

    draws = np.array([random_intercepts([1, 2, 0, slot, PARTICIPANT_EFFECT], (2.0, 0.5)) for slot in range(4000)])
    np.testing.assert_allclose(draws.std(axis=0), [2.0, 0.5], rtol=0.05)
    np.testing.assert_allclose(draws.mean(axis=0), [0.0, 0.0], atol=0.1)
    assert stats.kstest(draws[:, 0] / 2.0, "norm").pvalue > 0.001


@pytest.mark.parametrize("table, problem", [("participant_sd_logit = -1", "-1 is less than the minimum of 0"),
                                             ("scene_sd = 1", "scene_sd")])
def test_a_bad_variance_table_is_one_line(tmp_path, table, problem):
    from helpers import run_cli, write_protocol

    path = write_protocol(tmp_path)
    path.write_text(path.read_text() + f"\n[variance]\n{table}\n")
    code, _, err = run_cli("plan", path)
    assert code == 2 and err.startswith("thaumatrope: error: ") and "variance" in err and problem in err
    assert len(err.strip().splitlines()) == 1


def test_model_based_power_fits_the_model_analyze_reports():
    """--test model: each simulated study's p values are those of the model across datasets that
    analyze fits (and test_analysis_mixed checks against lme4/lmerTest) on the same trials."""
    from analysis.data import TrialData
    from analysis.models import across_datasets_frame
    from analysis.power import model_p_values
    from analysis.tables import TABLES

    demo = replace(load_protocol(ROOT / "protocols" / "demo.toml"), variance=replace(
        EXPERIMENT1.variance, participant_sd_logit=1.0, scene_sd_logit=0.5, participant_sd_rating=1.0))
    studies = simulate_studies(demo, load_model("paper"), 12, 2, seed=7)
    arrays = studies.design
    for spec in (s for s in TABLES if s.conditions == frozenset(demo.conditions)):
        p = model_p_values(demo, studies, spec)
        for s in range(2):
            frame = pd.DataFrame({
                "participant_id": [f"p{slot}" for slot in arrays.participant],
                "scene": [demo.scenes[i].name for i in arrays.scene],
                "setting": [demo.scenes[i].setting for i in arrays.scene],
                "dataset": arrays.dataset, "condition": arrays.condition,
                "correct": studies.correct[s], "rating": studies.rating[s].astype(int),
            })
            data = TrialData(source=Path("simulated"), frame=frame, study="demo", conditions=demo.conditions,
                             protocol_sha256=[], software_versions=[], simulated=True, stand_in_datasets=[])
            rows = across_datasets_frame(data, spec)
            expected = rows[rows["dataset"].isin(demo.datasets_in_order())].set_index("dataset")["p"]
            np.testing.assert_allclose(p[s], expected.loc[demo.datasets_in_order()].to_numpy(), rtol=1e-4)
            assert np.isfinite(p[s]).all()


def test_model_based_power_refuses_a_search(capsys):
    assert main(["power", str(ROOT / "protocols" / "demo.toml"), "--test", "model", "--search", "4", "8"]) == 2
    assert capsys.readouterr().err.startswith("thaumatrope: error: --test model: only with --participants")
