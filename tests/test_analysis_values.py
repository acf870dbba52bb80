"""The values of the documented statistics against independent computations: closed forms, scipy, statsmodels.

Every expected number is computed here from its definition (or written out by hand on a tiny
data set), never by calling the function under test: Holm's step-down adjustment, Cohen's d
and d_z with their intervals, the odds ratio (Woolf) and risk difference (Newcombe), the paired
and independent t tests with their mean-difference intervals, the paper's p format, and the
data behind Figs. 8-11, the conditional accuracy chart and the response-time summary.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.contingency_tables import Table2x2
from statsmodels.stats.multitest import multipletests

from analysis import figures
from analysis.data import TrialData
from analysis.figures import conditional_accuracy, judgment_time, mean_response_times, paper_figure, per_scene_means
from analysis.models import model_frame
from analysis.stats import odds_ratio, paired_t, risk_difference, student_t, welch_t
from analysis.tables import TABLES, beyond_layout, comparison_frame, fixed, format_p, holm, paper_layout

TABLE2, TABLE3, TABLE4, TABLE5 = (next(s for s in TABLES if s.name == f"table{i}") for i in range(2, 6))
Z975 = stats.norm.ppf(0.975)
COLUMNS = ["participant_id", "dataset", "setting", "scene", "condition", "rating", "correct", "rating_rt_s",
           "judgment_rt_s"]


def trial_data(rows: list[dict], conditions=("traditional", "thaumatrope")) -> TrialData:
    """Minimal trial data (only the columns the analysis reads), as in test_analysis_stability."""
    frame = pd.DataFrame(rows, columns=COLUMNS)
    return TrialData(Path("memory"), frame, "unit", conditions, [], [], True, [])


def trial(participant, dataset, setting, condition, rating=3, correct=True, rating_rt=2.0, judgment_rt=3.0) -> dict:
    return {"participant_id": participant, "dataset": dataset, "setting": setting,
            "scene": f"{dataset.lower()}_{setting}", "condition": condition, "rating": rating, "correct": correct,
            "rating_rt_s": rating_rt, "judgment_rt_s": judgment_rt}


def dataset_rows(dataset: str, measures: dict[str, list], column: str = "rating") -> list[dict]:
    """Participant i gives ``measures[condition][i]``; its thaumatrope scene is A for even i, B for odd."""
    rows = []
    for condition, values in measures.items():
        for i, value in enumerate(values):
            setting = "AB"[(i + (condition != "thaumatrope")) % 2]
            rows.append(trial(f"p{i}", dataset, setting, condition, **{column: value}))
    return rows


# Ratings of four datasets, traditional vs thaumatrope: three testable with different p, Bonsai all 3 (untestable).
RATINGS = {
    "Frog": {"traditional": [1, 2, 2, 3, 1, 2], "thaumatrope": [3, 4, 3, 4, 5, 3]},
    "Engine": {"traditional": [2, 3, 2, 3, 3, 2], "thaumatrope": [3, 3, 4, 2, 4, 3]},
    "Head": {"traditional": [2, 3, 4, 2, 3, 3], "thaumatrope": [3, 2, 4, 3, 3, 2]},
    "Bonsai": {"traditional": [3] * 6, "thaumatrope": [3] * 6},
}
# Correctness of two datasets; in Brain the thaumatrope is never wrong (an empty cell).
CORRECT = {
    "Frog": {"traditional": [1, 0, 0, 1, 0, 1, 0, 0], "thaumatrope": [1, 1, 0, 1, 1, 1, 0, 1]},
    "Brain": {"traditional": [1, 0, 1, 0, 0, 1, 0, 1], "thaumatrope": [1] * 8},
}


def ratings_data() -> TrialData:
    return trial_data([row for dataset, values in RATINGS.items() for row in dataset_rows(dataset, values)])


def correct_data() -> TrialData:
    rows = [row for dataset, values in CORRECT.items() for row in dataset_rows(dataset, values, "correct")]
    return trial_data([{**row, "correct": bool(row["correct"])} for row in rows])


def holm_closed_form(p: np.ndarray) -> np.ndarray:
    """Holm's step-down: the i-th smallest of m times (m - i + 1), running maximum, capped at 1."""
    order = np.argsort(p)
    m = len(p)
    adjusted = np.empty(m)
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    return adjusted


def woolf(a: float, b: float, c: float, d: float) -> tuple[float, float, float]:
    """Odds ratio a d / (b c) with its Woolf (logit) 95% interval."""
    ratio = a * d / (b * c)
    half = Z975 * math.sqrt(1 / a + 1 / b + 1 / c + 1 / d)
    return ratio, ratio * math.exp(-half), ratio * math.exp(half)


def wilson(successes: int, n: int) -> tuple[float, float]:
    p, z2 = successes / n, Z975**2
    centre, half = p + z2 / (2 * n), Z975 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return (centre - half) / (1 + z2 / n), (centre + half) / (1 + z2 / n)


def newcombe(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Newcombe's hybrid score interval of p_x - p_y (his method 10), from Wilson intervals."""
    px, py = x.mean(), y.mean()
    (lx, ux), (ly, uy) = wilson(int(x.sum()), len(x)), wilson(int(y.sum()), len(y))
    difference = px - py
    return difference - math.hypot(px - lx, uy - py), difference + math.hypot(ux - px, py - ly)


def cohen_d_closed_form(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Pooled-SD d and its t-based interval, d +- t(0.975, nx + ny - 2) sqrt((nx + ny) / (nx ny) + d^2 / (2 (nx + ny)))
    (pingouin's compute_esci)."""
    nx, ny = len(x), len(y)
    pooled = math.sqrt((np.sum((x - x.mean()) ** 2) + np.sum((y - y.mean()) ** 2)) / (nx + ny - 2))
    d = (x.mean() - y.mean()) / pooled
    se = math.sqrt((nx + ny) / (nx * ny) + d * d / (2 * (nx + ny)))
    t975 = stats.t.ppf(0.975, nx + ny - 2)
    return d, d - t975 * se, d + t975 * se


def test_holm_adjustment_matches_the_step_down_closed_form():
    """p_holm over a table's testable datasets is Holm's step-down (and statsmodels'); NaN stays NaN."""
    table = comparison_frame(ratings_data(), TABLE2).set_index("dataset")
    assert list(table.index) == ["Frog", "Engine", "Head", "Bonsai"]
    assert math.isnan(table.loc["Bonsai", "p"]) and math.isnan(table.loc["Bonsai", "p_holm"])
    testable = table.loc[["Frog", "Engine", "Head"]]
    raw = np.array(
        [stats.ttest_ind(RATINGS[d]["thaumatrope"], RATINGS[d]["traditional"]).pvalue for d in testable.index]
    )
    assert np.allclose(testable["p"], raw, rtol=1e-12)
    expected = holm_closed_form(raw)  # m = 3: the untestable dataset does not count
    assert np.allclose(expected, multipletests(raw, method="holm")[1], rtol=1e-12)
    assert np.allclose(testable["p_holm"], expected, rtol=1e-12)
    assert (testable["p_holm"] >= testable["p"]).all() and (testable["p_holm"] > testable["p"]).any()
    assert np.allclose(holm(pd.Series([0.04, np.nan, 0.01, 0.03])), [0.06, np.nan, 0.03, 0.06], equal_nan=True)
    beyond = beyond_layout(comparison_frame(ratings_data(), TABLE2), TABLE2)
    cells = beyond.loc["p (Holm over the 3 testable datasets)"]
    assert cells["Bonsai"].startswith("not testable: no variance")
    assert [cells[d] for d in testable.index] == [
        "> .999" if p > 0.9995 else f"{p:.3f}".lstrip("0") if p >= 0.001 else "< .001" for p in expected
    ]


def test_cohen_d_and_its_interval_match_the_closed_form():
    """Cohen's d (pooled SD) and its t-based interval, from student_t and Table 2."""
    x, y = np.array([4.0, 5.0, 3.0, 4.0]), np.array([2.0, 3.0, 3.0, 1.0])
    row = student_t(x, y, "greater")
    # by hand: means 4 and 2.25, squared deviations 2 and 2.75, pooled SD sqrt(4.75 / 6)
    assert math.isclose(row["effect_size"], 1.75 / math.sqrt(4.75 / 6), rel_tol=1e-12)
    for d, expected in zip(
        (row["effect_size"], row["effect_CI95_low"], row["effect_CI95_high"]), cohen_d_closed_form(x, y)
    ):
        assert math.isclose(d, expected, rel_tol=1e-6)
    table = comparison_frame(ratings_data(), TABLE2).set_index("dataset")
    for dataset in ("Frog", "Engine", "Head"):
        x, y = (np.array(RATINGS[dataset][c], dtype=float) for c in ("thaumatrope", "traditional"))
        got = table.loc[dataset, ["cohen_d", "cohen_d_CI95_low", "cohen_d_CI95_high"]].to_numpy(dtype=float)
        assert np.allclose(got, cohen_d_closed_form(x, y), rtol=1e-6)
    assert math.isclose(welch_t(x, y)["effect_size"], cohen_d_closed_form(x, y)[0], rel_tol=1e-12)


def test_odds_ratio_matches_woolf_and_table2x2():
    """The odds ratio and its logit interval: Woolf's closed form and statsmodels' Table2x2, 0.5 added on an
    empty cell."""
    x = [True, True, True, False, True, False, True]  # 5 of 7
    y = [True, False, False, True, False, False]  # 2 of 6
    row = odds_ratio(x, y)
    expected = woolf(5, 2, 2, 4)
    assert math.isclose(expected[0], 5.0) and row["note"] == ""
    assert np.allclose([row["effect_size"], row["effect_CI95_low"], row["effect_CI95_high"]], expected, rtol=1e-6)
    table = Table2x2(np.array([[5, 2], [2, 4]]))
    assert np.allclose(
        [row["effect_CI95_low"], row["effect_CI95_high"]], table.oddsratio_confint(0.05, "normal"), rtol=1e-6
    )
    empty = odds_ratio([True] * 5, [True, False, False])  # a = 5, b = 0, c = 1, d = 2
    haldane = Table2x2(np.array([[5.5, 0.5], [1.5, 2.5]]))
    assert math.isclose(empty["effect_size"], haldane.oddsratio, rel_tol=1e-12)
    assert np.allclose(
        [empty["effect_CI95_low"], empty["effect_CI95_high"]], haldane.oddsratio_confint(0.05, "normal"), rtol=1e-6
    )
    assert np.allclose(
        [empty["effect_size"], empty["effect_CI95_low"], empty["effect_CI95_high"]],
        woolf(5.5, 0.5, 1.5, 2.5),
        rtol=1e-6,
    )


def test_table3_effect_sizes_and_one_sided_interval_match_closed_forms():
    """Table 3's odds ratio (Woolf), risk difference (Newcombe) and one-sided mean-difference bound."""
    table = comparison_frame(correct_data(), TABLE3).set_index("dataset")
    for dataset, shift in (("Frog", 0.0), ("Brain", 0.5)):
        ours, other = (np.array(CORRECT[dataset][c], dtype=float) for c in ("thaumatrope", "traditional"))
        a, b, c, d = ours.sum(), len(ours) - ours.sum(), other.sum(), len(other) - other.sum()
        expected = woolf(a + shift, b + shift, c + shift, d + shift)
        got = table.loc[dataset, ["odds_ratio", "odds_ratio_CI95_low", "odds_ratio_CI95_high"]].to_numpy(dtype=float)
        assert np.allclose(got, expected, rtol=1e-6)
        got = table.loc[dataset, ["risk_difference", "risk_difference_CI95_low", "risk_difference_CI95_high"]]
        assert np.allclose(got.to_numpy(dtype=float), [ours.mean() - other.mean(), *newcombe(ours, other)], rtol=1e-9)
        dof = len(ours) + len(other) - 2
        pooled = (np.sum((ours - ours.mean()) ** 2) + np.sum((other - other.mean()) ** 2)) / dof
        se = math.sqrt(pooled * (1 / len(ours) + 1 / len(other)))
        difference = ours.mean() - other.mean()
        assert math.isclose(table.loc[dataset, "T"], difference / se, rel_tol=1e-9)
        assert math.isclose(table.loc[dataset, "p"], stats.t.sf(difference / se, dof), rel_tol=1e-9)
        assert math.isclose(table.loc[dataset, "CI95_low"], difference - stats.t.ppf(0.95, dof) * se, rel_tol=1e-9)
        assert table.loc[dataset, "CI95_high"] == math.inf
    assert "Haldane" in table.loc["Brain", "note"]
    rd = risk_difference([True, True, False], [False, False])
    assert np.allclose(
        [rd["effect_CI95_low"], rd["effect_CI95_high"]],
        newcombe(np.array([1.0, 1.0, 0.0]), np.array([0.0, 0.0])),
        rtol=1e-9,
    )


PAIRED_X = np.array([3.1, 4.0, 2.2, 5.0, 3.7, 4.4, 2.9, 3.3])
PAIRED_Y = np.array([2.8, 3.1, 2.0, 4.1, 3.9, 3.5, 2.1, 3.0])  # close to x pair by pair: pairing matters


@pytest.mark.parametrize("alternative", ["two-sided", "greater", "less"])
def test_paired_t_matches_ttest_rel_and_the_closed_form(alternative):
    """paired_t is the t test of the differences (scipy's ttest_rel), with its interval and d_z."""
    row = paired_t(PAIRED_X, PAIRED_Y, alternative)
    expected = stats.ttest_rel(PAIRED_X, PAIRED_Y, alternative=alternative)
    differences = PAIRED_X - PAIRED_Y
    n, mean, sd = len(differences), differences.mean(), differences.std(ddof=1)
    assert math.isclose(row["T"], mean / (sd / math.sqrt(n)), rel_tol=1e-9)
    assert math.isclose(row["T"], expected.statistic, rel_tol=1e-9)
    assert math.isclose(row["p"], expected.pvalue, rel_tol=1e-9)
    assert row["dof"] == n - 1
    interval = expected.confidence_interval(0.95)
    assert np.allclose([row["CI95_low"], row["CI95_high"]], [interval.low, interval.high], rtol=1e-9)
    d_z = mean / sd
    half = stats.t.ppf(0.975, n - 1) * math.sqrt(1 / n + d_z * d_z / (2 * n))
    assert np.allclose(
        [row["effect_size"], row["effect_CI95_low"], row["effect_CI95_high"]], [d_z, d_z - half, d_z + half], rtol=1e-6
    )
    independent = stats.ttest_ind(PAIRED_X, PAIRED_Y, alternative=alternative)
    assert not math.isclose(row["T"], independent.statistic, rel_tol=1e-3)


def test_model_frame_paired_test_pairs_by_participant():
    """The models table's paired t: each participant's thaumatrope value minus their static one (Table 5)."""
    values = {"static": [0, 1, 0, 0, 1, 0, 1, 0, 0, 1], "thaumatrope": [1, 1, 0, 1, 1, 1, 1, 0, 1, 1]}
    rows = [{**row, "correct": bool(row["correct"])} for row in dataset_rows("Head", values, "correct")]
    table = model_frame(trial_data(rows, ("static", "thaumatrope")), TABLE5).iloc[0]
    expected = stats.ttest_rel(values["thaumatrope"], values["static"], alternative="greater")
    assert math.isclose(table["paired_T"], expected.statistic, rel_tol=1e-9)
    assert math.isclose(table["paired_p"], expected.pvalue, rel_tol=1e-9)
    assert table["paired_dof"] == 9


@pytest.mark.parametrize("alternative", ["two-sided", "greater", "less"])
def test_mean_difference_interval_uses_the_right_t_quantile(alternative):
    """Student's and Welch's 95% interval: t(0.975) two-sided, t(0.95) one-sided, as scipy's confidence_interval."""
    x, y = np.array([4.0, 5.0, 3.0, 4.0, 6.0]), np.array([2.0, 3.0, 3.0, 1.0, 2.5, 4.0])
    difference = x.mean() - y.mean()
    for row, equal_var in ((student_t(x, y, alternative), True), (welch_t(x, y, alternative), False)):
        result = stats.ttest_ind(x, y, equal_var=equal_var, alternative=alternative)
        interval = result.confidence_interval(0.95)
        assert np.allclose([row["CI95_low"], row["CI95_high"]], [interval.low, interval.high], rtol=1e-9)
        se = difference / result.statistic
        quantile = stats.t.ppf(0.975 if alternative == "two-sided" else 0.95, result.df)
        low = difference - quantile * se if alternative != "less" else -math.inf
        high = difference + quantile * se if alternative != "greater" else math.inf
        assert np.allclose([row["CI95_low"], row["CI95_high"]], [low, high], rtol=1e-9)
    # Student two-sided by hand: se = sqrt(pooled var (1/5 + 1/6)), df = 9
    if alternative == "two-sided":
        pooled = (np.sum((x - x.mean()) ** 2) + np.sum((y - y.mean()) ** 2)) / 9
        half = stats.t.ppf(0.975, 9) * math.sqrt(pooled * (1 / 5 + 1 / 6))
        row = student_t(x, y)
        assert np.allclose([row["CI95_low"], row["CI95_high"]], [difference - half, difference + half], rtol=1e-12)


@pytest.mark.parametrize(
    "p, printed",
    [
        (0.5, ".500"),
        (0.0456, ".046"),
        (0.12345, ".123"),
        (0.994, ".994"),
        (0.0125, ".013"),
        (0.01, ".010"),
        (0.00987, ".010"),
        (0.00456, ".005"),
        (0.0001, "< .001"),
        (0.001, ".001"),
        (0.000999, "< .001"),
        (0.9995, "> .999"),
        (1.0, "> .999"),
        (0.0030, ".003"),
    ],
)
def test_format_p_prints_in_apa_style(p, printed):
    """Three decimals without the leading zero; '< .001' below 0.001, '> .999' where 1.000 would print."""
    assert format_p(p) == printed


def test_paper_layout_prints_t_df_and_p_to_the_papers_digits():
    """Table 2's cells from data with a hand-checked p: t to two decimals, df, p as the paper prints it."""
    expected = stats.ttest_ind(RATINGS["Engine"]["thaumatrope"], RATINGS["Engine"]["traditional"])
    assert math.isclose(expected.statistic, 1.7541, abs_tol=1e-4) and math.isclose(
        expected.pvalue, 0.1099, abs_tol=1e-4
    )
    column = paper_layout(comparison_frame(ratings_data(), TABLE2), TABLE2)["Engine"]
    sd = {c: np.std(RATINGS["Engine"][c], ddof=1) for c in ("traditional", "thaumatrope")}
    assert column.to_dict() == {
        "trad, M (SD) score": f"2.50 ({sd['traditional']:.2f})",
        "ours, M (SD) score": f"3.17 ({sd['thaumatrope']:.2f})",
        "trad, n": "6",
        "ours, n": "6",
        "t-value": "1.75",
        "df": "10",
        "p-value": ".110",
    }
    frog = stats.ttest_ind(RATINGS["Frog"]["thaumatrope"], RATINGS["Frog"]["traditional"]).pvalue
    assert math.isclose(frog, 0.002347, abs_tol=1e-6)
    assert paper_layout(comparison_frame(ratings_data(), TABLE2), TABLE2).loc["p-value", "Frog"] == ".002"


def test_an_untestable_comparison_has_an_empty_df_and_no_number_prints_minus_zero():
    """Bonsai (all ratings 3) cannot be tested: no t, so no df; a value that rounds to zero prints 0.00."""
    layout = paper_layout(comparison_frame(ratings_data(), TABLE2), TABLE2)
    assert layout.loc["df", "Bonsai"] == "" and layout.loc["t-value", "Bonsai"].startswith("not testable")
    assert layout.loc["trad, M (SD) score", "Bonsai"] == "3.00 (0.00)"
    assert [fixed(v) for v in (-0.004, -0.0, 0.004, -0.006)] == ["0.00", "0.00", "0.00", "-0.01"]
    beyond = beyond_layout(comparison_frame(ratings_data(), TABLE2), TABLE2)
    assert not any("-0.00" in str(cell) for cell in beyond.to_numpy().ravel())


def figure_rows() -> list[dict]:
    """Two datasets (Engine listed first, Frog first in the paper's order), two settings, by hand."""
    cells = {  # (dataset, setting, condition): (ratings, correct)
        ("Engine", "A", "traditional"): ([1, 2], [0, 0]),
        ("Engine", "A", "thaumatrope"): ([4, 5, 3], [1, 1, 0]),
        ("Engine", "B", "traditional"): ([2, 2, 5], [1, 0, 0]),
        ("Engine", "B", "thaumatrope"): ([0], [1]),
        ("Frog", "A", "traditional"): ([3, 4], [1, 0]),
        ("Frog", "A", "thaumatrope"): ([5, 4, 4, 1], [1, 1, 1, 0]),
        ("Frog", "B", "traditional"): ([0, 1, 2], [0, 0, 1]),  # Frog B has no thaumatrope trial
    }
    rows = []
    for (dataset, setting, condition), (ratings, correct) in cells.items():
        for i, (rating, right) in enumerate(zip(ratings, correct)):
            rows.append(trial(f"{dataset}{setting}{condition}{i}", dataset, setting, condition, rating, bool(right)))
    return rows


FIGURE_SCENES = ["frog_A", "frog_B", "engine_A", "engine_B"]
FIGURE_RATINGS = {"traditional": [3.5, 1.0, 1.5, 3.0], "thaumatrope": [3.5, math.nan, 4.0, 0.0]}
FIGURE_CORRECT = {"traditional": [0.5, 1 / 3, 0.0, 1 / 3], "thaumatrope": [0.75, math.nan, 2 / 3, 1.0]}


@pytest.mark.parametrize("spec, expected", [(TABLE2, FIGURE_RATINGS), (TABLE3, FIGURE_CORRECT)])
def test_figure_data_are_the_per_scene_means(spec, expected):
    """Figs. 8/9's data: the mean rating or correct rate per scene (paper order) and condition, by hand."""
    means = per_scene_means(trial_data(figure_rows()), spec)
    assert list(means.index) == FIGURE_SCENES and list(means.columns) == ["traditional", "thaumatrope"]
    for condition, values in expected.items():
        assert np.allclose(means[condition].to_numpy(dtype=float), values, equal_nan=True, rtol=1e-12)


FIGURE_N = {"traditional": [2, 3, 2, 3], "thaumatrope": [4, 0, 3, 1]}  # trials per scene, from figure_rows


@pytest.mark.parametrize("spec, expected, scale", [(TABLE2, FIGURE_RATINGS, 1), (TABLE3, FIGURE_CORRECT, 100)])
def test_paper_figure_bars_show_the_means_their_intervals_and_n(spec, expected, scale, monkeypatch, tmp_path):
    """The bars drawn in Fig. 8/9 are those means (correct rates in percent), each with its 95% interval
    (ratings: Student's t; rates: Wilson's) and its n; a missing cell is 'n = 0'."""
    from matplotlib.container import BarContainer, ErrorbarContainer

    drawn = []
    monkeypatch.setattr(figures, "_save", lambda figure, folder, name, **_: drawn.append(figure) or [])
    rows = figure_rows()
    paper_figure(trial_data(rows), spec, tmp_path)
    axes = drawn[0].axes[0]
    bars = [c for c in axes.containers if isinstance(c, BarContainer)]
    errors = [c for c in axes.containers if isinstance(c, ErrorbarContainer)]
    assert len(bars) == 2 and len(errors) == 2
    scenes = {
        "frog_A": ("Frog", "A"),
        "frog_B": ("Frog", "B"),
        "engine_A": ("Engine", "A"),
        "engine_B": ("Engine", "B"),
    }
    for container, error, condition in zip(bars, errors, ("traditional", "thaumatrope")):
        heights = [bar.get_height() for bar in container]
        assert np.allclose(heights, np.nan_to_num(np.array(expected[condition]) * scale), rtol=1e-12)
        drawn_intervals = [tuple(segment[:, 1]) for segment in error.lines[2][0].get_segments()]
        intervals = []
        for dataset, setting in scenes.values():
            values = np.array(
                [
                    r[spec.measure]
                    for r in rows
                    if (r["dataset"], r["setting"], r["condition"]) == (dataset, setting, condition)
                ],
                dtype=float,
            )
            if len(values) < 2 and spec.measure == "rating" or len(values) == 0:
                continue  # no interval from one rating, no bar without trials
            if spec.measure == "rating":
                low, high = stats.t.interval(0.95, len(values) - 1, values.mean(), stats.sem(values))
            else:
                low, high = wilson(int(values.sum()), len(values))
            intervals.append((low * scale, high * scale))
        assert np.allclose(drawn_intervals, intervals, rtol=1e-9)
    texts = [t.get_text() for t in axes.texts]
    assert texts.count("n = 0") == 1
    assert [t for t in texts if t.isdigit()] == [
        str(n) for c in ("traditional", "thaumatrope") for n in FIGURE_N[c] if n
    ]


def test_figs_10_11_data_static_vs_thaumatrope():
    """Figs. 10/11 take the static and thaumatrope columns of the static study."""
    rows = [{**row, "condition": "static"} if row["condition"] == "traditional" else row for row in figure_rows()]
    data = trial_data(rows, ("static", "thaumatrope"))
    for spec, expected in ((TABLE4, FIGURE_RATINGS), (TABLE5, FIGURE_CORRECT)):
        means = per_scene_means(data, spec)
        assert list(means.columns) == ["static", "thaumatrope"] and list(means.index) == FIGURE_SCENES
        assert np.allclose(means["static"], expected["traditional"], rtol=1e-12)
        assert np.allclose(means["thaumatrope"], expected["thaumatrope"], equal_nan=True, rtol=1e-12)


# (condition, rating RT, judgment RT, correct); judgment time = judgment RT - rating RT is in the comment
TIMED = [
    ("traditional", 2.0, 3.0, 1),  # 1.0
    ("thaumatrope", 4.0, 4.5, 0),  # 0.5
    ("traditional", 1.0, 3.5, 0),  # 2.5
    ("thaumatrope", 3.0, 5.0, 1),  # 2.0
    ("traditional", 1.5, 4.5, 1),  # 3.0
    ("thaumatrope", 2.0, 3.5, 1),  # 1.5
    ("traditional", 5.0, 9.0, 0),  # 4.0
    ("thaumatrope", 0.5, 4.0, 1),  # 3.5
    ("traditional", 2.0, 11.0, 1),  # 9.0: the times are not evenly spaced, so quantile bins are not equal-width bins
    ("thaumatrope", 1.0, 5.5, 1),  # 4.5
]


def timed_data() -> TrialData:
    return trial_data(
        [
            trial(f"p{i}", "Frog", "A", condition, 3, bool(right), rating_rt, judgment_rt)
            for i, (condition, rating_rt, judgment_rt, right) in enumerate(TIMED)
        ]
    )


def test_judgment_time_is_judgment_rt_minus_rating_rt():
    """The judgment's own time, from the rating response on."""
    times = judgment_time(timed_data().frame)
    assert np.allclose(times, [1.0, 0.5, 2.5, 2.0, 3.0, 1.5, 4.0, 3.5, 9.0, 4.5], rtol=1e-12)


@pytest.mark.parametrize(
    "bins, expected",
    [
        (
            5,
            [
                (1, "thaumatrope", 0.5, 0.0, 1),
                (1, "traditional", 1.0, 1.0, 1),
                (2, "thaumatrope", 1.75, 1.0, 2),
                (3, "traditional", 2.75, 0.5, 2),
                (4, "thaumatrope", 3.5, 1.0, 1),
                (4, "traditional", 4.0, 0.0, 1),
                (5, "thaumatrope", 4.5, 1.0, 1),
                (5, "traditional", 9.0, 1.0, 1),
            ],
        ),
        (
            2,
            [
                (1, "thaumatrope", 1.5, 2 / 3, 3),
                (1, "traditional", 1.75, 0.5, 2),
                (2, "thaumatrope", 4.0, 1.0, 2),
                (2, "traditional", 4.0, 2 / 3, 3),
            ],
        ),
    ],
)
def test_conditional_accuracy_bins_by_judgment_time_quantile(bins, expected):
    """Quantile bins of the judgment time over all trials; per bin and condition the median time, correct rate,
    count."""
    table = conditional_accuracy(timed_data(), bins)
    assert list(zip(table["bin"], table["condition"])) == [(b, c) for b, c, *_ in expected]
    assert np.allclose(table["median_time_s"], [e[2] for e in expected], rtol=1e-12)
    assert np.allclose(table["correct_rate"], [e[3] for e in expected], rtol=1e-12)
    assert table["trials"].tolist() == [e[4] for e in expected]


def test_mean_response_times_per_condition():
    """Mean rating RT, mean judgment time and correct rate per condition, in the study's order, by hand."""
    table = mean_response_times(timed_data())
    assert list(table.index) == ["trad", "ours"]
    assert table["trials"].tolist() == [5, 5]
    assert np.allclose(table["mean_rating_rt_s"], [2.3, 2.1], rtol=1e-12)
    assert np.allclose(table["mean_judgment_time_s"], [3.9, 2.4], rtol=1e-12)
    assert np.allclose(table["correct_rate"], [0.6, 0.8], rtol=1e-12)
