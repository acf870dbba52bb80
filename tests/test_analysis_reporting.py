"""What an analyst reports beside the paper's tests, against pingouin, scipy and closed forms:
the JZS Bayes factor, Hedges' g, the intervals of d (t-based and noncentral t), the rank tests
of the ordinal ratings, the sidedness of each interval, APA p and n per group in the tables.

pingouin is a test dependency only (``pip install -e .[test]``); the analysis computes every
value itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats
from test_analysis_values import TABLE2, TABLE3, correct_data, ratings_data

from analysis.stats import (
    bayes_factor_t,
    mann_whitney,
    paired_t,
    student_t,
    welch_t,
    wilcoxon_signed_rank,
)
from analysis.tables import beyond_layout, comparison_frame, paper_layout

try:
    import pingouin
except ImportError:  # a missing dependency fails, saying how to install it
    pingouin = None


@pytest.fixture(scope="module")
def pg():
    if pingouin is None:
        pytest.fail("pingouin is missing: pip install -e '.[test]' (or pip install pingouin)", pytrace=False)
    return pingouin


RNG = np.random.default_rng(29)
RATINGS_X = RNG.integers(0, 6, 40).astype(float)
RATINGS_Y = np.clip(RNG.integers(0, 6, 35) - RNG.integers(0, 2, 35), 0, 5).astype(float)


@pytest.mark.parametrize("t, nx, ny", [(-3.0, 40, 35), (0.4, 12, 12), (2.1, 33, 33), (5.5, 30, 28), (2.0, 9, None)])
def test_two_sided_bayes_factor_equals_pingouin(pg, t, nx, ny):
    expected = pg.bayesfactor_ttest(t, nx, ny, paired=ny is None)
    assert math.isclose(bayes_factor_t(t, nx, ny), expected, rel_tol=1e-9)


@pytest.mark.parametrize("t, nx, ny", [(-3.0, 40, 35), (0.4, 12, 12), (2.1, 33, 33), (2.0, 9, None)])
def test_one_sided_bayes_factors_fold_the_prior_onto_one_side(pg, t, nx, ny):
    """The Cauchy prior is the average of its two halves, so BF+0 and BF-0 average to pingouin's
    two-sided BF10; the side the observed t lies on gets the larger factor."""
    greater, less = bayes_factor_t(t, nx, ny, "greater"), bayes_factor_t(t, nx, ny, "less")
    assert math.isclose((greater + less) / 2, pg.bayesfactor_ttest(t, nx, ny, paired=ny is None), rel_tol=1e-6)
    assert (greater > less) == (t > 0)


def test_every_t_test_carries_its_bayes_factor(pg):
    student = student_t(RATINGS_X, RATINGS_Y)
    result = pg.ttest(RATINGS_X, RATINGS_Y, correction=False)
    assert math.isclose(student["BF10"], pg.bayesfactor_ttest(student["T"], 40, 35), rel_tol=1e-9)
    assert math.isclose(student["BF10"], float(result["BF10"].iloc[0]), rel_tol=5e-3)  # pingouin prints 3 digits
    paired = paired_t(RATINGS_X[:35], RATINGS_Y)
    assert math.isclose(paired["BF10"], pg.bayesfactor_ttest(paired["T"], 35, paired=True), rel_tol=1e-9)
    assert math.isnan(welch_t(RATINGS_X, RATINGS_Y)["BF10"])  # the JZS prior assumes one variance
    table = comparison_frame(ratings_data(), TABLE2).set_index("dataset")
    assert math.isclose(table.loc["Frog", "BF10"], pg.bayesfactor_ttest(table.loc["Frog", "T"], 6, 6), rel_tol=1e-9)


def test_hedges_g_and_the_t_based_intervals_equal_pingouin(pg):
    row = student_t(RATINGS_X, RATINGS_Y)
    assert math.isclose(row["effect_size"], pg.compute_effsize(RATINGS_X, RATINGS_Y, eftype="cohen"), rel_tol=1e-12)
    assert math.isclose(row["hedges_g"], pg.compute_effsize(RATINGS_X, RATINGS_Y, eftype="hedges"), rel_tol=1e-12)
    for effect, low, high, kind in ((row["effect_size"], row["effect_CI95_low"], row["effect_CI95_high"], "cohen"),
                                    (row["hedges_g"], row["hedges_g_CI95_low"], row["hedges_g_CI95_high"], "hedges")):
        expected = pg.compute_esci(effect, 40, 35, eftype=kind, decimals=12)
        assert np.allclose([low, high], expected, atol=1e-10)
    # by hand: J = 1 - 3 / (4 * 75 - 9)
    assert math.isclose(row["hedges_g"], row["effect_size"] * (1 - 3 / 291), rel_tol=1e-12)


def test_the_noncentral_t_interval_puts_the_observed_t_at_its_quantiles():
    """At the bounds of the exact interval, the noncentral t of that effect has the observed t at its
    97.5th and 2.5th percentiles (scipy's nct); the interval lies near the t-based one."""
    row = student_t(RATINGS_X, RATINGS_Y)
    scale = math.sqrt(1 / 40 + 1 / 35)
    low, high = row["effect_nct_CI95_low"], row["effect_nct_CI95_high"]
    assert math.isclose(stats.nct.cdf(row["T"], 73, low / scale), 0.975, abs_tol=1e-8)
    assert math.isclose(stats.nct.cdf(row["T"], 73, high / scale), 0.025, abs_tol=1e-8)
    assert abs(low - row["effect_CI95_low"]) < 0.02 and abs(high - row["effect_CI95_high"]) < 0.02
    paired = paired_t(RATINGS_X[:35], RATINGS_Y)
    for bound, quantile in ((paired["effect_nct_CI95_low"], 0.975), (paired["effect_nct_CI95_high"], 0.025)):
        assert math.isclose(stats.nct.cdf(paired["T"], 34, bound * math.sqrt(35)), quantile, abs_tol=1e-8)
    big = student_t(np.r_[np.full(30, 5.0), 4.0], np.r_[np.full(30, 0.0), 1.0])  # t near 80: scipy's far tail
    assert big["effect_nct_CI95_low"] < big["effect_size"] < big["effect_nct_CI95_high"]


def mann_whitney_closed_form(x: np.ndarray, y: np.ndarray, alternative: str) -> tuple[float, float]:
    """U of x from the pooled ranks; p by the normal approximation with the tie correction and a
    continuity correction of 0.5 (R's wilcox.test with ties)."""
    nx, ny = len(x), len(y)
    ranks = stats.rankdata(np.r_[x, y])
    u = ranks[:nx].sum() - nx * (nx + 1) / 2
    _, counts = np.unique(np.r_[x, y], return_counts=True)
    n = nx + ny
    sd = math.sqrt(nx * ny / 12 * ((n + 1) - (counts**3 - counts).sum() / (n * (n - 1))))
    shift = u - nx * ny / 2
    if alternative == "two-sided":
        return u, min(1.0, 2 * stats.norm.sf((abs(shift) - 0.5) / sd))
    sign = 1 if alternative == "greater" else -1
    return u, stats.norm.sf((sign * shift - 0.5) / sd)


@pytest.mark.parametrize("alternative", ["two-sided", "greater", "less"])
def test_mann_whitney_matches_the_closed_form_and_pingouin(pg, alternative):
    row = mann_whitney(RATINGS_X, RATINGS_Y, alternative)
    u, p = mann_whitney_closed_form(RATINGS_X, RATINGS_Y, alternative)
    assert row["T"] == u and math.isclose(row["p"], p, rel_tol=1e-9)
    expected = pg.mwu(RATINGS_X, RATINGS_Y, alternative=alternative)
    assert math.isclose(row["p"], float(expected["p_val"].iloc[0]), rel_tol=1e-9)
    assert math.isclose(row["effect_size"], float(expected["RBC"].iloc[0]), rel_tol=1e-9)


@pytest.mark.parametrize("alternative", ["two-sided", "greater", "less"])
def test_wilcoxon_signed_rank_matches_the_closed_form_and_pingouin(pg, alternative):
    """Pairs that differ by 0 dropped; V = sum of the positive ranks; normal approximation with the
    tie and continuity corrections (there are ties)."""
    x, y = RATINGS_X[:35], RATINGS_Y
    row = wilcoxon_signed_rank(x, y, alternative)
    d = (x - y)[x != y]
    ranks = stats.rankdata(np.abs(d))
    v = ranks[d > 0].sum()
    n = len(d)
    _, counts = np.unique(np.abs(d), return_counts=True)
    sd = math.sqrt(n * (n + 1) * (2 * n + 1) / 24 - (counts**3 - counts).sum() / 48)
    shift = v - n * (n + 1) / 4
    if alternative == "two-sided":
        p = 2 * stats.norm.sf((abs(shift) - 0.5) / sd)
    else:
        p = stats.norm.sf(((1 if alternative == "greater" else -1) * shift - 0.5) / sd)
    assert row["T"] == v and math.isclose(row["p"], p, rel_tol=1e-9)
    assert f"{int((x == y).sum())} pairs with no difference dropped" in row["note"]
    expected = pg.wilcoxon(x, y, alternative=alternative)
    assert math.isclose(row["p"], float(expected["p_val"].iloc[0]), rel_tol=1e-9)
    sign = -1 if alternative == "less" else 1  # pingouin turns its r to the test's side; ours is x - y's
    assert math.isclose(row["effect_size"], sign * float(expected["RBC"].iloc[0]), rel_tol=1e-9)


def test_rating_tables_carry_the_rank_tests_and_label_each_intervals_sides():
    data = ratings_data()
    table = comparison_frame(data, TABLE2).set_index("dataset")
    frog = data.frame[data.frame["dataset"] == "Frog"]
    x = frog.loc[frog["condition"] == "thaumatrope", "rating"].to_numpy(float)
    y = frog.loc[frog["condition"] == "traditional", "rating"].to_numpy(float)
    assert math.isclose(table.loc["Frog", "mann_whitney_p"], mann_whitney_closed_form(x, y, "two-sided")[1],
                        rel_tol=1e-9)
    assert table.loc["Frog", "wilcoxon_pairs"] == 6 and table.loc["Frog", "CI95_sides"] == "two-sided"
    assert table.loc["Bonsai", "mann_whitney_note"].startswith("not testable: no variance")
    beyond = beyond_layout(comparison_frame(data, TABLE2), TABLE2)
    assert "mean difference (ours - trad) [95% CI, two-sided]" in beyond.index
    assert beyond.loc["Wilcoxon signed-rank V, p (pairs; matched rank-biserial r)", "Bonsai"].startswith(
        "not testable: every pair differs by 0")
    depth = comparison_frame(correct_data(), TABLE3)
    assert set(depth["CI95_sides"]) == {"one-sided [low, inf)"} and (depth["CI95_high"] == math.inf).all()
    labels = list(beyond_layout(depth, TABLE3).index)
    assert "mean difference (ours - trad) [95% CI, one-sided [low, inf)]" in labels
    assert "BF+0 (JZS, r = 0.707; H1: ours - trad > 0)" in labels
    assert "risk difference (ours - other) [95% CI, two-sided]" in labels


def test_paper_tables_print_apa_p_and_n_per_group():
    layout = paper_layout(comparison_frame(ratings_data(), TABLE2), TABLE2)
    assert list(layout.index) == ["trad, M (SD) score", "ours, M (SD) score", "trad, n", "ours, n", "t-value", "df",
                                  "p-value"]
    assert (layout.loc["trad, n"] == "6").all()
    p = stats.ttest_ind([3, 4, 3, 4, 5, 3], [1, 2, 2, 3, 1, 2]).pvalue
    assert layout.loc["p-value", "Frog"] == f"{p:.3f}".lstrip("0")
