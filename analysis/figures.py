"""The paper's Figs. 8-11 (per-scene means by method) and the conditional accuracy chart, with matplotlib.

- Fig. 8 / Fig. 10: mean stereoscopic-quality score per scene, traditional (or static) vs thaumatrope.
- Fig. 9 / Fig. 11: correct rate of the depth judgment per scene, same pairs.
- Speed-accuracy: correct rate by quantile of the judgment time, per condition.

Each figure is written as PNG and SVG, each under a temporary name, then renamed. A scene with
no trials in a condition has no bar and is marked "n = 0".
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from analysis.data import TrialData
from analysis.tables import SHORT_NAMES, TableSpec, dataset_order
from renderer.output import file_in, write_atomically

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
    """Mean of the table's measure per scene (rows) and condition (columns); NaN where no trials."""
    frame = data.frame.assign(value=data.frame[spec.measure].astype(float))
    means = frame.pivot_table(index="scene", columns="condition", values="value", aggfunc="mean")
    conditions = [c for c in ("traditional", "static", "thaumatrope") if c in spec.conditions]
    return means.reindex(index=scene_order(data.frame), columns=conditions)


def _save(figure: plt.Figure, folder: Path, name: str) -> list[Path]:
    paths = [file_in(folder, f"{name}.png"), file_in(folder, f"{name}.svg")]
    try:
        for path in paths:
            options = {"format": path.suffix[1:], "dpi": 150 if path.suffix == ".png" else None, "bbox_inches": "tight"}
            write_atomically(path, lambda temporary, options=options: figure.savefig(temporary, **options))
    finally:
        plt.close(figure)
    return paths


def paper_figure(data: TrialData, spec: TableSpec, folder: Path) -> list[Path]:
    """Fig. 8, 9, 10 or 11 (the one that goes with ``spec``): grouped bars per scene."""
    means = per_scene_means(data, spec)
    figure, axes = plt.subplots(figsize=(max(4.0, 0.7 * len(means) + 1.5), 3.4))
    width = 0.38
    positions = np.arange(len(means))
    for offset, condition in zip((-width / 2, width / 2), means.columns):
        values = means[condition].to_numpy(dtype=float)
        shown = np.nan_to_num(values * (100 if spec.measure == "correct" else 1))
        axes.bar(positions + offset, shown, width, color=COLOURS[condition], label=LABELS[condition])
        for position, value in zip(positions + offset, values):
            if np.isnan(value):
                axes.text(position, 0.05, "n = 0", rotation=90, ha="center", va="bottom", fontsize=7)
    axes.set_xticks(positions, [s.replace("_", " ") for s in means.index], rotation=45, ha="right")
    if spec.measure == "rating":
        axes.set_ylabel("mean quality score (0-5)")
        axes.set_ylim(0, 5)
    else:
        axes.set_ylabel("correct rate (%)")
        axes.set_ylim(0, 100)
        axes.axhline(50, color="black", linewidth=0.6, linestyle=":")
    simulated = " (SIMULATED)" if data.simulated else ""
    axes.set_title(FIGURE_TITLES[spec.figure] + simulated, fontsize=9)
    axes.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(figure, folder, spec.figure)


def judgment_time(frame: pd.DataFrame) -> pd.Series:
    """Time of the depth judgment itself: from the rating response to the judgment response, seconds."""
    return frame["judgment_rt_s"] - frame["rating_rt_s"]


def conditional_accuracy(data: TrialData, bins: int = 5) -> pd.DataFrame:
    """Correct rate and trials per judgment-time quantile bin (over all trials) and condition."""
    frame = data.frame.assign(judgment_time_s=judgment_time(data.frame))
    if len(frame) == 0:
        return pd.DataFrame(columns=["bin", "condition", "median_time_s", "correct_rate", "trials"])
    bins = max(1, min(bins, frame["judgment_time_s"].nunique()))
    frame["bin"] = pd.qcut(frame["judgment_time_s"].rank(method="first"), bins, labels=False) + 1
    grouped = frame.groupby(["bin", "condition"])
    return grouped.agg(
        median_time_s=("judgment_time_s", "median"), correct_rate=("correct", "mean"), trials=("correct", "size")
    ).reset_index()


def speed_accuracy_figure(data: TrialData, folder: Path, bins: int = 5) -> list[Path]:
    """Conditional accuracy chart: correct rate against the median judgment time of each quantile bin."""
    table = conditional_accuracy(data, bins)
    figure, axes = plt.subplots(figsize=(4.5, 3.2))
    for condition in data.conditions:
        rows = table[table["condition"] == condition]
        axes.plot(rows["median_time_s"], 100 * rows["correct_rate"], marker="o", color=COLOURS[condition],
                  label=LABELS[condition])
    axes.set_xlabel("judgment time, median of the quantile bin (s)")
    axes.set_ylabel("correct rate (%)")
    axes.set_ylim(0, 100)
    axes.axhline(50, color="black", linewidth=0.6, linestyle=":")
    simulated = " (SIMULATED)" if data.simulated else ""
    axes.set_title(f"Conditional accuracy, {data.study}{simulated}", fontsize=9)
    axes.legend(fontsize=7)
    return _save(figure, folder, f"speed_accuracy_{data.study}")


def mean_response_times(data: TrialData) -> pd.DataFrame:
    """Mean rating RT and judgment time per condition, seconds, with trial counts."""
    frame = data.frame.assign(judgment_time_s=judgment_time(data.frame))
    table = frame.groupby("condition").agg(
        trials=("correct", "size"), mean_rating_rt_s=("rating_rt_s", "mean"),
        mean_judgment_time_s=("judgment_time_s", "mean"), correct_rate=("correct", "mean"),
    )
    return table.reindex([c for c in data.conditions if c in table.index]).rename(index=SHORT_NAMES)
