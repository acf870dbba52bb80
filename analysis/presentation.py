"""How the trials were presented, per session, and the protocol's exclusion rules applied to them.

Per session (participant and session ID) the table holds the display mode and refresh rate of
its trial rows (measured at the session's start), the refresh its dropped frames count against
(``required_hz``: the protocol's ``timing.eye_hz``, twice that frame-sequential), and, for a
session a window presented (the ``presentation_sessions`` table the presenter writes into the
study database), whether vsync held, the overrides taken, the display
check's verdict and the flip statistics. Simulated sessions show no display ("simulated").
Optional trial columns are used where the rows carry them (pauses, a display-check verdict
per row, a practice flag): a per-row ``display_check`` verdict wins over the session's
record, a ``pauses`` column is summed. Practice trials are never analysed: each is left out
as "practice trial", before any rule.

The rules come from the protocol's ``[exclusions]`` table (``data_schema/protocol.schema.json``)::

    [exclusions]
    max_dropped_frames = 2           # a trial with more dropped frames is left out
    failed_display_check = true      # sessions whose display check was skipped or did not pass
    refresh_override = true          # sessions run with --override-refresh (refresh or vsync refused)

A protocol without the table excludes nothing but practice trials. Each trial left out counts
under the first rule (in the order above) that removes it. A display check passes when its
verdict is ``PASSED``, also ``PASSED (refresh overridden at R Hz)``: the override is
``refresh_override``'s to exclude. ``refresh_override`` reads the verdict each row carries
(which says "refresh overridden" after any override) as well as a database's presentation
record, so a database and its CSV export leave out the same sessions.
"""

from __future__ import annotations

import json
import tomllib

import pandas as pd

from data_schema import Validator, schema
from study.data.store import StudyStore
from thaumatrope.errors import InputError

#: What a display-check verdict says when the session's refresh was overridden (study.presentation.display_check).
OVERRIDDEN = "refresh overridden"
RULE_ORDER = ("max_dropped_frames", "failed_display_check", "refresh_override")
DEFAULT_RULES: dict[str, object] = {}
PRESENTATION_COLUMNS = ("participant_id", "session_id", "trials", "display_mode", "refresh_hz", "required_hz", "vsync",
                        "overrides", "display_check", "dropped_frames", "frames", "dropped_percent", "pauses")


def exclusion_rules(protocol_text: str | None, source: str) -> dict[str, object]:
    """The ``[exclusions]`` of a protocol's text, over the defaults (InputError naming ``source`` if invalid)."""
    if not protocol_text:
        return dict(DEFAULT_RULES)
    try:
        document = tomllib.loads(protocol_text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(f"{source}: the protocol it holds is not TOML ({error})") from None
    rules = document.get("exclusions", {})
    errors = list(Validator(schema("protocol")["properties"]["exclusions"]).iter_errors(rules))
    if errors:
        where = ".".join(map(str, errors[0].absolute_path))
        raise InputError(f"{source}: protocol exclusions{'.' + where if where else ''}: {errors[0].message}")
    return {**DEFAULT_RULES, **rules}


def session_records(store: StudyStore) -> dict[tuple[str, int], dict]:
    """``presentation_sessions`` by (participant, session): refresh, overrides, frame statistics ({} if none)."""
    records = {}
    for participant, session, refresh, overrides, stats in store.presentation_sessions():
        records[(participant, int(session))] = {
            "refresh": json.loads(refresh or "{}"), "overrides": json.loads(overrides or "{}"),
            "frame_stats": json.loads(stats or "{}"),
        }
    return records


def _check_verdict(session: dict | None, rows: pd.DataFrame) -> str:
    """passed, skipped, failed, or "none (simulated)" without a display."""
    if "display_check" in rows.columns and rows["display_check"].notna().any():
        return str(rows["display_check"].dropna().iloc[0])
    if session is None:
        return "none (simulated)" if rows["simulated"].astype(bool).all() else "not recorded"
    check = session["overrides"].get("display_check")
    if check is None:
        return "not recorded"
    return "skipped" if check == "skipped" else "passed"


def presentation_table(frame: pd.DataFrame, sessions: dict[tuple[str, int], dict]) -> pd.DataFrame:
    """One row per session: how its trials were shown (see the module docstring)."""
    records = []
    for (participant, session_id), rows in frame.groupby(["participant_id", "session_id"], sort=False):
        session = sessions.get((participant, int(session_id)))
        refresh = session["refresh"] if session else {}
        overrides = {k: v for k, v in (session["overrides"] if session else {}).items() if k != "display_check"}
        dropped = pd.to_numeric(rows["dropped_frames"], errors="coerce")
        frames = session["frame_stats"].get("frames") if session else None
        period = session["frame_stats"].get("period_s") if session else None
        total_dropped = int(dropped.sum()) if dropped.notna().any() else None
        pause_column = "pauses" if "pauses" in rows.columns else None
        records.append({
            "participant_id": participant,
            "session_id": int(session_id),
            "trials": len(rows),
            "display_mode": ", ".join(sorted(set(rows["display_mode"].astype(str)))),
            "refresh_hz": float(pd.to_numeric(rows["refresh_hz"], errors="coerce").mean()),
            "required_hz": round(1 / period, 3) if period else None,  # what the drops count against
            "vsync": "-" if "vsync" not in refresh else ("yes" if refresh["vsync"] else "NO"),
            "overrides": "; ".join(f"{k}: {v}" for k, v in overrides.items()) or "none",
            "display_check": _check_verdict(session, rows),
            "dropped_frames": total_dropped,
            "frames": frames,
            "dropped_percent": 100 * total_dropped / frames if total_dropped is not None and frames else None,
            "pauses": int(pd.to_numeric(rows[pause_column], errors="coerce").sum()) if pause_column else None,
        })
    return pd.DataFrame(records, columns=list(PRESENTATION_COLUMNS))


def excluded_by(frame: pd.DataFrame, presentation: pd.DataFrame, rules: dict[str, object]) -> pd.Series:
    """Per trial, the first rule that leaves it out ("" where none does)."""
    reason = pd.Series("", index=frame.index, dtype=object)
    keys = list(zip(frame["participant_id"], frame["session_id"].astype(int)))
    by_session = presentation.set_index(["participant_id", "session_id"]) if len(presentation) else None

    def session_value(column: str) -> pd.Series:
        if by_session is None:
            return pd.Series([None] * len(frame), index=frame.index)
        return pd.Series([by_session.loc[key, column] if key in by_session.index else None for key in keys],
                         index=frame.index)

    conditions = []
    if "practice" in frame.columns:
        conditions.append((frame["practice"].fillna(False).astype(bool), "practice trial"))
    if rules.get("max_dropped_frames") is not None:
        limit = int(rules["max_dropped_frames"])
        dropped = pd.to_numeric(frame["dropped_frames"], errors="coerce")
        conditions.append((dropped > limit, f"more than {limit} dropped frames"))
    if rules.get("failed_display_check"):
        verdict = session_value("display_check").astype(str)
        failed = ~(verdict.str.lower().str.startswith("passed") | verdict.isin(["none (simulated)", "None"]))
        conditions.append((failed, "session's display check did not pass (" + verdict.map(quoted) + ")"))
    if rules.get("refresh_override"):
        overrides = session_value("overrides").astype(str)
        verdict = session_value("display_check").astype(str)
        overridden = overrides.str.contains("refresh", regex=False) | verdict.str.contains(OVERRIDDEN, regex=False)
        conditions.append((overridden, "session ran with --override-refresh"))
    for mask, why in conditions:
        take = mask.fillna(False).astype(bool) & (reason == "")
        reason[take] = why[take] if isinstance(why, pd.Series) else why
    return reason


def protocol_datasets(protocol_text: str | None) -> set[str]:
    """The datasets a protocol's ``[datasets]`` table names (none without a protocol or the table)."""
    if not protocol_text:
        return set()
    try:
        return set(tomllib.loads(protocol_text).get("datasets", {}))
    except tomllib.TOMLDecodeError:
        return set()


def rules_text(rules: dict[str, object]) -> str:
    """The rules in words, for the report and the table notes."""
    parts = ["practice trials"]
    if rules.get("max_dropped_frames") is not None:
        parts.append(f"trials with more than {rules['max_dropped_frames']} dropped frames")
    if rules.get("failed_display_check"):
        parts.append("sessions whose display check did not pass")
    if rules.get("refresh_override"):
        parts.append("sessions run with --override-refresh")
    return "excluded by the protocol: " + ", ".join(parts)


def quoted(verdict: str) -> str:
    """A verdict as it reads inside a sentence whose parts ";" separates: in quotes where it holds
    a ";" or "," of its own (``skipped; refresh overridden in this run at 52.7 Hz``)."""
    return f'"{verdict}"' if ";" in verdict or "," in verdict else verdict


def presentation_line(table: pd.DataFrame | None) -> str:
    """The presentation of a study in one sentence, for the table notes."""
    if table is None or table.empty:
        return "Presentation: no session records."
    if (table["display_mode"] == "simulated").all():
        return f"Presentation: {len(table)} simulated sessions, no display."
    refresh, required = table["refresh_hz"].dropna(), table["required_hz"].dropna()
    low, high = (f"{refresh.min():.0f}", f"{refresh.max():.0f}") if len(refresh) else ("", "")
    parts = [f"{len(table)} sessions, {', '.join(sorted(set(table['display_mode'])))}"
             + (f" at {low if low == high else f'{low}-{high}'} Hz measured" if len(refresh) else "")
             + (f" ({'/'.join(f'{r:g}' for r in sorted(set(required)))} Hz required)" if len(required) else "")]
    if (table["vsync"] == "NO").any():
        parts.append(f"{int((table['vsync'] == 'NO').sum())} with vsync off")
    if (table["overrides"] != "none").any():
        parts.append(f"{int((table['overrides'] != 'none').sum())} with overrides")
    verdicts = table["display_check"].value_counts()
    parts.append("display check " + ", ".join(f"{n} {quoted(v)}" for v, n in verdicts.items()))
    dropped = table["dropped_frames"].dropna()
    if len(dropped):
        against = " (against the required refresh)" if len(required) else ""
        parts.append(f"{int(dropped.sum())} dropped frames{against}")
    return "Presentation: " + "; ".join(parts) + "."
