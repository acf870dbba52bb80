"""One function per test, each returning a one-row result (pingouin style).

Every result row has the same columns (:data:`RESULT_COLUMNS`): the test, ``T``, ``dof``,
``alternative``, ``p``, the 95% confidence interval of the mean difference (``CI95_low``,
``CI95_high``), an effect size with its 95% interval (t-based; for d also Hedges' g and the
exact noncentral-t interval), the JZS Bayes factor of a t test (``BF10``), the means and sizes
of both groups, and a ``note``. The rank tests (Mann-Whitney, Wilcoxon signed-rank) fill the
same columns: ``T`` is their statistic, the effect a rank-biserial correlation. A test that
cannot be computed (an empty group, fewer than two values, no variance) returns its row with
NaN numbers and a ``note`` that starts with "not testable" and says why; it never raises.

The difference is always ``x - y``; ``alternative`` is scipy's (``greater``: H1 mean x > mean y).

>>> row = student_t([4, 5, 3, 4], [2, 3, 3, 1], "greater")
>>> round(row["T"], 3), row["dof"], round(row["p"], 4)
(2.782, 6.0, 0.016)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import integrate, optimize, stats
from statsmodels.stats.proportion import confint_proportions_2indep, proportion_confint

ALTERNATIVES = ("two-sided", "greater", "less")
RESULT_COLUMNS = (
    "test",
    "T",
    "dof",
    "alternative",
    "p",
    "CI95_low",
    "CI95_high",
    "effect",
    "effect_size",
    "effect_CI95_low",
    "effect_CI95_high",
    "mean_x",
    "mean_y",
    "n_x",
    "n_y",
    "hedges_g",
    "hedges_g_CI95_low",
    "hedges_g_CI95_high",
    "effect_nct_CI95_low",
    "effect_nct_CI95_high",
    "BF10",
    "note",
)
NOT_TESTABLE = "not testable"


def _values(values: Sequence[float]) -> tuple[np.ndarray, int]:
    """Finite values as float64 and how many were missing (NaN or None)."""
    array = np.asarray([np.nan if v is None else v for v in values], dtype=np.float64)
    finite = array[np.isfinite(array)]
    return finite, len(array) - len(finite)


def _row(test: str, alternative: str, x: np.ndarray, y: np.ndarray, **values: object) -> dict:
    row = dict.fromkeys(RESULT_COLUMNS, math.nan)
    row.update(
        test=test,
        alternative=alternative,
        effect="",
        note="",
        n_x=len(x),
        n_y=len(y),
        mean_x=float(x.mean()) if len(x) else math.nan,
        mean_y=float(y.mean()) if len(y) else math.nan,
    )
    row.update(values)
    return row


def _missing_note(missing_x: int, missing_y: int) -> str:
    missing = missing_x + missing_y
    return f"{missing} missing value{'s' * (missing != 1)} left out" if missing else ""


def _untestable_reason(x: np.ndarray, y: np.ndarray, names: tuple[str, str], paired: bool = False) -> str:
    """Why a t test cannot run on ``x`` and ``y`` ('' when it can)."""
    for values, name in zip((x, y), names):
        if len(values) == 0:
            return f"{NOT_TESTABLE}: no {'pairs' if paired else 'trials'} in {name}"
    if paired:
        if len(x) < 2:
            return f"{NOT_TESTABLE}: only {len(x)} pair"
        if np.ptp(x - y) == 0:
            return f"{NOT_TESTABLE}: every pair differs by the same amount ({float((x - y)[0]):g}), no variance"
        return ""
    if len(x) + len(y) < 3:
        return f"{NOT_TESTABLE}: {len(x) + len(y)} trials in all, a t test needs at least 3"
    if np.ptp(x) == 0 and np.ptp(y) == 0:
        if x[0] == y[0]:
            return f"{NOT_TESTABLE}: no variance (every value is {x[0]:g} in both conditions)"
        return f"{NOT_TESTABLE}: no variance within conditions (all {x[0]:g} in {names[0]}, all {y[0]:g} in {names[1]})"
    return ""


def _check_alternative(alternative: str) -> None:
    if alternative not in ALTERNATIVES:
        raise ValueError(f"alternative must be one of {', '.join(ALTERNATIVES)}, not {alternative!r}")


def _mean_difference_ci(difference: float, se: float, dof: float, alternative: str) -> tuple[float, float]:
    """95% interval of the mean difference, one-sided where the test is (as pingouin)."""
    if alternative == "two-sided":
        half = stats.t.ppf(0.975, dof) * se
        return difference - half, difference + half
    bound = stats.t.ppf(0.95, dof) * se
    return (difference - bound, math.inf) if alternative == "greater" else (-math.inf, difference + bound)


def cohen_d(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Cohen's d (pooled SD) with its t-based 95% interval: d +- t(0.975, nx + ny - 2) SE, SE the
    Hedges-Olkin large-sample SE, as ``pingouin.compute_esci`` gives it."""
    nx, ny = len(x), len(y)
    pooled = math.sqrt(((nx - 1) * x.var(ddof=1) + (ny - 1) * y.var(ddof=1)) / (nx + ny - 2))
    d = float((x.mean() - y.mean()) / pooled)
    low, high = t_based_interval(d, nx, ny)
    return d, low, high


def effect_size_se(d: float, nx: int, ny: int) -> float:
    """The Hedges-Olkin SE of a standardized mean difference (two independent groups)."""
    return math.sqrt((nx + ny) / (nx * ny) + d * d / (2 * (nx + ny)))


def t_based_interval(effect: float, nx: int, ny: int) -> tuple[float, float]:
    """95% interval effect +- t(0.975, nx + ny - 2) SE (pingouin's ``compute_esci`` convention)."""
    half = float(stats.t.ppf(0.975, nx + ny - 2)) * effect_size_se(effect, nx, ny)
    return effect - half, effect + half


def hedges_correction(nx: int, ny: int) -> float:
    """Hedges' small-sample factor J = 1 - 3 / (4 (nx + ny) - 9), as pingouin and R's effsize use."""
    return 1 - 3 / (4 * (nx + ny) - 9)


def noncentral_t_interval(t: float, dof: float, scale: float) -> tuple[float, float]:
    """Exact 95% interval of a standardized mean difference by inverting the noncentral t
    (Steiger and Fouladi; R's MBESS and ``effsize::cohen.d(noncentral = TRUE)``): the
    noncentrality parameters whose t distribution puts the observed t at its 97.5th and 2.5th
    percentiles, times ``scale`` (sqrt(1/nx + 1/ny); 1/sqrt(n) for a paired d_z)."""

    def ncp_at(quantile: float) -> float:
        def gap(ncp: float) -> float:
            cdf = float(stats.nct.cdf(t, dof, ncp))
            if math.isnan(cdf):  # scipy's far tail: t lies far below (or above) the distribution
                cdf = 0.0 if ncp > t else 1.0
            return cdf - quantile

        width = 3 * (1 + abs(t) / math.sqrt(dof))
        low, high = t - width, t + width
        while gap(low) < 0:
            low -= width
        while gap(high) > 0:
            high += width
        return float(optimize.brentq(gap, low, high, xtol=1e-10))

    return ncp_at(0.975) * scale, ncp_at(0.025) * scale


#: The Cauchy prior's scale on the standardized effect: pingouin's default (0.707; JASP and R's
#: BayesFactor use sqrt(2)/2 = 0.70711, a BF10 that differs in the fourth digit).
JZS_SCALE = 0.707


def bayes_factor_t(t: float, nx: int, ny: int | None = None, alternative: str = "two-sided",
                   r: float = JZS_SCALE) -> float:
    """JZS Bayes factor BF10 of a t test, a Cauchy(0, ``r``) prior on the standardized effect.
    ``ny`` None: a paired (one-sample) test of ``nx`` pairs; otherwise two independent groups.

    Two-sided: Rouder et al. (2009) eq. 1, integrated over g (``pingouin.bayesfactor_ttest``).
    One-sided (``greater``: H1 effect > 0): the prior folded onto that side (a half-Cauchy), as
    JASP and R BayesFactor's ``nullInterval``: the integral over the effect of the noncentral t
    density of the observed t, over the central t density. The two directions average to the
    two-sided factor."""
    if ny is None:
        n, dof = float(nx), nx - 1.0
    else:
        n, dof = nx * ny / (nx + ny), nx + ny - 2.0
    if alternative == "two-sided":
        def integrand(g: float) -> float:
            spread = 1 + n * g * r * r
            return (spread ** -0.5 * (1 + t * t / (spread * dof)) ** (-(dof + 1) / 2)
                    * (2 * math.pi) ** -0.5 * g ** -1.5 * math.exp(-1 / (2 * g)))

        return float(integrate.quad(integrand, 0, math.inf)[0] / (1 + t * t / dof) ** (-(dof + 1) / 2))
    sign = 1.0 if alternative == "greater" else -1.0

    def likelihood(effect: float) -> float:  # effect > 0 on the side of H1
        return float(stats.nct.pdf(t, dof, sign * effect * math.sqrt(n)) * 2 * stats.cauchy.pdf(effect, 0, r))

    peak = max(sign * t / math.sqrt(n), 0.0)  # the likelihood's mode, near the observed effect
    marginal = sum(integrate.quad(likelihood, low, high, limit=200)[0]
                   for low, high in ((0, peak), (peak, peak + 1), (peak + 1, math.inf)) if high > low)
    return float(marginal / stats.t.pdf(t, dof))


def independent_t(
    x: Sequence[float], y: Sequence[float], alternative: str = "two-sided", equal_var: bool = True,
    names: tuple[str, str] = ("x", "y"),
) -> dict:
    """Independent-samples t test of mean x vs mean y: Student's (``equal_var``) or Welch's."""
    _check_alternative(alternative)
    (x, missing_x), (y, missing_y) = _values(x), _values(y)
    test = "Student t" if equal_var else "Welch t"
    reason = _untestable_reason(x, y, names)
    if not reason and (len(x) < 2 or len(y) < 2) and not equal_var:
        reason = f"{NOT_TESTABLE}: Welch's test needs two values in each condition"
    if reason:
        return _row(test, alternative, x, y, note=reason)
    nx, ny = len(x), len(y)
    vx, vy = x.var(ddof=1) if nx > 1 else 0.0, y.var(ddof=1) if ny > 1 else 0.0
    if equal_var:
        dof = nx + ny - 2.0
        se = math.sqrt(((nx - 1) * vx + (ny - 1) * vy) / dof * (1 / nx + 1 / ny))
    else:
        se = math.sqrt(vx / nx + vy / ny)
        dof = (vx / nx + vy / ny) ** 2 / ((vx / nx) ** 2 / (nx - 1) + (vy / ny) ** 2 / (ny - 1))
    difference = float(x.mean() - y.mean())
    t = difference / se
    p = {"two-sided": 2 * stats.t.sf(abs(t), dof), "greater": stats.t.sf(t, dof), "less": stats.t.cdf(t, dof)}[
        alternative
    ]
    low, high = _mean_difference_ci(difference, se, dof, alternative)
    values = {
        "T": t,
        "dof": dof,
        "p": float(p),
        "CI95_low": low,
        "CI95_high": high,
        "note": _missing_note(missing_x, missing_y),
    }
    if nx > 1 and ny > 1 and (vx > 0 or vy > 0):
        d, d_low, d_high = cohen_d(x, y)
        g = d * hedges_correction(nx, ny)
        g_low, g_high = t_based_interval(g, nx, ny)
        scale = math.sqrt(1 / nx + 1 / ny)
        nct_low, nct_high = noncentral_t_interval(d / scale, nx + ny - 2, scale)
        values.update(effect="cohen_d", effect_size=d, effect_CI95_low=d_low, effect_CI95_high=d_high, hedges_g=g,
                      hedges_g_CI95_low=g_low, hedges_g_CI95_high=g_high, effect_nct_CI95_low=nct_low,
                      effect_nct_CI95_high=nct_high)
    if equal_var:  # the JZS prior is on the effect of a common-variance model: Student's test only
        values["BF10"] = bayes_factor_t(t, nx, ny, alternative)
    return _row(test, alternative, x, y, **values)


def student_t(
    x: Sequence[float], y: Sequence[float], alternative: str = "two-sided", names: tuple[str, str] = ("x", "y")
) -> dict:
    """Student's independent-samples t test (equal variances), as the paper."""
    return independent_t(x, y, alternative, equal_var=True, names=names)


def welch_t(
    x: Sequence[float], y: Sequence[float], alternative: str = "two-sided", names: tuple[str, str] = ("x", "y")
) -> dict:
    """Welch's independent-samples t test (unequal variances)."""
    return independent_t(x, y, alternative, equal_var=False, names=names)


def paired_t(
    x: Sequence[float], y: Sequence[float], alternative: str = "two-sided", names: tuple[str, str] = ("x", "y")
) -> dict:
    """Paired t test of x - y (pairs with a missing value are left out); effect size d_z."""
    _check_alternative(alternative)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError("paired_t needs two sequences of the same length")
    complete = np.isfinite(x) & np.isfinite(y)
    missing = int((~complete).sum())
    x, y = x[complete], y[complete]
    reason = _untestable_reason(x, y, names, paired=True)
    if reason:
        return _row("paired t", alternative, x, y, note=reason)
    result = stats.ttest_rel(x, y, alternative=alternative)
    differences = x - y
    n = len(differences)
    se = differences.std(ddof=1) / math.sqrt(n)
    low, high = _mean_difference_ci(float(differences.mean()), se, n - 1, alternative)
    d_z = float(differences.mean() / differences.std(ddof=1))
    half = float(stats.t.ppf(0.975, n - 1)) * math.sqrt(1 / n + d_z * d_z / (2 * n))
    nct_low, nct_high = noncentral_t_interval(d_z * math.sqrt(n), n - 1, 1 / math.sqrt(n))
    note = f"{missing} incomplete pair{'s' * (missing != 1)} left out" if missing else ""
    t = float(result.statistic)
    return _row(
        "paired t", alternative, x, y, T=t, dof=float(n - 1), p=float(result.pvalue),
        CI95_low=low, CI95_high=high, effect="cohen_dz", effect_size=d_z, effect_CI95_low=d_z - half,
        effect_CI95_high=d_z + half, effect_nct_CI95_low=nct_low, effect_nct_CI95_high=nct_high,
        BF10=bayes_factor_t(t, n, None, alternative), note=note,
    )


def mann_whitney(
    x: Sequence[float], y: Sequence[float], alternative: str = "two-sided", names: tuple[str, str] = ("x", "y")
) -> dict:
    """Mann-Whitney U test of x against y (ordinal values, independent trials): ``T`` is U of x,
    p by ``scipy.stats.mannwhitneyu`` (normal approximation with tie and continuity corrections,
    exact for small samples without ties, as R's ``wilcox.test``); effect: the rank-biserial
    correlation 2 U / (nx ny) - 1 (positive: x tends higher)."""
    _check_alternative(alternative)
    (x, missing_x), (y, missing_y) = _values(x), _values(y)
    for values, name in zip((x, y), names):
        if len(values) == 0:
            return _row("Mann-Whitney U", alternative, x, y, note=f"{NOT_TESTABLE}: no trials in {name}")
    if np.ptp(np.concatenate([x, y])) == 0:
        return _row("Mann-Whitney U", alternative, x, y,
                    note=f"{NOT_TESTABLE}: no variance (every value is {x[0]:g} in both conditions)")
    result = stats.mannwhitneyu(x, y, alternative=alternative, use_continuity=True, method="auto")
    u = float(result.statistic)
    return _row("Mann-Whitney U", alternative, x, y, T=u, p=float(result.pvalue), effect="rank_biserial",
                effect_size=2 * u / (len(x) * len(y)) - 1, note=_missing_note(missing_x, missing_y))


def wilcoxon_signed_rank(
    x: Sequence[float], y: Sequence[float], alternative: str = "two-sided", names: tuple[str, str] = ("x", "y")
) -> dict:
    """Wilcoxon signed-rank test of the pairs x - y (incomplete pairs left out; pairs that differ by
    0 dropped, as R's ``wilcox.test(paired = TRUE)``): ``T`` is the sum of the positive ranks, p by
    ``scipy.stats.wilcoxon`` (normal approximation with tie and continuity corrections where there
    are ties or zeros); effect: the matched-pairs rank-biserial correlation (positive: x higher)."""
    _check_alternative(alternative)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    complete = np.isfinite(x) & np.isfinite(y)
    missing = int((~complete).sum())
    x, y = x[complete], y[complete]
    differences = x - y
    nonzero = differences[differences != 0]
    note = f"{missing} incomplete pair{'s' * (missing != 1)} left out" if missing else ""
    if len(nonzero) == 0:
        reason = "no complete pairs" if len(x) == 0 else "every pair differs by 0, no variance"
        return _row("Wilcoxon signed-rank", alternative, x, y, note=f"{NOT_TESTABLE}: {reason}")
    zeros = len(differences) - len(nonzero)
    if zeros:
        note = "; ".join(n for n in (note, f"{zeros} pair{'s' * (zeros != 1)} with no difference dropped") if n)
    result = stats.wilcoxon(nonzero, zero_method="wilcox", correction=True, alternative=alternative, method="auto")
    ranks = stats.rankdata(np.abs(nonzero))
    positive = float(ranks[nonzero > 0].sum())
    return _row("Wilcoxon signed-rank", alternative, x, y, T=positive, p=float(result.pvalue),
                effect="matched_rank_biserial", effect_size=(2 * positive - ranks.sum()) / ranks.sum(), note=note)


def risk_difference(x: Sequence[bool], y: Sequence[bool], names: tuple[str, str] = ("x", "y")) -> dict:
    """Difference of the correct rates x - y with Newcombe's 95% interval (no test: T and p stay NaN)."""
    (x, _), (y, _) = _values(x), _values(y)
    if len(x) == 0 or len(y) == 0:
        return _row(
            "risk difference",
            "two-sided",
            x,
            y,
            note=f"{NOT_TESTABLE}: no trials in {names[0] if len(x) == 0 else names[1]}",
        )
    low, high = confint_proportions_2indep(x.sum(), len(x), y.sum(), len(y), compare="diff", method="newcomb")
    rd = float(x.mean() - y.mean())
    return _row("risk difference", "two-sided", x, y, effect="risk_difference", effect_size=rd,
                effect_CI95_low=float(low), effect_CI95_high=float(high))


def odds_ratio(x: Sequence[bool], y: Sequence[bool], names: tuple[str, str] = ("x", "y")) -> dict:
    """Odds ratio of a correct answer, x over y, with a 95% logit interval (0.5 added to every cell when one is 0)."""
    (x, _), (y, _) = _values(x), _values(y)
    if len(x) == 0 or len(y) == 0:
        return _row(
            "odds ratio",
            "two-sided",
            x,
            y,
            note=f"{NOT_TESTABLE}: no trials in {names[0] if len(x) == 0 else names[1]}",
        )
    a, b, c, d = x.sum(), len(x) - x.sum(), y.sum(), len(y) - y.sum()
    note = ""
    if min(a, b, c, d) == 0:
        a, b, c, d = a + 0.5, b + 0.5, c + 0.5, d + 0.5
        note = "a cell is empty: 0.5 added to each cell (Haldane-Anscombe)"
    ratio = float(a * d / (b * c))
    se = math.sqrt(1 / a + 1 / b + 1 / c + 1 / d)
    return _row("odds ratio", "two-sided", x, y, effect="odds_ratio", effect_size=ratio,
                effect_CI95_low=ratio * math.exp(-1.959964 * se), effect_CI95_high=ratio * math.exp(1.959964 * se),
                note=note)


def mean_interval(values: Sequence[float]) -> tuple[float, float]:
    """Student's t 95% interval of a mean (NaN below two values or without variance reported as a point)."""
    (values, _) = _values(values)
    if len(values) < 2:
        return math.nan, math.nan
    half = stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values))
    return float(values.mean() - half), float(values.mean() + half)


def rate_interval(successes: int, trials: int) -> tuple[float, float]:
    """Wilson's score 95% interval of a proportion (NaN without trials)."""
    if trials == 0:
        return math.nan, math.nan
    low, high = proportion_confint(successes, trials, alpha=0.05, method="wilson")
    return float(low), float(high)
