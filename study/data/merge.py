"""Merging station databases into one study database (``thaumatrope merge``).

Each station (laptop) of a study runs its own block of slots into its own database
(:meth:`StudyStore.create` with a :class:`~study.data.store.Station`). :func:`merge_stations` brings
them together in one study database that ``analyze``, ``export`` and ``slots`` read as any other.

What is copied. Every table of a station's database, generically, by the schema its file
declares (a table the merged file lacks is created with the station's own ``CREATE`` text and
indexes, so tables added to the store later are carried too), except the study-level ones:
``study`` and ``assignments`` (which must be those of the merged study), ``stations``,
``slot_transfers`` and ``station_participants`` (merge's own bookkeeping) and SQLite's
``sqlite_*``. A table with a ``participant_id`` column belongs to that participant's station; a
table with only a ``session_id`` column to that session's; any other table must hold the same
rows in every station. Values are copied as they are, session IDs too: merge never renumbers a
session, so the presenter's key presses (``key_events``), Escape dialogs (``pause_events``) and
session zeros (``session_clocks``) keep naming theirs. The IDs are unique across stations by
construction (:data:`~study.data.store.SESSION_ID_SPACING`); an ID at two stations is refused.
Only a table's own row number, an ``INTEGER PRIMARY KEY`` other than ``session_id``
(``trials.trial_id``), is numbered by the merged file.

Refused, before anything is written: a station file that fails the checks every command makes
(damaged, truncated, another version), a file that is no station's (a single-database study, a
merged one), another protocol (hash), another study (name, people vs simulated, or a station
name the merged study already holds from another file: another creation time), the same station
twice, blocks that overlap, the same participant ID or session ID at two stations (all listed),
a slot held at two stations, a slot held outside its station's block without a reassignment
recorded at both ends, and a station file that lacks rows merged from it before (participants,
trials, key presses, Escape dialogs: an older copy).

Every trial row of every station is checked as ``export`` checks it (the trial schema, a
known participant, one trial per scene and position), every row of the other tables
``data_schema/study_database.schema.json`` describes against it (the presenter's among them), and
in every per-station table each row's participant and session must be the station file's (the
session that participant's), before anything is written: a damaged row is refused naming its
station, table and row.

Idempotent and incremental: a station's rows in the merged file are replaced by its file's
rows only when they differ; merging the same files again writes nothing. The sources are
never written: each is copied (with its ``-wal`` file) into a staging folder beside ``--out``
(``.NAME.PID.staging``: the copies hold participant data, so they stay where the study is,
never in a shared temporary folder) and read there. The merged file is built beside ``--out``
(``.NAME.PID.merging``) and renamed over it. ``--out`` passes the output guard
(:func:`~thaumatrope.output.check_target`: no link, no journal name, an existing folder), and
a merge holds its lock (:func:`~thaumatrope.output.output_lock`) from reading ``--out`` to the
rename: a second merge into the same file waits, then merges into the first one's result. What
a killed merge left there is removed by the next one.
"""

from __future__ import annotations

import errno
import os
import shutil
import sqlite3
import stat
from collections import Counter
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path

from data_schema import problem, schema
from study.data.store import StudyStore, utc_now
from thaumatrope.errors import InputError, one_line
from thaumatrope.output import check_target, output_lock, remove_stale, staging_name

#: The longest quoted library message or value in a merge's error line, characters.
MAX_QUOTED = 200

#: Tables merge handles itself (or SQLite keeps), never copied generically.
OWN_TABLES = frozenset({"study", "assignments", "stations", "slot_transfers", "station_participants"})


@dataclass(frozen=True)
class StationChange:
    """What a merge did with one station file: its station, whether its rows changed, and counts."""

    station: str
    source: Path
    changed: bool
    participants: int
    trials: int
    new_trials: int


@dataclass
class _Source:
    """One station file, copied and opened."""

    path: Path
    store: StudyStore
    tables: dict[str, list[str]]  # per-station table -> columns (in the file's order)

    @property
    def station(self):
        return self.store.station


def quoted(name: str) -> str:
    """``name`` as an SQL identifier: in double quotes, a quote inside doubled (a table a station
    file declares may be named anything)."""
    return '"' + str(name).replace('"', '""') + '"'


def _short(text: object) -> str:
    """``text`` on one line, at most :data:`MAX_QUOTED` characters (a library message may quote raw bytes)."""
    text = one_line(text)
    return text if len(text) <= MAX_QUOTED else text[:MAX_QUOTED] + "..."


def _tables(connection: sqlite3.Connection) -> list[str]:
    return [
        r[0]
        for r in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
        if not r[0].startswith("sqlite_")
    ]


def _columns(connection: sqlite3.Connection, table: str) -> list[str]:
    return [r[1] for r in connection.execute(f"PRAGMA table_info({quoted(table)})")]


def _row_number_column(connection: sqlite3.Connection, table: str) -> str | None:
    """The table's own row number (an ``INTEGER PRIMARY KEY`` other than ``session_id``), renumbered on merge."""
    info = connection.execute(f"PRAGMA table_info({quoted(table)})").fetchall()
    keys = [r for r in info if r[5]]
    if len(keys) == 1 and keys[0][2].upper() == "INTEGER" and keys[0][1] != "session_id":
        return keys[0][1]
    return None


def _source_problem(path: Path) -> str | None:
    """Why ``path`` is no station file to read (None: it is a regular file); a link loop named as one."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "no such station database" + (" (a dangling symbolic link)" if os.path.islink(path) else "")
    except (OSError, ValueError) as error:  # ELOOP: a symbolic link loop; ValueError: a NUL byte
        return one_line(f"cannot read the station database ({getattr(error, 'strerror', None) or error})")
    if not stat.S_ISREG(mode):
        return "is not a regular file (a folder, a pipe or a device), not a station database"
    return None


def _open_copy(path: Path, scratch: Path, index: int) -> StudyStore:
    """Copy a station file (and its ``-wal``) into ``scratch`` and open the copy; errors name ``path``,
    and say whether reading the station or writing the copy (a full disk) failed."""
    if found := _source_problem(path):
        raise InputError(f"{path}: {found}")
    folder = scratch / str(index)
    folder.mkdir()
    copy = folder / path.name
    for source, target in ((path, copy), (path.with_name(path.name + "-wal"), copy.with_name(copy.name + "-wal"))):
        if source != path and not os.path.isfile(source):
            continue
        _copy(source, target, path, scratch)
    try:
        store = StudyStore.open(copy)
    except InputError as error:
        raise InputError(_short(str(error).replace(str(copy), str(path)))) from None
    try:
        _check_readable(store, path)
    except BaseException:
        store.close()
        raise
    return store


def _copy(source: Path, target: Path, station: Path, scratch: Path) -> None:
    """Copy ``source`` to ``target``; a failure to read names the station file, one to write (a full
    disk) the staging folder."""
    def refuse(error: OSError, reading: bool) -> InputError:
        cause = error.strerror or error
        cause = f"the disk is full: {cause}" if error.errno in (errno.ENOSPC, errno.EDQUOT) else cause
        if reading:
            return InputError(f"{source}: cannot read the station database ({_short(cause)})")
        return InputError(
            f"{station}: cannot copy the station database beside the merged study, into {scratch.parent} "
            f"({_short(cause)}); nothing written"
        )

    try:
        reader = open(source, "rb")  # noqa: SIM115 (closed below)
    except OSError as error:
        raise refuse(error, True) from None
    with reader:
        try:
            writer = open(target, "wb")  # noqa: SIM115 (closed below)
        except OSError as error:
            raise refuse(error, False) from None
        with writer:
            while True:
                try:
                    chunk = reader.read(1 << 20)
                except OSError as error:
                    raise refuse(error, True) from None
                if not chunk:
                    break
                try:
                    writer.write(chunk)
                except OSError as error:
                    raise refuse(error, False) from None
            try:
                writer.flush()
            except OSError as error:
                raise refuse(error, False) from None


def _check_readable(store: StudyStore, path: Path) -> None:
    """Read every table of a station file whole, and check its trial rows as ``export`` does:
    damage is refused here, naming the station file and the row, before anything is written."""
    from study.data.export import checked_rows  # here: pandas is imported with the export

    where = f"{path} ({store.station.describe()})" if store.station else str(path)
    try:
        for table in _tables(store.connection):
            for _ in store.connection.execute(f"SELECT * FROM {quoted(table)}"):
                pass
        checked_rows(store)
        _check_station_rows(store)
    except sqlite3.Error as error:
        raise InputError(_short(f"{where}: damaged, cannot be read ({error}); nothing written")) from None
    except InputError as error:
        message = str(error).replace(str(store.path), where).replace("not exported", "not merged")
        raise InputError(_short(message) if len(message) > 2 * MAX_QUOTED else message) from None


def _row_definitions() -> dict[str, str]:
    """Table -> the ``$defs`` entry of ``data_schema/study_database.schema.json`` its rows match (the
    trials aside: :func:`~study.data.export.checked_rows` checks them, typed)."""
    tables = schema("study_database")["properties"]
    return {
        table: spec["items"]["$ref"].removeprefix("#/$defs/")
        for table, spec in tables.items()
        if table != "trials" and "$ref" in spec.get("items", {})
    }


def _check_station_rows(store: StudyStore) -> None:
    """Every row of a station file's other tables: those the study database schema describes
    checked against it (the presenter's key presses, Escape dialogs and session clocks among them),
    and in every per-station table a participant and a session that are the file's, the session
    that participant's. A row that names neither would stay in the merged study when its station
    is merged again (its rows are found by their participants): refused here."""
    db = store.connection
    sessions = dict(db.execute("SELECT session_id, participant_id FROM sessions").fetchall())
    participants = {r[0] for r in db.execute("SELECT participant_id FROM participants")}
    definitions = _row_definitions()
    for table in _tables(db):
        columns = _columns(db, table)
        definition = definitions.get(table)
        linked = table not in OWN_TABLES and {"participant_id", "session_id"} & set(columns)
        if definition is None and not linked:
            continue
        for number, values in enumerate(db.execute(f"SELECT * FROM {quoted(table)}"), start=1):
            row = dict(zip(columns, values))
            where = f"{store.path}: {table} row {number}"
            if definition is not None and (found := problem(row, f"study_database#{definition}")):
                raise InputError(f"{where}: {found}; damaged, not merged")
            if not linked:
                continue
            participant, session = row.get("participant_id"), row.get("session_id")
            if "participant_id" in row and participant not in participants:
                raise InputError(
                    _short(f"{where}: participant {participant!r} is not in the participants table; damaged, "
                           "not merged")
                )
            if "session_id" in row and table != "sessions":
                if session not in sessions:
                    raise InputError(
                        _short(f"{where}: session {session!r} is not in the sessions table; damaged, not merged")
                    )
                if "participant_id" in row and sessions[session] != participant:
                    raise InputError(
                        _short(f"{where}: session {session} is {sessions[session]}'s, not {participant}'s; damaged, "
                               "not merged")
                    )


def _station_rows(connection: sqlite3.Connection, table: str, columns: list[str], station: str | None) -> list[tuple]:
    """Rows of ``table``, sorted: all of them (a station's own file, ``station`` None), or in a merged
    study those of ``station``'s participants (by ``participant_id``, or through their sessions)."""
    listed = ", ".join(quoted(c) for c in columns)
    if station is None:
        return sorted(connection.execute(f"SELECT {listed} FROM {quoted(table)}").fetchall(), key=repr)
    rows = connection.execute(
        f"SELECT {listed} FROM {quoted(table)} WHERE {_of_station(connection, table)}", (station,)
    ).fetchall()
    return sorted(rows, key=repr)


def _of_station(connection: sqlite3.Connection, table: str) -> str:
    """SQL condition on ``table``'s rows in a merged study: they belong to the station given as the parameter."""
    participants = "SELECT participant_id FROM station_participants WHERE station = ?"
    if "participant_id" in _columns(connection, table):
        return f"participant_id IN ({participants})"
    return f"session_id IN (SELECT session_id FROM sessions WHERE participant_id IN ({participants}))"


def _per_station_tables(connection: sqlite3.Connection) -> dict[str, list[str]]:
    """Every table of a station's rows -> its columns less the row number; study-level tables are left out."""
    tables = {}
    for table in _tables(connection):
        columns = _columns(connection, table)
        if table in OWN_TABLES or not {"participant_id", "session_id"} & set(columns):
            continue
        number = _row_number_column(connection, table)
        tables[table] = [c for c in columns if c != number]
    return tables


def _study_level_rows(connection: sqlite3.Connection) -> dict[str, list[tuple]]:
    """Rows of the tables that are neither per station nor merge's own (must agree across stations)."""
    result = {}
    for table in _tables(connection):
        columns = _columns(connection, table)
        if table in OWN_TABLES or {"participant_id", "session_id"} & set(columns):
            continue
        result[table] = sorted(connection.execute(f"SELECT * FROM {quoted(table)}").fetchall(), key=repr)
    return result


def _create_merged(staging: Path, first: StudyStore) -> sqlite3.Connection:
    """A new merged study at ``staging``: the first station's table layout, study row and design, no participants."""
    connection = sqlite3.connect(staging, isolation_level=None)
    connection.execute("BEGIN")
    statements = first.connection.execute(
        "SELECT type, name, sql FROM sqlite_master WHERE sql IS NOT NULL AND type IN ('table', 'index') "
        "AND name NOT LIKE 'sqlite_%' ORDER BY type DESC, rowid"
    ).fetchall()
    for _, _, sql in statements:
        connection.execute(sql)
    columns = _columns(first.connection, "study")
    row = dict(zip(columns, first.connection.execute("SELECT * FROM study").fetchone()))
    row["created_utc"] = utc_now()  # the merged study's own creation (an export of it names this)
    connection.execute(
        f"INSERT INTO study ({', '.join(map(quoted, columns))}) VALUES ({', '.join('?' * len(columns))})",
        [row[c] for c in columns],
    )
    columns = _columns(first.connection, "assignments")
    connection.executemany(
        f"INSERT INTO assignments ({', '.join(map(quoted, columns))}) VALUES ({', '.join('?' * len(columns))})",
        first.connection.execute("SELECT * FROM assignments").fetchall(),
    )
    connection.execute("COMMIT")
    return connection


def _design(connection: sqlite3.Connection) -> list[tuple]:
    return connection.execute(
        "SELECT slot, position, scene, dataset, setting, condition FROM assignments ORDER BY slot, position"
    ).fetchall()


def _check_same_study(source: StudyStore, path: Path, reference: StudyStore, where: str) -> None:
    if source.protocol_sha256 != reference.protocol_sha256:
        raise InputError(
            f"{path}: holds study {source.name!r} of another protocol (sha256 {source.protocol_sha256[:12]}...) "
            f"than {where} "
            f"({reference.name!r}, sha256 {reference.protocol_sha256[:12]}...): a merged study holds one protocol"
        )
    if source.simulated != reference.simulated:
        held = ("simulated participants", "people") if source.simulated else ("people", "simulated participants")
        raise InputError(f"{path}: holds {held[0]}, {where} {held[1]}: they never share a database")
    if _design(source.connection) != _design(reference.connection):
        raise InputError(f"{path}: its recorded design differs from that of {where}: not the same study")


def merge_stations(sources: list[Path], out: Path) -> list[StationChange]:
    """Merge the station databases ``sources`` into the study database ``out`` (created, or brought up to date)."""
    out = Path(out)
    if not sources:
        raise InputError("merge: give at least one station database")
    for source in sources:
        if found := _source_problem(Path(source)):
            raise InputError(f"{source}: {found}")
    resolved = [Path(os.path.realpath(s)) for s in sources]  # realpath: a link loop raises nothing
    if len(set(resolved)) != len(resolved):
        twice = [str(s) for s, n in Counter(resolved).items() if n > 1]
        raise InputError(f"merge: {', '.join(twice)} listed twice")
    check_target(out, create_folder=False, database=True)
    if Path(os.path.realpath(out)) in resolved:
        raise InputError(f"{out}: is also a station listed: --out names the merged study, never a station's file")
    with output_lock(out):
        remove_stale(out)  # what a killed merge left: its staging folder, its unfinished merged file
        scratch = staging_name(out, "staging")
        opened: list[StudyStore] = []
        try:
            scratch.mkdir()
        except OSError as error:
            raise InputError(one_line(f"{out}: cannot make the staging folder {scratch} ({error.strerror})")) from None
        try:
            return _merge(sources, out, scratch, opened)
        finally:
            for store in opened:
                store.close()
            shutil.rmtree(scratch, ignore_errors=True)


def _merge(sources: list[Path], out: Path, scratch: Path, opened: list[StudyStore]) -> list[StationChange]:
    merged = None
    if out.exists():
        merged = _open_copy(out, scratch, 0)
        opened.append(merged)
        if not merged.merged:
            kind = f"the database of {merged.station.describe()}" if merged.station else "a single-database study"
            raise InputError(
                f"{out}: is {kind}, not a merged study: --out names a merged study (new, or made by merge)"
            )
    stations: list[_Source] = []
    for index, path in enumerate(sources, start=1):
        store = _open_copy(Path(path), scratch, index)
        opened.append(store)
        if store.station is None:
            kind = "a merged study" if store.merged else "a single-database study (run without --station)"
            raise InputError(f"{path}: is {kind}, not a station's database")
        stations.append(_Source(Path(path), store, _per_station_tables(store.connection)))
    reference, where = (merged, str(out)) if merged else (stations[0].store, str(stations[0].path))
    for source in stations:
        if reference.name != source.store.name:
            raise InputError(
                f"{source.path}: holds study {source.store.name!r}, "
                f"{where} study {reference.name!r}: a merged study holds one study"
            )
        _check_same_study(source.store, source.path, reference, where)
    names = Counter(s.station.name for s in stations)
    if twice := [n for n, count in names.items() if count > 1]:
        files = [str(s.path) for s in stations if s.station.name in twice]
        raise InputError(f"merge: station {', '.join(twice)} is in more than one file listed ({', '.join(files)})")

    known = {row["station"]: row for row in merged.station_rows()} if merged else {}
    for source in stations:
        row = known.get(source.station.name)
        if row is None:
            continue
        created = source.store.connection.execute("SELECT created_utc FROM stations").fetchone()[0]
        if row["created_utc"] != created or (row["first_slot"], row["last_slot"]) != (
            source.station.first_slot, source.station.last_slot
        ):
            raise InputError(
                f"{source.path}: station {source.station.name} of {out} was merged from another database "
                f"(created {row['created_utc']}, slots {row['first_slot']}-{row['last_slot']}), not this one "
                f"(created {created}, slots {source.station.first_slot}-{source.station.last_slot}): "
                "another study's station?"
            )

    # The whole study after the merge: the stations not listed as merged before, and the listed ones as their files say.
    listed = {s.station.name for s in stations}
    blocks = {name: (row["first_slot"], row["last_slot"]) for name, row in known.items() if name not in listed}
    blocks.update({s.station.name: (s.station.first_slot, s.station.last_slot) for s in stations})
    ordered = sorted(blocks.items(), key=lambda item: item[1])
    for (name_a, (first_a, last_a)), (name_b, (first_b, _)) in pairwise(ordered):
        if first_b <= last_a:
            raise InputError(
                f"merge: the blocks of station {name_a} (slots {first_a}-{last_a}) and station {name_b} overlap "
                f"(slot {first_b}): a slot belongs to one station's block"
            )

    holders: list[tuple[str, str, int, str]] = []  # (station, participant, slot, status)
    transfers: list[tuple[int, str, str, str]] = []  # (slot, from, to, recorded by)
    if merged:
        holders += merged.connection.execute(
            "SELECT sp.station, p.participant_id, p.slot, p.status FROM participants p "
            "JOIN station_participants sp USING (participant_id)"
        ).fetchall()
        transfers += merged.connection.execute(
            "SELECT slot, from_station, to_station, recorded_by FROM slot_transfers"
        ).fetchall()
        holders = [h for h in holders if h[0] not in listed]
        transfers = [t for t in transfers if t[3] not in listed]
    for source in stations:
        holders += [
            (source.station.name, *row)
            for row in source.store.connection.execute("SELECT participant_id, slot, status FROM participants")
        ]
        transfers += source.store.connection.execute(
            "SELECT slot, from_station, to_station, recorded_by FROM slot_transfers"
        ).fetchall()
    _check_holders(holders, transfers, blocks)
    sessions = merged.connection.execute(
        "SELECT sp.station, s.session_id FROM sessions s JOIN station_participants sp USING (participant_id)"
    ).fetchall() if merged else []  # fmt: skip
    sessions = [s for s in sessions if s[0] not in listed]
    for source in stations:
        ids = source.store.connection.execute("SELECT session_id FROM sessions")
        sessions += [(source.station.name, session_id) for (session_id,) in ids]
    _check_sessions(sessions)

    if merged:
        for source in stations:
            _check_nothing_lost(merged, source)

    target = out  # no link (check_target): the file itself is replaced
    staging = staging_name(out, "merging")
    staging.unlink(missing_ok=True)
    try:
        if merged:
            merged.connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")  # the copy holds every row in its main file
            shutil.copyfile(merged.path, staging)
            connection = sqlite3.connect(staging, isolation_level=None)
        else:
            connection = _create_merged(staging, stations[0].store)
        try:
            changes = _apply(connection, stations, known)
            if merged and not any(c.changed for c in changes):
                return changes  # nothing new: the merged file stays as it was, byte for byte
            connection.execute("PRAGMA journal_mode = DELETE")
            problem = connection.execute("PRAGMA integrity_check").fetchone()[0]
            if problem != "ok":
                raise InputError(
                    one_line(f"{out}: the merged database failed its integrity check ({problem}); nothing written")
                )
        finally:
            connection.close()
        with staging.open("rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(staging, target)
        for leftover in (target.with_name(target.name + "-wal"), target.with_name(target.name + "-shm")):
            leftover.unlink(missing_ok=True)  # of the file replaced; the new one is whole without them
        folder = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(folder)  # the rename itself survives a power cut
        finally:
            os.close(folder)
    except (sqlite3.Error, OSError) as error:
        full = isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT) or (
            getattr(error, "sqlite_errorcode", 0) or 0) & 0xFF == sqlite3.SQLITE_FULL
        cause = f"the disk is full: {_short(error)}" if full else _short(error)
        raise InputError(f"{out}: cannot write the merged study ({cause}); {out} is as it was") from None
    finally:
        staging.unlink(missing_ok=True)
    return changes


def _check_holders(
    holders: list[tuple[str, str, int, str]],
    transfers: list[tuple[int, str, str, str]],
    blocks: dict[str, tuple[int, int]],
) -> None:
    """Refuse an ID at two stations, a slot held at two, a slot held outside its block without a
    two-sided reassignment."""
    stations_of: dict[str, set[str]] = {}
    for station, participant, _, _ in holders:
        stations_of.setdefault(participant, set()).add(station)
    if clashes := sorted(p for p, where in stations_of.items() if len(where) > 1):
        listed = "; ".join(f"{p} (stations {', '.join(sorted(stations_of[p]))})" for p in clashes)
        raise InputError(
            f"merge: {len(clashes)} participant ID(s) at more than one station: {listed}; "
            "a participant ID names one person in the whole study"
        )
    held: dict[int, list[tuple[str, str]]] = {}
    for station, participant, slot, status in holders:
        if status != "withdrawn":
            held.setdefault(slot, []).append((station, participant))
    if twice := sorted(s for s, who in held.items() if len(who) > 1):
        listed = "; ".join(f"slot {s}: " + ", ".join(f"{p} at station {st}" for st, p in held[s]) for s in twice)
        raise InputError(f"merge: {len(twice)} slot(s) held twice: {listed}")
    owner = {slot: name for name, (first, last) in blocks.items() for slot in range(first, last + 1)}
    recorded = {(slot, source, target, by) for slot, source, target, by in transfers}
    for station, participant, slot, _ in sorted(holders, key=lambda h: h[2]):
        home = owner.get(slot)
        if home == station:
            continue
        if home is None:
            raise InputError(
                f"merge: {participant} holds slot {slot} at station {station}, in no block of the stations merged: "
                "merge the station whose block holds it too"
            )
        missing = [
            f"station {end} ({how})"
            for end, how in ((home, "slots --hand-over"), (station, "slots --take-over"))
            if (slot, home, station, end) not in recorded
        ]
        if missing:
            raise InputError(
                f"merge: {participant} holds slot {slot} of station {home}'s block at station {station} without the "
                f"reassignment recorded at {' and '.join(missing)}: a slot changes station only through both"
            )


#: The per-station tables whose rows are only ever added (a row lost is an older copy of the station's file),
#: what their rows are, and the columns a later session may change in place.
APPEND_ONLY = {
    "participants": ("participant(s)", ("status", "finished_utc", "withdrawn_utc")),
    "trials": ("trial(s)", ()),
    "key_events": ("key press(es)", ()),
    "pause_events": ("Escape dialog(s)", ()),
}


def _check_sessions(sessions: list[tuple[str, int]]) -> None:
    """Refuse a session ID at two stations: merge keeps the IDs (the stations number their sessions from
    their first slot, :data:`~study.data.store.SESSION_ID_SPACING`), and every presentation row names its session."""
    stations_of: dict[int, set[str]] = {}
    for station, session_id in sessions:
        stations_of.setdefault(session_id, set()).add(station)
    if twice := sorted(s for s, where in stations_of.items() if len(where) > 1):
        listed = "; ".join(f"{s} (stations {', '.join(sorted(stations_of[s]))})" for s in twice[:10])
        raise InputError(
            f"merge: {len(twice)} session ID(s) at more than one station: {listed}; "
            "a station numbers its sessions from its block's first slot, so these files are not the study's stations"
        )


def _check_nothing_lost(merged: StudyStore, source: _Source) -> None:
    """Refuse a station file that lacks rows merged from it before (an older copy)."""
    merged_tables = _per_station_tables(merged.connection)
    lost = {}
    for table, (_, changing) in APPEND_ONLY.items():
        if table not in merged_tables:
            continue
        columns = [c for c in merged_tables[table] if c not in changing]
        before = Counter(_station_rows(merged.connection, table, columns, source.station.name))
        ours = table in source.tables and set(columns) <= set(source.tables[table])
        now = Counter(_station_rows(source.store.connection, table, columns, None)) if ours else Counter()
        lost[table] = sum((before - now).values())
    if any(lost.values()):
        counts = [f"{lost.get(t, 0)} {what}" for t, (what, _) in APPEND_ONLY.items() if lost.get(t) or t in (
            "participants", "trials")]  # fmt: skip
        raise InputError(
            f"{source.path}: lacks {', '.join(counts[:-1])} and {counts[-1]} merged from station "
            f"{source.station.name} before (an older copy of the station's file?); nothing written"
        )


def _apply(connection: sqlite3.Connection, stations: list[_Source], known: dict[str, dict]) -> list[StationChange]:
    """Replace each listed station's rows in the merged file where they differ from its file's; one transaction."""
    changes = []
    connection.execute("BEGIN IMMEDIATE")
    try:
        for source in stations:
            name = source.station.name
            db = source.store.connection
            mine = [
                r[0]
                for r in connection.execute(
                    "SELECT participant_id FROM station_participants WHERE station = ?", (name,)
                )
            ]
            theirs = [r[0] for r in db.execute("SELECT participant_id FROM participants")]
            merged_tables = _per_station_tables(connection)
            for table, columns in source.tables.items():
                if table in merged_tables and merged_tables[table] != columns:
                    raise InputError(
                        f"{source.path}: "
                        f"table {table} has other columns than in the merged study ({', '.join(columns)}): "
                        "station files of another thaumatrope version?"
                    )
            merged_level = _study_level_rows(connection)
            for table, rows in _study_level_rows(db).items():
                if table not in merged_level:
                    raise InputError(
                        f"{source.path}: table {table} is not in the merged study: station files of another version?"
                    )
                if rows != merged_level[table]:
                    raise InputError(f"{source.path}: table {table} differs from that of the merged study")
            transfers = sorted(db.execute("SELECT * FROM slot_transfers").fetchall())
            recorded = sorted(
                connection.execute("SELECT * FROM slot_transfers WHERE recorded_by = ?", (name,)).fetchall()
            )
            differs = name not in known or sorted(mine) != sorted(theirs) or transfers != recorded
            for table in set(source.tables) | set(merged_tables):
                if differs:
                    break
                ours = _station_rows(connection, table, merged_tables[table], name) if table in merged_tables else []
                their = _station_rows(db, table, source.tables[table], None) if table in source.tables else []
                differs = ours != their
            trials_before = len(_station_rows(connection, "trials", ["participant_id"], name))
            if differs:
                _replace_station(connection, source, merged_tables, transfers)
            changes.append(
                StationChange(
                    name, source.path, differs, len(theirs), _count(db, "trials"), _count(db, "trials") - trials_before
                )
            )
    except BaseException:
        connection.execute("ROLLBACK")
        raise
    connection.execute("COMMIT")
    return changes


def _count(connection: sqlite3.Connection, table: str) -> int:
    return connection.execute(f"SELECT COUNT(*) FROM {quoted(table)}").fetchone()[0]


def _replace_station(
    connection: sqlite3.Connection, source: _Source, merged_tables: dict[str, list[str]], transfers: list[tuple]
) -> None:
    """Delete the station's rows from the merged file and insert its file's rows (and its bookkeeping)."""
    db = source.store.connection
    name = source.station.name
    for table in source.tables:
        if table in merged_tables:
            continue
        for (sql,) in db.execute(
            "SELECT sql FROM sqlite_master WHERE tbl_name = ? AND sql IS NOT NULL AND type IN ('table', 'index') "
            "ORDER BY type DESC", (table,)
        ):
            connection.execute(sql)
    # session-only tables first: they find their rows through the sessions about to go
    for table in sorted(merged_tables, key=lambda t: "participant_id" in _columns(connection, t)):
        connection.execute(f"DELETE FROM {quoted(table)} WHERE {_of_station(connection, table)}", (name,))
    for table, columns in source.tables.items():
        listed = ", ".join(quoted(c) for c in columns)
        rows = db.execute(f"SELECT {listed} FROM {quoted(table)} ORDER BY rowid").fetchall()
        connection.executemany(f"INSERT INTO {quoted(table)} ({listed}) VALUES ({', '.join('?' * len(columns))})", rows)
    connection.execute("DELETE FROM station_participants WHERE station = ?", (name,))
    connection.executemany(
        "INSERT INTO station_participants VALUES (?, ?)",
        [(r[0], name) for r in db.execute("SELECT participant_id FROM participants")],
    )
    connection.execute("DELETE FROM slot_transfers WHERE recorded_by = ?", (name,))
    connection.executemany("INSERT INTO slot_transfers VALUES (?, ?, ?, ?, ?)", transfers)
    created = db.execute("SELECT created_utc FROM stations").fetchone()[0]
    connection.execute("DELETE FROM stations WHERE station = ?", (name,))
    connection.execute(
        "INSERT INTO stations VALUES (?, ?, ?, ?, ?)",
        (name, source.station.first_slot, source.station.last_slot, created, utc_now()),
    )
