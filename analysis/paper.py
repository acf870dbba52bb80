"""The paper's printed Tables 2-5 and the check that each printed p follows from its printed t and df.

The rule: a printed p agrees when some t that rounds to the printed t (t +- 0.005) gives a p
that rounds to the printed p at its printed digits, with the paper's test: Table 2
two-tailed, Tables 3-5 one-tailed; df 64 in experiment 1 (33 x 2 - 2, printed as T(64) in
Tables 2 and 3) and 58 in experiment 2 (30 x 2 - 2, "about 58" in the notes; Tables 4 and 5
print no df). A p that does not agree is tested, where the paper prints no df, against the
df Welch's test can have for two groups of 30 (29 to 58: R's ``t.test`` default, a common
source of such tables); then for truncation instead of rounding; and otherwise the check
gives the range of df that would produce it. Each entry names its reason rather than hiding.
"""

from __future__ import annotations

from dataclasses import dataclass
from decimal import Decimal

from scipy import stats

DATASETS = ("Frog", "Engine", "Head", "Brain", "Bonsai", "Chest")
T_HALF_STEP = 0.005  # printed t values have two decimals


@dataclass(frozen=True)
class PrintedTable:
    """A paper table as printed: t and p per dataset, the df and the number of tails."""

    name: str
    t: tuple[float, ...]
    p: tuple[str, ...]  # as printed, so that its digits are known
    dof: int
    tails: int
    dof_printed: bool


PRINTED = (
    PrintedTable("table2", (-0.12, -0.35, 0.57, 0.48, -1.36, 0.15), ("0.90", "0.73", "0.57", "0.63", "0.18", "0.88"), 64, 2, True),
    PrintedTable("table3", (1.81, 1.71, 0.99, 1.83, 1.71, 2.21), ("0.04", "0.05", "0.16", "0.04", "0.05", "0.02"), 64, 1, True),
    PrintedTable("table4", (0.47, 1.09, 1.98, 1.39, 0.16, 0.99), ("0.32", "0.14", "0.03", "0.09", "0.44", "0.16"), 58, 1, False),
    PrintedTable("table5", (0.46, 0.17, 1.32, 3.47, 1.83, 1.87), ("0.32", "0.43", "0.09", "0.0006", "0.04", "0.03"), 58, 1, False),
)


@dataclass(frozen=True)
class PaperCheck:
    """One printed p value against the p its printed t and df give."""

    table: str
    dataset: str
    t: float
    dof: int
    tails: int
    printed_p: str
    computed_p: float
    p_low: float  # over t +- 0.005
    p_high: float
    verdict: str  # "agrees", "agrees with Welch's df", "agrees if truncated", "does not reproduce"
    reason: str


def p_value(t: float, dof: float, tails: int) -> float:
    """p of a t statistic: two-tailed, or one-tailed in the direction of the printed (positive) t."""
    return float(tails * stats.t.sf(abs(t), dof))


def _p_range(t: float, dof: float, tails: int) -> tuple[float, float]:
    """p over every t that prints as ``t`` (two decimals)."""
    ends = [p_value(abs(t) + T_HALF_STEP, dof, tails), p_value(max(abs(t) - T_HALF_STEP, 0.0), dof, tails)]
    return min(ends), max(ends)


def _rounding_interval(printed: str) -> tuple[float, float, float]:
    """The interval of values that round to ``printed``, and one unit of its last digit."""
    unit = float(Decimal(1).scaleb(Decimal(printed).as_tuple().exponent))
    value = float(printed)
    return value - unit / 2, value + unit / 2, unit


def _overlaps(low: float, high: float, lower: float, upper: float) -> bool:
    return low <= upper and high >= lower


def check_entry(table: PrintedTable, index: int) -> PaperCheck:
    """Check one printed p value."""
    t, printed = table.t[index], table.p[index]
    low, high = _p_range(t, table.dof, table.tails)
    lower, upper, unit = _rounding_interval(printed)
    computed = p_value(t, table.dof, table.tails)
    fitting = [d for d in range(2, 201) if _overlaps(*_p_range(t, d, table.tails), lower, upper)]
    group = table.dof // 2 + 1  # trials per condition and dataset
    welch = [d for d in fitting if group - 1 <= d <= 2 * group - 2]  # Welch's df for two groups of `group`
    if _overlaps(low, high, lower, upper):
        verdict, reason = "agrees", ""
    elif welch and not table.dof_printed:
        verdict = "agrees with Welch's df"
        reason = (f"Student's df {table.dof} gives p = {computed:.2g}; df {welch[0]} to {welch[-1]}, which Welch's "
                  f"test has for two groups of {group} with unequal variances, gives {printed}")
    elif _overlaps(low, high, float(printed), float(printed) + unit):
        verdict = "agrees if truncated"
        reason = f"p = {computed:.4g} rounds to {round(computed / unit) * unit:.{len(printed) - 2}f}; the paper printed it truncated"
    else:
        verdict = "does not reproduce"
        df_note = f"it would need df {fitting[0]} to {fitting[-1]}" if fitting else "no df from 2 to 200 gives it"
        reason = (f"t = {t} +- {T_HALF_STEP} with df {table.dof} gives p in [{low:.2g}, {high:.2g}], not {printed}; {df_note}"
                  f" (or a t of about {stats.t.isf(float(printed) / table.tails, table.dof):.2f})")
    return PaperCheck(table.name, DATASETS[index], t, table.dof, table.tails, printed, computed, low, high, verdict, reason)


def paper_check() -> list[PaperCheck]:
    """All 24 printed p values, checked."""
    return [check_entry(table, i) for table in PRINTED for i in range(len(DATASETS))]


def format_check(checks: list[PaperCheck]) -> list[str]:
    """The check as text lines, one per printed p, then a summary."""
    lines = ["table   dataset  t      df  tails  printed p  computed p  verdict"]
    for c in checks:
        line = (f"{c.table}  {c.dataset:<7}  {c.t:>5.2f}  {c.dof}  {c.tails}      {c.printed_p:<9}  "
                f"{c.computed_p:<10.4g}  {c.verdict}")
        lines.append(line + (f": {c.reason}" if c.reason else ""))
    agree, welch, truncated = (sum(c.verdict == verdict for c in checks) for verdict in
                               ("agrees", "agrees with Welch's df", "agrees if truncated"))
    failed = [c for c in checks if c.verdict == "does not reproduce"]
    lines.append(
        f"{agree} of {len(checks)} printed p values agree to the printed digits with Student's df; "
        f"{welch} with a df Welch's test can have (where the paper prints none); "
        f"{truncated} only if the paper truncated; {len(failed)} not"
        + (f" ({', '.join(f'{c.table} {c.dataset}' for c in failed)})" if failed else "")
    )
    return lines
