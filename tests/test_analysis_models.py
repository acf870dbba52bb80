"""The models of analysis.models checked against independent computations: closed forms, NumPy, scipy.optimize."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import statsmodels.api as sm
from scipy import optimize, special, stats
from statsmodels.tools.sm_exceptions import ConvergenceWarning

from analysis import models
from analysis.models import condition_model, fit_gee_logistic, fit_linear_mixed, fit_ordinal, model_inputs
from analysis.tables import TABLES

TABLE2, TABLE3, TABLE4 = (next(s for s in TABLES if s.name == name) for name in ("table2", "table3", "table4"))


def balanced_trials(participants: int, value, settings: str = "AB") -> pd.DataFrame:
    """One dataset, every participant one trial per condition. With settings "AB" the participant's
    thaumatrope scene is A for even and B for odd participants (the other condition the other
    scene), as the protocol's design counterbalances; ``value(participant, condition, setting)``
    gives the measure (stored as both rating and correct)."""
    rows = []
    for i in range(participants):
        for condition in ("thaumatrope", "traditional"):
            setting = settings[(i + (condition == "traditional")) % len(settings)]
            v = value(i, condition, setting)
            rows.append({"participant_id": f"p{i:03d}", "dataset": "Frog", "setting": setting,
                         "scene": f"frog_{setting}", "condition": condition, "rating": v, "correct": v})
    return pd.DataFrame(rows)


def random_intercept_ratings(seed: int, participants: int, sd_participant: float) -> pd.DataFrame:
    """Continuous ratings: 3 + 0.4 (thaumatrope) + 0.3 (setting B) + participant intercept + error (SD 0.7)."""
    rng = np.random.default_rng(seed)
    intercepts = rng.normal(0.0, sd_participant, participants)
    return balanced_trials(participants, lambda i, c, s: 3 + 0.4 * (c == "thaumatrope") + 0.3 * (s == "B")
                           + intercepts[i] + rng.normal(0.0, 0.7))


def anova_estimates(trials: pd.DataFrame) -> dict[str, float]:
    """Closed forms for the balanced two-trial design, in NumPy.

    Per participant the difference d = y_tha - y_trad = beta + gamma g + e (g = +1 when the
    thaumatrope scene is B, -1 when it is A; Var e = 2 sigma_e^2) carries the condition and setting
    effects, the sum carries only the intercept. REML factorises over these two strata, so with
    the groups of g of equal size: beta = mean d (= the difference of the condition means),
    gamma = mean(d g), sigma_e^2 = the within-participant residual mean square
    sum(residual of d)^2 / (2 (n - 2)), sigma_u^2 = (MS_between - sigma_e^2) / 2 with MS_between =
    2 Var(participant means), and SE(beta) = sqrt(Var d / n) = sqrt(2 sigma_e^2 / n).
    """
    wide = trials.pivot(index="participant_id", columns="condition", values="rating")
    settings = trials.pivot(index="participant_id", columns="condition", values="setting")
    d = (wide["thaumatrope"] - wide["traditional"]).to_numpy()
    g = np.where(settings["thaumatrope"] == "B", 1.0, -1.0)
    assert g.sum() == 0
    n = len(d)
    beta, gamma = d.mean(), (d * g).mean()
    ms_within = np.sum((d - beta - gamma * g) ** 2) / (2 * (n - 2))
    ms_between = 2 * wide.mean(axis=1).var(ddof=1)
    return {"beta": beta, "gamma": gamma, "sigma_e2": ms_within, "sigma_u2": (ms_between - ms_within) / 2,
            "se_beta": math.sqrt(2 * ms_within / n),
            "mean_difference": wide["thaumatrope"].mean() - wide["traditional"].mean()}


def test_linear_mixed_model_equals_the_balanced_closed_form():
    trials = random_intercept_ratings(seed=3, participants=40, sd_participant=1.0)
    expected = anova_estimates(trials)
    assert expected["sigma_u2"] > 0
    fitted = fit_linear_mixed(model_inputs(trials, TABLE2))
    result = condition_model(trials, TABLE2, "lmm")
    assert math.isclose(expected["beta"], expected["mean_difference"], rel_tol=1e-12)
    assert math.isclose(result["estimate"], expected["beta"], rel_tol=1e-9)
    assert math.isclose(fitted.params["C(setting_code)[T.B]"], expected["gamma"], rel_tol=1e-9)
    # variance components and SE: to the REML optimiser's tolerance
    assert math.isclose(fitted.scale, expected["sigma_e2"], rel_tol=1e-5)
    assert math.isclose(float(fitted.cov_re.iloc[0, 0]), expected["sigma_u2"], rel_tol=1e-5)
    assert math.isclose(fitted.bse["treated"], expected["se_beta"], rel_tol=1e-5)
    assert math.isclose(result["z"], expected["beta"] / expected["se_beta"], rel_tol=1e-5)
    # beta lives in the within-participant stratum alone (the differences d, n - 2 residual df), so
    # Satterthwaite's df is n - 2 exactly and the p value is the t test of that stratum
    assert math.isclose(result["dof"], 40 - 2, rel_tol=1e-4)
    assert math.isclose(result["p"], 2 * stats.t.sf(abs(result["z"]), 38), rel_tol=1e-4)


def test_linear_mixed_model_at_the_boundary_is_least_squares():
    """Where the ANOVA participant variance is negative, REML puts it at 0: ordinary least squares, and the
    cell says the fit is on the boundary."""
    trials = random_intercept_ratings(seed=9, participants=40, sd_participant=0.0)
    assert anova_estimates(trials)["sigma_u2"] < 0
    frame = model_inputs(trials, TABLE2)
    with pytest.warns(ConvergenceWarning, match="boundary"):
        fitted = fit_linear_mixed(frame)
    ols = sm.OLS(frame["value"].to_numpy(), sm.add_constant(
        np.column_stack([frame["treated"], frame["setting_code"] == "B"]).astype(float))).fit()
    assert float(fitted.cov_re.iloc[0, 0]) < 1e-6
    assert math.isclose(fitted.params["treated"], ols.params[1], rel_tol=1e-6)
    assert math.isclose(fitted.bse["treated"], ols.bse[1], rel_tol=1e-5)
    result = condition_model(trials, TABLE2, "lmm")
    assert "boundary" in result["note"] and "t reference with df 77" in result["note"]
    # OLS in effect, so the t reference: OLS's own p (df 80 trials - 3 parameters), not the normal one
    assert ols.df_resid == 77 and math.isclose(result["p"], ols.pvalues[1], rel_tol=1e-4)
    assert not math.isclose(result["p"], 2 * stats.norm.sf(abs(result["z"])), rel_tol=1e-3)


@pytest.mark.parametrize("p, other, differ", [(0.0496, 0.0504, False), (0.0499, 0.0503, False), (0.046, 0.052, True),
                                               (0.03, 0.20, True), (0.03, 0.04, False), (math.nan, 0.01, False)])
def test_a_conclusion_changes_only_where_the_printed_decisions_differ(p, other, differ):
    """Opposite sides of 0.05 and printed differently (0.0496 and 0.0504 both print .050)."""
    assert models.decisions_differ(p, other) is differ


def bernoulli_trials(seed: int, participants: int, settings: str, p_setting_b: float = 0.0) -> pd.DataFrame:
    """Independent correct/wrong trials: P = 0.70 thaumatrope, 0.55 traditional (+- p_setting_b for B / A)."""
    rng = np.random.default_rng(seed)
    base = {"thaumatrope": 0.70, "traditional": 0.55}
    return balanced_trials(participants, lambda i, c, s: bool(
        rng.random() < base[c] + (p_setting_b if s == "B" else -p_setting_b if len(settings) > 1 else 0.0)),
        settings)


def numpy_sandwich(x: np.ndarray, y: np.ndarray, coefficients: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Cluster-robust covariance of a logistic fit: A^-1 (sum_g s_g s_g') A^-1, A = X' diag(mu (1 - mu)) X."""
    mu = special.expit(x @ coefficients)
    bread = np.linalg.inv((x * (mu * (1 - mu))[:, None]).T @ x)
    scores = np.zeros((groups.max() + 1, x.shape[1]))
    np.add.at(scores, groups, x * (y - mu)[:, None])
    return bread @ scores.T @ scores @ bread


def test_gee_independence_is_the_log_odds_ratio_with_the_numpy_sandwich():
    trials = bernoulli_trials(seed=5, participants=300, settings="A")
    frame = model_inputs(trials, TABLE3)
    counts = pd.crosstab(frame["treated"], frame["value"])
    a, b, c, d = counts.loc[1.0, 1.0], counts.loc[1.0, 0.0], counts.loc[0.0, 1.0], counts.loc[0.0, 0.0]
    log_odds_ratio = math.log(a * d / (b * c))
    independence = fit_gee_logistic(frame, sm.cov_struct.Independence())
    assert math.isclose(independence.params["treated"], log_odds_ratio, rel_tol=1e-9)
    x = np.column_stack([np.ones(len(frame)), frame["treated"]])
    covariance = numpy_sandwich(x, frame["value"].to_numpy(), np.array([math.log(c / d), log_odds_ratio]),
                                pd.factorize(frame["participant_id"])[0])
    assert math.isclose(independence.bse["treated"], math.sqrt(covariance[1, 1]), rel_tol=1e-9)
    # Every cluster holds one trial per condition and the marginal model is saturated, so the
    # estimating equations are solved by the two correct rates whatever the working correlation:
    # the product's exchangeable GEE gives the same estimate and SE here.
    exchangeable = condition_model(trials, TABLE3, "gee")
    assert math.isclose(exchangeable["estimate"], log_odds_ratio, rel_tol=1e-6)
    assert math.isclose(exchangeable["z"], log_odds_ratio / math.sqrt(covariance[1, 1]), rel_tol=1e-6)
    assert math.isclose(exchangeable["p"], stats.norm.sf(exchangeable["z"]), rel_tol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_gee_exchangeable_agrees_with_independence_without_correlation(seed):
    """With the setting as a second predictor (not saturated) the working correlation matters a little."""
    frame = model_inputs(bernoulli_trials(seed, participants=200, settings="AB", p_setting_b=0.08), TABLE3)
    independence = fit_gee_logistic(frame, sm.cov_struct.Independence())
    exchangeable = fit_gee_logistic(frame)
    difference = exchangeable.params["treated"] - independence.params["treated"]
    assert np.sign(exchangeable.params["treated"]) == np.sign(independence.params["treated"])
    assert abs(difference) < 0.05 * independence.bse["treated"]
    assert math.isclose(exchangeable.bse["treated"], independence.bse["treated"], rel_tol=0.01)


def ordinal_trials(seed: int, participants: int, effect: float = 0.8) -> pd.DataFrame:
    """Ratings 0-5 from a latent logistic: effect (thaumatrope) + 0.4 (setting B), cut at -2, -1, 0, 1, 2."""
    rng = np.random.default_rng(seed)
    return balanced_trials(participants, lambda i, c, s: int(np.digitize(
        effect * (c == "thaumatrope") + 0.4 * (s == "B") + rng.logistic(), [-2, -1, 0, 1, 2])))


def cumulative_logit_mle(x: np.ndarray, ratings: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Independent ML fit of P(rating <= k) = expit(theta_k - x b) with free thresholds.

    Returns (b then thresholds, per-observation scores at the optimum, Hessian of -log L).
    """
    levels = np.unique(ratings)
    k = np.searchsorted(levels, ratings)
    n_x, rows = x.shape[1], np.arange(len(ratings))

    def density(z: np.ndarray) -> np.ndarray:
        return np.where(np.isfinite(z), special.expit(z) * special.expit(-z), 0.0)

    def scores(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cuts = np.concatenate([[-np.inf], params[n_x:], [np.inf]])
        eta = x @ params[:n_x]
        upper, lower = cuts[k + 1] - eta, cuts[k] - eta
        probability = special.expit(upper) - special.expit(lower)
        per_observation = np.zeros((len(ratings), len(params)))
        per_observation[:, :n_x] = -x * ((density(upper) - density(lower)) / probability)[:, None]
        top, bottom = k < len(levels) - 1, k > 0
        per_observation[rows[top], n_x + k[top]] += density(upper[top]) / probability[top]
        per_observation[rows[bottom], n_x + k[bottom] - 1] -= density(lower[bottom]) / probability[bottom]
        return np.log(probability), per_observation

    def objective(params: np.ndarray) -> tuple[float, np.ndarray]:
        log_p, per_observation = scores(params)
        return -log_p.sum(), -per_observation.sum(axis=0)

    start = np.concatenate([np.zeros(n_x), special.logit(np.cumsum(np.bincount(k))[:-1] / len(ratings))])
    solution = optimize.minimize(objective, start, jac=True, method="BFGS", options={"gtol": 1e-8})
    assert np.abs(objective(solution.x)[1]).max() < 1e-6
    step = 1e-6
    hessian = np.array([(objective(solution.x + step * e)[1] - objective(solution.x - step * e)[1]) / (2 * step)
                        for e in np.eye(len(solution.x))])
    return solution.x, scores(solution.x)[1], hessian


def test_ordinal_model_equals_an_independent_maximum_likelihood_fit():
    trials = ordinal_trials(seed=11, participants=150)
    frame = model_inputs(trials, TABLE2)
    x = np.column_stack([frame["treated"], frame["setting_code"] == "B"]).astype(float)
    expected, per_observation, hessian = cumulative_logit_mle(x, frame["value"].to_numpy().astype(int))
    fitted = fit_ordinal(frame)
    assert abs(fitted.params["treated"] - expected[0]) < 1e-4
    assert abs(fitted.params["C(setting_code)[T.B]"] - expected[1]) < 1e-4
    thresholds = fitted.model.transform_threshold_params(fitted.params.to_numpy())[1:-1]
    assert np.allclose(thresholds, expected[2:], atol=1e-4)
    # CRV1 sandwich by participant: H^-1 (sum_g s_g s_g') H^-1 G / (G - 1) (N - 1) / (N - K)
    groups = pd.factorize(frame["participant_id"])[0]
    cluster_scores = np.zeros((groups.max() + 1, len(expected)))
    np.add.at(cluster_scores, groups, per_observation)
    bread = np.linalg.inv(hessian)
    n_groups, n, k = groups.max() + 1, len(groups), len(expected)
    covariance = bread @ cluster_scores.T @ cluster_scores @ bread * n_groups / (n_groups - 1) * (n - 1) / (n - k)
    assert math.isclose(fitted.bse["treated"], math.sqrt(covariance[0, 0]), rel_tol=1e-4)
    result = condition_model(trials, TABLE2, "ordinal")
    assert math.isclose(result["z"], expected[0] / math.sqrt(covariance[0, 0]), rel_tol=1e-4)
    assert math.isclose(result["p"], 2 * stats.norm.sf(abs(result["z"])), rel_tol=1e-9) and result["note"] == ""
    # the known effect (0.8) lies within 3 SE, and the one-sided Table 4 p (static > thaumatrope) is its mirror
    assert abs(expected[0] - 0.8) < 3 * math.sqrt(covariance[0, 0])
    mirrored = condition_model(trials.replace({"condition": {"traditional": "static"}}), TABLE4, "ordinal")
    assert math.isclose(mirrored["estimate"], -result["estimate"], rel_tol=1e-4)
    assert math.isclose(mirrored["p"], stats.norm.sf(mirrored["z"]), rel_tol=1e-9) and mirrored["p"] > 0.5


def test_models_say_why_they_cannot_be_fitted(monkeypatch):
    constant = balanced_trials(10, lambda i, c, s: 3)
    assert condition_model(constant, TABLE2, "ordinal")["note"].startswith("not testable: needs both conditions")
    separated = balanced_trials(10, lambda i, c, s: (4 + i % 2) if c == "thaumatrope" else i % 4)
    result = condition_model(separated, TABLE2, "ordinal")
    assert math.isnan(result["p"]) and result["note"].startswith("not testable: separation")
    tied_at_the_border = balanced_trials(10, lambda i, c, s: (3 + i % 2) if c == "thaumatrope" else i % 4)
    assert condition_model(tied_at_the_border, TABLE2, "ordinal")["note"].startswith("not testable: separation")
    unused = condition_model(ordinal_trials(seed=2, participants=30).replace({"rating": {0: 1, 5: 4}}), TABLE2,
                             "ordinal")
    assert math.isfinite(unused["p"]) and unused["note"] == "ratings 0, 5 unused: thresholds between the used ones"
    confounded = ordinal_trials(seed=2, participants=30).assign(
        setting=lambda t: np.where(t["condition"] == "thaumatrope", "A", "B"))
    for table, key in ((TABLE2, "ordinal"), (TABLE2, "lmm"), (TABLE3, "gee")):
        assert condition_model(confounded, table, key)["note"] == (
            "not testable: condition and setting confounded (each condition seen in one setting only)")
    monkeypatch.setattr(models, "ORDINAL_MAX_ITERATIONS", 1)
    stopped = condition_model(ordinal_trials(seed=2, participants=30), TABLE2, "ordinal")
    assert math.isnan(stopped["p"]) and stopped["note"] == "not testable: the fit did not converge in 1 iterations"


def test_ordered_separation_linear_program():
    x = np.array([[0.0], [0.0], [1.0], [1.0]])
    assert models.ordered_separation(np.array([0, 1, 1, 2]), x)  # the groups meet at one level only
    assert not models.ordered_separation(np.array([0, 2, 1, 2]), x)  # they overlap
    assert not models.ordered_separation(np.array([1, 1, 1, 1]), x)  # no ordered pair
