"""Power of the paper's per-dataset tests: analytic (statsmodels) and by simulating whole studies.

- :func:`analytic_participants`: participants needed for a Cohen's d (ratings) or a pair of
  correct rates (correctness, via Cohen's h) with Student's / the normal test. Each participant
  gives one trial per condition and dataset, so participants = trials per condition.
- :func:`simulate_power`: whole studies drawn from an observer model (``study.observers.simulate``) on
  the protocol's own design (``study.design.assignment``) with a given number of participants; each
  dataset's table test (the paper's trial-level Student t) is run on every simulated study and
  the rejection rate is reported with its Clopper-Pearson 95% interval. Under the ``null``
  model the rate is the type-I error rate and should be near alpha.
- :func:`search_participants`: per table and dataset, the smallest number of participants
  whose simulated power reaches a target, by bisection over a range of counts (power taken as
  non-decreasing in the count) on one set of simulated studies at the top of the range, a
  smaller count using their first participants; the power at the chosen count comes with its
  Clopper-Pearson interval, and a test that does not reach the target at the top of the range
  says so.
- Participant and scene variance: the protocol's ``[variance]`` SDs (or :func:`variance_from_pilot`,
  :func:`parse_variance`) give every simulated participant and scene a normal intercept on the
  log odds of correct and on the rating's cumulative logit (:func:`draw_studies`, :func:`answer`).
- :func:`sensitivity`: the smallest effect each test detects with a target power at a count.
- :func:`model_rejection_rates`: the power of the mixed model across datasets, fitted to every
  simulated study (as R's simr), instead of the paper's t test.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from scipy import stats
from statsmodels.stats.power import NormalIndPower, TTestIndPower
from statsmodels.stats.proportion import proportion_confint, proportion_effectsize
from statsmodels.tools.sm_exceptions import ConvergenceWarning

from analysis.data import TrialData
from analysis.tables import TABLES, TableSpec
from study.design.assignment import design
from study.design.protocol import ObserverVariance, Protocol
from study.observers.simulate import ObserverModel, shifted_probability
from thaumatrope.errors import InputError

ALTERNATIVE_NAMES = {"two-sided": "two-sided", "greater": "larger", "less": "smaller"}
#: The fewest participants an analytic answer gives (Student's t needs two per group).
MIN_PARTICIPANTS = 2


def analytic_participants(
    power: float = 0.8, alpha: float = 0.05, alternative: str = "two-sided", cohen_d: float | None = None,
    rates: tuple[float, float] | None = None,
) -> int:
    """Participants (= trials per condition and dataset) for ``power`` at ``alpha``.

    Give ``cohen_d`` (ratings; its size, taken in the test's direction) or ``rates`` =
    (thaumatrope, other) correct rates; at least :data:`MIN_PARTICIPANTS`. ValueError for an
    effect that is 0 or not finite, rates on the side a one-sided test does not look at, or
    when the solver finds no count.

    >>> analytic_participants(cohen_d=0.5, alternative="greater")
    51
    """
    if (cohen_d is None) == (rates is None):
        raise ValueError("give cohen_d or rates")
    if cohen_d is not None:
        effect, solver = cohen_d, TTestIndPower()
    else:
        effect, solver = proportion_effectsize(*rates), NormalIndPower()
    if not math.isfinite(effect):
        raise ValueError(f"the effect must be a finite number, got {effect}")
    if effect == 0:
        raise ValueError("an effect of 0 needs infinitely many participants")
    if rates is not None and alternative != "two-sided" and (effect > 0) != (alternative == "greater"):
        raise ValueError(f"the test is one-sided ({alternative}: thaumatrope's rate {ALTERNATIVE_NAMES[alternative]}); "
                         "rates the other way round are never detected")
    settings = {"effect_size": abs(effect), "alpha": alpha, "ratio": 1.0, "alternative": ALTERNATIVE_NAMES[alternative]}
    if solver.power(nobs1=MIN_PARTICIPANTS, **settings) >= power:  # the solver finds no count below the least
        return MIN_PARTICIPANTS
    with warnings.catch_warnings():  # a solver that fails says so with a NaN, reported below
        warnings.simplefilter("ignore", ConvergenceWarning)
        n = float(np.atleast_1d(solver.solve_power(power=power, **settings))[0])
    if not math.isfinite(n):
        raise ValueError(f"no participant count found for power {power} with an effect of {effect:g}")
    return math.ceil(n)


@dataclass(frozen=True)
class DesignArrays:
    """A protocol's design as arrays (one entry per planned trial)."""

    participant: np.ndarray
    scene: np.ndarray  # index into protocol.scenes
    dataset: np.ndarray
    condition: np.ndarray
    p_correct: np.ndarray
    rating_cdf: np.ndarray  # per trial: P(rating <= k) for k = 0..4 of an average participant and scene


def design_arrays(protocol: Protocol, model: ObserverModel, participants: int) -> DesignArrays:
    """Every planned trial of ``protocol`` with ``participants`` slots, with the model's probabilities."""
    trials = [t for slot in design(replace(protocol, participants=participants)) for t in slot]
    scene_index = {scene.name: i for i, scene in enumerate(protocol.scenes)}
    cdf = {condition: np.minimum(np.cumsum(model.rating[condition])[:-1], 1.0) for condition in protocol.conditions}
    return DesignArrays(
        participant=np.array([t.slot for t in trials]),
        scene=np.array([scene_index[t.scene] for t in trials]),
        dataset=np.array([t.dataset for t in trials]),
        condition=np.array([t.condition for t in trials]),
        p_correct=np.array([model.probability_correct(t.dataset, t.condition) for t in trials]),
        rating_cdf=np.array([cdf[t.condition] for t in trials]),
    )


def _student_p(x: np.ndarray, y: np.ndarray, alternative: str) -> np.ndarray:
    """Student's t p value per row of ``x`` and ``y`` (simulations x trials); NaN where there is no variance."""
    nx, ny = x.shape[1], y.shape[1]
    dof = nx + ny - 2
    pooled = ((nx - 1) * x.var(axis=1, ddof=1) + (ny - 1) * y.var(axis=1, ddof=1)) / dof
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (x.mean(axis=1) - y.mean(axis=1)) / np.sqrt(pooled * (1 / nx + 1 / ny))
    if alternative == "two-sided":
        return 2 * stats.t.sf(np.abs(t), dof)
    return stats.t.sf(t, dof) if alternative == "greater" else stats.t.cdf(t, dof)


@dataclass(frozen=True)
class StudyDraws:
    """The random numbers of whole studies on one design (simulations x trials): a uniform per
    trial and measure, and each trial's participant + scene intercept per measure (0 without
    ``[variance]``). :func:`answer` turns them into answers for given probabilities."""

    design: DesignArrays
    correct_uniform: np.ndarray
    rating_uniform: np.ndarray
    correct_shift: np.ndarray | None  # log odds; None: no variance
    rating_shift: np.ndarray | None  # cumulative-logit scale; None: no variance


@dataclass(frozen=True)
class SimulatedStudies:
    """Whole studies drawn on one design: the measures as (simulations x trials) arrays."""

    design: DesignArrays
    correct: np.ndarray  # bool
    rating: np.ndarray  # int8, 0-5


def draw_studies(
    protocol: Protocol, model: ObserverModel, participants: int, simulations: int = 1000, seed: int = 0,
) -> StudyDraws:
    """The random numbers of ``simulations`` studies of ``protocol`` with ``participants`` slots; the
    intercepts of participant slot i and scene j are normal with ``protocol.variance``'s SDs."""
    arrays = design_arrays(protocol, model, participants)
    rng = np.random.default_rng(seed)
    shape = (simulations, len(arrays.p_correct))
    correct_uniform, rating_uniform = rng.random(shape), rng.random(shape)
    person = rng.standard_normal((simulations, participants, 2))
    scene = rng.standard_normal((simulations, len(protocol.scenes), 2))
    variance = protocol.variance

    def shift(measure: int, person_sd: float, scene_sd: float) -> np.ndarray | None:
        if person_sd == 0 and scene_sd == 0:
            return None
        return person_sd * person[:, arrays.participant, measure] + scene_sd * scene[:, arrays.scene, measure]

    return StudyDraws(arrays, correct_uniform, rating_uniform,
                      shift(0, variance.participant_sd_logit, variance.scene_sd_logit),
                      shift(1, variance.participant_sd_rating, variance.scene_sd_rating))


def answer(draws: StudyDraws, p_correct: np.ndarray | None = None, rating_cdf: np.ndarray | None = None,
           trials: np.ndarray | None = None) -> SimulatedStudies:
    """The answers of the drawn studies with the design's probabilities (or those given, per trial),
    on all trials or the ``trials`` mask: correct when u < logistic(logit(p) + shift); the rating is
    the number of thresholds logistic(logit(P(rating <= k)) - shift) below its u."""
    arrays = draws.design
    keep = np.ones(len(arrays.p_correct), bool) if trials is None else trials
    p = (arrays.p_correct if p_correct is None else p_correct)[keep]
    cdf = (arrays.rating_cdf if rating_cdf is None else rating_cdf)[keep]
    if draws.correct_shift is None:
        correct = draws.correct_uniform[:, keep] < p
    else:
        correct = draws.correct_uniform[:, keep] < shifted_probability(p, draws.correct_shift[:, keep])
    u = draws.rating_uniform[:, keep]
    rating = np.zeros(u.shape, dtype=np.int8)
    for k in range(cdf.shape[1]):
        threshold = cdf[:, k] if draws.rating_shift is None else shifted_probability(
            cdf[:, k], -draws.rating_shift[:, keep])
        rating += u > threshold
    design_kept = DesignArrays(*(getattr(arrays, f.name)[keep] for f in dataclasses.fields(arrays)))
    return SimulatedStudies(design_kept, correct, rating)


def simulate_studies(
    protocol: Protocol, model: ObserverModel, participants: int, simulations: int = 1000, seed: int = 0,
) -> SimulatedStudies:
    """``simulations`` studies of ``protocol`` with ``participants`` slots answered by ``model``
    (with the participant and scene variation of ``protocol.variance``)."""
    return answer(draw_studies(protocol, model, participants, simulations, seed))


def rejection_rates(
    protocol: Protocol, studies: SimulatedStudies, participants: int | None = None, alpha: float = 0.05,
) -> pd.DataFrame:
    """Rejection rate of each table's test per dataset over ``studies``, on their first ``participants`` slots
    (all by default), with its Clopper-Pearson 95% interval."""
    arrays = studies.design
    participants = participants or int(arrays.participant.max()) + 1
    included = arrays.participant < participants
    measures = {"correct": studies.correct, "rating": studies.rating}
    simulations = len(studies.correct)
    records = []
    for spec in (s for s in TABLES if s.conditions == frozenset(protocol.conditions)):
        for dataset in protocol.datasets_in_order():
            in_x = included & (arrays.dataset == dataset) & (arrays.condition == spec.x)
            in_y = included & (arrays.dataset == dataset) & (arrays.condition == spec.y)
            values = measures[spec.measure]
            p = _student_p(values[:, in_x].astype(float), values[:, in_y].astype(float), spec.alternative)
            rejected = int(np.sum(p < alpha))
            low, high = proportion_confint(rejected, simulations, alpha=0.05, method="beta")
            records.append({
                "table": spec.name, "measure": spec.measure, "dataset": dataset, "participants": participants,
                "simulations": simulations, "rejection_rate": rejected / simulations, "CI95_low": low,
                "CI95_high": high, "untestable_studies": int(np.isnan(p).sum()),
            })
    return pd.DataFrame(records)


def simulate_power(
    protocol: Protocol, model: ObserverModel, participants: int, simulations: int = 1000, alpha: float = 0.05,
    seed: int = 0,
) -> pd.DataFrame:
    """Rejection rate of each table's test per dataset over ``simulations`` simulated studies."""
    return rejection_rates(protocol, simulate_studies(protocol, model, participants, simulations, seed), alpha=alpha)


def table_for(protocol: Protocol, measure: str) -> TableSpec:
    """The table of ``protocol``'s condition pair for ``measure``."""
    return next(s for s in TABLES if s.conditions == frozenset(protocol.conditions) and s.measure == measure)


def search_participants(
    protocol: Protocol, model: ObserverModel, target: float = 0.8, low: int = 2, high: int = 200,
    simulations: int = 1000, alpha: float = 0.05, seed: int = 0,
) -> pd.DataFrame:
    """Per table and dataset, the smallest participant count in ``[low, high]`` with simulated power >= ``target``.

    ``simulations`` studies with ``high`` participants are drawn once (``seed``); the power at a
    smaller count is that of their first participants (common random numbers, so the estimate
    moves smoothly with the count). Bisection per test, each count's rates shared by all tests.
    ``reached`` is False where the power at ``high`` is below the target (the range is
    exhausted); the row then gives the power at ``high``.
    """
    if not 2 <= low <= high:
        raise ValueError(f"the search range needs 2 <= low <= high, got {low}..{high}")
    studies = simulate_studies(protocol, model, high, simulations, seed)
    powers: dict[int, pd.DataFrame] = {}

    def power_at(participants: int) -> pd.DataFrame:
        if participants not in powers:
            powers[participants] = rejection_rates(protocol, studies, participants, alpha).set_index(
                ["table", "dataset"])
        return powers[participants]

    records = []
    for test in power_at(high).index:
        def reaches(participants: int) -> bool:
            return power_at(participants).loc[test, "rejection_rate"] >= target

        reached = reaches(high)
        if not reached or reaches(low):
            chosen = high if not reached else low
        else:  # power below target at fails, at least target at passes
            fails, passes = low, high
            while passes - fails > 1:
                middle = (fails + passes) // 2
                fails, passes = (fails, middle) if reaches(middle) else (middle, passes)
            chosen = passes
        row = power_at(chosen).loc[test]
        records.append({
            "table": test[0], "measure": row["measure"], "dataset": test[1], "target": target, "reached": reached,
            "participants": chosen, "power": row["rejection_rate"], "CI95_low": row["CI95_low"],
            "CI95_high": row["CI95_high"], "simulations": simulations, "search_low": low, "search_high": high,
        })
    return pd.DataFrame(records)


#: The largest effect the sensitivity search tries (log odds; cumulative log odds for ratings).
MAX_EFFECT_LOGIT = 6.0
#: The sensitivity search stops when the effect is known to this width (log odds).
EFFECT_TOLERANCE = 0.005


def effect_probabilities(draws: StudyDraws, spec: TableSpec, dataset: str, effect: float) -> tuple[np.ndarray, ...]:
    """Per trial, the probabilities with condition ``spec.x`` in ``dataset`` set ``effect`` log odds from
    ``spec.y`` in the direction the test looks (two-sided: upwards): correct rates on the log-odds
    scale, ratings on the cumulative-logit scale (the latent rating moved up)."""
    arrays = draws.design
    signed = -effect if spec.alternative == "less" else effect
    in_dataset = arrays.dataset == dataset
    in_x, in_y = in_dataset & (arrays.condition == spec.x), in_dataset & (arrays.condition == spec.y)
    p_correct, cdf = arrays.p_correct.copy(), arrays.rating_cdf.copy()
    p_correct[in_x] = shifted_probability(p_correct[in_y][0], signed)
    cdf[in_x] = shifted_probability(cdf[in_y][0], -signed)
    return p_correct, cdf, in_x | in_y


def sensitivity(
    protocol: Protocol, model: ObserverModel, participants: int, target: float = 0.8, simulations: int = 1000,
    alpha: float = 0.05, seed: int = 0,
) -> pd.DataFrame:
    """Per table and dataset, the smallest effect the test detects with power >= ``target`` at ``participants``.

    The effect is condition x's distance from condition y (the model's y, per dataset) in log odds,
    for an average participant on an average scene: of a correct judgment (Tables 3 and 5) or of
    the cumulative logit of the rating (Tables 2 and 4). One set of draws (``seed``) serves every
    effect (common random numbers: each answer moves one way with the effect), bisected on
    [0, :data:`MAX_EFFECT_LOGIT`] to :data:`EFFECT_TOLERANCE`; ``reached`` is False where even the
    largest effect falls short. ``x_at_effect``: x's correct rate or mean rating at that effect (an
    average participant and scene), beside ``y_value``, y's.
    """
    draws = draw_studies(protocol, model, participants, simulations, seed)
    records = []
    for spec in (s for s in TABLES if s.conditions == frozenset(protocol.conditions)):
        for dataset in protocol.datasets_in_order():
            def power_at(effect: float, spec=spec, dataset=dataset) -> tuple[float, float, float]:
                p_correct, cdf, trials = effect_probabilities(draws, spec, dataset, effect)
                studies = answer(draws, p_correct, cdf, trials)
                values = getattr(studies, spec.measure).astype(float)
                arrays = studies.design
                p = _student_p(values[:, arrays.condition == spec.x], values[:, arrays.condition == spec.y],
                               spec.alternative)
                rejected = int(np.sum(p < alpha))
                low, high = proportion_confint(rejected, simulations, alpha=0.05, method="beta")
                return rejected / simulations, low, high

            fails, passes = 0.0, MAX_EFFECT_LOGIT
            reached = power_at(passes)[0] >= target
            while reached and passes - fails > EFFECT_TOLERANCE:
                middle = (fails + passes) / 2
                fails, passes = (fails, middle) if power_at(middle)[0] >= target else (middle, passes)
            power, low, high = power_at(passes)
            p_correct, cdf, _ = effect_probabilities(draws, spec, dataset, passes)
            arrays = draws.design
            x = (arrays.dataset == dataset) & (arrays.condition == spec.x)
            y = (arrays.dataset == dataset) & (arrays.condition == spec.y)

            def value(index: np.ndarray, p_correct=p_correct, cdf=cdf, spec=spec) -> float:
                first = np.flatnonzero(index)[0]
                return float(p_correct[first]) if spec.measure == "correct" else float(5 - cdf[first].sum())

            records.append({
                "table": spec.name, "measure": spec.measure, "dataset": dataset, "participants": participants,
                "target": target, "reached": reached, "effect_logit": passes, "x": spec.x, "y": spec.y,
                "y_value": value(y), "x_at_effect": value(x), "power": power, "CI95_low": low, "CI95_high": high,
                "simulations": simulations,
            })
    return pd.DataFrame(records)


#: SD of the standard logistic distribution: the residual SD of the latent rating in a cumulative-logit model.
LOGISTIC_SD = math.pi / math.sqrt(3)


def variance_from_pilot(data: TrialData) -> tuple[ObserverVariance, list[str]]:
    """The participant and scene SDs of a pilot study, for simulated observers, and a line per measure.

    Correctness: the SDs of the binomial GLMM across datasets (log odds, as the observers use them).
    Ratings: the linear mixed model's SDs in rating points, put on the cumulative-logit scale the
    observers use by keeping their ratio to the residual SD (latent residual SD pi / sqrt(3)), the
    usual latent-variable reading of an intraclass correlation. InputError when a model cannot be
    fitted (its note says why)."""
    from analysis.models import across_datasets_frame
    from analysis.tables import specs_for

    fitted, lines = {}, []
    for spec in specs_for(data):
        if spec.measure in fitted:
            continue
        first = across_datasets_frame(data, spec).iloc[0]
        if math.isnan(first["participant_sd"]):
            raise InputError(f"--from-pilot {data.source}: the {spec.measure} model cannot be fitted ({first['note']})")
        fitted[spec.measure] = first
    if set(fitted) != {"correct", "rating"}:
        raise InputError(f"--from-pilot {data.source}: no table of the paper compares {' and '.join(data.conditions)}")
    correct, rating = fitted["correct"], fitted["rating"]
    to_latent = LOGISTIC_SD / rating["residual_sd"]
    variance = ObserverVariance(float(correct["participant_sd"]), float(correct["scene_sd"]),
                                float(rating["participant_sd"] * to_latent), float(rating["scene_sd"] * to_latent))
    lines.append(f"pilot {data.source}: {correct['trials']} trials of {correct['participants']} participants, "
                 f"{correct['scenes']} scenes")
    lines.append(f"  correct ({correct['model']}): participant SD {correct['participant_sd']:.3f}, "
                 f"scene SD {correct['scene_sd']:.3f} (log odds)")
    lines.append(f"  rating ({rating['model']}): participant SD {rating['participant_sd']:.3f}, scene SD "
                 f"{rating['scene_sd']:.3f}, residual SD {rating['residual_sd']:.3f} (rating points); on the "
                 f"cumulative-logit scale {variance.participant_sd_rating:.3f} and {variance.scene_sd_rating:.3f}")
    return variance, lines


def parse_variance(entries: list[str], base: ObserverVariance) -> ObserverVariance:
    """``NAME=SD`` entries (the fields of ``[variance]``) over ``base``; InputError naming a bad one."""
    names = [f.name for f in dataclasses.fields(ObserverVariance)]
    values = {}
    for entry in entries:
        name, _, text = entry.partition("=")
        if name not in names:
            raise InputError(f"--variance {entry}: unknown name {name!r} (use {', '.join(names)})")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not 0 <= value <= 10:  # NaN fails too
            raise InputError(f"--variance {entry}: the SD must be a number from 0 to 10")
        values[name] = value
    return replace(base, **values)


def describe_variance(variance: ObserverVariance) -> str:
    """The SDs in one phrase."""
    if variance == ObserverVariance():
        return "no participant or scene variance"
    v = variance
    return (f"participant SD {v.participant_sd_logit:.3g} and scene SD {v.scene_sd_logit:.3g} (log odds of correct), "
            f"{v.participant_sd_rating:.3g} and {v.scene_sd_rating:.3g} (rating, cumulative logit)")


def model_p_values(protocol: Protocol, studies: SimulatedStudies, spec: TableSpec) -> np.ndarray:
    """Per simulated study (rows) and dataset (columns, the protocol's order), the p value of the
    condition effect in ``measure ~ condition * dataset + (1 | participant) + (1 | scene)`` (a binomial
    GLMM by Laplace for correctness, an LMM with Satterthwaite's df for ratings, as
    ``analysis.models.across_datasets_frame`` fits it), one-sided where the table's test is; NaN
    where the model cannot be fitted."""
    from analysis.mixed import fit_glmm, fit_lmm, satterthwaite_t
    from analysis.models import across_design

    arrays = studies.design
    datasets = protocol.datasets_in_order()
    x, _ = across_design(pd.DataFrame({"dataset": arrays.dataset, "condition": arrays.condition}), spec, datasets)
    k = len(datasets)
    contrasts = [np.eye(2 * k)[1] + (np.eye(2 * k)[k + i] if i else 0) for i in range(k)]
    tails = {"two-sided": lambda d, z: 2 * d.sf(abs(z)), "greater": lambda d, z: d.sf(z),
             "less": lambda d, z: d.cdf(z)}[spec.alternative]
    p = np.full((len(studies.correct), k), np.nan)
    for s, values in enumerate(getattr(studies, spec.measure)):
        try:
            if spec.measure == "correct":
                fit = fit_glmm(values.astype(float), x, [arrays.participant, arrays.scene])
                p[s] = [tails(stats.norm, float(c @ fit.beta) / math.sqrt(float(c @ fit.cov_beta @ c)))
                        for c in contrasts]
            else:
                fit = fit_lmm(values.astype(float), x, [arrays.participant, arrays.scene])
                tests = [satterthwaite_t(fit, c) for c in contrasts]
                p[s] = [tails(stats.t(dof), estimate / se) for estimate, se, dof in tests]
        except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
            continue
    return p


def model_rejection_rates(protocol: Protocol, studies: SimulatedStudies, alpha: float = 0.05) -> pd.DataFrame:
    """As :func:`rejection_rates`, with the test of the model across datasets (:func:`model_p_values`)
    instead of the paper's t test, as R's simr tests the model it simulates from. A study whose model
    cannot be fitted counts as not rejected (``untestable_studies``)."""
    simulations = len(studies.correct)
    records = []
    for spec in (s for s in TABLES if s.conditions == frozenset(protocol.conditions)):
        p = model_p_values(protocol, studies, spec)
        for i, dataset in enumerate(protocol.datasets_in_order()):
            rejected = int(np.sum(p[:, i] < alpha))
            low, high = proportion_confint(rejected, simulations, alpha=0.05, method="beta")
            records.append({
                "table": spec.name, "measure": spec.measure, "dataset": dataset,
                "participants": int(studies.design.participant.max()) + 1, "simulations": simulations,
                "rejection_rate": rejected / simulations, "CI95_low": low, "CI95_high": high,
                "untestable_studies": int(np.isnan(p[:, i]).sum()),
            })
    return pd.DataFrame(records)
