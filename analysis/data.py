"""Trial data for the analysis: a study database (opened read-only) or its CSV export, validated.

Every row is checked against ``data_schema/trial.schema.json`` (and every number must be
finite); a row that fails is left out of the analysis and named (its row number, participant,
scene and the first problem). The types come first; then rows of two studies, or two rows of one
trial (a participant's scene or order position twice), or rows of one scene that name two datasets
or settings, refuse the whole file, as does valid data
without both conditions, or a CSV without a column the schema requires. A reformatted timestamp
(a column nothing reads) keeps its row, and a participant copied under a new ID is warned
(:attr:`TrialData.warnings`). In a CSV only an
empty cell is missing: IDs such as ``NA`` or ``None`` stay text.
A row whose rating is blank keeps its depth judgment, and a row whose judgment (answer,
correctness) is blank keeps its rating: the blank measure's fields (key, value, RT) are NaN
and only that measure's tables leave the trial out (:attr:`TrialData.blank_measures`).
Rows of withdrawn participants (their slot was given back) are kept in the file but left out
of the analysis too, and counted as exclusions. Unfinished (active) participants stay in.

Use: ``load_trials("e1.db").frame.groupby("condition")["correct"].mean()`` (a database or CSV).
"""

from __future__ import annotations

import re
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from analysis.presentation import (
    excluded_by,
    exclusion_rules,
    presentation_table,
    protocol_datasets,
    session_records,
)
from data_schema import Validator, column_types, problem, schema, typed_cell
from study.data.store import StudyStore, read_only_hint
from thaumatrope.errors import InputError, one_line
from thaumatrope.output import SQLITE_MAGIC

TRIAL_SCHEMA = schema("trial")
TRIAL_COLUMNS: tuple[str, ...] = tuple(TRIAL_SCHEMA["properties"])
#: A measure's fields and, for the schema check of a row where that measure is blank, stand-in values.
MEASURE_FIELDS: dict[str, dict[str, object]] = {
    "rating": {"rating_key": "x", "rating": 0, "rating_rt_s": 1.0},
    "correct": {"judgment_key": "x", "answer": "red", "correct": False, "judgment_rt_s": 1.0},
}


@dataclass(frozen=True)
class BadRow:
    """A row that failed the trial schema: where it is and what is wrong."""

    row: int
    participant_id: str
    scene: str
    problem: str

    def __str__(self) -> str:
        return f"row {self.row} (participant {self.participant_id}, scene {self.scene}): {self.problem}"


@dataclass
class TrialData:
    """The valid, included trials of one study, with what was left out and why."""

    source: Path
    frame: pd.DataFrame
    study: str
    conditions: tuple[str, str]
    protocol_sha256: list[str]
    software_versions: list[str]
    simulated: bool
    stand_in_datasets: list[str]
    bad_rows: list[BadRow] = field(default_factory=list)
    withdrawn: dict[str, int] = field(default_factory=dict)
    stations: list[str] = field(default_factory=list)  # of a station's or a merged study database
    observer_models: list[str] = field(default_factory=list)
    #: per measure ("rating", "correct"): the analysed trials whose value is blank
    blank_measures: dict[str, int] = field(default_factory=dict)
    #: trials the protocol's exclusion rules removed, per reason (a trial counts under its first reason)
    excluded: dict[str, int] = field(default_factory=dict)
    #: per session: display mode, refresh, vsync, overrides, display check, dropped frames
    presentation: pd.DataFrame | None = None
    #: the protocol's exclusion rules as applied (empty: none set)
    exclusion_rules: dict[str, object] = field(default_factory=dict)
    #: every dataset of the study, with trials or not: its protocol's ``[datasets]`` and those of
    #: every valid row (also of rows withdrawn or excluded)
    datasets: list[str] = field(default_factory=list)
    #: every scene of the valid rows (also of rows withdrawn or excluded), with its dataset
    scenes: dict[str, str] = field(default_factory=dict)
    #: what the reader says of the data beyond the rows left out: a participant seen twice under two
    #: IDs, a column the statistics do not use that a spreadsheet reformatted
    warnings: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        """The study's name and its two conditions."""
        return f"{self.study} ({' vs '.join(self.conditions)})"

    @property
    def origin(self) -> str:
        """Where the rows come from, in one line that every file of the analysis carries: people or
        SIMULATED participants (with the observer model), and the datasets shown as stand-in
        phantoms (a DRY RUN)."""
        if self.simulated:
            models = ", ".join(self.observer_models) or "unknown"
            who = f"SIMULATED participants (observer model {models}), not people"
        else:
            who = "people (recorded sessions)"
        if self.stand_in_datasets:
            who += (f"; DRY RUN: stand-in phantoms replaced the volumes of {', '.join(self.stand_in_datasets)}"
                    " (their results say nothing about those scans)")
        return f"Data: {self.study}, {who}."


def blank_measures(row: dict) -> list[str]:
    """The measures (``rating``, ``correct``) whose value is blank in ``row``, if not both."""
    blank = [measure for measure in MEASURE_FIELDS if row.get(measure) is None]
    return blank if len(blank) < len(MEASURE_FIELDS) else []


#: Columns no statistic, rule or check of the analysis reads, with a valid stand-in: a cell a
#: spreadsheet reformatted there (a date shown as 01.12.2026 10:00) does not cost its row.
UNUSED_COLUMNS: dict[str, object] = {"started_utc": "2000-01-01T00:00:00Z", "finished_utc": "2000-01-01T00:00:00Z"}
UNUSED_VALIDATORS = {column: Validator(TRIAL_SCHEMA["properties"][column]) for column in UNUSED_COLUMNS}


def validate_rows(records: list[dict], reformatted: dict[str, int] | None = None) -> tuple[list[dict], list[BadRow]]:
    """Schema-checked rows (typed, each with its row number from 1 under ``_row``) and the rows that
    failed. A row with one measure blank is checked with that measure's fields stood in for, and kept
    with them blank. A cell of :data:`UNUSED_COLUMNS` that fails its own check is kept as it is and
    counted per column in ``reformatted``."""
    properties = TRIAL_SCHEMA["properties"]
    good, bad = [], []
    for number, record in enumerate(records, start=1):
        row = {
            name: typed_cell(value, properties[name]) if name in properties else value for name, value in record.items()
        }
        blank = blank_measures(row)
        checked = dict(row)
        for measure in blank:
            checked.update(MEASURE_FIELDS[measure])
        unusable = [c for c in UNUSED_COLUMNS if c in checked and not UNUSED_VALIDATORS[c].is_valid(checked[c])]
        found = problem({**checked, **{c: UNUSED_COLUMNS[c] for c in unusable}}, "trial") or _too_large(checked)
        if found is None:
            for measure in blank:
                row.update(dict.fromkeys(MEASURE_FIELDS[measure]))
            for column in unusable:
                if reformatted is not None:
                    reformatted[column] = reformatted.get(column, 0) + 1
            good.append({**row, "_row": number})
        else:
            bad.append(BadRow(number, str(record.get("participant_id")), str(record.get("scene")), found))
    return good, bad


#: The largest integer a study database stores (SQLite's are 64-bit), and the analysis's arrays hold.
MAX_INTEGER = 2**63 - 1


def _too_large(row: dict) -> str | None:
    """The first integer cell beyond :data:`MAX_INTEGER` either way (the trial schema bounds few of
    them: ``session_id`` 1e+300 types as an integer), as a problem."""
    for name, value in row.items():
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_INTEGER:
            digits = str(abs(value))
            sign = "-" * (value < 0)
            shown = str(value) if len(digits) <= 24 else f"{sign}{digits[0]}.{digits[1:4]}e+{len(digits) - 1}"
            return f"{name}: {shown} is beyond the 64-bit integers a study database stores"
    return None


def refuse_mixed_studies(records: list[dict], path: Path) -> None:
    """Refuse rows of more than one study in one file, naming the ``study`` column's values."""
    studies = sorted({str(r["study"]) for r in records if r.get("study") is not None})
    if len(studies) > 1:
        shown = ", ".join(studies[:5]) + (", ..." if len(studies) > 5 else "")
        raise InputError(f"{path}: rows of {len(studies)} studies (column study: {shown}); "
                         "analyse one study per file (a merged station database, or one export each)")


def refuse_duplicates(rows: list[dict], path: Path) -> None:
    """Refuse two valid rows of one trial (a participant's scene, or order position, twice among the
    trials or among the practice trials), named by their row numbers (``_row``). The rows are typed
    (:func:`validate_rows` first), so a value the schema does not know fails as itself, not as a repeat."""
    for column in ("scene", "order_position"):
        seen: dict[tuple, int] = {}
        for row in rows:
            key = (str(row["participant_id"]), bool(row.get("practice")), str(row[column]))
            if key in seen:
                raise InputError(
                    f"{path}: "
                    f"rows {seen[key]} and {row['_row']} are both participant {key[0]}'s "
                    f"{'practice ' if key[1] else ''}{column} {key[2]}: "
                    "a participant has one trial per scene and position (rows repeated?)"
                )
            seen[key] = row["_row"]


def refuse_mixed_scenes(rows: list[dict], path: Path) -> None:
    """Refuse a scene whose valid rows name two datasets or two settings (a cell edited by hand), named by
    the first two rows that differ (``_row``): every table and figure groups a scene under its one
    dataset and setting."""
    for column in ("dataset", "setting"):
        first: dict[str, dict] = {}
        for row in rows:
            seen = first.setdefault(str(row["scene"]), row)
            if str(seen[column]) != str(row[column]):
                raise InputError(
                    f"{path}: rows {seen['_row']} and {row['_row']} show scene {row['scene']} with {column} "
                    f"{seen[column]!r} and {row[column]!r}: a scene is of one dataset in one setting (a cell edited?)"
                )


#: What makes two participants' rows one person's: the same slot and session, and per trial the same
#: scene, position, times and answers.
SAME_PERSON_COLUMNS = ("slot", "session_id", "order_position", "scene", "started_utc", "finished_utc", "onset_s",
                       "rating", "rating_rt_s", "answer", "judgment_rt_s")


def repeated_participants(frame: pd.DataFrame) -> list[str]:
    """One line per group of participant IDs whose rows are the same person's (see
    :data:`SAME_PERSON_COLUMNS`): a session entered twice, or copied under a new ID."""
    groups: dict[tuple, list[str]] = {}
    for participant, rows in frame.groupby("participant_id", sort=True):
        trials = rows[list(SAME_PERSON_COLUMNS)].astype(str).sort_values(["order_position", "scene"])
        groups.setdefault(tuple(map(tuple, trials.to_numpy())), []).append(str(participant))
    return [
        f"participants {', '.join(ids)} have the same slot, session, trial times and answers "
        f"({len(frame[frame['participant_id'] == ids[0]])} trials each): one person entered {len(ids)} times? "
        "All are analysed; remove the copies if so"
        for ids in groups.values() if len(ids) > 1
    ]


def _read_database(path: Path) -> tuple[list[dict], dict[str, str], dict]:
    """Trial records, participant statuses and the study row (with the protocol's text and the
    presentation records) of a study database, opened read-only and checked as every command
    opens one (:meth:`StudyStore.open`)."""
    store = StudyStore.open(path, read_only=True)
    try:
        records = store.trial_rows()
        status = {p["participant_id"]: p["status"] for p in store.participant_rows()}
        study = {
            "study": store.name,
            "conditions": store.conditions,
            "simulated": store.simulated,
            "stations": [f"{r['station']} (slots {r['first_slot']}-{r['last_slot']})" for r in store.station_rows()],
            "protocol_text": store.connection.execute("SELECT protocol_text FROM study").fetchone()[0],
            "sessions": session_records(store),
        }
    except sqlite3.Error as error:  # locked, or an I/O error after the open
        raise InputError(one_line(f"{path}: cannot read the study database ({error}){read_only_hint(path)}")) from None
    finally:
        store.close()
    return records, status, study


REQUIRED_CSV_COLUMNS = ("participant_id", "scene", "condition")
DELIMITERS = {",": "comma", ";": "semicolon", "\t": "tab"}
DECIMAL_COMMA = re.compile(r"\s*[-+]?[0-9]+,[0-9]+([eE][-+]?[0-9]+)?\s*")
SPREADSHEET_BOOLEANS = {"TRUE": "true", "FALSE": "false"}


def csv_delimiter(path: Path) -> str:
    """The delimiter whose split of the header line holds the trial columns: a comma, or the
    semicolon (or tab) a spreadsheet saves in locales with a decimal comma; InputError naming
    the delimiter the header seems to use otherwise."""
    try:
        with path.open(encoding="utf-8-sig", newline="") as handle:
            header = handle.readline()
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(one_line(f"{path}: not a readable CSV of trials ({error})")) from None
    for delimiter in DELIMITERS:
        names = [name.strip().strip('"') for name in header.rstrip("\r\n").split(delimiter)]
        if all(column in names for column in REQUIRED_CSV_COLUMNS):
            return delimiter
    found = max(DELIMITERS, key=header.count)
    missing = [c for c in REQUIRED_CSV_COLUMNS if c not in header]
    raise InputError(
        f"{path}: not a trial export (no column {', '.join(missing) or ', '.join(REQUIRED_CSV_COLUMNS)}"
        + (f"; its header splits on the {DELIMITERS[found]} ({found!r}) into {header.count(found) + 1} fields"
           if header.count(found) else "") + ")"
    )


def spreadsheet_cell(value: object, spec: dict, decimal_comma: bool) -> object:
    """A cell as a spreadsheet saved it, in the export's form: TRUE/FALSE as true/false and, in a
    semicolon CSV, a decimal comma as a point (only in number columns)."""
    if not isinstance(value, str):
        return value
    types = column_types(spec)
    if "boolean" in types and value.strip() in SPREADSHEET_BOOLEANS:
        return SPREADSHEET_BOOLEANS[value.strip()]
    if decimal_comma and {"number", "integer"} & set(types) and DECIMAL_COMMA.fullmatch(value):
        return value.replace(",", ".")
    return value


def _read_csv(path: Path) -> tuple[list[dict], dict[str, str]]:
    """Trial records and participant statuses of a CSV export, or of the CSV a spreadsheet saved
    from it (semicolons and decimal commas, TRUE/FALSE)."""
    delimiter = csv_delimiter(path)
    try:
        # Only an empty cell is missing: IDs such as NA, nan, null or None stay text.
        table = pd.read_csv(path, sep=delimiter, dtype=object, keep_default_na=False, na_values=[""],
                            encoding="utf-8-sig")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise InputError(one_line(f"{path}: not a readable CSV of trials ({error})")) from None
    table.columns = [str(c).strip() for c in table.columns]
    missing = [c for c in TRIAL_SCHEMA["required"] if c not in table.columns]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise InputError(f"{path}: no column {shown}: a trial export has every trial column (a missing column "
                         "is not a column of blank cells; export again with `thaumatrope export --csv`)")
    properties = TRIAL_SCHEMA["properties"]
    for column in table.columns:
        if column in properties:
            table[column] = [spreadsheet_cell(v, properties[column], delimiter != ",") for v in table[column]]
    status: dict[str, str] = {}
    if "participant_status" in table.columns:
        status = dict(zip(table["participant_id"], table["participant_status"]))
        table = table.drop(columns="participant_status")
    records = [{k: (None if v is pd.NA else v) for k, v in r.items()} for r in table.to_dict(orient="records")]
    return records, status


def load_trials(path: str | Path, protocol_text: str | None = None) -> TrialData:
    """Load and validate the trials of a study database (``.db``, ``.sqlite``) or CSV export.

    The exclusion rules are those of the protocol the database holds, or of ``protocol_text``
    (a CSV holds none; given, it wins)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        with path.open("rb") as handle:
            is_sqlite = handle.read(len(SQLITE_MAGIC)) == SQLITE_MAGIC
    except OSError as error:
        raise InputError(f"{path}: cannot read ({error.strerror or error})") from None
    study: dict = {}
    if is_sqlite:
        records, status, study = _read_database(path)
    else:
        records, status = _read_csv(path)
    reformatted: dict[str, int] = {}
    good, bad = validate_rows(records, reformatted)
    refuse_mixed_studies(good, path)
    refuse_duplicates(good, path)
    refuse_mixed_scenes(good, path)
    frame = pd.DataFrame(good, columns=list(TRIAL_COLUMNS))
    frame["participant_status"] = frame["participant_id"].map(status).fillna("unknown")
    withdrawn_rows = frame[frame["participant_status"] == "withdrawn"]
    withdrawn = withdrawn_rows.groupby("participant_id").size().to_dict()
    frame = frame[frame["participant_status"] != "withdrawn"].reset_index(drop=True)
    protocol = protocol_text or study.get("protocol_text")
    rules = exclusion_rules(protocol, str(path))
    warnings = [f"{column} of {count} row{'s' * (count != 1)} not in the export's form (a spreadsheet reformatted "
                "it?): kept, the analysis does not use it" for column, count in reformatted.items()]
    warnings += repeated_participants(frame)
    presentation = presentation_table(frame, study.get("sessions", {}))
    reasons = excluded_by(frame, presentation, rules)
    excluded = reasons[reasons != ""].value_counts().to_dict()
    frame = frame[reasons == ""].reset_index(drop=True)
    found = tuple(sorted(frame["condition"].unique(), key=lambda c: (c == "thaumatrope", c)))
    conditions = study.get("conditions") or found
    if len(found) != 2 or set(found) != set(conditions):  # a database names its conditions; its rows must hold both
        raise InputError(
            f"{path}: the analysis compares two conditions; "
            f"the data has {len(found)} ({', '.join(found) or 'no valid rows'})"
            + (f"; the study compares {' and '.join(conditions)}" if set(found) - set(conditions) else "")
            + (f"; {len(bad)} rows failed the checks, the first: {bad[0]}" if bad else "")
        )
    return TrialData(
        source=path,
        frame=frame,
        study=study.get("study") or (frame["study"].iloc[0] if len(frame) else path.stem),
        conditions=tuple(conditions),
        protocol_sha256=sorted(frame["protocol_sha256"].unique()),
        software_versions=sorted(frame["software_version"].unique()),
        simulated=bool(study.get("simulated", False) or frame["simulated"].any()),
        stand_in_datasets=sorted(frame.loc[frame["stand_in"].astype(bool), "dataset"].unique()),
        bad_rows=bad,
        withdrawn=withdrawn,
        stations=study.get("stations", []),
        observer_models=sorted(frame["observer_model"].dropna().astype(str).unique()),
        blank_measures={m: int(frame[m].isna().sum()) for m in MEASURE_FIELDS},
        excluded={str(k): int(v) for k, v in excluded.items()},
        presentation=presentation,
        exclusion_rules=rules,
        datasets=sorted(protocol_datasets(protocol) | {str(r["dataset"]) for r in good}),
        scenes={str(r["scene"]): str(r["dataset"]) for r in good},
        warnings=warnings,
    )
