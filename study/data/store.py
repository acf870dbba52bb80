"""The study database: one SQLite file per study (WAL), one transaction per finished trial.

Tables: ``study`` (one row: the protocol's text, its scene files and hash, the seed, whether
the study is simulated), ``assignments`` (the whole design, slot x position -> scene and
condition, recorded when the study is created), ``participants`` (pseudonymous IDs and the
slot each holds), ``sessions`` (one per run of a participant; a resumed participant has
several) and ``trials`` (one row per finished trial, one column per property of
``data_schema/trial.schema.json``, each row validated against it before the INSERT; practice
trials are rows with ``practice`` set, numbered apart from the trials); and ``stations``,
``slot_transfers`` and ``station_participants`` for a study run on several laptops: a station's
database records its block of slots and allocates only those, a merged study
(``study/data/merge.py``) records every station and each participant's station; and, once a
person's session has run, the window presenter's ``presentation_sessions``,
``presentation_trials``, ``pause_events``, ``session_clocks`` and ``key_events``
(:data:`PRESENTATION_TABLES`), written through the methods here like every other table.

Crash safety: the database is created under a temporary name and linked into place only when
complete; every trial is one transaction (``synchronous = FULL``), so a killed session loses
at most the trial it was showing. Allocating a slot is one ``BEGIN IMMEDIATE`` transaction and
a partial unique index allows one non-withdrawn participant per slot. Nothing is ever
overwritten: a finished participant is refused, and a withdrawn one (whose slot the
experimenter gave back) keeps their rows, marked.

An existing file is checked before anything is written to it: the SQLite header and size, an
integrity check, the tables this version writes, and (by the caller) the protocol hash. A file
that fails is reported in one line and left untouched.
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from data_schema import schema, typed_cell, validate
from study.design.assignment import Assignment, balance_problems, design
from study.design.protocol import Protocol
from thaumatrope.errors import InputError, one_line
from thaumatrope.output import SQLITE_MAGIC, remove_stale, staging_name

#: Version of the table layout below; a database of another layout is refused.
STORE_FORMAT = 1
PARTICIPANT_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
TRIAL_PROPERTIES: dict[str, dict] = schema("trial")["properties"]
TRIAL_COLUMNS: tuple[str, ...] = tuple(TRIAL_PROPERTIES)
STUDY_NAME = re.compile(TRIAL_PROPERTIES["study"]["pattern"].removeprefix("^").removesuffix("$"))

TABLES = """
CREATE TABLE study (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    store_format INTEGER NOT NULL,
    name TEXT NOT NULL,
    title TEXT NOT NULL,
    protocol_path TEXT NOT NULL,
    protocol_text TEXT NOT NULL,
    scene_files TEXT NOT NULL,
    protocol_sha256 TEXT NOT NULL,
    seed INTEGER NOT NULL,
    participants INTEGER NOT NULL,
    conditions TEXT NOT NULL,
    simulated INTEGER NOT NULL,
    software_version TEXT NOT NULL,
    created_utc TEXT NOT NULL
);
CREATE TABLE assignments (
    slot INTEGER NOT NULL,
    position INTEGER NOT NULL,
    scene TEXT NOT NULL,
    dataset TEXT NOT NULL,
    setting TEXT NOT NULL,
    condition TEXT NOT NULL,
    PRIMARY KEY (slot, position),
    UNIQUE (slot, scene)
);
CREATE TABLE participants (
    participant_id TEXT PRIMARY KEY,
    slot INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('active', 'finished', 'withdrawn')),
    simulated INTEGER NOT NULL,
    enrolled_utc TEXT NOT NULL,
    finished_utc TEXT,
    withdrawn_utc TEXT
);
CREATE UNIQUE INDEX one_participant_per_slot ON participants (slot) WHERE status != 'withdrawn';
CREATE TABLE sessions (
    session_id INTEGER PRIMARY KEY AUTOINCREMENT,
    participant_id TEXT NOT NULL REFERENCES participants (participant_id),
    started_utc TEXT NOT NULL,
    ended_utc TEXT,
    outcome TEXT CHECK (outcome IN ('finished', 'interrupted')),
    software_version TEXT NOT NULL,
    responder TEXT NOT NULL,
    stand_in_datasets TEXT NOT NULL
);
"""
REQUIRED_TABLES = ("study", "assignments", "participants", "sessions", "trials")
#: A station's block, the slots handed from one station to another, and (in a merged study) each
#: participant's station. A station's own database has one ``stations`` row with ``merged_utc``
#: null; a merged study one row per station merged; a single-database study none.
STATION_TABLES = """
CREATE TABLE stations (
    station TEXT PRIMARY KEY,
    first_slot INTEGER NOT NULL,
    last_slot INTEGER NOT NULL,
    created_utc TEXT NOT NULL,
    merged_utc TEXT
);
CREATE TABLE slot_transfers (
    slot INTEGER NOT NULL,
    from_station TEXT NOT NULL,
    to_station TEXT NOT NULL,
    recorded_by TEXT NOT NULL,
    transferred_utc TEXT NOT NULL,
    PRIMARY KEY (slot, recorded_by)
);
CREATE TABLE station_participants (
    participant_id TEXT PRIMARY KEY,
    station TEXT NOT NULL
)
"""
#: A station's database refuses, in SQL too, a participant on a slot outside its block (unless handed to it).
STATION_TRIGGER = """
CREATE TRIGGER slot_in_station_block BEFORE INSERT ON participants
WHEN NOT (
    (NEW.slot BETWEEN (SELECT first_slot FROM stations) AND (SELECT last_slot FROM stations)
     AND NEW.slot NOT IN (SELECT slot FROM slot_transfers WHERE from_station = (SELECT station FROM stations)))
    OR NEW.slot IN (SELECT slot FROM slot_transfers WHERE to_station = (SELECT station FROM stations))
)
BEGIN SELECT RAISE(ABORT, 'slot outside this station''s block'); END
"""
#: The window presenter's records (:mod:`study.presentation.presenter`), made when a person's
#: session first runs: what a trial row has no column for (ignored keys, each trial's flip
#: intervals, the session's interval statistics, the refresh measurement, any override), the
#: experimenter's Escape dialogs, each session's zero (``session_clocks``: what ``onset_s`` counts
#: from, in UTC and on the monotonic clock) and every key press (``key_events``). A simulated study
#: has none of them.
PRESENTATION_TABLES = """
CREATE TABLE IF NOT EXISTS presentation_sessions (
    session_id INTEGER PRIMARY KEY,
    participant_id TEXT NOT NULL,
    display_mode TEXT NOT NULL,
    machine TEXT NOT NULL,
    refresh TEXT NOT NULL,
    overrides TEXT NOT NULL,
    outcome TEXT,
    frame_stats TEXT,
    updated_utc TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS presentation_trials (
    participant_id TEXT NOT NULL,
    order_position INTEGER NOT NULL,
    practice INTEGER NOT NULL,
    session_id INTEGER NOT NULL,
    ignored_early INTEGER NOT NULL,
    ignored_repeat INTEGER NOT NULL,
    ignored_unmapped INTEGER NOT NULL,
    frame_stats TEXT NOT NULL,
    flip_intervals TEXT NOT NULL,
    PRIMARY KEY (participant_id, practice, order_position, session_id)
);
CREATE TABLE IF NOT EXISTS pause_events (
    participant_id TEXT NOT NULL,
    session_id INTEGER NOT NULL,
    order_position INTEGER,
    practice INTEGER,
    screen TEXT NOT NULL,
    onset_s REAL,
    shown_s REAL NOT NULL,
    dialog_s REAL NOT NULL,
    outcome TEXT NOT NULL,
    recorded_utc TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS session_clocks (
    session_id INTEGER PRIMARY KEY,
    participant_id TEXT NOT NULL,
    zero TEXT NOT NULL,
    zero_utc TEXT NOT NULL,
    zero_monotonic_s REAL NOT NULL,
    zero_flip_clock_s REAL NOT NULL,
    key_backend TEXT NOT NULL,
    key_clock TEXT NOT NULL,
    lsl_source_id TEXT,
    lsl_offset_s REAL
);
CREATE TABLE IF NOT EXISTS key_events (
    participant_id TEXT NOT NULL,
    session_id INTEGER NOT NULL,
    order_position INTEGER,
    practice INTEGER,
    screen TEXT NOT NULL,
    key TEXT NOT NULL,
    onset_s REAL,
    monotonic_s REAL NOT NULL,
    fate TEXT NOT NULL
);
"""
#: Session IDs of a station start at ``first_slot * SESSION_ID_SPACING + 1``: unique across the
#: stations of a study (their blocks start at different slots), so merged rows keep them.
SESSION_ID_SPACING = 1_000_000
STATION_NAME = re.compile(r"[A-Za-z0-9_-]{1,32}")


@dataclass(frozen=True)
class Station:
    """A station of a study: its name and block of slots ``first_slot .. last_slot``."""

    name: str
    first_slot: int
    last_slot: int

    def describe(self) -> str:
        """``station lab-a (slots 0-11)``."""
        return f"station {self.name} (slots {self.first_slot}-{self.last_slot})"


def check_station_name(name: str) -> str:
    """``name`` if it can name a station (``[A-Za-z0-9_-]{1,32}``), else InputError."""
    if not STATION_NAME.fullmatch(name):
        raise InputError(f"station name {name!r} refused: use 1 to 32 letters, digits, '_' or '-'")
    return name


#: SQLite's primary result codes of a write the disk refused: full, an I/O error, a quota or size limit.
DISK_ERRORS = frozenset({sqlite3.SQLITE_FULL, sqlite3.SQLITE_IOERR})


def _remove_database_files(path: Path) -> None:
    """Remove ``path`` and the ``-wal``, ``-shm`` and ``-journal`` files SQLite keeps beside it."""
    for name in (path.name, *(path.name + s for s in ("-wal", "-shm", "-journal"))):
        try:
            path.with_name(name).unlink(missing_ok=True)
        except OSError:
            pass


def utc_now() -> str:
    """The current time, UTC, ISO 8601 with milliseconds and a ``Z``."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


def check_participant_id(participant_id: str) -> str:
    """``participant_id`` if it is a pseudonymous ID (``[A-Za-z0-9_-]{1,32}``), else InputError."""
    if not PARTICIPANT_ID.fullmatch(participant_id):
        raise InputError(
            f"participant ID {participant_id!r} refused: use 1 to 32 letters, "
            "digits, '_' or '-' (a pseudonym, never a name)"
        )
    return participant_id


def _column_type(spec: dict) -> tuple[str, bool]:
    """SQLite type of a trial property, and whether it may be null."""
    types = spec.get("type", "string")
    types = [types] if isinstance(types, str) else list(types)
    nullable = "null" in types
    kind = next(t for t in types if t != "null")
    return {"string": "TEXT", "integer": "INTEGER", "number": "REAL", "boolean": "INTEGER"}[kind], nullable


def trials_table_sql() -> str:
    """``CREATE TABLE trials``: one column per trial property, in the schema's order."""
    columns = []
    for name, spec in TRIAL_PROPERTIES.items():
        sql_type, nullable = _column_type(spec)
        columns.append(f"    {name} {sql_type}{'' if nullable else ' NOT NULL'}")
    keys = "    UNIQUE (participant_id, practice, scene),\n    UNIQUE (participant_id, practice, order_position)"
    return "CREATE TABLE trials (\n    trial_id INTEGER PRIMARY KEY,\n" + ",\n".join(columns) + ",\n" + keys + "\n);"


BOOLEAN_COLUMNS = frozenset(n for n, s in TRIAL_PROPERTIES.items() if s.get("type") == "boolean")


class NotNew(InputError):
    """A participant ID meant to be new is already in the study (another process took it)."""


@dataclass(frozen=True)
class Enrolment:
    """A participant's place in the study for one session: slot, plan, and trials already written."""

    participant_id: str
    slot: int
    session_id: int
    plan: list[Assignment]
    done_positions: frozenset[int]

    @property
    def remaining(self) -> list[Assignment]:
        """The planned trials not yet written, in order."""
        return [a for a in self.plan if a.position not in self.done_positions]


def _wal_holds_pages(path: Path) -> bool:
    """True when a ``-wal`` file beside ``path`` holds frames (more than its 32-byte header)."""
    try:
        return path.with_name(path.name + "-wal").stat().st_size > 32
    except OSError:
        return False


def _check_file(path: Path) -> None:
    """Refuse a file that is not a whole SQLite database, reading its header only.

    The header's page count may run ahead of the file's size while pages are still in the
    ``-wal`` file: a checkpoint writes page 1 (the count) before the pages that extend the
    file, and one stopped by a full disk leaves it so. SQLite reads such a database whole from
    the WAL, so it is accepted when a ``-wal`` file holds frames; otherwise the header and size
    are read once more (a checkpoint that just ended removes the WAL after the pages are in
    place) before a database is called truncated.
    """
    for attempt in range(3):
        size, header = _read_header(path)
        if not _truncated(path, size, header) or _wal_holds_pages(path):
            return
        time.sleep(0.02 * (attempt + 1))
    page_count = int.from_bytes(header[28:32], "big")
    raise InputError(f"{path}: truncated SQLite database ({size} bytes of {page_count * _page_size(header)})")


def _page_size(header: bytes) -> int:
    page_size = int.from_bytes(header[16:18], "big")
    return 65536 if page_size == 1 else page_size


def _read_header(path: Path) -> tuple[int, bytes]:
    """The size and the first 100 bytes of ``path``, checked to be an SQLite file of whole pages."""
    try:
        size = path.stat().st_size
        with path.open("rb") as handle:
            header = handle.read(100)
    except OSError as error:
        raise InputError(one_line(f"{path}: cannot read the study database ({error})")) from None
    if size == 0:
        raise InputError(f"{path}: is empty, not a thaumatrope study database")
    if size < 100 or header[:16] != SQLITE_MAGIC:
        raise InputError(f"{path}: not an SQLite database (not a thaumatrope study database)")
    page_size = _page_size(header)
    if page_size < 512 or page_size & (page_size - 1) or size % page_size:
        raise InputError(
            f"{path}: damaged SQLite database (size {size} is not a whole number of {page_size}-byte pages)"
        )
    return size, header


def _truncated(path: Path, size: int, header: bytes) -> bool:
    """The header's page count (where valid: its change counter is current) exceeds the file."""
    page_count = int.from_bytes(header[28:32], "big")
    return bool(page_count) and header[24:28] == header[92:96] and size < page_count * _page_size(header)


def _check_study_row(path: Path, connection: sqlite3.Connection) -> None:
    """Refuse a study row edited outside thaumatrope where its values steer what is done: the
    name (it becomes part of file names) and the slot count (every slot is listed); and
    participant rows whose ID, slot or status no command could have written."""
    name, participants = connection.execute("SELECT name, participants FROM study").fetchone()
    if not isinstance(name, str) or not STUDY_NAME.fullmatch(name):
        raise InputError(
            one_line(
                f"{path}: damaged study table: "
                f"the study name {str(name)[:80]!r} is not 1 to 64 letters, digits, '_' or '-'"
            )
        )
    most = schema("protocol")["properties"]["participants"]["maximum"]
    if not isinstance(participants, int) or not 1 <= participants <= most:
        raise InputError(
            f"{path}: damaged study table: {str(participants)[:40]} participant slots (a protocol has 1 to {most})"
        )
    rows = connection.execute("SELECT rowid, participant_id, slot, status FROM participants ORDER BY rowid")
    for number, (_, participant_id, slot, status) in enumerate(rows, start=1):
        if not isinstance(participant_id, str) or not PARTICIPANT_ID.fullmatch(participant_id):
            problem = f"participant ID {str(participant_id)[:40]!r} is not 1 to 32 letters, digits, '_' or '-'"
        elif not isinstance(slot, int) or not 0 <= slot < participants:
            problem = f"slot {str(slot)[:40]} of participant {participant_id} is not one of the {participants} slots"
        elif status not in ("active", "finished", "withdrawn"):
            problem = (
                f"status {str(status)[:40]!r} of participant {participant_id} is not active, finished or withdrawn"
            )
        else:
            continue
        raise InputError(f"{path}: damaged participants table: row {number}: {problem}")


#: The longest protocol or scene text a study row may hold, bytes (a protocol file's own limit).
MAX_STORED_TEXT = 4 * 1024 * 1024


def _check_stored_texts(path: Path, connection: sqlite3.Connection) -> None:
    """Refuse stored protocol and scene texts no command could have written: not text (a blob),
    longer than :data:`MAX_STORED_TEXT`, nested deeper than a platform file is (measured before
    any parser runs), not TOML or JSON."""
    import tomllib

    from thaumatrope.inputs import MAX_DEPTH, check_nesting

    protocol_text, scene_files, conditions = connection.execute(
        "SELECT protocol_text, scene_files, conditions FROM study"
    ).fetchone()
    for column, value, comments in (("protocol_text", protocol_text, True), ("scene_files", scene_files, False),
                                    ("conditions", conditions, False)):
        where = f"{path}: damaged study table: {column}"
        if not isinstance(value, str):
            raise InputError(f"{where} is {type(value).__name__}, not text")
        if len(value) > MAX_STORED_TEXT:
            raise InputError(f"{where} is longer than {MAX_STORED_TEXT // (1024 * 1024)} MiB")
        check_nesting(value, where, comments=comments, limit=MAX_DEPTH)
        try:
            parsed = tomllib.loads(value) if comments else json.loads(value)
        except (ValueError, RecursionError) as error:  # TOMLDecodeError is a ValueError
            kind = "TOML" if comments else "JSON"
            raise InputError(one_line(f"{where} is not {kind} ({str(error)[:120]})")) from None
        if column == "scene_files" and not isinstance(parsed, dict):
            raise InputError(f"{where} is not a JSON object of scene texts")
        if column == "conditions" and not (
            isinstance(parsed, list) and len(parsed) == 2 and all(isinstance(c, str) for c in parsed)
        ):
            raise InputError(f"{where} is not a JSON list of two conditions")


def _check_station_tables(path: Path, connection: sqlite3.Connection, participants: int) -> None:
    """Refuse station bookkeeping no command could have written: a station table missing beside
    the others, a station name that is not one, a block that is not ``0 <= first <= last`` within
    the study's slots, a slot transfer outside them; each cell's type checked too. A station's own
    database has one row with ``merged_utc`` null, a merged study rows with it set."""
    tables = {r[0] for r in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    present = [t for t in ("stations", "slot_transfers", "station_participants") if t in tables]
    if not present:
        return
    if missing := [t for t in ("stations", "slot_transfers", "station_participants") if t not in tables]:
        raise InputError(f"{path}: damaged station tables: {', '.join(present)} without {', '.join(missing)}")

    def refuse(table: str, number: int, problem: str) -> None:
        raise InputError(one_line(f"{path}: damaged {table} table: row {number}: {problem}"))

    def name_ok(value: object) -> bool:
        return isinstance(value, str) and bool(STATION_NAME.fullmatch(value))

    def slot_ok(value: object) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < participants

    rows = connection.execute(
        "SELECT station, first_slot, last_slot, created_utc, merged_utc FROM stations"
    ).fetchall()
    merged_flags = set()
    for number, (name, first, last, created, merged) in enumerate(rows, start=1):
        if not name_ok(name):
            refuse("stations", number, f"station name {str(name)[:40]!r} is not 1 to 32 letters, digits, '_' or '-'")
        if not slot_ok(first) or not slot_ok(last) or first > last:
            refuse(
                "stations", number,
                f"station {name}'s block {str(first)[:24]}-{str(last)[:24]} is not slots a-b with "
                f"0 <= a <= b <= {participants - 1} (the study has {participants} slots)",
            )
        if not isinstance(created, str) or not (merged is None or isinstance(merged, str)):
            refuse("stations", number, f"station {name}'s created_utc or merged_utc is not a time")
        merged_flags.add(merged is None)
    if (merged_flags == {True} and len(rows) > 1) or len(merged_flags) > 1:
        raise InputError(f"{path}: damaged stations table: a station's database holds one station, a merged study "
                         "only merged ones")
    rows = connection.execute("SELECT slot, from_station, to_station, recorded_by, transferred_utc FROM slot_transfers")
    for number, (slot, source, target, by, when) in enumerate(rows, start=1):
        if not slot_ok(slot):
            refuse("slot_transfers", number, f"slot {str(slot)[:24]} is not one of the {participants} slots")
        if not all(name_ok(v) for v in (source, target, by)) or not isinstance(when, str):
            refuse("slot_transfers", number, "a station name or the time is not one a command writes")
    rows = connection.execute("SELECT participant_id, station FROM station_participants")
    for number, (participant, station) in enumerate(rows, start=1):
        if not isinstance(participant, str) or not PARTICIPANT_ID.fullmatch(participant) or not name_ok(station):
            refuse("station_participants", number, "a participant ID or station name is not one a command writes")


def _quoted_error(error: Exception, limit: int = 200) -> str:
    """A library's message as quoted in an error line: at most ``limit`` characters (SQLite's
    decoding error quotes the damaged cell, which may be a whole protocol)."""
    text = one_line(error)
    return text if len(text) <= limit else text[:limit] + "..."


def connect_read_only(path: Path) -> sqlite3.Connection:
    """A connection that never writes the database (analyze, export, listing slots).

    Where the file and its folder can be written it is an ordinary connection made
    ``query_only``: the last connection to close removes the WAL database's ``-wal`` and
    ``-shm`` files, which a ``mode=ro`` reader would leave beside the study. Elsewhere it is
    ``mode=ro``, and ``immutable`` when no ``-wal`` file shows a writer at work (a read-only
    reader of a WAL database must otherwise make the ``-shm`` file, which a read-only folder
    refuses).
    """
    path = Path(path).resolve()
    # as_uri() percent-encodes '#', '?' and '%', which a raw "file:" URI would misread
    if os.access(path, os.W_OK) and os.access(path.parent, os.W_OK):
        connection = sqlite3.connect(path.as_uri() + "?mode=rw", uri=True, isolation_level=None, timeout=30.0)
        connection.execute("PRAGMA query_only = ON")
        return connection
    uri = path.as_uri() + "?mode=ro"
    if not path.with_name(path.name + "-wal").exists():
        uri += "&immutable=1"
    return sqlite3.connect(uri, uri=True, isolation_level=None, timeout=30.0)


def read_only_hint(path: Path) -> str:
    """Why a database that fails to open may be unreadable here: '' or '; ...' to append."""
    path = Path(path)
    if not os.access(path.parent, os.W_OK) and path.with_name(path.name + "-wal").exists():
        return ("; its folder is read-only and a -wal file lies beside it, which SQLite cannot read there: "
                "copy the database with its -wal file into a writable folder")
    return ""


class StudyStore:
    """An open, checked study database."""

    def __init__(self, path: Path, connection: sqlite3.Connection) -> None:
        self.path = path
        self.connection = connection
        row = connection.execute(
            "SELECT name, title, protocol_sha256, seed, participants, conditions, simulated, created_utc FROM study"
        ).fetchone()
        (
            self.name,
            self.title,
            self.protocol_sha256,
            self.seed,
            self.participants,
            conditions,
            simulated,
            self.created_utc,
        ) = row
        self.conditions = tuple(json.loads(conditions))
        self.simulated = bool(simulated)
        tables = {r[0] for r in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        stations = connection.execute(
            "SELECT station, first_slot, last_slot, merged_utc FROM stations ORDER BY first_slot"
        ).fetchall() if "stations" in tables else []
        #: This database's own station (None: a single-database or a merged study).
        self.station = Station(*stations[0][:3]) if len(stations) == 1 and stations[0][3] is None else None
        #: Whether this is a merged study (``thaumatrope merge``): never run, only read.
        self.merged = any(row[3] is not None for row in stations)

    # ------------------------------------------------------------------ opening

    @classmethod
    def open(cls, path: str | Path, read_only: bool = False) -> StudyStore:
        """Open an existing study database, checked (nothing is written to a file that fails).

        ``read_only`` (export, listing slots) opens it with :func:`connect_read_only`, which
        works in a read-only folder too; otherwise the file and its folder must be writable.
        """
        path = Path(path)
        if not path.is_file():
            if os.path.islink(path):
                target = os.readlink(path)
                raise InputError(one_line(f"{path}: is a symbolic link to {target[:200]}, which does not exist "
                                          "(or is a link loop): no study database there"))
            raise InputError(f"{path}: no such study database")
        _check_file(path)
        if not read_only and not os.access(path.parent, os.W_OK | os.X_OK):
            raise InputError(
                f"{path}: cannot write to the study database: its folder {path.parent} is read-only "
                "(SQLite keeps its -wal and -shm files beside the database)"
            )
        if not read_only and not os.access(path, os.W_OK):
            raise InputError(f"{path}: cannot write to the study database: the file is read-only")
        connection = None
        try:
            connection = (
                connect_read_only(path) if read_only else sqlite3.connect(path, isolation_level=None, timeout=30.0)
            )
            check = connection.execute("PRAGMA quick_check").fetchall()
            if check != [("ok",)]:
                raise InputError(one_line(f"{path}: damaged SQLite database ({check[0][0]})"))
            tables = {r[0] for r in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if missing := [t for t in REQUIRED_TABLES if t not in tables]:
                raise InputError(f"{path}: not a thaumatrope study database (no table {', '.join(missing)})")
            rows = connection.execute("SELECT store_format FROM study").fetchall()
            if len(rows) != 1 or rows[0][0] != STORE_FORMAT:
                raise InputError(
                    f"{path}: study table of another thaumatrope version (store format "
                    f"{rows[0][0] if rows else 'missing'}, this version reads {STORE_FORMAT})"
                )
            _check_study_row(path, connection)
            _check_stored_texts(path, connection)
            _check_station_tables(path, connection, connection.execute("SELECT participants FROM study").fetchone()[0])
            columns = tuple(r[1] for r in connection.execute("PRAGMA table_info(trials)"))
            if columns != ("trial_id", *TRIAL_COLUMNS):
                raise InputError(
                    f"{path}: "
                    "trials table of another thaumatrope version (columns differ from data_schema/trial.schema.json)"
                )
            connection.execute("PRAGMA synchronous = FULL")
            connection.execute("PRAGMA foreign_keys = ON")
            return cls(path, connection)
        except (sqlite3.Error, ValueError, TypeError) as error:
            if connection is not None:
                connection.close()
            raise InputError(
                f"{path}: not a readable thaumatrope study database ({_quoted_error(error)}){read_only_hint(path)}"
            ) from None
        except InputError:
            if connection is not None:
                connection.close()
            raise

    @classmethod
    def create(
        cls,
        path: str | Path,
        protocol: Protocol,
        simulated: bool,
        software_version: str,
        station: Station | None = None,
    ) -> StudyStore:
        """Create the database of ``protocol`` (design recorded) atomically; open it if another process just did.

        With ``station`` it is that station's database: it allocates only the slots of the
        station's block, and its session IDs start at ``first_slot * SESSION_ID_SPACING + 1``.
        """
        path = Path(path)
        if not path.parent.is_dir():
            raise InputError(f"{path}: folder {path.parent} does not exist")
        plan = design(protocol)
        if problems := balance_problems(protocol, plan):
            raise InputError(f"{protocol.path}: the design is not balanced: {problems[0]}")
        remove_stale(path)  # what a killed creation left: its staging file and journals
        staging = staging_name(path, "creating")
        try:
            _remove_database_files(staging)
            connection = sqlite3.connect(staging, isolation_level=None)
        except (OSError, sqlite3.Error) as error:
            _remove_database_files(staging)
            raise InputError(one_line(f"{path}: cannot create the study database ({error})")) from None
        try:
            cls._fill(connection, protocol, plan, simulated, software_version, station)
            connection.close()
            try:
                os.link(staging, path)
            except FileExistsError:
                pass  # created meanwhile by another process: open and check that one
        except (OSError, sqlite3.Error) as error:  # a full disk, most often: nothing is left behind
            raise InputError(
                one_line(f"{path}: cannot create the study database ({error}); nothing was written")
            ) from None
        finally:
            connection.close()
            _remove_database_files(staging)
        return cls.open(path)

    @staticmethod
    def _fill(
        connection: sqlite3.Connection,
        protocol: Protocol,
        plan: list[list[Assignment]],
        simulated: bool,
        software_version: str,
        station: Station | None,
    ) -> None:
        """Write the tables, the study row and the design into a new database, in one transaction."""
        try:
            connection.execute("BEGIN")
            # executescript() would commit at once: the statements run one by one inside BEGIN
            for statement in (TABLES + trials_table_sql() + ";" + STATION_TABLES).split(";"):
                if statement.strip():
                    connection.execute(statement)
            if station is not None:
                connection.execute(STATION_TRIGGER)
                connection.execute(
                    "INSERT INTO stations VALUES (?, ?, ?, ?, NULL)",
                    (station.name, station.first_slot, station.last_slot, utc_now()),
                )
                connection.execute(
                    "INSERT INTO sqlite_sequence (name, seq) VALUES ('sessions', ?)",
                    (station.first_slot * SESSION_ID_SPACING,),
                )
            connection.execute(
                "INSERT INTO study VALUES (1, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    STORE_FORMAT,
                    protocol.name,
                    protocol.title,
                    str(protocol.path),
                    protocol.text,
                    json.dumps(protocol.scene_texts),
                    protocol.sha256,
                    protocol.seed,
                    protocol.participants,
                    json.dumps(protocol.conditions),
                    int(simulated),
                    software_version,
                    utc_now(),
                ),
            )
            connection.executemany(
                "INSERT INTO assignments VALUES (?, ?, ?, ?, ?, ?)",
                [(a.slot, a.position, a.scene, a.dataset, a.setting, a.condition) for trials in plan for a in trials],
            )
            connection.execute("COMMIT")
        except BaseException:
            if connection.in_transaction:
                connection.execute("ROLLBACK")
            raise
        # WAL only now that every page is in the file: the staging file is linked into place
        # after this connection closes, and a checkpoint failing at the close (a full disk)
        # would otherwise leave pages in a -wal file that the link does not take along.
        if connection.execute("PRAGMA journal_mode = WAL").fetchone()[0] != "wal":
            raise sqlite3.OperationalError("the database could not be switched to WAL")

    def close(self) -> None:
        """Close the connection."""
        self.connection.close()

    def check_protocol(self, protocol: Protocol) -> None:
        """Refuse a protocol other than the one this study was created with."""
        if protocol.sha256 != self.protocol_sha256:
            raise InputError(
                f"{self.path}: holds study {self.name!r} of another protocol (sha256 {self.protocol_sha256[:12]}...), "
                f"not {protocol.path} (sha256 {protocol.sha256[:12]}...); use another --data file"
            )

    def check_simulated(self, simulated: bool) -> None:
        """Refuse to mix simulated participants and people in one database."""
        if simulated != self.simulated:
            held = "simulated participants" if self.simulated else "people"
            raise InputError(
                f"{self.path}: holds {held}; "
                "simulated participants and people never share a database: use another --data file"
            )

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` ... ``COMMIT``; ``ROLLBACK`` on any exception. A full disk (or an
        I/O error) is one :class:`InputError`: the transactions committed before stay whole."""
        try:
            self.connection.execute("BEGIN IMMEDIATE")
            try:
                yield self.connection
            except BaseException:
                if self.connection.in_transaction:  # SQLite may have rolled back already (a full disk)
                    self.connection.execute("ROLLBACK")
                raise
            self.connection.execute("COMMIT")
        except sqlite3.OperationalError as error:
            if getattr(error, "sqlite_errorcode", None) is None or error.sqlite_errorcode & 0xFF not in DISK_ERRORS:
                raise
            if self.connection.in_transaction:
                try:
                    self.connection.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
            raise InputError(
                one_line(
                    f"{self.path}: cannot write to the study database ({error}); every trial finished before is kept: "
                    "free space and run the same command to resume"
                )
            ) from None

    # ------------------------------------------------------------------ participants

    def plan(self, slot: int) -> list[Assignment]:
        """The recorded trials of ``slot``, in order."""
        rows = self.connection.execute(
            "SELECT slot, position, scene, dataset, setting, "
            "condition FROM assignments WHERE slot = ? ORDER BY position",
            (slot,),
        ).fetchall()
        return [Assignment(*row) for row in rows]

    def check_can_run(self, participant_id: str) -> None:
        """Raise if ``participant_id`` cannot run now: finished, withdrawn, or new with no slot free."""
        row = self.connection.execute(
            "SELECT slot, status FROM participants WHERE participant_id = ?", (participant_id,)
        ).fetchone()
        self._refuse(participant_id, row)

    def _refuse(self, participant_id: str, row: tuple[int, str] | None) -> None:
        if self.merged:
            raise InputError(
                f"{self.path}: is a merged study (thaumatrope merge): "
                "run participants at their station, then merge again"
            )
        if row is None and not self.free_slots() and self.station is not None:
            raise InputError(
                f"{self.path}: all slots of {self.station.describe()} of study {self.name!r} are taken; "
                "give back an aborted participant's slot with `thaumatrope slots DB --give-back ID`"
            )
        if row is None and not self.free_slots():
            raise InputError(
                f"{self.path}: all {self.participants} slots of study {self.name!r} are taken; "
                "give back an aborted participant's slot with `thaumatrope slots DB --give-back ID`"
            )
        if row is not None and row[1] == "finished":
            raise InputError(
                f"{self.path}: participant {participant_id} has finished (slot {row[0]}); "
                "a finished participant is never run again"
            )
        if row is not None and row[1] == "withdrawn":
            raise InputError(
                f"{self.path}: participant {participant_id} was withdrawn (slot {row[0]} given back); "
                "run them with a new ID"
            )

    def enrol(
        self,
        participant_id: str,
        responder: str,
        stand_in_datasets: list[str],
        software_version: str,
        new: bool = False,
    ) -> Enrolment:
        """Allocate a slot to a new participant, or resume an interrupted one; start a session.

        One transaction: the lowest free slot (never allocated, or given back) goes to a new
        ID. A finished participant is refused, as is a withdrawn one. With ``new`` an ID the
        study already knows (another process enrolled it a moment ago) raises :class:`NotNew`.
        """
        check_participant_id(participant_id)
        with self._transaction() as db:
            row = db.execute(
                "SELECT slot, status FROM participants WHERE participant_id = ?", (participant_id,)
            ).fetchone()
            if new and (row is not None or not self.free_slots()):
                raise NotNew(f"{self.path}: participant {participant_id} is already enrolled, or no slot is free")
            self._refuse(participant_id, row)
            if row is None:
                slot = self.free_slots()[0]
                db.execute(
                    "INSERT INTO participants (participant_id, slot, status, "
                    "simulated, enrolled_utc) VALUES (?, ?, 'active', ?, ?)",
                    (participant_id, slot, int(self.simulated), utc_now()),
                )
            else:
                slot = row[0]
            db.execute(
                "UPDATE sessions SET outcome = 'interrupted' WHERE participant_id = ? AND outcome IS NULL",
                (participant_id,),
            )
            cursor = db.execute(
                "INSERT INTO sessions (participant_id, started_utc, software_version, "
                "responder, stand_in_datasets) VALUES (?, ?, ?, ?, ?)",
                (participant_id, utc_now(), software_version, responder, json.dumps(stand_in_datasets)),
            )
            done = frozenset(
                r[0]
                for r in db.execute(
                    "SELECT order_position FROM trials WHERE participant_id = ? AND practice = 0", (participant_id,)
                )
            )
        return Enrolment(participant_id, slot, cursor.lastrowid, self.plan(slot), done)

    def record_trial(self, row: dict, last: bool) -> None:
        """Write one finished trial (validated against the trial schema) in one transaction.

        With ``last``, the participant is marked finished and the session ended in the same
        transaction.
        """
        validate(row, "trial", f"trial {row.get('order_position')} of participant {row.get('participant_id')}")
        with self._transaction() as db:
            status = db.execute(
                "SELECT status FROM participants WHERE participant_id = ?", (row["participant_id"],)
            ).fetchone()
            if status is None or status[0] != "active":
                raise InputError(
                    f"{self.path}: participant {row['participant_id']} is no longer "
                    f"active ({status[0] if status else 'unknown'}): trial not written"
                )
            try:
                db.execute(
                    f"INSERT INTO trials ({', '.join(TRIAL_COLUMNS)}) VALUES ({', '.join('?' * len(TRIAL_COLUMNS))})",
                    [int(row[c]) if c in BOOLEAN_COLUMNS else row[c] for c in TRIAL_COLUMNS],
                )
            except sqlite3.IntegrityError:
                raise InputError(
                    f"{self.path}: trial {row['order_position']} ({row['scene']}) "
                    f"of participant {row['participant_id']} is already written; "
                    "is the participant running in another process?"
                ) from None
            if last:
                now = utc_now()
                db.execute(
                    "UPDATE participants SET status = 'finished', finished_utc = ? WHERE participant_id = ?",
                    (now, row["participant_id"]),
                )
                db.execute(
                    "UPDATE sessions SET ended_utc = ?, outcome = 'finished' WHERE session_id = ?",
                    (now, row["session_id"]),
                )

    def end_session(self, session_id: int, outcome: str) -> None:
        """Mark a session ended (``interrupted`` after Ctrl-C, an abort or an error; a killed one
        stays open until resumed)."""
        with self._transaction() as db:
            db.execute(
                "UPDATE sessions SET ended_utc = ?, outcome = ? WHERE session_id = ? AND outcome IS NULL",
                (utc_now(), outcome, session_id),
            )

    def give_back(self, participant_id: str) -> int:
        """Withdraw an unfinished participant and free their slot for the next new participant; return the slot."""
        check_participant_id(participant_id)
        if self.merged:
            raise InputError(
                f"{self.path}: is a merged study: give the slot back in the station's own database, then merge again"
            )
        with self._transaction() as db:
            row = db.execute(
                "SELECT slot, status FROM participants WHERE participant_id = ?", (participant_id,)
            ).fetchone()
            if row is None:
                raise InputError(f"{self.path}: no participant {participant_id}")
            slot, status = row
            if status != "active":
                reason = (
                    "has finished: a finished participant keeps their slot"
                    if status == "finished"
                    else "was already withdrawn"
                )
                raise InputError(f"{self.path}: participant {participant_id} {reason}")
            now = utc_now()
            db.execute(
                "UPDATE participants SET status = 'withdrawn', withdrawn_utc = ? WHERE participant_id = ?",
                (now, participant_id),
            )
            db.execute(
                "UPDATE sessions SET outcome = 'interrupted' WHERE participant_id = ? AND outcome IS NULL",
                (participant_id,),
            )
        return slot

    # ------------------------------------------------------------------ presentation records

    def create_presentation_tables(self) -> None:
        """The window presenter's tables (:data:`PRESENTATION_TABLES`), where missing."""
        with self.connection:
            for statement in PRESENTATION_TABLES.split(";"):
                if statement.strip():
                    self.connection.execute(statement)

    def close_stale_presentations(self, participant_id: str, session_id: int) -> int:
        """Mark ``interrupted`` the participant's earlier presentation records still without an
        outcome (their process was killed), as :meth:`enrol` does their sessions on resume;
        return how many."""
        with self.connection:
            cursor = self.connection.execute(
                "UPDATE presentation_sessions SET outcome = 'interrupted', updated_utc = ? "
                "WHERE participant_id = ? AND session_id != ? AND outcome IS NULL",
                (utc_now(), participant_id, session_id),
            )
        return cursor.rowcount

    def write_presentation_session(
        self,
        session_id: int,
        participant_id: str,
        display_mode: str,
        machine: str,
        refresh: dict,
        overrides: dict,
        outcome: str | None,
        frame_stats: dict,
    ) -> None:
        """A session's presentation record (replaced as it goes on): the display, its refresh, the
        overrides taken, the outcome (None while it runs) and the interval statistics so far."""
        with self.connection:
            self.connection.execute(
                "INSERT OR REPLACE INTO presentation_sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    session_id,
                    participant_id,
                    display_mode,
                    machine,
                    json.dumps(refresh),
                    json.dumps(overrides),
                    outcome,
                    json.dumps(frame_stats),
                    utc_now(),
                ),
            )

    def write_presentation_trial(
        self,
        participant_id: str,
        order_position: int,
        practice: bool,
        session_id: int,
        ignored_early: int,
        ignored_repeat: int,
        ignored_unmapped: int,
        frame_stats: dict,
        flip_intervals: list[float],
    ) -> None:
        """A shown trial's presentation record: the keys ignored (early, auto-repeat, unmapped),
        its frame statistics and flip intervals."""
        with self.connection:
            self.connection.execute(
                "INSERT OR REPLACE INTO presentation_trials VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    participant_id,
                    order_position,
                    int(practice),
                    session_id,
                    ignored_early,
                    ignored_repeat,
                    ignored_unmapped,
                    json.dumps(frame_stats),
                    json.dumps(flip_intervals),
                ),
            )

    def write_pause_event(
        self,
        participant_id: str,
        session_id: int,
        order_position: int | None,
        practice: bool | None,
        screen: str,
        onset_s: float | None,
        shown_s: float,
        dialog_s: float,
        outcome: str,
    ) -> None:
        """One Escape dialog: the trial (None: between trials) and screen it interrupted, when it
        came up on the session clock, for how long each was up, and its answer."""
        with self.connection:
            self.connection.execute(
                "INSERT INTO pause_events VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    participant_id,
                    session_id,
                    order_position,
                    None if practice is None else int(practice),
                    screen,
                    onset_s,
                    shown_s,
                    dialog_s,
                    outcome,
                    utc_now(),
                ),
            )

    def write_session_clock(
        self,
        session_id: int,
        participant_id: str,
        zero: str,
        zero_utc: str,
        zero_monotonic_s: float,
        zero_flip_clock_s: float,
        key_backend: str,
        key_clock: str,
        lsl_source_id: str | None,
        lsl_offset_s: float | None,
    ) -> None:
        """A session's zero (``onset_s`` 0): which flip it is (``zero``), in UTC, on the monotonic clock and on
        the flips' clock; what stamped the keys; the LSL outlet (None: none) and LSL's clock minus the flips'."""
        with self.connection:
            self.connection.execute(
                "INSERT OR REPLACE INTO session_clocks VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (session_id, participant_id, zero, zero_utc, zero_monotonic_s, zero_flip_clock_s, key_backend,
                 key_clock, lsl_source_id, lsl_offset_s),
            )  # fmt: skip

    def write_key_events(self, participant_id: str, session_id: int, events: list[dict]) -> None:
        """Key presses (the columns of ``key_events`` after the session: ``order_position``, ``practice``,
        ``screen``, ``key``, ``onset_s``, ``monotonic_s``, ``fate``), in one transaction."""
        with self.connection:
            self.connection.executemany(
                "INSERT INTO key_events VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [
                    (participant_id, session_id, e["order_position"],
                     None if e["practice"] is None else int(e["practice"]), e["screen"], e["key"], e["onset_s"],
                     e["monotonic_s"], e["fate"])
                    for e in events
                ],
            )  # fmt: skip

    def _presentation_rows(self, table: str, columns: tuple[str, ...]) -> list[tuple]:
        """``columns`` of every row of a presentation table in the order written; none where no person's session
        has run (or ran before this version made the table)."""
        exists = self.connection.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?", (table,)
        ).fetchone()
        if not exists:
            return []
        return self.connection.execute(f"SELECT {', '.join(columns)} FROM {table} ORDER BY rowid").fetchall()

    def key_events(self, columns: tuple[str, ...]) -> list[tuple]:
        """``columns`` of every key press, in the order written (:meth:`_presentation_rows`)."""
        return self._presentation_rows("key_events", columns)

    def session_clocks(self, columns: tuple[str, ...]) -> list[tuple]:
        """``columns`` of every session's zero (:meth:`_presentation_rows`)."""
        return self._presentation_rows("session_clocks", columns)

    def presentation_sessions(self) -> list[tuple]:
        """``(participant_id, session_id, refresh, overrides, frame_stats)`` of every presentation
        record, the last three as stored (JSON text); none where no person's session has run."""
        tables = {r[0] for r in self.connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "presentation_sessions" not in tables:
            return []
        return self.connection.execute(
            "SELECT participant_id, session_id, refresh, overrides, frame_stats FROM presentation_sessions"
        ).fetchall()

    def pause_events(self, columns: tuple[str, ...]) -> list[tuple]:
        """``columns`` of every Escape dialog, in the order they were written; none where no
        person's session has run."""
        exists = self.connection.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'pause_events'"
        ).fetchone()
        if not exists:
            return []
        return self.connection.execute(f"SELECT {', '.join(columns)} FROM pause_events ORDER BY rowid").fetchall()

    # ------------------------------------------------------------------ reading

    def practice_done(self, participant_id: str) -> frozenset[int]:
        """The practice positions the participant has finished."""
        rows = self.connection.execute(
            "SELECT order_position FROM trials WHERE participant_id = ? AND practice = 1", (participant_id,)
        )
        return frozenset(r[0] for r in rows)

    def free_slots(self) -> list[int]:
        """Slots no participant holds (never allocated, or given back), lowest first; at a station, of its slots."""
        taken = {r[0] for r in self.connection.execute("SELECT slot FROM participants WHERE status != 'withdrawn'")}
        allowed = self.station_slots()
        return [slot for slot in range(self.participants) if slot not in taken and (allowed is None or slot in allowed)]

    # ------------------------------------------------------------------ stations

    def station_slots(self) -> set[int] | None:
        """The slots this station may allocate: its block, less those handed over, plus those taken
        over (None: no station)."""
        if self.station is None:
            return None
        transfers = self.connection.execute("SELECT slot, from_station, to_station FROM slot_transfers").fetchall()
        block = set(range(self.station.first_slot, self.station.last_slot + 1))
        handed = {slot for slot, source, _ in transfers if source == self.station.name}
        taken = {slot for slot, _, target in transfers if target == self.station.name}
        return (block - handed) | taken

    def check_station(self, station: Station | None) -> None:
        """Refuse ``run --station`` on a database of another station, or of no station (and a merged study)."""
        if self.merged:
            raise InputError(
                f"{self.path}: is a merged study (thaumatrope merge): "
                "run participants at their station, then merge again"
            )
        if station is None or station == self.station:
            return
        held = self.station.describe() if self.station else "a single-database study (no station)"
        raise InputError(f"{self.path}: holds {held}, not {station.describe()}: use that station's own --data file")

    def station_rows(self) -> list[dict]:
        """Every station this database knows (its own, or each merged one): name, block, participants, trials."""
        tables = {r[0] for r in self.connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "stations" not in tables:
            return []
        rows = self.connection.execute(
            "SELECT station, first_slot, last_slot, created_utc, merged_utc FROM stations ORDER BY first_slot"
        ).fetchall()
        result = []
        for name, first, last, created, merged in rows:
            where = (
                "SELECT participant_id FROM station_participants WHERE station = ?"
                if merged is not None
                else "SELECT participant_id FROM participants WHERE ? IS NOT NULL"
            )
            participants, trials = self.connection.execute(
                f"SELECT (SELECT COUNT(*) FROM participants WHERE participant_id IN ({where})), "
                f"(SELECT COUNT(*) FROM trials WHERE participant_id IN ({where}))",
                (name, name),
            ).fetchone()
            result.append({
                "station": name, "first_slot": first, "last_slot": last, "created_utc": created,
                "merged_utc": merged, "participants": participants, "trials": trials,
            })
        return result

    def become_station(self, station: Station) -> None:
        """Make a single-database study the database of ``station`` (its block from slot 0, holding
        every slot run here).

        For a study that outgrows one laptop: this database keeps its rows and from now on
        allocates only its block; the other stations take the slots after it.
        """
        check_station_name(station.name)
        if self.merged or self.station is not None:
            held = "a merged study" if self.merged else f"the database of {self.station.describe()}"
            raise InputError(f"{self.path}: is {held} already, not a single-database study")
        if station.first_slot != 0:
            raise InputError(
                f"{self.path}: a single-database study becomes the station of the first block (slots 0-B): "
                "it allocated the lowest slots first"
            )
        with self._transaction() as db:
            outside = [s for (s,) in db.execute("SELECT slot FROM participants") if s > station.last_slot]
            if outside:
                raise InputError(
                    f"{self.path}: slots {', '.join(map(str, sorted(set(outside))))} were run here and lie outside "
                    f"slots 0-{station.last_slot}: give a block that holds them"
                )
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            for statement in STATION_TABLES.split(";"):
                name = statement.split("CREATE TABLE")[-1].split("(")[0].strip()
                if statement.strip() and name not in tables:
                    db.execute(statement)
            db.execute(STATION_TRIGGER)
            db.execute(
                "INSERT INTO stations VALUES (?, ?, ?, ?, NULL)", (station.name, 0, station.last_slot, utc_now())
            )
        self.station = station

    def hand_over(self, slot: int, to_station: str) -> None:
        """Record that this station gives ``slot`` of its block (free: never run, or given back) to ``to_station``."""
        check_station_name(to_station)
        if self.station is None:
            raise InputError(f"{self.path}: is not a station's database: a slot is handed over between stations")
        with self._transaction() as db:
            if slot not in range(self.station.first_slot, self.station.last_slot + 1):
                raise InputError(f"{self.path}: slot {slot} is not in the block of {self.station.describe()}")
            if to_station == self.station.name:
                raise InputError(f"{self.path}: slot {slot} is already {self.station.describe()}'s")
            if slot not in self.free_slots():
                raise InputError(
                    f"{self.path}: slot {slot} is not free here (held, or handed over already): "
                    "give back its participant first with --give-back ID"
                )
            db.execute(
                "INSERT INTO slot_transfers VALUES (?, ?, ?, ?, ?)",
                (slot, self.station.name, to_station, self.station.name, utc_now()),
            )

    def take_over(self, slot: int, from_station: str) -> None:
        """Record that this station runs ``slot`` of ``from_station``'s block (that station hands
        it over; merge checks both)."""
        check_station_name(from_station)
        if self.station is None:
            raise InputError(f"{self.path}: is not a station's database: a slot is taken over between stations")
        if not 0 <= slot < self.participants:
            raise InputError(f"{self.path}: slot {slot} is outside 0..{self.participants - 1}")
        if from_station == self.station.name or slot in range(self.station.first_slot, self.station.last_slot + 1):
            raise InputError(f"{self.path}: slot {slot} is in the block of {self.station.describe()} already")
        with self._transaction() as db:
            if db.execute("SELECT 1 FROM slot_transfers WHERE slot = ?", (slot,)).fetchone():
                raise InputError(f"{self.path}: slot {slot} was taken over already")
            db.execute(
                "INSERT INTO slot_transfers VALUES (?, ?, ?, ?, ?)",
                (slot, from_station, self.station.name, self.station.name, utc_now()),
            )

    def participant_status(self, participant_id: str) -> str | None:
        """``active``, ``finished`` or ``withdrawn``; None for an ID the study has not seen."""
        row = self.connection.execute(
            "SELECT status FROM participants WHERE participant_id = ?", (participant_id,)
        ).fetchone()
        return row[0] if row else None

    def participant_rows(self) -> list[dict]:
        """Every participant with slot, status, simulated flag, times and trials written, by slot."""
        rows = self.connection.execute(
            """SELECT p.participant_id, p.slot, p.status, p.simulated, p.enrolled_utc, p.finished_utc, p.withdrawn_utc,
                      (SELECT COUNT(*) FROM trials t WHERE t.participant_id = p.participant_id AND t.practice = 0)
               FROM participants p ORDER BY p.slot, p.enrolled_utc"""
        ).fetchall()
        keys = (
            "participant_id",
            "slot",
            "status",
            "simulated",
            "enrolled_utc",
            "finished_utc",
            "withdrawn_utc",
            "trials",
        )
        return [{**dict(zip(keys, r)), "simulated": bool(r[3])} for r in rows]

    def trial_rows(self) -> list[dict]:
        """Every trial row (schema types), by slot, participant and order position; a damaged
        cell is left as stored (each row was validated before its INSERT, so only a change
        made outside thaumatrope can make one)."""
        rows = self.connection.execute(
            f"SELECT {', '.join(TRIAL_COLUMNS)} FROM trials ORDER BY slot, participant_id, order_position"
        ).fetchall()
        # Only 0 and 1 are booleans (typed_cell): any other cell stays as stored, for the schema check to name.
        return [
            {c: (typed_cell(v, TRIAL_PROPERTIES[c]) if c in BOOLEAN_COLUMNS else v) for c, v in zip(TRIAL_COLUMNS, r)}
            for r in rows
        ]
