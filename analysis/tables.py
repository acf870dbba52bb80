"""The paper's Tables 2-5 from trial data, in its layout, and their CSV, Markdown and LaTeX files.

Each table compares two conditions per dataset (scenes A and B pooled) with a trial-level
independent-samples Student t test, as the paper's df show (66 - 2 = 64 for 33 participants):

- Table 2: ratings, thaumatrope - traditional, two-tailed.
- Table 3: correctness (0/1), thaumatrope - traditional, one-tailed, H1 thaumatrope > traditional.
- Table 4: ratings, static - thaumatrope, one-tailed, H1 thaumatrope < static (the paper
  reports this t positive: t = (mean_sta - mean_tha) / se).
- Table 5: correctness, thaumatrope - static, one-tailed, H1 thaumatrope > static.

Beside Student's test every row also carries its JZS Bayes factor, Welch's test, Holm's
correction over the testable datasets of the table, and effect sizes with 95% intervals (Cohen's
d and Hedges' g, and the Mann-Whitney and Wilcoxon signed-rank tests, for ratings; risk
difference and odds ratio for correctness): see :func:`comparison_frame`. A dataset of the
study without trials keeps its column ("no trials"). p prints in APA style (:func:`format_p`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from statsmodels.stats.multitest import multipletests

from analysis.data import TrialData
from analysis.presentation import presentation_line
from analysis.stats import (
    NOT_TESTABLE,
    mann_whitney,
    odds_ratio,
    risk_difference,
    student_t,
    welch_t,
    wilcoxon_signed_rank,
)
from thaumatrope.output import write_atomically

PAPER_DATASETS = ("Frog", "Engine", "Head", "Brain", "Bonsai", "Chest")
SHORT_NAMES = {"traditional": "trad", "static": "static", "thaumatrope": "ours"}


@dataclass(frozen=True)
class TableSpec:
    """One of the paper's comparison tables: what is measured, which difference, which alternative."""

    name: str
    figure: str
    measure: str  # trial column: "rating" or "correct"
    x: str  # the difference is mean x - mean y
    y: str
    alternative: str
    caption: str

    @property
    def conditions(self) -> frozenset[str]:
        """The two conditions the table compares."""
        return frozenset((self.x, self.y))


TABLES = (
    TableSpec(
        "table2",
        "fig8",
        "rating",
        "thaumatrope",
        "traditional",
        "two-sided",
        "Two-tailed t test on the stereoscopic quality scores, traditional method vs thaumatrope (paper Table 2).",
    ),
    TableSpec(
        "table3",
        "fig9",
        "correct",
        "thaumatrope",
        "traditional",
        "greater",
        "One-tailed t test on the depth judgment, H1: thaumatrope > traditional (paper Table 3).",
    ),
    TableSpec(
        "table4",
        "fig10",
        "rating",
        "static",
        "thaumatrope",
        "greater",
        "One-tailed t test on the stereoscopic quality, H1: "
        "thaumatrope < static, t = (static - thaumatrope) / se (paper Table 4).",
    ),
    TableSpec(
        "table5",
        "fig11",
        "correct",
        "thaumatrope",
        "static",
        "greater",
        "One-tailed t test on the depth judgment, H1: thaumatrope > static (paper Table 5).",
    ),
)


def specs_for(data: TrialData) -> list[TableSpec]:
    """The tables a study's two conditions answer."""
    return [spec for spec in TABLES if spec.conditions == frozenset(data.conditions)]


def dataset_order(frame: pd.DataFrame, expected: Sequence[str] = ()) -> list[str]:
    """Datasets in the paper's order, any others after them alphabetically: those of ``frame`` and
    the ``expected`` ones (of the protocol, or of rows left out), which may have no trials."""
    present = set(frame["dataset"]) | set(expected)
    return [d for d in PAPER_DATASETS if d in present] + sorted(present - set(PAPER_DATASETS))


def _measure(rows: pd.DataFrame, spec: TableSpec, condition: str) -> np.ndarray:
    """The measure's values in one condition, blanks (NaN) left out."""
    values = rows.loc[rows["condition"] == condition, spec.measure].astype(float).to_numpy()
    return values[np.isfinite(values)]


def participant_means(rows: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """Per participant (rows), the mean measure in condition x and in y (columns; NaN where none)."""
    if rows.empty:
        return pd.DataFrame(columns=[spec.x, spec.y], dtype=float)
    values = rows.assign(value=rows[spec.measure].astype(float)).pivot_table(
        index="participant_id", columns="condition", values="value", aggfunc="mean")
    return values.reindex(columns=[spec.x, spec.y])


def _sd(values: np.ndarray) -> float:
    """Sample SD (n - 1), NaN below two values."""
    return float(values.std(ddof=1)) if len(values) > 1 else math.nan


def fixed(value: float, digits: int = 2) -> str:
    """``value`` to ``digits`` decimals, never "-0.00" (a negative that rounds to zero prints as 0)."""
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def mean_sd(mean: float, sd: float, digits: int = 2) -> str:
    """``M (SD)`` as papers print it; an SD that does not exist (one value) says so."""
    return f"{fixed(mean, digits)} ({'no SD: n = 1' if math.isnan(sd) else fixed(sd, digits)})"


MEASURE_NAMES = {"rating": "rating", "correct": "depth judgment"}


def left_out_note(data: TrialData, spec: TableSpec) -> str:
    """What the table left out, counted: trials with this measure blank, rows that failed the
    trial schema, rows of withdrawn participants, trials the protocol's rules excluded."""
    parts = []
    blank = data.blank_measures.get(spec.measure, 0)
    if blank:
        parts.append(f"{blank} trial{'s' * (blank != 1)} without a {MEASURE_NAMES[spec.measure]} (blank)")
    if data.bad_rows:
        parts.append(f"{len(data.bad_rows)} row{'s' * (len(data.bad_rows) != 1)} that failed the trial schema")
    if data.withdrawn:
        rows = sum(data.withdrawn.values())
        parts.append(f"{rows} row{'s' * (rows != 1)} of {len(data.withdrawn)} withdrawn participant"
                     f"{'s' * (len(data.withdrawn) != 1)}")
    for reason, count in sorted(data.excluded.items()):
        if reason == "practice trial":  # never analysed, whatever the protocol says
            parts.append(f"{count} practice trial{'s' * (count != 1)}")
        else:
            parts.append(f"{count} trial{'s' * (count != 1)} excluded by the protocol ({reason})")
    return "Left out: " + ("; ".join(parts) if parts else "nothing") + "."


def comparison_frame(data: TrialData, spec: TableSpec) -> pd.DataFrame:
    """One row per dataset: Student's and Welch's tests, Holm-adjusted p, effect sizes, notes."""
    records = []
    names = (spec.x, spec.y)
    for dataset in dataset_order(data.frame, data.datasets):
        rows = data.frame[data.frame["dataset"] == dataset]
        x, y = _measure(rows, spec, spec.x), _measure(rows, spec, spec.y)
        student = student_t(x, y, spec.alternative, names)
        welch = welch_t(x, y, spec.alternative, names)
        if rows.empty:
            no_trials = f"{NOT_TESTABLE}: no trials (every trial of {dataset} left out, or none run)"
            student["note"] = welch["note"] = no_trials
        record = {
            "dataset": dataset,
            "measure": spec.measure,
            "x": spec.x,
            "y": spec.y,
            **{k: student[k] for k in ("mean_x", "mean_y")},
            "sd_x": _sd(x),
            "sd_y": _sd(y),
            **{k: student[k] for k in ("n_x", "n_y", "T", "dof", "alternative", "p", "CI95_low", "CI95_high")},
            "CI95_sides": interval_sides(spec.alternative),
            "BF10": student["BF10"],
            "welch_T": welch["T"],
            "welch_dof": welch["dof"],
            "welch_p": welch["p"],
            "welch_note": welch["note"],
            "note": student["note"],
        }
        if spec.measure == "rating":
            pairs = participant_means(rows, spec)
            ranks = mann_whitney(x, y, spec.alternative, names)
            signed = wilcoxon_signed_rank(pairs[spec.x].to_numpy(), pairs[spec.y].to_numpy(), spec.alternative, names)
            record.update(
                cohen_d=student["effect_size"], cohen_d_CI95_low=student["effect_CI95_low"],
                cohen_d_CI95_high=student["effect_CI95_high"], cohen_d_nct_CI95_low=student["effect_nct_CI95_low"],
                cohen_d_nct_CI95_high=student["effect_nct_CI95_high"], hedges_g=student["hedges_g"],
                hedges_g_CI95_low=student["hedges_g_CI95_low"], hedges_g_CI95_high=student["hedges_g_CI95_high"],
                mann_whitney_U=ranks["T"], mann_whitney_p=ranks["p"], rank_biserial=ranks["effect_size"],
                mann_whitney_note=ranks["note"], wilcoxon_pairs=len(pairs.dropna()), wilcoxon_W=signed["T"],
                wilcoxon_p=signed["p"], wilcoxon_rank_biserial=signed["effect_size"], wilcoxon_note=signed["note"],
            )
        else:
            thaumatrope, other = (x, y) if spec.x == "thaumatrope" else (y, x)
            rd = risk_difference(thaumatrope, other, ("thaumatrope", spec.y))
            ratio = odds_ratio(thaumatrope, other, ("thaumatrope", spec.y))
            record.update(
                risk_difference=rd["effect_size"], risk_difference_CI95_low=rd["effect_CI95_low"],
                risk_difference_CI95_high=rd["effect_CI95_high"], odds_ratio=ratio["effect_size"],
                odds_ratio_CI95_low=ratio["effect_CI95_low"], odds_ratio_CI95_high=ratio["effect_CI95_high"],
            )
            record["note"] = "; ".join(n for n in (student["note"], ratio["note"]) if n)
        records.append(record)
    frame = pd.DataFrame(records)
    frame.insert(frame.columns.get_loc("p") + 1, "p_holm", holm(frame["p"]) if len(frame) else [])
    frame.insert(frame.columns.get_loc("p_holm") + 1, "holm_family", int(frame["p"].notna().sum()))
    frame["left_out"] = f"{left_out_note(data, spec)} {presentation_line(data.presentation)}"
    frame["data_origin"] = data.origin
    return frame


def interval_sides(alternative: str) -> str:
    """How the mean difference's 95% interval is bounded: two-sided, or one-sided as its test."""
    return {"two-sided": "two-sided", "greater": "one-sided [low, inf)", "less": "one-sided (-inf, high]"}[alternative]


def holm(p_values: pd.Series) -> np.ndarray:
    """Holm-adjusted p values over the testable entries (NaN stays NaN)."""
    adjusted = np.full(len(p_values), np.nan)
    testable = p_values.notna().to_numpy()
    if testable.any():
        adjusted[testable] = multipletests(p_values[testable], method="holm")[1]
    return adjusted


def format_p(p: float) -> str:
    """A p value in APA style: three decimals without the leading zero (a p cannot exceed 1),
    "< .001" below 0.001 and "> .999" where three decimals would print 1.000."""
    if p < 0.001:
        return "< .001"
    text = f"{p:.3f}"
    return "> .999" if text == "1.000" else text.removeprefix("0")


def _untestable_cell(note: str) -> str:
    return note.split(";")[0] if note.startswith(NOT_TESTABLE) else f"{NOT_TESTABLE}: no result"


def paper_layout(comparison: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """The table as the paper prints it (rows: the two means, t, df, p; a column per dataset)."""
    mean_label = "M (SD) score" if spec.measure == "rating" else "M (SD) correct rate"
    first, second = (spec.y, spec.x) if spec.x == "thaumatrope" else (spec.x, spec.y)
    columns = {}
    for record in comparison.to_dict(orient="records"):
        means = {spec.x: (record["mean_x"], record["sd_x"], record["n_x"]),
                 spec.y: (record["mean_y"], record["sd_y"], record["n_y"])}
        cells = {}
        for condition in (first, second):
            mean, sd, n = means[condition]
            cells[f"{SHORT_NAMES[condition]}, {mean_label}"] = "no trials" if n == 0 else mean_sd(mean, sd)
        for condition in (first, second):
            cells[f"{SHORT_NAMES[condition]}, n"] = f"{means[condition][2]:.0f}"
        if math.isnan(record["T"]):
            reason = _untestable_cell(record["note"])
            cells.update({"t-value": reason, "df": "", "p-value": reason})  # no test, so no df
        else:
            cells.update(
                {"t-value": fixed(record["T"]), "df": f"{record['dof']:.0f}", "p-value": format_p(record["p"])}
            )
        columns[record["dataset"]] = cells
    return pd.DataFrame(columns)


def beyond_layout(comparison: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """Welch's test, Holm-adjusted p and effect sizes with 95% intervals, a column per dataset."""

    def interval(value: float, low: float, high: float, why: str = "") -> str:
        if math.isnan(value):
            return _untestable_cell(why) if why else "-"
        return f"{fixed(value)} [{fixed(low)}, {fixed(high)}]"

    def p_cell(p: float, why: str) -> str:
        return _untestable_cell(why) if math.isnan(p) else format_p(p)

    difference = f"{SHORT_NAMES[spec.x]} - {SHORT_NAMES[spec.y]}"
    sides = interval_sides(spec.alternative)
    bf_label = {"two-sided": "BF10 (JZS, r = 0.707)", "greater": f"BF+0 (JZS, r = 0.707; H1: {difference} > 0)",
                "less": f"BF-0 (JZS, r = 0.707; H1: {difference} < 0)"}[spec.alternative]
    columns = {}
    family = int(comparison["holm_family"].iloc[0]) if len(comparison) else 0
    for r in comparison.to_dict(orient="records"):
        cells = {
            f"mean difference ({difference}) [95% CI, {sides}]": interval(
                r["mean_x"] - r["mean_y"], r["CI95_low"], r["CI95_high"], r["note"]),
            f"p (Holm over the {family} testable datasets)": p_cell(r["p_holm"], r["note"]),
            bf_label: p_cell(r["BF10"], r["note"]) if math.isnan(r["BF10"]) else format_bayes_factor(r["BF10"]),
            "Welch t (df)": _untestable_cell(r["welch_note"]) if math.isnan(r["welch_T"])
            else f"{fixed(r['welch_T'])} ({r['welch_dof']:.1f})",
            "Welch p": p_cell(r["welch_p"], r["welch_note"]),
        }
        if spec.measure == "rating":
            cells[f"Cohen's d ({difference}) [95% CI, two-sided: t-based (pingouin); noncentral t]"] = (
                interval(r["cohen_d"], r["cohen_d_CI95_low"], r["cohen_d_CI95_high"], r["note"])
                + ("" if math.isnan(r["cohen_d"]) else f"; [{fixed(r['cohen_d_nct_CI95_low'])}, "
                   f"{fixed(r['cohen_d_nct_CI95_high'])}]"))
            cells["Hedges' g [95% CI, two-sided, t-based]"] = interval(
                r["hedges_g"], r["hedges_g_CI95_low"], r["hedges_g_CI95_high"], r["note"])
            cells["Mann-Whitney U, p (rank-biserial r)"] = (
                _untestable_cell(r["mann_whitney_note"]) if math.isnan(r["mann_whitney_p"])
                else f"{r['mann_whitney_U']:.1f}, {format_p(r['mann_whitney_p'])} ({fixed(r['rank_biserial'])})")
            cells["Wilcoxon signed-rank V, p (pairs; matched rank-biserial r)"] = (
                _untestable_cell(r["wilcoxon_note"]) if math.isnan(r["wilcoxon_p"])
                else f"{r['wilcoxon_W']:.1f}, {format_p(r['wilcoxon_p'])} ({r['wilcoxon_pairs']}; "
                     f"{fixed(r['wilcoxon_rank_biserial'])})")
        else:
            cells["risk difference (ours - other) [95% CI, two-sided]"] = interval(
                r["risk_difference"], r["risk_difference_CI95_low"], r["risk_difference_CI95_high"])
            cells["odds ratio (ours / other) [95% CI, two-sided]"] = interval(
                r["odds_ratio"], r["odds_ratio_CI95_low"], r["odds_ratio_CI95_high"])
        cells["note"] = r["note"] or "-"
        columns[r["dataset"]] = cells
    return pd.DataFrame(columns)


def format_bayes_factor(bf: float) -> str:
    """A Bayes factor to two decimals, three significant digits below 0.1, "> 1000" above a thousand."""
    if bf > 1000:
        return "> 1000"
    return f"{bf:.2f}" if bf >= 0.1 else f"{bf:.3g}"


BEYOND_CAPTION = (
    "Beyond the paper: the mean difference with its 95% interval (one-sided where the test is), Holm over the "
    "testable datasets, the JZS Bayes factor, Welch's test, effect sizes with 95% intervals (two-sided) and, for "
    "the ordinal ratings, the Mann-Whitney and Wilcoxon signed-rank tests. p in APA style."
)


def to_markdown(table: pd.DataFrame) -> str:
    """A pipe table with the row labels in the first column."""
    header = "| | " + " | ".join(map(str, table.columns)) + " |"
    rule = "|---|" + "---|" * len(table.columns)
    lines = [header, rule]
    for label, row in table.iterrows():
        lines.append(f"| {label} | " + " | ".join(str(v).replace("|", "\\|") for v in row) + " |")
    return "\n".join(lines) + "\n"


def _latex_escape(text: str) -> str:
    for char, escaped in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
                          ("<", r"$<$"), (">", r"$>$")):
        text = text.replace(char, escaped)
    return text


def to_latex(table: pd.DataFrame, caption: str, label: str) -> str:
    """A booktabs ``table`` environment."""
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        rf"\caption{{{_latex_escape(caption)}}}",
        rf"\label{{tab:{label}}}",
        r"\begin{tabular}{l" + "c" * len(table.columns) + "}",
        r"\toprule",
        " & " + " & ".join(_latex_escape(str(c)) for c in table.columns) + r" \\",
        r"\midrule",
    ]
    for row_label, row in table.iterrows():
        lines.append(_latex_escape(str(row_label)) + " & " + " & ".join(_latex_escape(str(v)) for v in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def mark_stand_ins(table: pd.DataFrame, stand_in: Sequence[str]) -> pd.DataFrame:
    """The layout with each stand-in dataset's column headed "<dataset> (stand-in)"."""
    return table.rename(columns={d: f"{d} (stand-in)" for d in stand_in})


def table_notes(comparison: pd.DataFrame) -> str:
    """The data's origin and what the table left out, one sentence each (from the comparison's columns)."""
    if not len(comparison):
        return ""
    return f"{comparison['data_origin'].iloc[0]} {comparison['left_out'].iloc[0]}"


def write_table(comparison: pd.DataFrame, spec: TableSpec, folder: Path, stand_in: Sequence[str] = ()) -> list[Path]:
    """``<name>.csv/.md/.tex`` (paper layout), ``<name>_beyond.md`` and ``<name>_full.csv`` (every number), each
    atomically. Every file states the data's origin: the CSVs in a ``data_origin`` column, the Markdown in a
    line under the caption, the LaTeX in its caption (with what the table left out); the Markdown and LaTeX
    head a stand-in dataset's column "<dataset> (stand-in)"."""
    paper = paper_layout(comparison, spec)
    notes = table_notes(comparison)
    paths = {
        "csv": folder / f"{spec.name}.csv",
        "md": folder / f"{spec.name}.md",
        "tex": folder / f"{spec.name}.tex",
        "beyond": folder / f"{spec.name}_beyond.md",
        "full": folder / f"{spec.name}_full.csv",
    }
    origin = comparison["data_origin"].iloc[0] if len(comparison) else ""
    write_atomically(paths["csv"], paper.assign(data_origin=origin).to_csv(index_label="row"))
    write_atomically(paths["md"], f"{spec.caption}\n\n{notes}\n\n" + to_markdown(mark_stand_ins(paper, stand_in)))
    write_atomically(paths["tex"], to_latex(mark_stand_ins(paper, stand_in), f"{spec.caption} {notes}", spec.name))
    write_atomically(paths["beyond"], f"{spec.caption} {BEYOND_CAPTION}\n\n{notes}\n\n"
                     + to_markdown(mark_stand_ins(beyond_layout(comparison, spec), stand_in)))
    write_atomically(paths["full"], comparison.to_csv(index=False))
    return list(paths.values())
