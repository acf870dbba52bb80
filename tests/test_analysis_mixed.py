"""The mixed models of analysis.mixed and analysis.models against R: lme4's glmer, lmer and lmerTest.

Each test writes the trials to a CSV, fits the same model in R (Rscript) and compares. R is
required: without it the tests fail with the install line.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.data import TrialData
from analysis.models import across_datasets_frame, condition_model
from analysis.tables import TABLES

R_INSTALL = "apt-get install -y --no-install-recommends r-base-core r-cran-lme4 r-cran-lmertest"
TABLE2, TABLE3 = (next(s for s in TABLES if s.name == name) for name in ("table2", "table3"))
DATASETS = ("Frog", "Engine", "Head")


def rscript() -> str:
    """The Rscript executable, or a failure that says how to install R with lme4 and lmerTest."""
    found = shutil.which("Rscript")
    if found is None:
        pytest.fail(f"Rscript not found: the mixed models are checked against R's lme4 and lmerTest ({R_INSTALL})",
                    pytrace=False)
    return found


def run_r(script: str, folder: Path) -> None:
    """Run ``script`` in ``folder``; a failure (such as a missing lme4) shows R's message and the install line."""
    done = subprocess.run([rscript(), "-e", script], cwd=folder, capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        pytest.fail(f"Rscript failed ({R_INSTALL}):\n{done.stderr[-2000:]}", pytrace=False)


def simulated_trials(participants: int = 30, seed: int = 3, person_sd: float = 1.0, scene_sd: float = 0.8
                     ) -> pd.DataFrame:
    """Three datasets of two scenes; each participant sees one scene of a dataset in each condition
    (scene A in the thaumatrope condition for even participants of a dataset's pattern, B for odd).
    Correct: logistic(0.3 + 0.8 thaumatrope - 0.5 thaumatrope in Head + participant (SD ``person_sd``)
    + scene (SD ``scene_sd``)); rating: 0-5, rounded 2.8 + 0.5 thaumatrope + participant (SD 0.6) +
    scene (SD 0.5) + noise (0.9)."""
    rng = np.random.default_rng(seed)
    person_logit, person_rating = rng.normal(0, person_sd, participants), rng.normal(0, 0.6, participants)
    scene_logit, scene_rating = rng.normal(0, scene_sd, 2 * len(DATASETS)), rng.normal(0, 0.5, 2 * len(DATASETS))
    rows = []
    for i in range(participants):
        for d, dataset in enumerate(DATASETS):
            for s, setting in enumerate("AB"):
                scene = 2 * d + s
                thaumatrope = (i + s + d) % 2 == 0
                eta = 0.3 + 0.8 * thaumatrope - 0.5 * thaumatrope * (dataset == "Head") + person_logit[i] + scene_logit[
                    scene]
                rating = 2.8 + 0.5 * thaumatrope + person_rating[i] + scene_rating[scene] + rng.normal(0, 0.9)
                rows.append({"participant_id": f"p{i:02d}", "dataset": dataset, "setting": setting,
                             "scene": f"{dataset.lower()}_{setting}",
                             "condition": "thaumatrope" if thaumatrope else "traditional",
                             "correct": bool(rng.random() < 1 / (1 + math.exp(-eta))),
                             "rating": int(np.clip(np.rint(rating), 0, 5))})
    return pd.DataFrame(rows)


def trial_data(frame: pd.DataFrame) -> TrialData:
    return TrialData(source=Path("simulated.csv"), frame=frame, study="mixed",
                     conditions=("traditional", "thaumatrope"), protocol_sha256=[], software_versions=[],
                     simulated=True, stand_in_datasets=[])


R_ACROSS = """
suppressMessages({library(lme4); library(lmerTest)})
d <- read.csv("trials.csv", stringsAsFactors = FALSE)
d$condition <- factor(d$condition, levels = c("traditional", "thaumatrope"))
d$dataset <- factor(d$dataset, levels = c("Frog", "Engine", "Head"))
d$correct <- as.integer(as.logical(d$correct))
# lme4's defaults stop PIRLS at tolPwrss = 1e-7, which leaves its working weights one step behind
# the conditional mode (a Laplace deviance off by about 2e-3 here): the reference is the same
# Laplace likelihood optimised to tight tolerances.
g <- glmer(correct ~ condition * dataset + (1 | participant_id) + (1 | scene), family = binomial, data = d,
           control = glmerControl(optimizer = "bobyqa", optCtrl = list(rhoend = 1e-10, maxfun = 1e6),
                                  tolPwrss = 1e-13))
write.csv(data.frame(estimate = fixef(g), se = sqrt(diag(as.matrix(vcov(g))))), "glmm.csv")
write.csv(data.frame(sd = sqrt(unlist(VarCorr(g)))), "glmm_sd.csv")
l <- lmer(rating ~ condition * dataset + (1 | participant_id) + (1 | scene), data = d, REML = TRUE)
s <- coef(summary(l))
write.csv(data.frame(estimate = s[, "Estimate"], se = s[, "Std. Error"], df = s[, "df"]), "lmm.csv")
a <- anova(l, type = 3)
write.csv(data.frame(F = a[, "F value"], numdf = a[, "NumDF"], dendf = a[, "DenDF"], row.names = rownames(a)),
          "lmm_anova.csv")
frog <- d[d$dataset == "Frog", ]
frog$treated <- as.numeric(frog$condition == "thaumatrope")
f <- lmer(rating ~ treated + setting + (1 | participant_id), data = frog, REML = TRUE)
write.csv(data.frame(coef(summary(f))), "frog_lmm.csv")
"""


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """The trials, R's fits (as CSVs) and ours."""
    folder = tmp_path_factory.mktemp("mixed")
    frame = simulated_trials()
    frame.to_csv(folder / "trials.csv", index=False)
    run_r(R_ACROSS, folder)
    data = trial_data(frame)
    return {
        "folder": folder, "frame": frame,
        "glmm": across_datasets_frame(data, TABLE3).set_index("term"),
        "lmm": across_datasets_frame(data, TABLE2).set_index("term"),
    }


def read_r(folder: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(folder / name, index_col=0)


def contrasts_from_coefficients(r: pd.DataFrame) -> dict[str, tuple[float, float]]:
    """Per dataset, the thaumatrope - traditional effect from R's coefficients (estimate and its
    coefficient sum), for comparison with our per-dataset rows."""
    base = r.loc["conditionthaumatrope", "estimate"]
    return {"Frog": base, "Engine": base + r.loc["conditionthaumatrope:datasetEngine", "estimate"],
            "Head": base + r.loc["conditionthaumatrope:datasetHead", "estimate"]}


def test_glmm_equals_lme4_glmer(fitted):
    """Fixed effects, standard errors and SDs within 1e-3 of glmer's (Laplace, nAGQ = 1)."""
    r = read_r(fitted["folder"], "glmm.csv")
    ours = fitted["glmm"]
    r_sd = read_r(fitted["folder"], "glmm_sd.csv")["sd"]
    first = ours.iloc[0]
    assert abs(first["participant_sd"] - r_sd["participant_id"]) < 1e-3
    assert abs(first["scene_sd"] - r_sd["scene"]) < 1e-3
    assert first["scene_sd"] > 0.05 and first["participant_sd"] > 0.3  # neither on the boundary: a real check
    for dataset, estimate in contrasts_from_coefficients(r).items():
        row = ours.loc[f"thaumatrope - traditional in {dataset}"]
        assert abs(row["estimate"] - estimate) < 1e-3, dataset
    # the Frog effect is the condition coefficient itself: its SE is glmer's
    assert abs(ours.loc["thaumatrope - traditional in Frog", "SE"] - r.loc["conditionthaumatrope", "se"]) < 1e-3


def test_glmm_coefficients_and_errors_equal_lme4(fitted):
    """Every coefficient and SE of analysis.mixed.fit_glmm on the same design within 1e-3 of glmer's."""
    from analysis.mixed import fit_glmm
    from analysis.models import across_design, model_inputs

    frame = model_inputs(fitted["frame"], TABLE3)
    x, names = across_design(frame, TABLE3, list(DATASETS))
    fit = fit_glmm(frame["value"].to_numpy(), x, [pd.factorize(frame["participant_id"])[0],
                                                   pd.factorize(frame["scene"])[0]])
    r = read_r(fitted["folder"], "glmm.csv")
    assert len(r) == len(names) == 6
    np.testing.assert_allclose(fit.beta, r["estimate"].to_numpy(), atol=1e-3)
    np.testing.assert_allclose(fit.se, r["se"].to_numpy(), atol=1e-3)


def test_lmm_satterthwaite_equals_lmertest(fitted):
    """Per-dataset effects: estimate and SE to 1e-6, Satterthwaite's df to 1e-3 relative of lmerTest's;
    the interaction F and its denominator df as lmerTest's anova (type III)."""
    r = read_r(fitted["folder"], "lmm.csv")
    ours = fitted["lmm"]
    frog = ours.loc["thaumatrope - traditional in Frog"]
    assert math.isclose(frog["estimate"], r.loc["conditionthaumatrope", "estimate"], abs_tol=1e-6)
    assert math.isclose(frog["SE"], r.loc["conditionthaumatrope", "se"], rel_tol=1e-5)
    assert math.isclose(frog["df1"], r.loc["conditionthaumatrope", "df"], rel_tol=1e-3)
    for dataset, estimate in contrasts_from_coefficients(r).items():
        assert math.isclose(ours.loc[f"thaumatrope - traditional in {dataset}", "estimate"], estimate, abs_tol=1e-6)
    anova = read_r(fitted["folder"], "lmm_anova.csv").loc["condition:dataset"]
    interaction = ours.loc["condition x dataset"]
    assert interaction["statistic_name"] == "F" and interaction["df1"] == anova["numdf"] == 2
    assert math.isclose(interaction["statistic"], anova["F"], rel_tol=1e-5)
    assert math.isclose(interaction["df2"], anova["dendf"], rel_tol=1e-3)
    assert ours.iloc[0]["scene_sd"] > 0.05  # not on the boundary, so every df is a real Satterthwaite df


def test_per_dataset_lmm_df_equals_lmertest(fitted):
    """The per-dataset linear mixed model (condition and setting fixed, participant random) gives
    lmerTest's Satterthwaite df and the t test p from it."""
    r = read_r(fitted["folder"], "frog_lmm.csv").loc["treated"]
    frog = fitted["frame"][fitted["frame"]["dataset"] == "Frog"]
    result = condition_model(frog, TABLE2, "lmm")
    assert "boundary" not in result["note"]
    assert math.isclose(result["estimate"], r["Estimate"], rel_tol=1e-5)
    assert math.isclose(result["dof"], r["df"], rel_tol=1e-3)
    assert math.isclose(result["p"], r["Pr...t.."], rel_tol=1e-3)


def test_the_glmm_says_when_a_condition_is_all_correct(fitted):
    frame = fitted["frame"].copy()
    frame.loc[(frame["dataset"] == "Head") & (frame["condition"] == "thaumatrope"), "correct"] = True
    rows = across_datasets_frame(trial_data(frame), TABLE3)
    assert rows["p"].isna().all()
    assert (rows["note"] == "not testable: separation (in Head a condition is all correct or all wrong)").all()


def test_every_lmm_coefficient_and_df_equals_lmertest(fitted):
    """Every coefficient, SE and Satterthwaite df of analysis.mixed.fit_lmm as lmerTest's summary; the
    dataset coefficients live between scenes (few df, not an integer), the condition ones within participants."""
    from analysis.mixed import fit_lmm, satterthwaite_t
    from analysis.models import across_design, model_inputs

    frame = model_inputs(fitted["frame"], TABLE2)
    x, _ = across_design(frame, TABLE2, list(DATASETS))
    fit = fit_lmm(frame["value"].to_numpy(), x, [pd.factorize(frame["participant_id"])[0],
                                                  pd.factorize(frame["scene"])[0]])
    r = read_r(fitted["folder"], "lmm.csv")
    ours = np.array([satterthwaite_t(fit, row) for row in np.eye(x.shape[1])])
    np.testing.assert_allclose(ours[:, 0], r["estimate"].to_numpy(), atol=1e-6)
    np.testing.assert_allclose(ours[:, 1], r["se"].to_numpy(), rtol=1e-5)
    np.testing.assert_allclose(ours[:, 2], r["df"].to_numpy(), rtol=1e-3)
    assert r.loc["datasetEngine", "df"] < 10 and r.loc["datasetEngine", "df"] % 1 > 0.01


def test_laplace_gradient_equals_central_differences(fitted):
    """The analytic gradient the GLMM's optimiser uses, against central differences of the deviance."""
    from analysis.mixed import RandomEffectsDesign, laplace_deviance
    from analysis.models import across_design, model_inputs

    frame = model_inputs(fitted["frame"], TABLE3)
    x, _ = across_design(frame, TABLE3, list(DATASETS))
    z = RandomEffectsDesign([pd.factorize(frame["participant_id"])[0], pd.factorize(frame["scene"])[0]])
    y = frame["value"].to_numpy()
    at = np.array([0.9, 0.4, 0.2, 0.7, -0.3, 0.1, 0.2, -0.4])
    _, gradient = laplace_deviance(y, x, z, at[:2], at[2:])
    step = 1e-5
    numeric = [(laplace_deviance(y, x, z, (at + e)[:2], (at + e)[2:])[0]
                - laplace_deviance(y, x, z, (at - e)[:2], (at - e)[2:])[0]) / (2 * step) for e in step * np.eye(8)]
    np.testing.assert_allclose(gradient, numeric, atol=1e-6)


def test_glmm_with_a_small_participant_sd_and_no_scene_sd_equals_lme4(tmp_path):
    """Near the boundary: the deviance is even in each SD, so its gradient there is 0 and a gradient
    optimiser can stop at SD 0; glmer's derivative-free bobyqa finds the small participant SD, and
    so must the fit."""
    frame = simulated_trials(40, seed=5, person_sd=0.35, scene_sd=0.0)
    frame.to_csv(tmp_path / "trials.csv", index=False)
    run_r(R_ACROSS.split("l <- lmer")[0], tmp_path)
    r = read_r(tmp_path, "glmm.csv")
    r_sd = read_r(tmp_path, "glmm_sd.csv")["sd"]
    ours = across_datasets_frame(trial_data(frame), TABLE3).set_index("term")
    assert r_sd["participant_id"] > 0.1 and r_sd["scene"] < 1e-3
    assert abs(ours.iloc[0]["participant_sd"] - r_sd["participant_id"]) < 1e-3
    for dataset, estimate in contrasts_from_coefficients(r).items():
        assert abs(ours.loc[f"thaumatrope - traditional in {dataset}", "estimate"] - estimate) < 1e-3
