"""Analyses the design allows beyond the paper's trial-level t tests.

Each participant sees, within a dataset, one scene in each condition, so:

- **Paired t test** per dataset: per participant, the value in one condition minus the value
  in the other (participants missing either are left out).
- **Models with participant and scene effects** per dataset, condition and setting A/B as fixed
  effects: correctness by a logistic GEE (exchangeable working correlation, clustered by
  participant); ratings by a linear mixed model (random participant intercept, REML) and by a
  cumulative-logit (proportional odds) model, its standard errors cluster-robust by
  participant (CRV1 sandwich). The p value of the condition coefficient is one-sided where the
  table's test is.

:func:`model_frame` puts them beside Student's test and says, per dataset, whether the
conclusion at alpha = 0.05 changes.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable

import numpy as np
import pandas as pd
import statsmodels.api as sm
import statsmodels.formula.api as smf
from scipy import optimize, stats
from statsmodels.miscmodels.ordinal_model import OrderedModel

from analysis.data import TRIAL_SCHEMA, TrialData
from analysis.stats import NOT_TESTABLE, paired_t
from analysis.tables import TableSpec, comparison_frame, dataset_order, format_bayes_factor, format_p

ALPHA = 0.05
RATING_LEVELS = tuple(range(TRIAL_SCHEMA["properties"]["rating"]["minimum"],
                            TRIAL_SCHEMA["properties"]["rating"]["maximum"] + 1))
#: model key: (name, what its condition estimate measures)
MODELS = {
    "gee": ("GEE logistic", "log odds ratio"),
    "lmm": ("linear mixed model", "rating points"),
    "ordinal": ("ordinal logit", "log cumulative odds ratio"),
}
ORDINAL_MAX_ITERATIONS = 1000


def model_keys(spec: TableSpec) -> tuple[str, ...]:
    """The models fitted for a table's measure."""
    return ("gee",) if spec.measure == "correct" else ("lmm", "ordinal")


def paired_values(rows: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """Per participant, the mean measure in condition x and in condition y (NaN where none)."""
    values = rows.assign(value=rows[spec.measure].astype(float)).pivot_table(
        index="participant_id", columns="condition", values="value", aggfunc="mean"
    )
    return values.reindex(columns=[spec.x, spec.y])


def model_inputs(rows: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """A dataset's trials with ``value`` (the measure), ``treated`` (1 in condition x) and ``setting_code``;
    trials whose measure is blank left out."""
    return rows.assign(
        value=rows[spec.measure].astype(float),
        treated=(rows["condition"] == spec.x).astype(float),
        setting_code=rows["setting"].astype(str),
    ).dropna(subset=["value"])


def fixed_effects_formula(frame: pd.DataFrame) -> str:
    """``value ~ treated`` plus the setting where the dataset has more than one."""
    return "value ~ treated" + (" + C(setting_code)" if frame["setting_code"].nunique() > 1 else "")


def fit_gee_logistic(frame: pd.DataFrame, working_correlation: sm.cov_struct.CovStruct | None = None):
    """Logistic GEE clustered by participant (exchangeable working correlation unless given); robust SEs."""
    return smf.gee(fixed_effects_formula(frame), groups="participant_id", data=frame, family=sm.families.Binomial(),
                   cov_struct=working_correlation or sm.cov_struct.Exchangeable()).fit()


def fit_linear_mixed(frame: pd.DataFrame):
    """Linear mixed model with a random participant intercept, by REML.

    Powell first: the gradient optimisers statsmodels starts with stop short of a participant
    variance of 0 (two trials per participant often put it there) with a lower likelihood.
    """
    return smf.mixedlm(fixed_effects_formula(frame), data=frame, groups="participant_id").fit(
        reml=True, method=["powell", "lbfgs"])


def ordinal_model(frame: pd.DataFrame) -> OrderedModel:
    """Cumulative logit, P(value <= k) = logistic(threshold_k - x b), over the ratings that occur."""
    return OrderedModel.from_formula(fixed_effects_formula(frame), frame, distr="logit")


def fit_ordinal(frame: pd.DataFrame):
    """The cumulative-logit model by maximum likelihood (BFGS), SEs cluster-robust by participant (CRV1)."""
    groups = pd.factorize(frame["participant_id"])[0]
    return ordinal_model(frame).fit(method="bfgs", maxiter=ORDINAL_MAX_ITERATIONS, gtol=1e-8, disp=False,
                                    cov_type="cluster", cov_kwds={"groups": groups})


def ordered_separation(levels: np.ndarray, exog: np.ndarray) -> bool:
    """Whether a direction b != 0 never orders a higher level below a lower one (x_i b >= x_j b when
    level_i > level_j, strictly for some pair): then the likelihood keeps rising along b and the
    cumulative-logit estimates are infinite. A linear program over the distinct pair differences."""
    higher = levels[:, None] > levels[None, :]
    differences = np.unique((exog[:, None, :] - exog[None, :, :])[higher], axis=0)
    if len(differences) == 0:
        return False
    solution = optimize.linprog(-differences.sum(axis=0), A_ub=-differences, b_ub=np.zeros(len(differences)),
                                bounds=[(-1, 1)] * exog.shape[1], method="highs")
    return bool(solution.status == 0 and -solution.fun > 1e-9)


def _one_sided(z: float, p_two_sided: float, alternative: str) -> float:
    if alternative == "two-sided":
        return p_two_sided
    return float(stats.norm.sf(z) if alternative == "greater" else stats.norm.cdf(z))


def _one_sided_t(t: float, dof: int, alternative: str) -> float:
    if alternative == "two-sided":
        return float(2 * stats.t.sf(abs(t), dof))
    return float(stats.t.sf(t, dof) if alternative == "greater" else stats.t.cdf(t, dof))


def ols_in_effect(fitted) -> bool:
    """Whether a linear mixed fit put the participant variance at 0 (relative to the residual's):
    then it is ordinary least squares, whose reference distribution is t, not normal."""
    return float(np.asarray(fitted.cov_re).ravel()[0]) <= 1e-6 * float(fitted.scale)


def _untestable_reason(frame: pd.DataFrame, key: str) -> str:
    """Why ``key``'s model cannot be fitted to ``frame`` ('' when it can)."""
    if frame["treated"].nunique() < 2 or frame["value"].nunique() < 2 or frame["participant_id"].nunique() < 2:
        return f"{NOT_TESTABLE}: needs both conditions, some variance and two participants"
    design = np.column_stack([np.ones(len(frame)), frame["treated"],
                              pd.get_dummies(frame["setting_code"], drop_first=True, dtype=float)])
    if np.linalg.matrix_rank(design) < design.shape[1]:
        return f"{NOT_TESTABLE}: condition and setting confounded (each condition seen in one setting only)"
    if key == "lmm" and frame.groupby("participant_id").size().max() < 2:
        return f"{NOT_TESTABLE}: one observation per participant, so the participant variance is not identifiable"
    if key == "gee":
        cell_rates = frame.groupby(["treated", "setting_code"])["value"].mean()
        if ((cell_rates == 0) | (cell_rates == 1)).any():
            return f"{NOT_TESTABLE}: separation (a condition is all correct or all wrong in a setting)"
    if key == "ordinal":
        model = ordinal_model(frame)
        if ordered_separation(np.asarray(model.endog), np.asarray(model.exog)):
            return f"{NOT_TESTABLE}: separation (condition and setting order the ratings completely)"
    return ""


def _unused_ratings_note(frame: pd.DataFrame) -> str:
    """A note naming the rating levels no trial used (the model is fitted without them), or ""."""
    unused = sorted(set(RATING_LEVELS) - set(frame["value"].astype(int)))
    if not unused:
        return ""
    return f"rating{'s' * (len(unused) > 1)} {', '.join(map(str, unused))} unused: thresholds between the used ones"


FITTERS: dict[str, Callable[[pd.DataFrame], object]] = {
    "gee": fit_gee_logistic, "lmm": fit_linear_mixed, "ordinal": fit_ordinal,
}


def condition_model(rows: pd.DataFrame, spec: TableSpec, key: str) -> dict:
    """The condition effect (x vs y) in model ``key`` (see :data:`MODELS`): estimate, z, p and a note."""
    frame = model_inputs(rows, spec)
    result = {"key": key, "model": MODELS[key][0], "estimate": math.nan, "z": math.nan, "p": math.nan, "note": ""}
    reason = _untestable_reason(frame, key)
    if reason:
        result["note"] = reason
        return result
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fitted = FITTERS[key](frame)
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError) as error:
            result["note"] = f"{NOT_TESTABLE}: the model could not be fitted ({type(error).__name__})"
            return result
    if key == "ordinal" and not fitted.mle_retvals["converged"]:
        result["note"] = f"{NOT_TESTABLE}: the fit did not converge in {ORDINAL_MAX_ITERATIONS} iterations"
        return result
    estimate, z, p = float(fitted.params["treated"]), float(fitted.tvalues["treated"]), float(fitted.pvalues["treated"])
    if not all(map(math.isfinite, (estimate, z, p))):
        result["note"] = f"{NOT_TESTABLE}: the model gives no finite estimate (separation or no variance)"
        return result
    notes = []
    if key == "lmm" and ols_in_effect(fitted):
        dof = len(frame) - len(fitted.fe_params)
        p = _one_sided_t(z, dof, spec.alternative)
        notes.append(f"participant variance 0: ordinary least squares in effect, t reference with df {dof}")
    else:
        p = _one_sided(z, p, spec.alternative)
    result.update(estimate=estimate, z=z, p=p)
    warned = sorted({str(w.message).split(".")[0] for w in caught if "Convergence" in type(w.message).__name__})
    notes += [f"fit warning: {'; '.join(warned)}"] if warned else []
    if key == "ordinal" and (unused := _unused_ratings_note(frame)):
        notes.append(unused)
    result["note"] = "; ".join(notes)
    return result


def _significant(p: float) -> bool | None:
    return None if math.isnan(p) else p < ALPHA


def decisions_differ(p: float, other: float) -> bool:
    """Whether two p values reach different decisions at alpha that the tables can show: on
    opposite sides of alpha and printed differently (0.0496 and 0.0504 both print .050: no
    reader of the tables could tell the two decisions apart, so they are not flagged)."""
    first, second = _significant(p), _significant(other)
    return first is not None and second is not None and first != second and format_p(p) != format_p(other)


def model_frame(data: TrialData, spec: TableSpec) -> pd.DataFrame:
    """Per dataset: Student's p, the paired test, the models, and whether any changes the conclusion.

    A model's columns are ``<key>_estimate``, ``<key>_z``, ``<key>_p`` and ``<key>_note`` for each
    key of :func:`model_keys`.
    """
    student = comparison_frame(data, spec).set_index("dataset")
    records = []
    for dataset in dataset_order(data.frame, data.datasets):
        rows = data.frame[data.frame["dataset"] == dataset]
        pairs = paired_values(rows, spec)
        paired = paired_t(pairs[spec.x].to_numpy(), pairs[spec.y].to_numpy(), spec.alternative, (spec.x, spec.y))
        models = [condition_model(rows, spec, key) for key in model_keys(spec)]
        t_significant = _significant(student.loc[dataset, "p"])
        changes = []
        for name, p in [("paired t", paired["p"])] + [(m["model"], m["p"]) for m in models]:
            verdict = _significant(p)
            if decisions_differ(p, student.loc[dataset, "p"]):
                changes.append(f"{name} {'significant' if verdict else 'not significant'} where Student's t is "
                               f"{'significant' if t_significant else 'not'}")
        record = {
            "dataset": dataset,
            "student_p": student.loc[dataset, "p"],
            "paired_T": paired["T"], "paired_dof": paired["dof"], "paired_p": paired["p"],
            "paired_dz": paired["effect_size"], "paired_BF10": paired["BF10"], "paired_note": paired["note"],
        }
        for m in models:
            record.update({f"{m['key']}_{column}": m[column] for column in ("estimate", "z", "p", "note")})
        record["conclusion_changes"] = "; ".join(changes) or "no"
        records.append(record)
    return pd.DataFrame(records)


def format_models(models: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """The model comparison as text cells, a column per dataset."""
    def p_cell(p: float, note: str) -> str:
        return note.split(";")[0] if math.isnan(p) else format_p(p) + (f" ({note})" if note else "")

    columns = {}
    for r in models.to_dict(orient="records"):
        cells = {
            "Student t p": "-" if math.isnan(r["student_p"]) else format_p(r["student_p"]),
            "paired t (df)": "-" if math.isnan(r["paired_T"]) else f"{r['paired_T']:.2f} ({r['paired_dof']:.0f})",
            "paired p": p_cell(r["paired_p"], r["paired_note"]),
            "paired BF10 (JZS, r = 0.707; one-sided: on the test's side)": "-" if math.isnan(r["paired_BF10"])
            else format_bayes_factor(r["paired_BF10"]),
        }
        for key in model_keys(spec):
            name, scale = MODELS[key]
            estimate = r[f"{key}_estimate"]
            cells[f"{name} estimate ({scale})"] = "-" if math.isnan(estimate) else f"{estimate:.2f}"
            cells[f"{name} p"] = p_cell(r[f"{key}_p"], r[f"{key}_note"])
        cells["changes the conclusion?"] = r["conclusion_changes"]
        columns[r["dataset"]] = cells
    return pd.DataFrame(columns)
