"""The paper's printed Tables 2-5 and the check that each printed p follows from its printed t and df.

The test is the paper's: Table 2 two-tailed, Tables 3-5 one-tailed; df 64 in experiment 1
(33 x 2 - 2; only Table 2 prints it, as T(64)) and 58 in experiment 2 (30 x 2 - 2, "about 58"
in the notes; Tables 3, 4 and 5 print no df). Verdicts:

- **agrees**: the printed t gives a p that rounds to the printed p at its printed digits.
- **agrees at the edge of t's rounding**: only a t near the end of those that round to the
  printed t (t +- 0.005) gives it; the entry names that range of t.
- **agrees if truncated**: only truncating the p (not rounding it) gives the printed digits, and
  no other cell shows how the paper shortens its p values.
- **not explained**: none of the above. Where truncation would explain the cell but other cells
  prove the paper rounds (truncated, they would print other digits), the entry says so. Where
  the paper prints no df, the df Welch's test can have for two groups of that size (R's
  ``t.test`` default, a common source of such tables) that would give the printed p are shown
  as a hypothesis the printed table cannot confirm; otherwise the range of df that would.
"""

from __future__ import annotations

import math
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
    PrintedTable(
        "table2", (-0.12, -0.35, 0.57, 0.48, -1.36, 0.15), ("0.90", "0.73", "0.57", "0.63", "0.18", "0.88"), 64, 2, True
    ),
    PrintedTable(
        "table3", (1.81, 1.71, 0.99, 1.83, 1.71, 2.21), ("0.04", "0.05", "0.16", "0.04", "0.05", "0.02"), 64, 1, False
    ),
    PrintedTable(
        "table4", (0.47, 1.09, 1.98, 1.39, 0.16, 0.99), ("0.32", "0.14", "0.03", "0.09", "0.44", "0.16"), 58, 1, False
    ),
    PrintedTable(
        "table5", (0.46, 0.17, 1.32, 3.47, 1.83, 1.87), ("0.32", "0.43", "0.09", "0.0006", "0.04", "0.03"), 58, 1, False
    ),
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
    verdict: str  # one of VERDICTS
    reason: str


VERDICTS = ("agrees", "agrees at the edge of t's rounding", "agrees if truncated", "not explained")
PLURAL = {"agrees": "agree", "agrees at the edge of t's rounding": "agree only at the edge of t's rounding",
          "agrees if truncated": "agree only if truncated", "not explained": "not explained"}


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


def _truncated(p: float, unit: float) -> float:
    return math.floor(p / unit + 1e-9) * unit


def proves_rounding(table: PrintedTable, index: int) -> bool:
    """Whether this cell shows the paper rounds: every t that prints as its t gives a p that rounds
    to the printed p, and none whose truncation does."""
    low, high = _p_range(table.t[index], table.dof, table.tails)
    lower, upper, unit = _rounding_interval(table.p[index])
    printed = float(table.p[index])
    return lower <= low and high <= upper and not _overlaps(low, high, printed, printed + unit)


def check_entry(table: PrintedTable, index: int, rounding_proofs: list[str] | None = None) -> PaperCheck:
    """Check one printed p value; ``rounding_proofs`` names the cells that show the paper rounds."""
    t, printed = table.t[index], table.p[index]
    low, high = _p_range(t, table.dof, table.tails)
    lower, upper, unit = _rounding_interval(printed)
    computed = p_value(t, table.dof, table.tails)
    digits = max(len(printed) - 2, 0)
    fitting = [d for d in range(2, 201) if _overlaps(*_p_range(t, d, table.tails), lower, upper)]
    group = table.dof // 2 + 1  # trials per condition and dataset
    welch = [d for d in fitting if group - 1 <= d <= 2 * group - 2]  # Welch's df for two groups of `group`
    if lower <= computed <= upper:
        verdict, reason = "agrees", ""
    elif _overlaps(low, high, lower, upper):
        edge = [round(t + step / 1000, 3) for step in range(-5, 6)
                if lower <= p_value(abs(t) + step / 1000 * (1 if t >= 0 else -1), table.dof, table.tails) <= upper]
        verdict = "agrees at the edge of t's rounding"
        reason = (f"t = {t:.2f} gives p = {computed:.4g}, which rounds to {round(computed, digits):.{digits}f}; "
                  f"only t from about {min(edge):.3f} to {max(edge):.3f} (which print as {t:.2f}) gives {printed}")
    elif _overlaps(low, high, float(printed), float(printed) + unit) and not rounding_proofs:
        verdict = "agrees if truncated"
        reason = f"p = {computed:.4g} rounds to {round(computed, digits):.{digits}f}; truncated it prints {printed}"
    else:
        verdict = "not explained"
        notes = [(f"t = {t:.2f} +- {T_HALF_STEP} with df {table.dof} gives p in [{low:.2g}, {high:.2g}], "
                 f"which rounds to {round(computed, digits):.{digits}f}, not {printed}")]
        if _overlaps(low, high, float(printed), float(printed) + unit):
            notes.append(f"truncated it would print {printed}, but {len(rounding_proofs or [])} other cells prove the "
                         f"paper rounds ({', '.join((rounding_proofs or [])[:3])}, ...)")
        if welch and not table.dof_printed:
            notes.append(f"hypothesis, not checkable from the table: Welch's df {welch[0]} to {welch[-1]} (two groups "
                         f"of {group} with unequal variances) would give {printed}")
        elif fitting:
            notes.append(f"it would need df {fitting[0]} to {fitting[-1]}")
        else:
            notes.append(f"no df from 2 to 200 gives it (a t of about "
                         f"{stats.t.isf(float(printed) / table.tails, table.dof):.2f} would)")
        reason = "; ".join(notes)
    return PaperCheck(
        table.name, DATASETS[index], t, table.dof, table.tails, printed, computed, low, high, verdict, reason
    )


def paper_check() -> list[PaperCheck]:
    """All 24 printed p values, checked (truncation weighed against the cells that prove rounding)."""
    proofs = [
        f"{table.name} {DATASETS[i]}" for table in PRINTED for i in range(len(DATASETS)) if proves_rounding(table, i)
    ]
    return [check_entry(table, i, [c for c in proofs if c != f"{table.name} {DATASETS[i]}"])
            for table in PRINTED for i in range(len(DATASETS))]


def format_check(checks: list[PaperCheck]) -> list[str]:
    """The check as text lines, one per printed p, then a summary that counts each verdict."""
    lines = ["table   dataset  t      df  tails  printed p  computed p  verdict"]
    for c in checks:
        line = (f"{c.table}  {c.dataset:<7}  {c.t:>5.2f}  {c.dof}  {c.tails}      {c.printed_p:<9}  "
                f"{c.computed_p:<10.4g}  {c.verdict}")
        lines.append(line + (f": {c.reason}" if c.reason else ""))
    counts = []
    for verdict in VERDICTS:
        cells = [f"{c.table} {c.dataset}" for c in checks if c.verdict == verdict]
        if verdict == "agrees" or cells:
            counts.append(
                f"{len(cells)} {PLURAL[verdict]}" + (f" ({', '.join(cells)})" if cells and verdict != "agrees" else "")
            )
    lines.append(f"{len(checks)} printed p values, with Student's df (64, 58): " + "; ".join(counts))
    return lines
