"""Simulated participants: an observer model with stated parameters that answers trials with no window.

A model states, per condition, the probability of a correct depth judgment (optionally per
dataset) and the distribution of the 0-5 rating, and lognormal response times: the rating
comes ``rating_rt`` after the onset, the judgment a further lognormal time later. Presets:

- ``paper``: the direction of the paper's results (Figs. 8-11, Tables 2-5): depth judgments
  correct 55% of the time in the traditional and static conditions and 70% with the
  thaumatrope, except Head (the cut already gives depth: 60% vs 65%); ratings alike for
  traditional and thaumatrope (mean about 3.4) and slightly higher for static (about 3.5).
- ``null``: no difference between conditions (60% correct, the same ratings): for checking
  the false-positive rate of the analysis.

A model file (TOML) has the same fields as a preset (see ``PRESETS``). The protocol's
``[variance]`` adds participant and scene variation: each participant and each scene draws a
normal intercept once, added to the log odds of a correct judgment (:func:`shifted_probability`)
and to the cumulative-logit (latent) scale of the rating (:func:`shifted_rating_probabilities`);
the model's probabilities are then those of an average participant on an average scene, as a
mixed model's fixed effects are. Every draw comes from
``default_rng([study seed, SIMULATION_STREAM, model seed, slot, scene index])`` (a participant's
intercepts: ``[..., slot, PARTICIPANT_EFFECT]``, a scene's: ``[..., SCENE_EFFECT, scene index]``), so a trial's
answers do not depend on when or in which session it runs: a resumed participant answers as an
uninterrupted one would. Times run on a simulated clock (fixation, then the stimulus until the
judgment); nothing waits unless ``pace_s`` asks for it (for tests that kill a session).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import special

from renderer.inputs import load_toml, regular_file_problem
from study.design.assignment import SIMULATION_STREAM
from study.design.protocol import Protocol
from study.session.trial import TrialResponse, TrialStimulus
from thaumatrope.errors import InputError, one_line

CONDITIONS = ("traditional", "static", "thaumatrope")

PRESETS: dict[str, dict] = {
    "paper": {
        "name": "paper",
        "p_correct": {"traditional": 0.55, "static": 0.55, "thaumatrope": 0.70},
        "p_correct_by_dataset": {"Head": {"traditional": 0.60, "static": 0.60, "thaumatrope": 0.65}},
        "rating": {
            "traditional": [0.02, 0.05, 0.15, 0.28, 0.33, 0.17],
            "thaumatrope": [0.02, 0.05, 0.15, 0.28, 0.33, 0.17],
            "static": [0.01, 0.04, 0.12, 0.27, 0.36, 0.20],
        },
        "rt": {"rating_median_s": 4.0, "rating_sigma": 0.5, "judgment_median_s": 2.5, "judgment_sigma": 0.5},
    },
    "null": {
        "name": "null",
        "p_correct": {"traditional": 0.60, "static": 0.60, "thaumatrope": 0.60},
        "rating": {c: [0.02, 0.05, 0.15, 0.28, 0.33, 0.17] for c in CONDITIONS},
        "rt": {"rating_median_s": 4.0, "rating_sigma": 0.5, "judgment_median_s": 2.5, "judgment_sigma": 0.5},
    },
}

#: Last entries of the seed of a participant's (after its slot) and first of a scene's (before its index)
#: random intercepts: no slot or scene index reaches them.
PARTICIPANT_EFFECT = 2**32 - 1
SCENE_EFFECT = 2**32 - 2

#: Bounds of the response-time parameters (medians in seconds; sigmas of the log times):
#: within them every draw is a positive, finite time.
RT_BOUNDS = {
    "rating_median_s": (0.05, 60.0),
    "rating_sigma": (0.01, 2.0),
    "judgment_median_s": (0.05, 60.0),
    "judgment_sigma": (0.01, 2.0),
}


@dataclass(frozen=True)
class ObserverModel:
    """Stated parameters of a simulated observer."""

    name: str
    p_correct: dict[str, float]
    rating: dict[str, tuple[float, ...]]
    rt: dict[str, float]
    p_correct_by_dataset: dict[str, dict[str, float]] = field(default_factory=dict)
    #: The model file, or None for a preset (whose per-dataset entries serve any protocol).
    source: str | None = None

    def probability_correct(self, dataset: str, condition: str) -> float:
        """P(correct depth judgment) for a scene of ``dataset`` in ``condition``."""
        return self.p_correct_by_dataset.get(dataset, {}).get(condition, self.p_correct[condition])

    def check_covers(self, protocol: Protocol) -> None:
        """Raise unless the model states every condition the protocol compares, and (a model
        file) names only datasets the protocol shows: another name is most likely a typo that
        would leave the dataset at the general rate unnoticed."""
        for condition in protocol.conditions:
            if condition not in self.p_correct or condition not in self.rating:
                raise InputError(
                    f"observer model {self.name!r} states nothing for condition {condition!r} (p_correct and rating)"
                )
        shown = protocol.datasets_in_order()
        absent = sorted(set(self.p_correct_by_dataset) - set(shown))
        if self.source is not None and absent:
            raise InputError(
                f"{self.source}: p_correct_by_dataset.{absent[0]}: "
                f"the protocol {protocol.path} shows no dataset {absent[0]!r} "
                f"(it shows {', '.join(shown)})"
            )


def model_from_dict(document: dict, source: str) -> ObserverModel:
    """Check a model given as a dict (a preset or a parsed file)."""

    def fail(where: str, problem: str) -> InputError:
        return InputError(one_line(f"{source}: {where}: {problem}"))

    unknown = set(document) - {"name", "p_correct", "p_correct_by_dataset", "rating", "rt"}
    if unknown:
        raise fail("(top level)", f"unknown field(s) {', '.join(sorted(unknown))}")
    name = document.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise fail("name", "must be a non-empty string")

    def probabilities(table, where: str) -> dict[str, float]:
        if not isinstance(table, dict) or not table:
            raise fail(where, "must be a table of conditions")
        for condition, p in table.items():
            if condition not in CONDITIONS:
                raise fail(f"{where}.{condition}", f"unknown condition (use {', '.join(CONDITIONS)})")
            if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p <= 1:
                raise fail(f"{where}.{condition}", f"must be a probability in [0, 1], got {p!r}")
        return {c: float(p) for c, p in table.items()}

    p_correct = probabilities(document.get("p_correct"), "p_correct")
    by_dataset = document.get("p_correct_by_dataset", {})
    if not isinstance(by_dataset, dict):
        raise fail("p_correct_by_dataset", "must be a table of datasets")
    by_dataset = {
        dataset: probabilities(table, f"p_correct_by_dataset.{dataset}") for dataset, table in by_dataset.items()
    }

    rating_table = document.get("rating")
    if not isinstance(rating_table, dict) or not rating_table:
        raise fail("rating", "must be a table of conditions")
    rating = {}
    for condition, values in rating_table.items():
        where = f"rating.{condition}"
        if condition not in CONDITIONS:
            raise fail(where, f"unknown condition (use {', '.join(CONDITIONS)})")
        if (
            not isinstance(values, list)
            or len(values) != 6
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0 for v in values)
        ):
            raise fail(where, "must be six probabilities >= 0, for ratings 0 to 5")
        if not math.isclose(sum(values), 1.0, abs_tol=1e-6):
            raise fail(where, f"probabilities must sum to 1, they sum to {sum(values):.6g}")
        rating[condition] = tuple(float(v) / sum(values) for v in values)

    rt = document.get("rt")
    if not isinstance(rt, dict) or set(rt) != set(RT_BOUNDS):
        raise fail("rt", f"must have exactly {', '.join(RT_BOUNDS)}")
    for key, value in rt.items():
        low, high = RT_BOUNDS[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
            raise fail(f"rt.{key}", f"must be a number from {low:g} to {high:g}, got {value!r}")
    return ObserverModel(name, p_correct, rating, {k: float(v) for k, v in rt.items()}, by_dataset)


def load_model(spec: str) -> ObserverModel:
    """A preset by name, or a model file (TOML)."""
    if spec in PRESETS:
        return model_from_dict(PRESETS[spec], f"preset {spec}")
    path = Path(spec)
    if regular_file_problem(path) == "not found":
        raise InputError(f"--simulate {spec}: neither a preset ({', '.join(PRESETS)}) nor a model file")
    return dataclasses.replace(model_from_dict(load_toml(path, "model file"), str(path)), source=str(path))


def shifted_probability(p: np.ndarray | float, shift: np.ndarray | float) -> np.ndarray:
    """``p`` moved by ``shift`` on the log-odds scale: logistic(logit(p) + shift); 0 and 1 stay."""
    p = np.asarray(p, dtype=float)
    with np.errstate(divide="ignore"):
        return special.expit(special.logit(p) + shift)


def shifted_rating_probabilities(probabilities: tuple[float, ...], shift: float) -> np.ndarray:
    """The probabilities of the ratings 0-5 with the latent rating moved up by ``shift``:
    P(rating <= k) = logistic(logit(P_model(rating <= k)) - shift)."""
    cdf = np.minimum(np.cumsum(probabilities)[:-1], 1.0)
    return np.diff(np.concatenate([[0.0], shifted_probability(cdf, -shift), [1.0]]))


def random_intercepts(seed: list[int], variance_sds: tuple[float, float]) -> tuple[float, float]:
    """One participant's or scene's two intercepts (log odds of correct, latent rating), from ``seed``."""
    rng = np.random.default_rng(seed)
    return tuple(float(sd * z) for sd, z in zip(variance_sds, rng.standard_normal(2), strict=True))


class SimulatedObserver:
    """A :class:`~study.session.trial.Responder` that draws answers from an :class:`ObserverModel`; one per session."""

    simulated = True

    def __init__(self, model: ObserverModel, protocol: Protocol, seed: int = 0, pace_s: float = 0.0) -> None:
        model.check_covers(protocol)
        self.model = model
        self.protocol = protocol
        self.seed = seed
        self.pace_s = pace_s
        variance = protocol.variance
        sds = [(name, getattr(variance, name)) for name in ("participant_sd_logit", "scene_sd_logit",
                                                            "participant_sd_rating", "scene_sd_rating")]
        stated = "".join(f"; {name} {value:g}" for name, value in sds if value)
        self.observer_model = f"{model.name} (seed {seed}{stated})"
        self.clock_s = 0.0

    def present(self, trial: TrialStimulus) -> TrialResponse:
        """Answer one trial; advance the simulated clock by the fixation and the time to the judgment."""
        stream = [self.protocol.seed, SIMULATION_STREAM, self.seed]
        rng = np.random.default_rng(stream + [trial.slot, trial.scene_index])
        variance = self.protocol.variance
        person = random_intercepts(stream + [trial.slot, PARTICIPANT_EFFECT],
                                   (variance.participant_sd_logit, variance.participant_sd_rating))
        scene = random_intercepts(stream + [SCENE_EFFECT, trial.scene_index],
                                  (variance.scene_sd_logit, variance.scene_sd_rating))
        rating_shift, correct_shift = person[1] + scene[1], person[0] + scene[0]
        rating_p = self.model.rating[trial.condition]
        p_correct = self.model.probability_correct(trial.dataset, trial.condition)
        rt = self.model.rt
        if rating_shift:
            rating_p = shifted_rating_probabilities(rating_p, rating_shift)
        rating = int(rng.choice(6, p=rating_p))
        rating_rt = float(rng.lognormal(math.log(rt["rating_median_s"]), rt["rating_sigma"]))
        correct = bool(rng.random() < (shifted_probability(p_correct, correct_shift) if correct_shift else p_correct))
        judgment_rt = rating_rt + float(rng.lognormal(math.log(rt["judgment_median_s"]), rt["judgment_sigma"]))
        answer = trial.nearer_probe if correct else ("green" if trial.nearer_probe == "red" else "red")
        onset = self.clock_s + self.protocol.fixation_s
        self.clock_s = onset + judgment_rt
        if self.pace_s:
            time.sleep(self.pace_s)
        return TrialResponse(
            rating_key=self.protocol.rating_keys[rating],
            rating_rt_s=rating_rt,
            judgment_key=self.protocol.red_key if answer == "red" else self.protocol.green_key,
            judgment_rt_s=judgment_rt,
            onset_s=onset,
            duration_s=min(judgment_rt, self.protocol.max_viewing_s),
            dropped_frames=None,
            display_mode="simulated",
            refresh_hz=None,
        )
