"""``report.html``: one page with the tables, figures, models, counts and provenance of an analysis.

The figures are linked (PNG beside the page). The page says in its first lines when rows come
from simulated participants or when stand-in phantoms replaced missing volumes.
"""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from analysis.data import TrialData
from analysis.figures import scene_order
from analysis.tables import TableSpec
from renderer.output import write_atomically

STYLE = """
body { font-family: sans-serif; max-width: 70em; margin: 1em auto; line-height: 1.4; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: center; }
.warning { background: #fff3cd; border: 2px solid #d39e00; padding: 0.6em; font-weight: bold; }
.changed { background: #f8d7da; }
img { max-width: 100%; }
"""


@dataclass
class StudyResult:
    """What the analysis of one study produced, for the report."""

    data: TrialData
    tables: list[tuple[TableSpec, pd.DataFrame, pd.DataFrame]]  # spec, paper layout, beyond layout
    models: list[tuple[TableSpec, pd.DataFrame, pd.DataFrame]]  # spec, model frame, formatted
    response_times: pd.DataFrame
    figures: list[str] = field(default_factory=list)  # PNG file names in the report's folder


def counts_table(data: TrialData) -> pd.DataFrame:
    """Trials (= participants: one trial per participant and scene) per scene and condition."""
    counts = data.frame.pivot_table(index="scene", columns="condition", values="participant_id", aggfunc="count",
                                    fill_value=0)
    counts = counts.reindex(index=scene_order(data.frame), columns=list(data.conditions), fill_value=0)
    counts.loc["all scenes"] = counts.sum()
    return counts


def _table_html(frame: pd.DataFrame) -> str:
    return frame.to_html(escape=True, border=0, na_rep="-")


def _study_section(result: StudyResult) -> str:
    data = result.data
    frame = data.frame
    status = frame.drop_duplicates("participant_id")["participant_status"].value_counts().to_dict()
    parts = [f"<h2>{html.escape(data.label)}</h2>"]
    if data.simulated:
        parts.append('<p class="warning">These rows come from SIMULATED participants (an observer model), not people.</p>')
    if data.stand_in_datasets:
        parts.append(f'<p class="warning">DRY RUN: procedural stand-in phantoms replaced the volumes of '
                     f'{html.escape(", ".join(data.stand_in_datasets))}.</p>')
    parts.append("<ul>")
    parts.append(f"<li>data: <code>{html.escape(str(data.source))}</code></li>")
    if data.stations:
        parts.append(f"<li>stations: {html.escape(', '.join(data.stations))}</li>")
    parts.append(f"<li>protocol sha256: <code>{html.escape(', '.join(data.protocol_sha256) or '-')}</code></li>")
    parts.append(f"<li>software that ran the trials: {html.escape(', '.join(data.software_versions) or '-')}</li>")
    checks = frame["display_check"].dropna().value_counts().sort_index()
    parts.append("<li>display checks of the trials: "
                 f"{html.escape('; '.join(f'{n} {v}' for v, n in checks.items()) or 'none (no display)')}</li>")
    parts.append(f"<li>participants analysed: {frame['participant_id'].nunique()} "
                 f"({html.escape(', '.join(f'{n} {s}' for s, n in sorted(status.items())) or 'none')}); trials analysed: {len(frame)}</li>")
    excluded = [f"{len(data.bad_rows)} rows failed the trial schema"] if data.bad_rows else []
    if data.withdrawn:
        excluded.append(f"{sum(data.withdrawn.values())} rows of {len(data.withdrawn)} withdrawn participants "
                        f"({', '.join(sorted(data.withdrawn))})")
    parts.append(f"<li>exclusions: {html.escape('; '.join(excluded) or 'none')}</li></ul>")
    if data.bad_rows:
        parts.append("<ul>" + "".join(f"<li>{html.escape(str(b))}</li>" for b in data.bad_rows) + "</ul>")
    parts.append("<h3>Participants and trials per condition and scene</h3>" + _table_html(counts_table(data)))
    for spec, paper, beyond in result.tables:
        parts.append(f"<h3>{spec.name.replace('table', 'Table ')}</h3><p>{html.escape(spec.caption)}</p>")
        parts.append(_table_html(paper))
        parts.append("<p>Beyond the paper: Holm over the datasets, Welch's test, effect sizes with 95% intervals.</p>")
        parts.append(_table_html(beyond))
    for name in result.figures:
        parts.append(f'<p><img src="{html.escape(name)}" alt="{html.escape(name)}"></p>')
    for spec, models, formatted in result.models:
        changed = models[models["conclusion_changes"] != "no"]
        parts.append(f"<h3>Paired test and models for {spec.name.replace('table', 'Table ')}</h3>")
        parts.append(_table_html(formatted))
        if changed.empty:
            parts.append("<p>Neither the paired test nor a model changes a conclusion of the t tests (alpha 0.05).</p>")
        else:
            parts.append('<p class="changed">Changed conclusions: ' + html.escape(
                "; ".join(f"{r.dataset}: {r.conclusion_changes}" for r in changed.itertuples())) + "</p>")
    parts.append("<h3>Speed and accuracy</h3>" + _table_html(result.response_times.round(3)))
    return "\n".join(parts)


def write_report(results: list[StudyResult], path: Path, software_version: str) -> Path:
    """Write the page; return its path."""
    simulated = any(r.data.simulated for r in results)
    title = "thaumatrope analysis" + (" (SIMULATED participants)" if simulated else "")
    body = [f"<h1>{html.escape(title)}</h1>",
            (f"<p>Analysis by thaumatrope {html.escape(software_version)}. Tables follow the paper (Sec. 4): "
             "trial-level independent-samples Student t tests per dataset, scenes A and B pooled. "
             "A cell that says <em>not testable</em> gives the reason.</p>")]
    body += [_study_section(r) for r in results]
    page = (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    return write_atomically(path, page)
