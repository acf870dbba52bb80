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
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from scipy import stats
from statsmodels.stats.power import NormalIndPower, TTestIndPower
from statsmodels.stats.proportion import proportion_confint, proportion_effectsize
from statsmodels.tools.sm_exceptions import ConvergenceWarning

from analysis.tables import TABLES, TableSpec
from study.design.assignment import design
from study.design.protocol import Protocol
from study.observers.simulate import ObserverModel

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
    dataset: np.ndarray
    condition: np.ndarray
    p_correct: np.ndarray
    rating_cdf: dict[str, np.ndarray]  # per condition: cumulative probabilities of the ratings 0-5


def design_arrays(protocol: Protocol, model: ObserverModel, participants: int) -> DesignArrays:
    """Every planned trial of ``protocol`` with ``participants`` slots, with the model's probabilities."""
    trials = [t for slot in design(replace(protocol, participants=participants)) for t in slot]
    return DesignArrays(
        participant=np.array([t.slot for t in trials]),
        dataset=np.array([t.dataset for t in trials]),
        condition=np.array([t.condition for t in trials]),
        p_correct=np.array([model.probability_correct(t.dataset, t.condition) for t in trials]),
        rating_cdf={condition: np.cumsum(model.rating[condition]) for condition in protocol.conditions},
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
class SimulatedStudies:
    """Whole studies drawn on one design: the measures as (simulations x trials) arrays."""

    design: DesignArrays
    correct: np.ndarray  # bool
    rating: np.ndarray  # int8, 0-5


def simulate_studies(
    protocol: Protocol, model: ObserverModel, participants: int, simulations: int = 1000, seed: int = 0,
) -> SimulatedStudies:
    """``simulations`` studies of ``protocol`` with ``participants`` slots answered by ``model``."""
    arrays = design_arrays(protocol, model, participants)
    rng = np.random.default_rng(seed)
    correct = rng.random((simulations, len(arrays.p_correct))) < arrays.p_correct
    uniform = rng.random((simulations, len(arrays.p_correct)))
    rating = np.empty(uniform.shape, dtype=np.int8)
    for condition, cdf in arrays.rating_cdf.items():  # rating = how many cumulative probabilities lie below u
        in_condition = arrays.condition == condition
        rating[:, in_condition] = np.minimum(np.searchsorted(cdf, uniform[:, in_condition]), 5)
    return SimulatedStudies(arrays, correct, rating)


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
