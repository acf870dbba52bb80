"""``report.html``: one page with the tables, figures, models, counts and provenance of an analysis.

The page is one self-contained file (the PNG figures embedded as base64 data), so it can be
mailed. It says in its first lines when rows come from simulated participants or when stand-in
phantoms replaced missing volumes, and each study's section carries its presentation (per
session: display mode, refresh, vsync, overrides, display check, dropped frames) and every
trial left out, counted with its reason.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from analysis.data import TrialData
from analysis.figures import scene_order
from analysis.presentation import quoted, rules_text
from analysis.tables import BEYOND_CAPTION, TableSpec, mark_stand_ins
from thaumatrope.output import write_atomically

STYLE = """
body { font-family: sans-serif; max-width: 70em; margin: 1em auto; line-height: 1.4; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: center; }
.warning { background: #fff3cd; border: 2px solid #d39e00; padding: 0.6em; font-weight: bold; }
.changed { background: #f8d7da; }
img { max-width: 100%; }
.origin { font-weight: bold; }
"""


@dataclass
class StudyResult:
    """What the analysis of one study produced, for the report."""

    data: TrialData
    tables: list[tuple[TableSpec, pd.DataFrame, pd.DataFrame]]  # spec, paper layout, beyond layout
    models: list[tuple[TableSpec, pd.DataFrame, pd.DataFrame]]  # spec, model frame, formatted
    response_times: pd.DataFrame
    figures: list[str] = field(default_factory=list)  # PNG file names in the report's folder
    left_out: dict[str, str] = field(default_factory=dict)  # table name -> what it left out
    #: spec, model across datasets (analysis.models.across_datasets_frame), formatted, caption
    across: list[tuple[TableSpec, pd.DataFrame, pd.DataFrame, str]] = field(default_factory=list)


def counts_table(data: TrialData) -> pd.DataFrame:
    """Trials (= participants: one trial per participant and scene) per condition (rows) and scene
    (columns, so that the table stays two rows high); a scene of rows that were all left out has
    its column, with 0."""
    counts = data.frame.pivot_table(index="scene", columns="condition", values="participant_id", aggfunc="count",
                                    fill_value=0)
    present = scene_order(data.frame)
    scenes = present + sorted(set(data.scenes) - set(present), key=lambda s: (data.scenes[s], s))
    counts = counts.reindex(index=scenes, columns=list(data.conditions), fill_value=0)
    counts.loc["all scenes"] = counts.sum()
    counts = counts.T
    counts.index.name = counts.columns.name = None  # one header row
    return counts


def presentation_html(data: TrialData) -> str:
    """The presentation section: per session how its trials were shown, and the exclusions."""
    table = data.presentation
    parts = ["<h3>Presentation</h3>"]
    if table is None or table.empty:
        parts.append("<p>No session records.</p>")
    elif (table["display_mode"] == "simulated").all():
        parts.append(f"<p>All {len(table)} sessions simulated: no display, no refresh, no dropped frames.</p>")
    else:
        shown = table.dropna(axis="columns", how="all")  # pauses, where the rows have no such column
        shown = shown.rename(columns={"dropped_percent": "dropped %", "refresh_hz": "measured Hz",
                                      "required_hz": "required Hz"}).round({"measured Hz": 1, "dropped %": 2})
        parts.append(shown.astype(object).where(shown.notna(), "-").to_html(escape=True, border=0, index=False))
    return "\n".join(parts)


def figure_html(folder: Path, name: str) -> str:
    """A PNG of ``folder`` as an embedded image."""
    encoded = base64.b64encode((folder / name).read_bytes()).decode("ascii")
    return f'<p><img src="data:image/png;base64,{encoded}" alt="{html.escape(name)}"></p>'


def _table_html(frame: pd.DataFrame) -> str:
    return frame.to_html(escape=True, border=0, na_rep="-")


def _study_section(result: StudyResult, folder: Path) -> str:
    data = result.data
    frame = data.frame
    status = frame.drop_duplicates("participant_id")["participant_status"].value_counts().to_dict()
    flagged = data.simulated or data.stand_in_datasets
    parts = [f"<h2>{html.escape(data.label)}</h2>",
             f'<p class="{"warning" if flagged else "origin"}">{html.escape(data.origin)}</p>']
    parts.append("<ul>")
    parts.append(f"<li>data: <code>{html.escape(str(data.source))}</code></li>")
    if data.stations:
        parts.append(f"<li>stations: {html.escape(', '.join(data.stations))}</li>")
    parts.append(f"<li>protocol sha256: <code>{html.escape(', '.join(data.protocol_sha256) or '-')}</code></li>")
    parts.append(f"<li>software that ran the trials: {html.escape(', '.join(data.software_versions) or '-')}</li>")
    checks = frame["display_check"].dropna().value_counts().sort_index()
    parts.append("<li>display checks of the trials: "
                 f"{html.escape('; '.join(f'{n} {quoted(v)}' for v, n in checks.items()) or 'none (no display)')}</li>")
    parts.append(
        f"<li>participants analysed: {frame['participant_id'].nunique()} "
        f"({html.escape(', '.join(f'{n} {s}' for s, n in sorted(status.items())) or 'none')}); "
        f"trials analysed: {len(frame)}</li>"
    )
    excluded = [f"{len(data.bad_rows)} rows failed the trial schema"] if data.bad_rows else []
    if data.withdrawn:
        excluded.append(f"{sum(data.withdrawn.values())} rows of {len(data.withdrawn)} withdrawn participants "
                        f"({', '.join(sorted(data.withdrawn))})")
    excluded += [f"{count} trials: {reason}" for reason, count in sorted(data.excluded.items())]
    blank = [
        f"{n} without a {'rating' if m == 'rating' else 'depth judgment'}" for m, n in data.blank_measures.items() if n
    ]
    parts.append(f"<li>exclusions ({html.escape(rules_text(data.exclusion_rules))}): "
                 f"{html.escape('; '.join(excluded) or 'none')}</li>")
    if blank:
        parts.append(f"<li>trials kept with one measure blank: {html.escape('; '.join(blank))} "
                     "(each left out of its own tables only)</li>")
    parts.append("</ul>")
    if data.bad_rows:
        parts.append("<ul>" + "".join(f"<li>{html.escape(str(b))}</li>" for b in data.bad_rows) + "</ul>")
    if data.warnings:
        parts.append('<ul class="warning">' + "".join(f"<li>{html.escape(w)}</li>" for w in data.warnings) + "</ul>")
    parts.append("<h3>Trials per condition and scene</h3>" + _table_html(counts_table(data)))
    without = [d for d in data.datasets if d not in set(data.frame["dataset"])]
    if without:
        parts.append(f"<p>No trials: {html.escape(', '.join(without))} (every trial left out, or none run); "
                     "the tables show them as such.</p>")
    for spec, paper, beyond in result.tables:
        parts.append(f"<h3>{spec.name.replace('table', 'Table ')}</h3><p>{html.escape(spec.caption)}</p>")
        parts.append(_table_html(mark_stand_ins(paper, data.stand_in_datasets)))
        parts.append(f"<p>{html.escape(result.left_out.get(spec.name, ''))}</p>")
        parts.append(f"<p>{html.escape(BEYOND_CAPTION)}</p>")
        parts.append(_table_html(mark_stand_ins(beyond, data.stand_in_datasets)))
    parts.append(presentation_html(data))
    for name in result.figures:
        parts.append(figure_html(folder, name))
    for spec, models, formatted in result.models:
        changed = models[models["conclusion_changes"] != "no"]
        parts.append(f"<h3>Paired test and models for {spec.name.replace('table', 'Table ')}</h3>")
        parts.append(_table_html(mark_stand_ins(formatted, data.stand_in_datasets)))
        if changed.empty:
            parts.append("<p>Neither the paired test nor a model changes a conclusion of the t tests (alpha 0.05).</p>")
        else:
            parts.append('<p class="changed">Changed conclusions: ' + html.escape(
                "; ".join(f"{r.dataset}: {r.conclusion_changes}" for r in changed.itertuples())) + "</p>")
    for spec, _, formatted, caption in result.across:
        parts.append(f"<h3>One model across datasets for {spec.name.replace('table', 'Table ')}</h3>")
        parts.append(f"<p>{html.escape(caption)}</p>" + _table_html(formatted))
    parts.append("<h3>Speed and accuracy</h3>"
                 + result.response_times.round(3).reset_index().to_html(escape=True, border=0, na_rep="-", index=False))
    return "\n".join(parts)


def write_report(results: list[StudyResult], path: Path, software_version: str) -> Path:
    """Write the page; return its path."""
    simulated = any(r.data.simulated for r in results)
    title = "thaumatrope analysis" + (" (SIMULATED participants)" if simulated else "")
    body = [f"<h1>{html.escape(title)}</h1>",
            (f"<p>Analysis by thaumatrope {html.escape(software_version)}. Tables follow the paper (Sec. 4): "
             "trial-level independent-samples Student t tests per dataset, scenes A and B pooled. "
             "A cell that says <em>not testable</em> gives the reason.</p>")]
    body += [_study_section(r, path.parent) for r in results]
    page = (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    return write_atomically(path, page)
