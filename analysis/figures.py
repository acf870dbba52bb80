"""The paper's Figs. 8-11 (per-scene means by method) and the conditional accuracy chart, with matplotlib.

- Fig. 8 / Fig. 10: mean stereoscopic-quality score per scene, traditional (or static) vs thaumatrope.
- Fig. 9 / Fig. 11: correct rate of the depth judgment per scene, same pairs.
- ``<fig>_pooled``: the same per dataset, scenes A and B pooled: the contrast each table's test makes.
- ``ratings_<study>``: the distribution of the 0-5 ratings per dataset and condition (the scale is ordinal).
- Speed-accuracy: correct rate by quantile of the judgment time, per condition.

Every bar and point carries its 95% interval (a mean rating: Student's t interval; a correct
rate: Wilson's score interval) and its n. Each figure is written as PNG and SVG, each under a
temporary name, then renamed; its footer states the data's origin and a stand-in dataset's
scenes are labelled "(stand-in)". A scene with no trials in a condition has no bar and is
marked "n = 0".
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from analysis.data import TrialData
from analysis.stats import mean_interval, rate_interval
from analysis.tables import SHORT_NAMES, TableSpec, dataset_order
from thaumatrope.output import file_in, write_atomically

COLOURS = {"traditional": "#7f7f7f", "static": "#e69f00", "thaumatrope": "#0072b2"}
LABELS = {"traditional": "traditional method", "static": "static combination", "thaumatrope": "thaumatrope (ours)"}
FIGURE_TITLES = {
    "fig8": "Fig. 8: stereoscopic quality, traditional vs thaumatrope",
    "fig9": "Fig. 9: depth judgment, traditional vs thaumatrope",
    "fig10": "Fig. 10: stereoscopic quality, static combination vs thaumatrope",
    "fig11": "Fig. 11: depth judgment, static combination vs thaumatrope",
}


def scene_order(frame: pd.DataFrame) -> list[str]:
    """Scenes by dataset (paper order) then setting."""
    order = {d: i for i, d in enumerate(dataset_order(frame))}
    scenes = frame[["scene", "dataset", "setting"]].drop_duplicates()
    scenes = scenes.assign(rank=scenes["dataset"].map(order)).sort_values(["rank", "setting", "scene"])
    return scenes["scene"].tolist()


def per_scene_means(data: TrialData, spec: TableSpec) -> pd.DataFrame:
    """Mean of the table's measure per scene (rows) and condition (columns), as the figure draws
    it; NaN where no trials."""
    table = summaries(data, spec, "scene")
    means = table.pivot(index="scene", columns="condition", values="mean")
    conditions = [c for c in ("traditional", "static", "thaumatrope") if c in spec.conditions]
    return means.reindex(index=scene_order(data.frame), columns=conditions)


def _subplots(figsize: tuple[float, float]):
    """A figure of one axes on the Agg canvas (no pyplot: nothing process-wide is chosen), and its axes."""
    figure = Figure(figsize=figsize)
    FigureCanvasAgg(figure)
    return figure, figure.subplots()


def _save(figure: Figure, folder: Path, name: str, description: str = "") -> list[Path]:
    """PNG and SVG, ``description`` (the data's origin) in their metadata too, beside the footer."""
    paths = [file_in(folder, f"{name}.png"), file_in(folder, f"{name}.svg")]
    for path in paths:
        options = {"format": path.suffix[1:], "dpi": 150 if path.suffix == ".png" else None, "bbox_inches": "tight",
                   "metadata": {"Description": description} if description else None}
        write_atomically(path, lambda temporary, options=options: figure.savefig(temporary, **options))
    return paths


def _footer(figure: Figure, data: TrialData) -> None:
    """The data's origin under the axes and their tick labels (kept by ``bbox_inches="tight"``)."""
    renderer = figure.canvas.get_renderer()
    bottom = min(axes.get_tightbbox(renderer).y0 for axes in figure.axes) / (figure.dpi * figure.get_figheight())
    figure.text(0.01, bottom - 0.02, textwrap.fill(data.origin, 110), fontsize=6, va="top", ha="left",
                color="#a00000" if data.simulated or data.stand_in_datasets else "black")


def group_summary(values: np.ndarray, measure: str) -> tuple[float, float, float, int]:
    """Mean, 95% interval and n of one bar (blanks left out); NaN without values."""
    values = values[np.isfinite(values)]
    if measure == "rating":
        low, high = mean_interval(values)
    else:
        low, high = rate_interval(int(values.sum()), len(values))
    return (float(values.mean()) if len(values) else math.nan), low, high, len(values)


def summaries(data: TrialData, spec: TableSpec, by: str) -> pd.DataFrame:
    """Per ``by`` (scene or dataset, paper order) and condition: mean, CI95_low, CI95_high, n."""
    order = scene_order(data.frame) if by == "scene" else dataset_order(data.frame)
    conditions = [c for c in ("traditional", "static", "thaumatrope") if c in spec.conditions]
    records = []
    for group in order:
        rows = data.frame[data.frame[by] == group]
        for condition in conditions:
            values = rows.loc[rows["condition"] == condition, spec.measure].astype(float).to_numpy()
            mean, low, high, n = group_summary(values, spec.measure)
            records.append(
                {by: group, "condition": condition, "mean": mean, "CI95_low": low, "CI95_high": high, "n": n}
            )
    return pd.DataFrame(records, columns=[by, "condition", "mean", "CI95_low", "CI95_high", "n"])


def error_bars(values: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """matplotlib's ``yerr`` (2 x n: below, above) of intervals around ``values``, clipped at 0: an
    interval that ends at its value (a Wilson bound of a 100% rate is 0.9999999999999999) has no bar
    on that side, not a negative one."""
    return np.clip(np.vstack([values - low, high - values]), 0, None)


def _bars(axes, table: pd.DataFrame, by: str, spec: TableSpec) -> None:
    """Grouped bars with 95% intervals and n under each bar."""
    groups = list(dict.fromkeys(table[by]))
    positions = np.arange(len(groups))
    width = 0.38
    scale = 100 if spec.measure == "correct" else 1
    conditions = list(dict.fromkeys(table["condition"]))
    for offset, condition in zip((-width / 2, width / 2), conditions):
        rows = table[table["condition"] == condition].set_index(by).reindex(groups)
        means = rows["mean"].to_numpy(dtype=float) * scale
        errors = error_bars(means, rows["CI95_low"].to_numpy(dtype=float) * scale,
                            rows["CI95_high"].to_numpy(dtype=float) * scale)
        axes.bar(positions + offset, np.nan_to_num(means), width, color=COLOURS[condition], label=LABELS[condition])
        shown = np.isfinite(means) & np.isfinite(errors).all(axis=0)
        axes.errorbar((positions + offset)[shown], means[shown], yerr=errors[:, shown], fmt="none", ecolor="black",
                      elinewidth=0.8, capsize=2)
        for position, mean, n in zip(positions + offset, means, rows["n"].astype(int)):
            if np.isnan(mean):
                axes.text(position, 0.05 * scale, "n = 0", rotation=90, ha="center", va="bottom", fontsize=7)
            else:
                axes.annotate(f"{n}", (position, 0), xytext=(0, 2), textcoords="offset points", ha="center",
                              va="bottom", fontsize=5.5, color="white")
    axes.set_xticks(positions, groups, rotation=45, ha="right")
    axes.text(1.01, 0.0, "n per bar\nat its foot", transform=axes.transAxes, fontsize=6, va="bottom")
    if spec.measure == "rating":
        axes.set_ylabel("mean quality score (0-5), 95% CI")
        axes.set_ylim(0, 5)
    else:
        axes.set_ylabel("correct rate (%), 95% CI")
        axes.set_ylim(0, 100)
        axes.axhline(50, color="black", linewidth=0.6, linestyle=":")


def _label(name: str, data: TrialData, dataset_of: dict[str, str]) -> str:
    label = name.replace("_", " ")
    return label + " (stand-in)" if dataset_of.get(name, name) in data.stand_in_datasets else label


def paper_figure(data: TrialData, spec: TableSpec, folder: Path) -> list[Path]:
    """Fig. 8, 9, 10 or 11 (the one that goes with ``spec``): grouped bars per scene, 95% intervals and n."""
    table = summaries(data, spec, "scene")
    dataset_of = dict(zip(data.frame["scene"], data.frame["dataset"]))
    table["scene"] = [_label(s, data, dataset_of) for s in table["scene"]]
    scenes = table["scene"].nunique()
    figure, axes = _subplots(figsize=(max(4.5, 0.75 * scenes + 1.8), 3.6))
    _bars(axes, table, "scene", spec)
    simulated = " (SIMULATED)" if data.simulated else ""
    axes.set_title(FIGURE_TITLES[spec.figure] + simulated, fontsize=9)
    axes.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    _footer(figure, data)
    return _save(figure, folder, spec.figure, description=data.origin)


def pooled_figure(data: TrialData, spec: TableSpec, folder: Path) -> list[Path]:
    """Per dataset, scenes A and B pooled, the two conditions the table's test compares (95% intervals, n)."""
    table = summaries(data, spec, "dataset")
    table["dataset"] = [_label(d, data, {}) for d in table["dataset"]]
    figure, axes = _subplots(figsize=(max(4.5, 0.75 * table["dataset"].nunique() + 1.8), 3.6))
    _bars(axes, table, "dataset", spec)
    simulated = " (SIMULATED)" if data.simulated else ""
    axes.set_title(f"{spec.name.replace('table', 'Table ')}'s contrast: scenes A and B pooled{simulated}", fontsize=9)
    axes.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    _footer(figure, data)
    return _save(figure, folder, f"{spec.figure}_pooled", description=data.origin)


def rating_distribution(data: TrialData) -> pd.DataFrame:
    """Trials per dataset, condition and rating 0-5 (blank ratings left out)."""
    frame = data.frame.dropna(subset=["rating"]).assign(rating=lambda f: f["rating"].astype(int))
    counts = frame.groupby(["dataset", "condition", "rating"]).size()
    index = pd.MultiIndex.from_product([dataset_order(data.frame), list(data.conditions), range(6)],
                                       names=["dataset", "condition", "rating"])
    return counts.reindex(index, fill_value=0).rename("trials").reset_index()


def rating_figure(data: TrialData, folder: Path) -> list[Path]:
    """The share of each rating per dataset and condition, one stacked bar each, n on top."""
    table = rating_distribution(data)
    datasets = list(dict.fromkeys(table["dataset"]))
    figure, axes = _subplots(figsize=(max(4.5, 0.9 * len(datasets) + 2.0), 3.6))
    colours = matplotlib.colormaps["RdYlGn"](np.linspace(0.05, 0.95, 6))
    width = 0.38
    for offset, condition in zip((-width / 2, width / 2), data.conditions):
        rows = table[table["condition"] == condition].pivot(index="dataset", columns="rating", values="trials")
        rows = rows.reindex(datasets)
        totals = rows.sum(axis=1).to_numpy(dtype=float)
        bottom = np.zeros(len(datasets))
        for rating in range(6):
            share = np.divide(rows[rating].to_numpy(dtype=float), totals, out=np.zeros(len(datasets)), where=totals > 0)
            axes.bar(
                np.arange(len(datasets)) + offset,
                100 * share,
                width,
                bottom=100 * bottom,
                color=colours[rating],
                edgecolor="white",
                linewidth=0.3,
                label=f"rating {rating}" if condition == data.conditions[0] else None,
            )
            bottom += share
        for position, total in zip(np.arange(len(datasets)) + offset, totals):
            axes.text(position, 101, f"{SHORT_NAMES[condition]}\n{int(total)}", ha="center", va="bottom", fontsize=5.5)
    axes.set_xticks(np.arange(len(datasets)), [_label(d, data, {}) for d in datasets], rotation=45, ha="right")
    axes.set_ylabel("share of trials (%)")
    axes.set_ylim(0, 118)
    simulated = " (SIMULATED)" if data.simulated else ""
    axes.set_title(f"Ratings 0-5 per dataset, {data.study}{simulated}", fontsize=9)
    axes.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    _footer(figure, data)
    return _save(figure, folder, f"ratings_{data.study}", description=data.origin)


def judgment_time(frame: pd.DataFrame) -> pd.Series:
    """Time of the depth judgment itself: from the rating response to the judgment response, seconds."""
    return frame["judgment_rt_s"] - frame["rating_rt_s"]


def conditional_accuracy(data: TrialData, bins: int = 5) -> pd.DataFrame:
    """Correct rate and trials per judgment-time quantile bin (over all trials) and condition."""
    frame = data.frame.assign(judgment_time_s=judgment_time(data.frame), correct=data.frame["correct"].astype(float))
    frame = frame.dropna(subset=["judgment_time_s", "correct"])
    if len(frame) == 0:
        return pd.DataFrame(
            columns=["bin", "condition", "median_time_s", "correct_rate", "trials", "CI95_low", "CI95_high"]
        )
    bins = max(1, min(bins, frame["judgment_time_s"].nunique()))
    frame["bin"] = pd.qcut(frame["judgment_time_s"].rank(method="first"), bins, labels=False) + 1
    grouped = frame.groupby(["bin", "condition"])
    table = grouped.agg(
        median_time_s=("judgment_time_s", "median"), correct_rate=("correct", "mean"), trials=("correct", "size")
    ).reset_index()
    intervals = [rate_interval(int(round(r * n)), int(n)) for r, n in zip(table["correct_rate"], table["trials"])]
    table["CI95_low"], table["CI95_high"] = [i[0] for i in intervals], [i[1] for i in intervals]
    return table


def speed_accuracy_figure(data: TrialData, folder: Path, bins: int = 5) -> list[Path]:
    """Conditional accuracy chart: correct rate against the median judgment time of each quantile bin."""
    table = conditional_accuracy(data, bins)
    figure, axes = _subplots(figsize=(4.5, 3.2))
    for condition in data.conditions:
        rows = table[table["condition"] == condition]
        rate = 100 * rows["correct_rate"].to_numpy(dtype=float)
        errors = error_bars(rate, 100 * rows["CI95_low"].to_numpy(dtype=float),
                            100 * rows["CI95_high"].to_numpy(dtype=float))
        axes.errorbar(rows["median_time_s"], rate, yerr=errors, marker="o", color=COLOURS[condition], capsize=2,
                      elinewidth=0.8, label=LABELS[condition])
        for time, value, n in zip(rows["median_time_s"], rate, rows["trials"]):
            axes.annotate(f"n={n}", (time, value), xytext=(3, -9), textcoords="offset points", fontsize=5.5,
                          color=COLOURS[condition])
    axes.set_xlabel("judgment time, median of the quantile bin (s)")
    axes.set_ylabel("correct rate (%), 95% CI")
    axes.set_ylim(0, 100)
    axes.axhline(50, color="black", linewidth=0.6, linestyle=":")
    simulated = " (SIMULATED)" if data.simulated else ""
    axes.set_title(f"Conditional accuracy, {data.study}{simulated}", fontsize=9)
    axes.legend(fontsize=7)
    _footer(figure, data)
    return _save(figure, folder, f"speed_accuracy_{data.study}", description=data.origin)


def mean_response_times(data: TrialData) -> pd.DataFrame:
    """Mean (and SD) rating RT and judgment time per condition, seconds, and the correct rate, each
    beside the count of trials it is computed over (blanks left out): ``trials`` (all analysed),
    ``rated_trials``, ``timed_judgments`` (a rating and a judgment time), ``judged_trials``."""
    frame = data.frame.assign(judgment_time_s=judgment_time(data.frame), correct=data.frame["correct"].astype(float))
    table = frame.groupby("condition").agg(
        trials=("condition", "size"),
        rated_trials=("rating_rt_s", "count"), mean_rating_rt_s=("rating_rt_s", "mean"),
        sd_rating_rt_s=("rating_rt_s", "std"),
        timed_judgments=("judgment_time_s", "count"), mean_judgment_time_s=("judgment_time_s", "mean"),
        sd_judgment_time_s=("judgment_time_s", "std"),
        judged_trials=("correct", "count"), correct_rate=("correct", "mean"),
    )
    return table.reindex([c for c in data.conditions if c in table.index]).rename(index=SHORT_NAMES)
