"""Analyses the design allows beyond the paper's trial-level t tests.

Each participant sees, within a dataset, one scene in each condition, so:

- **Paired t test** per dataset: per participant, the value in one condition minus the value
  in the other (participants missing either are left out).
- **Models with participant and scene effects** per dataset: correctness by a logistic GEE
  (exchangeable working correlation, clustered by participant; condition and setting A/B as
  fixed effects), ratings by a linear mixed model (random participant intercept; condition and
  setting fixed). The p value of the condition coefficient is one-sided where the table's test is.

:func:`model_frame` puts them beside Student's test and says, per dataset, whether the
conclusion at alpha = 0.05 changes.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import statsmodels.api as sm
import statsmodels.formula.api as smf
from scipy import stats

from analysis.data import TrialData
from analysis.tables import TableSpec, comparison_frame, dataset_order, format_p
from analysis.stats import NOT_TESTABLE, paired_t

ALPHA = 0.05


def paired_values(rows: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """Per participant, the mean measure in condition x and in condition y (NaN where none)."""
    values = rows.assign(value=rows[spec.measure].astype(float)).pivot_table(
        index="participant_id", columns="condition", values="value", aggfunc="mean"
    )
    return values.reindex(columns=[spec.x, spec.y])


def _one_sided(z: float, p_two_sided: float, alternative: str) -> float:
    if alternative == "two-sided":
        return p_two_sided
    return float(stats.norm.sf(z) if alternative == "greater" else stats.norm.cdf(z))


def condition_model(rows: pd.DataFrame, spec: TableSpec) -> dict:
    """The condition effect (x vs y) in a GEE logistic (correctness) or linear mixed model (ratings)."""
    frame = rows.assign(
        value=rows[spec.measure].astype(float),
        treated=(rows["condition"] == spec.x).astype(float),
        setting_code=rows["setting"].astype(str),
    )
    result = {"model": "GEE logistic" if spec.measure == "correct" else "linear mixed model", "estimate": math.nan,
              "z": math.nan, "p": math.nan, "note": ""}
    if frame["treated"].nunique() < 2 or frame["value"].nunique() < 2 or frame["participant_id"].nunique() < 2:
        result["note"] = f"{NOT_TESTABLE}: needs both conditions, some variance and two participants"
        return result
    if spec.measure == "correct":
        cell_rates = frame.groupby(["treated", "setting_code"])["value"].mean()
        if ((cell_rates == 0) | (cell_rates == 1)).any():
            result["note"] = f"{NOT_TESTABLE}: separation (a condition is all correct or all wrong in a setting)"
            return result
    formula = "value ~ treated" + (" + C(setting_code)" if frame["setting_code"].nunique() > 1 else "")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if spec.measure == "correct":
                fitted = smf.gee(formula, groups="participant_id", data=frame, family=sm.families.Binomial(),
                                 cov_struct=sm.cov_struct.Exchangeable()).fit()
            else:
                fitted = smf.mixedlm(formula, data=frame, groups="participant_id").fit(reml=True)
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError) as error:
            result["note"] = f"{NOT_TESTABLE}: the model could not be fitted ({type(error).__name__})"
            return result
    estimate, z, p = float(fitted.params["treated"]), float(fitted.tvalues["treated"]), float(fitted.pvalues["treated"])
    if not all(map(math.isfinite, (estimate, z, p))):
        result["note"] = f"{NOT_TESTABLE}: the model gives no finite estimate (separation or no variance)"
        return result
    result.update(estimate=estimate, z=z, p=_one_sided(z, p, spec.alternative))
    if spec.measure == "correct":
        result["odds_ratio"] = math.exp(estimate)
    warned = sorted({str(w.message).split(".")[0] for w in caught if "Convergence" in type(w.message).__name__})
    if warned:
        result["note"] = f"fit warning: {'; '.join(warned)}"
    return result


def _significant(p: float) -> bool | None:
    return None if math.isnan(p) else p < ALPHA


def model_frame(data: TrialData, spec: TableSpec) -> pd.DataFrame:
    """Per dataset: Student's p, the paired test, the model, and whether either changes the conclusion."""
    student = comparison_frame(data, spec).set_index("dataset")
    records = []
    for dataset in dataset_order(data.frame):
        rows = data.frame[data.frame["dataset"] == dataset]
        pairs = paired_values(rows, spec)
        paired = paired_t(pairs[spec.x].to_numpy(), pairs[spec.y].to_numpy(), spec.alternative, (spec.x, spec.y))
        model = condition_model(rows, spec)
        t_significant = _significant(student.loc[dataset, "p"])
        changes = []
        for name, p in (("paired t", paired["p"]), (model["model"], model["p"])):
            verdict = _significant(p)
            if verdict is not None and t_significant is not None and verdict != t_significant:
                changes.append(f"{name} {'significant' if verdict else 'not significant'} where Student's t is "
                               f"{'significant' if t_significant else 'not'}")
        records.append({
            "dataset": dataset,
            "student_p": student.loc[dataset, "p"],
            "paired_T": paired["T"], "paired_dof": paired["dof"], "paired_p": paired["p"],
            "paired_dz": paired["effect_size"], "paired_note": paired["note"],
            "model": model["model"], "model_estimate": model["estimate"], "model_z": model["z"],
            "model_p": model["p"], "model_note": model["note"],
            "conclusion_changes": "; ".join(changes) or "no",
        })
    return pd.DataFrame(records)


def format_models(models: pd.DataFrame) -> pd.DataFrame:
    """The model comparison as text cells, a column per dataset."""
    def p_cell(p: float, note: str) -> str:
        return note.split(";")[0] if math.isnan(p) else format_p(p) + (f" ({note})" if note else "")

    columns = {}
    for r in models.to_dict(orient="records"):
        columns[r["dataset"]] = {
            "Student t p": "-" if math.isnan(r["student_p"]) else format_p(r["student_p"]),
            "paired t (df)": "-" if math.isnan(r["paired_T"]) else f"{r['paired_T']:.2f} ({r['paired_dof']:.0f})",
            "paired p": p_cell(r["paired_p"], r["paired_note"]),
            f"{r['model']} estimate": "-" if math.isnan(r["model_estimate"]) else f"{r['model_estimate']:.2f}",
            f"{r['model']} p": p_cell(r["model_p"], r["model_note"]),
            "changes the conclusion?": r["conclusion_changes"],
        }
    return pd.DataFrame(columns)
