"""Power of the paper's per-dataset tests: analytic (statsmodels) and by simulating whole studies.

- :func:`analytic_participants`: participants needed for a Cohen's d (ratings) or a pair of
  correct rates (correctness, via Cohen's h) with Student's / the normal test. Each participant
  gives one trial per condition and dataset, so participants = trials per condition.
- :func:`simulate_power`: whole studies drawn from an observer model (``study.simulate``) on
  the protocol's own design (``study.design``) with a given number of participants; each
  dataset's table test (the paper's trial-level Student t) is run on every simulated study and
  the rejection rate is reported with its Clopper-Pearson 95% interval. Under the ``null``
  model the rate is the type-I error rate and should be near alpha.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd
from scipy import stats
from statsmodels.stats.power import NormalIndPower, TTestIndPower
from statsmodels.stats.proportion import proportion_confint, proportion_effectsize

from analysis.tables import TABLES, TableSpec
from study.design import design
from study.protocol import Protocol
from study.simulate import ObserverModel

ALTERNATIVE_NAMES = {"two-sided": "two-sided", "greater": "larger", "less": "smaller"}


def analytic_participants(
    power: float = 0.8, alpha: float = 0.05, alternative: str = "two-sided", cohen_d: float | None = None,
    rates: tuple[float, float] | None = None,
) -> int:
    """Participants (= trials per condition and dataset) for ``power`` at ``alpha``.

    Give ``cohen_d`` (ratings) or ``rates`` = (thaumatrope, other) correct rates.

    >>> analytic_participants(cohen_d=0.5, alternative="greater")
    51
    """
    if (cohen_d is None) == (rates is None):
        raise ValueError("give cohen_d or rates")
    if cohen_d is not None:
        effect, solver = cohen_d, TTestIndPower()
    else:
        effect, solver = proportion_effectsize(*rates), NormalIndPower()
    if effect == 0:
        raise ValueError("an effect of 0 needs infinitely many participants")
    n = solver.solve_power(effect_size=abs(effect), alpha=alpha, power=power, ratio=1.0,
                           alternative=ALTERNATIVE_NAMES[alternative])
    return math.ceil(float(np.atleast_1d(n)[0]))


@dataclass(frozen=True)
class DesignArrays:
    """A protocol's design as arrays (one entry per planned trial)."""

    participant: np.ndarray
    dataset: np.ndarray
    condition: np.ndarray
    p_correct: np.ndarray
    rating_cdf: np.ndarray  # (trials, 6): cumulative rating probabilities


def design_arrays(protocol: Protocol, model: ObserverModel, participants: int) -> DesignArrays:
    """Every planned trial of ``protocol`` with ``participants`` slots, with the model's probabilities."""
    trials = [t for slot in design(replace(protocol, participants=participants)) for t in slot]
    return DesignArrays(
        participant=np.array([t.slot for t in trials]),
        dataset=np.array([t.dataset for t in trials]),
        condition=np.array([t.condition for t in trials]),
        p_correct=np.array([model.probability_correct(t.dataset, t.condition) for t in trials]),
        rating_cdf=np.array([np.cumsum(model.rating[t.condition]) for t in trials]),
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


def simulate_power(
    protocol: Protocol, model: ObserverModel, participants: int, simulations: int = 1000, alpha: float = 0.05,
    seed: int = 0,
) -> pd.DataFrame:
    """Rejection rate of each table's test per dataset over ``simulations`` simulated studies."""
    arrays = design_arrays(protocol, model, participants)
    rng = np.random.default_rng(seed)
    correct = rng.random((simulations, len(arrays.p_correct))) < arrays.p_correct
    uniform = rng.random((simulations, len(arrays.p_correct)))
    rating = np.minimum((uniform[:, :, None] > arrays.rating_cdf[None, :, :]).sum(axis=2), 5)
    measures = {"correct": correct.astype(float), "rating": rating.astype(float)}
    records = []
    for spec in (s for s in TABLES if s.conditions == frozenset(protocol.conditions)):
        for dataset in protocol.datasets_in_order():
            in_x = (arrays.dataset == dataset) & (arrays.condition == spec.x)
            in_y = (arrays.dataset == dataset) & (arrays.condition == spec.y)
            p = _student_p(measures[spec.measure][:, in_x], measures[spec.measure][:, in_y], spec.alternative)
            rejected = int(np.sum(p < alpha))
            low, high = proportion_confint(rejected, simulations, alpha=0.05, method="beta")
            records.append({
                "table": spec.name, "measure": spec.measure, "dataset": dataset, "participants": participants,
                "simulations": simulations, "rejection_rate": rejected / simulations, "CI95_low": low,
                "CI95_high": high, "untestable_studies": int(np.isnan(p).sum()),
            })
    return pd.DataFrame(records)


def table_for(protocol: Protocol, measure: str) -> TableSpec:
    """The table of ``protocol``'s condition pair for ``measure``."""
    return next(s for s in TABLES if s.conditions == frozenset(protocol.conditions) and s.measure == measure)
