"""Analyses the design allows beyond the paper's trial-level t tests.

Each participant sees, within a dataset, one scene in each condition, so:

- **Paired t test** per dataset: per participant, the value in one condition minus the value
  in the other (participants missing either are left out).
- **Models with participant and scene effects** per dataset, condition and setting A/B as fixed
  effects: correctness by a logistic GEE (exchangeable working correlation, clustered by
  participant); ratings by a linear mixed model (random participant intercept, REML) and by a
  cumulative-logit (proportional odds) model, its standard errors cluster-robust by
  participant (CRV1 sandwich). The p value of the condition coefficient is one-sided where the
  table's test is: a z test for the GEE and the ordinal model, a t test with Satterthwaite's
  degrees of freedom (as lmerTest) for the linear mixed model.

:func:`model_frame` puts them beside Student's test and says, per dataset, whether the
conclusion at alpha = 0.05 changes.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
import statsmodels.api as sm
import statsmodels.formula.api as smf
from scipy import optimize, stats
from statsmodels.miscmodels.ordinal_model import OrderedModel

from analysis.data import TRIAL_SCHEMA, TrialData
from analysis.mixed import fit_glmm, fit_lmm, satterthwaite_f, satterthwaite_t, wald_chi2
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


def _one_sided_t(t: float, dof: float, alternative: str) -> float:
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


def satterthwaite_dof(frame: pd.DataFrame, fitted) -> float:
    """Satterthwaite's df of the condition coefficient of a linear mixed fit (``analysis.mixed``'s
    REML fit of the same design, whose optimum is statsmodels')."""
    exog = np.asarray(fitted.model.exog)
    fit = fit_lmm(frame["value"].to_numpy(), exog, [pd.factorize(frame["participant_id"])[0]])
    contrast = np.zeros(exog.shape[1])
    contrast[list(fitted.model.exog_names).index("treated")] = 1.0
    return satterthwaite_t(fit, contrast)[2]


def condition_model(rows: pd.DataFrame, spec: TableSpec, key: str) -> dict:
    """The condition effect (x vs y) in model ``key`` (see :data:`MODELS`): estimate, z (the linear
    mixed model: t), its df (the linear mixed model's; NaN for a z), p and a note."""
    frame = model_inputs(rows, spec)
    result = {"key": key, "model": MODELS[key][0], "estimate": math.nan, "z": math.nan, "dof": math.nan,
              "p": math.nan, "note": ""}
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
    dof = math.nan
    if key == "lmm" and ols_in_effect(fitted):
        dof = len(frame) - len(fitted.fe_params)
        p = _one_sided_t(z, dof, spec.alternative)
        notes.append(f"participant variance 0: ordinary least squares in effect, t reference with df {dof}")
    elif key == "lmm":
        try:
            dof = satterthwaite_dof(frame, fitted)
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError) as error:
            dof = math.nan
            notes.append(f"Satterthwaite df not computable ({type(error).__name__}): z reference")
        if math.isfinite(dof):
            p = _one_sided_t(z, dof, spec.alternative)
        else:
            p = _one_sided(z, p, spec.alternative)
    else:
        p = _one_sided(z, p, spec.alternative)
    result.update(estimate=estimate, z=z, dof=dof, p=p)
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

    A model's columns are ``<key>_estimate``, ``<key>_z`` (the linear mixed model's t),
    ``<key>_dof`` (its df; empty for a z), ``<key>_p`` and ``<key>_note`` for each key of :func:`model_keys`.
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
            record.update({f"{m['key']}_{column}": m[column] for column in ("estimate", "z", "dof", "p", "note")})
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
            if key == "lmm":
                dof = r[f"{key}_dof"]
                cells[f"{name} t (df)"] = "-" if math.isnan(dof) else f"{r[f'{key}_z']:.2f} ({dof:.1f})"
            cells[f"{name} p"] = p_cell(r[f"{key}_p"], r[f"{key}_note"])
        cells["changes the conclusion?"] = r["conclusion_changes"]
        columns[r["dataset"]] = cells
    return pd.DataFrame(columns)


# One model across datasets ------------------------------------------------------------------

#: measure: (model name, what its condition estimate measures)
ACROSS_MODELS = {
    "correct": ("binomial GLMM (Laplace)", "log odds ratio"),
    "rating": ("linear mixed model (REML)", "rating points"),
}


def across_design(frame: pd.DataFrame, spec: TableSpec, datasets: list[str]) -> tuple[np.ndarray, list[str]]:
    """The fixed effects of ``value ~ condition * dataset`` (treatment coding: the first dataset and
    condition y are the reference): intercept, condition x, each other dataset, condition x in it."""
    treated = (frame["condition"] == spec.x).to_numpy(float)
    dummies = [(frame["dataset"] == d).to_numpy(float) for d in datasets[1:]]
    columns = [np.ones(len(frame)), treated] + dummies + [treated * d for d in dummies]
    names = ["(Intercept)", spec.x] + [f"dataset {d}" for d in datasets[1:]] + [f"{spec.x} x {d}" for d in datasets[1:]]
    return np.column_stack(columns), names


def _across_untestable(frame: pd.DataFrame, spec: TableSpec, datasets: list[str]) -> str:
    if frame["participant_id"].nunique() < 2 or frame["scene"].nunique() < 2 or frame["value"].nunique() < 2:
        return f"{NOT_TESTABLE}: needs two participants, two scenes and some variance"
    for dataset in datasets:
        values = {c: frame.loc[(frame["dataset"] == dataset) & (frame["condition"] == c), "value"]
                  for c in (spec.x, spec.y)}
        if any(len(v) == 0 for v in values.values()):
            return f"{NOT_TESTABLE}: {dataset} has no trials in a condition"
        if spec.measure == "correct" and any(v.nunique() < 2 for v in values.values()):
            return f"{NOT_TESTABLE}: separation (in {dataset} a condition is all correct or all wrong)"
    return ""


def across_datasets_frame(data: TrialData, spec: TableSpec) -> pd.DataFrame:
    """``value ~ condition * dataset + (1 | participant) + (1 | scene)`` over all datasets of a study:
    a binomial GLMM (Laplace, as lme4's ``glmer``) for correctness, a linear mixed model (REML, as
    ``lmer``; t with Satterthwaite's df, as lmerTest) for ratings.

    Rows: the condition effect in each dataset (x - y; the condition coefficient plus that dataset's
    interaction) beside Student's p of the paper's table, the effect averaged over the datasets (both
    one-sided where the table's test is), and the condition x dataset interaction (all interaction
    coefficients 0; GLMM: Wald chi-square, LMM: F with Satterthwaite's denominator df, as lmerTest's
    ``anova``). Every row carries the model's SDs and counts.
    """
    datasets = dataset_order(data.frame)
    frame = model_inputs(data.frame, spec)
    frame = frame[frame["condition"].isin([spec.x, spec.y])]
    name, scale = ACROSS_MODELS[spec.measure]
    student = comparison_frame(data, spec).set_index("dataset")["p"]
    base = {"model": name, "scale": scale, "trials": len(frame), "participants": frame["participant_id"].nunique(),
            "scenes": frame["scene"].nunique(), "participant_sd": math.nan, "scene_sd": math.nan,
            "residual_sd": math.nan, "note": ""}
    terms = [(f"{spec.x} - {spec.y} in {d}", d) for d in datasets] + [(f"{spec.x} - {spec.y}, mean over datasets", ""),
                                                                       ("condition x dataset", "")]
    empty = {"estimate": math.nan, "SE": math.nan, "statistic": math.nan, "statistic_name": "", "df1": math.nan,
             "df2": math.nan, "p": math.nan, "alternative": spec.alternative}
    reason = _across_untestable(frame, spec, datasets)
    fit = None
    if not reason:
        x, _ = across_design(frame, spec, datasets)
        groups = [pd.factorize(frame["participant_id"])[0], pd.factorize(frame["scene"])[0]]
        try:
            fit = (fit_glmm if spec.measure == "correct" else fit_lmm)(frame["value"].to_numpy(), x, groups)
        except (np.linalg.LinAlgError, ValueError) as error:
            reason = f"{NOT_TESTABLE}: the model could not be fitted ({type(error).__name__})"
        else:
            if not np.all(np.isfinite(fit.se)):
                reason, fit = f"{NOT_TESTABLE}: the model gives no finite standard errors", None
    if fit is None:
        return pd.DataFrame([{"term": t, "dataset": d, **empty, "student_p": student.get(d, math.nan),
                              **base, "note": reason} for t, d in terms])
    base.update(participant_sd=float(fit.sds[0]), scene_sd=float(fit.sds[1]), residual_sd=fit.residual_sd,
                note="" if fit.converged else "fit warning: the optimiser did not report convergence")
    k = len(datasets)
    contrasts = []
    for i in range(k):
        c = np.zeros(2 * k)
        c[1] = 1.0
        if i:
            c[k + i] = 1.0
        contrasts.append(c)
    contrasts.append(np.mean(contrasts, axis=0))
    records = []
    for (term, dataset), c in zip(terms[:-1], contrasts, strict=True):
        if spec.measure == "correct":
            estimate, se = float(c @ fit.beta), math.sqrt(float(c @ fit.cov_beta @ c))
            statistic, dof, statistic_name = estimate / se, math.nan, "z"
            p = float({"two-sided": 2 * stats.norm.sf(abs(statistic)), "greater": stats.norm.sf(statistic),
                       "less": stats.norm.cdf(statistic)}[spec.alternative])
        else:
            estimate, se, dof = satterthwaite_t(fit, c)
            statistic, statistic_name = estimate / se, "t"
            p = _one_sided_t(statistic, dof, spec.alternative)
        records.append({"term": term, "dataset": dataset, "estimate": estimate, "SE": se, "statistic": statistic,
                        "statistic_name": statistic_name, "df1": dof, "df2": math.nan, "p": p,
                        "alternative": spec.alternative, "student_p": student.get(dataset, math.nan), **base})
    interaction = np.eye(2 * k)[k + 1:]
    row = {**empty, "alternative": "two-sided"}
    if k > 1 and spec.measure == "correct":
        chi2, dof, p = wald_chi2(fit, interaction)
        row.update(statistic=chi2, statistic_name="Wald chi2", df1=float(dof), p=p)
    elif k > 1:
        f, df1, df2 = satterthwaite_f(fit, interaction)
        row.update(statistic=f, statistic_name="F", df1=df1, df2=df2, p=float(stats.f.sf(f, df1, df2)))
    records.append({"term": terms[-1][0], "dataset": "", **row, "student_p": math.nan, **base,
                    **({} if k > 1 else {"note": f"{NOT_TESTABLE}: one dataset"})})
    return pd.DataFrame(records)


def format_across(across: pd.DataFrame, stand_in: Sequence[str] = ()) -> pd.DataFrame:
    """The model across datasets as text cells, a row per term (a stand-in dataset's marked "(stand-in)")."""
    rows = {}
    for r in across.to_dict(orient="records"):
        if r["dataset"] in stand_in:
            r["term"] = f"{r['term']} (stand-in)"
        if math.isnan(r["p"]):
            rows[r["term"]] = {"estimate (SE)": "-", "test": "-", "p": r["note"].split(";")[0] or "-",
                               "Student t p (paper)": "-" if math.isnan(r["student_p"]) else format_p(r["student_p"])}
            continue
        if r["statistic_name"] == "F":
            test = f"F({r['df1']:.0f}, {r['df2']:.1f}) = {r['statistic']:.2f}"
        elif r["statistic_name"] == "Wald chi2":
            test = f"chi2({r['df1']:.0f}) = {r['statistic']:.2f}"
        elif r["statistic_name"] == "t":
            test = f"t({r['df1']:.1f}) = {r['statistic']:.2f}"
        else:
            test = f"z = {r['statistic']:.2f}"
        rows[r["term"]] = {
            "estimate (SE)": "-" if math.isnan(r["estimate"]) else f"{r['estimate']:.2f} ({r['SE']:.2f})",
            "test": test, "p": format_p(r["p"]) + ("" if r["alternative"] == "two-sided" else " (one-sided)"),
            "Student t p (paper)": "-" if math.isnan(r["student_p"]) else format_p(r["student_p"]),
        }
    return pd.DataFrame(rows).T


def across_caption(across: pd.DataFrame, spec: TableSpec) -> str:
    """One sentence naming the model, its formula and its variance estimates."""
    first = across.iloc[0]
    formula = f"{spec.measure} ~ condition * dataset + (1 | participant) + (1 | scene)"
    if math.isnan(first["participant_sd"]):
        return f"{first['model']}, {formula}: {first['note']}."
    residual = "" if math.isnan(first["residual_sd"]) else f", residual SD {first['residual_sd']:.2f}"
    return (f"{first['model']}, {formula}, {first['trials']} trials of {first['participants']} participants and "
            f"{first['scenes']} scenes; participant SD {first['participant_sd']:.2f}, scene SD "
            f"{first['scene_sd']:.2f}{residual} ({first['scale']}).")
