"""``thaumatrope check FILE [--schema NAME]``: validate a file the platform wrote against its schema.

For analysts who edit exports by hand. The schema is inferred from the file's name (the names
the platform writes), or given with ``--schema`` (a name of ``data_schema/``, without
``.schema.json``). Tables (CSV, TSV) are checked row by row with their cells typed as the
schema states (BIDS files: ``n/a`` is missing; the others: an empty cell; a CSV without a name
pattern by its header: the trial CSV, the pause-event CSV, the brightness CSV); JSON documents as
a whole; a BIDS ``README.md`` as one string; a study database through its every table (as
``data_schema/study_database.schema.json`` describes it); a protocol or scene file (TOML) by its
loader, which checks more than the schema can. A valid file prints one line and exits 0; an
invalid one is one error line naming the row and field, exit 2.
"""

from __future__ import annotations

import json
import os
import re
import resource
import sqlite3
from pathlib import Path

from data_schema import SCHEMA_DIR, schema, typed_cell, validate, validate_table
from renderer.inputs import read_bytes, read_text, regular_file_problem
from renderer.memory import available_bytes, gib
from renderer.scene import load_scene
from study.design.protocol import load_protocol
from thaumatrope.errors import InputError, one_line
from thaumatrope.inputs import check_nesting
from thaumatrope.output import SQLITE_MAGIC

#: The largest JSON document checked, bytes (the platform's are kilobytes).
MAX_JSON_BYTES = 64 * 1024 * 1024
#: A table is read whole; one larger than this many times its size in available memory is refused first.
TABLE_MEMORY_FACTOR = 10
#: A TOML file is a protocol when it has a top-level ``scenes`` key (a protocol lists scenes): found
#: in the text, without parsing it (the loader then parses it, with its guards).
PROTOCOL_KEY = re.compile(r"""^[ \t]*(scenes|"scenes"|'scenes')[ \t]*=""", re.MULTILINE)

#: file-name patterns the platform writes -> schema name
NAMED = (
    (r"dataset_description\.json", "bids_dataset_description"),
    (r"README\.md", "bids_readme"),
    (r"participants\.json|.*_events\.json", "bids_sidecar"),
    (r"participants\.tsv", "bids_participants"),
    (r".*_events\.tsv", "bids_events"),
    (r".*_keys\.tsv", "keys_tsv"),
    (r"table\d+_full\.csv", "analysis_comparison"),
    (r"table\d+_models\.csv", "analysis_models"),
    (r"table\d+_across\.csv", "analysis_across"),
    (r"table\d+\.csv", "analysis_paper_table"),
    (r"response_times_.*\.csv", "analysis_response_times"),
    (r"presentation_.*\.csv", "analysis_presentation"),
    (r"figures\.json", "figures"),
    (r"render\.json", "render"),
    (r"stimulus\.json", "stimulus"),
    (r"display-checks\.json", "display_checks"),
)
TABLE_SCHEMAS = {"bids_participants", "bids_events", "analysis_comparison", "analysis_models", "analysis_paper_table",
                 "analysis_response_times", "analysis_presentation", "trials_csv", "brightness", "pauses_csv",
                 "keys_tsv", "analysis_across"}


def schema_names() -> list[str]:
    """Every schema of ``data_schema/``."""
    return sorted(p.name.removesuffix(".schema.json") for p in SCHEMA_DIR.glob("*.schema.json"))


def _head(path: Path, size: int) -> bytes:
    """The first ``size`` bytes of the regular file ``path`` (never the whole file)."""
    try:
        with path.open("rb") as handle:
            return handle.read(size)
    except OSError as error:
        raise InputError(one_line(f"{path}: cannot read ({error.strerror or error})")) from None


def infer_schema(path: Path) -> str:
    """The schema of a file the platform writes, from its name (and its first bytes: the SQLite
    header, a CSV's header line, a protocol's ``scenes`` key); the file is never read whole here."""
    if path.suffix in (".db", ".sqlite") or _head(path, 16) == SQLITE_MAGIC:
        return "study_database"
    for pattern, name in NAMED:
        if re.fullmatch(pattern, path.name):
            return name
    if path.suffix == ".toml":
        text = read_text(path, "TOML file")  # at most 4 MiB, as the loaders read it
        return "protocol" if PROTOCOL_KEY.search(text.split("\n[", 1)[0]) else "scene"
    if path.suffix == ".csv":
        header = _head(path, 64 * 1024).decode("utf-8", "replace").split("\n", 1)[0]
        for name in ("trials_csv", "pauses_csv", "brightness"):
            if set(schema(name)["required"]) <= {c.strip() for c in header.split(",")}:
                return name
    raise InputError(f"{path}: cannot tell its schema from the name; give --schema NAME ({', '.join(schema_names())})")


def database_document(path: Path) -> dict[str, list[dict]]:
    """A study database as its schema describes it: every table's rows, the trials' typed and
    without ``trial_id``."""
    from study.data.store import StudyStore  # here: the store is 25 ms of every check, needed for a database only

    trial = schema("trial")["properties"]
    store = StudyStore.open(path, read_only=True)
    try:
        document = {}
        for (table,) in store.connection.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name"):
            if table.startswith("sqlite_"):
                continue
            cursor = store.connection.execute(f'SELECT * FROM "{table}"')
            columns = [d[0] for d in cursor.description]
            document[table] = [dict(zip(columns, row)) for row in cursor.fetchall()]
    except sqlite3.Error as error:
        raise InputError(one_line(f"{path}: cannot read the study database ({error})")) from None
    finally:
        store.close()
    document["trials"] = [{c: typed_cell(v, trial[c]) for c, v in row.items() if c != "trial_id"}
                          for row in document.get("trials", [])]
    return document


def check_file(path: Path, name: str | None = None) -> str:
    """Validate ``path`` against schema ``name`` (inferred when None); InputError naming the first
    problem; the line to print when it passes."""
    if found := regular_file_problem(path):
        raise InputError(f"{path}: {'no such file' if found == 'not found' else found}")
    name = name or infer_schema(path)
    if name not in schema_names():
        raise InputError(f"--schema {name}: no such schema ({', '.join(schema_names())})")
    where = f"data_schema/{name}.schema.json"
    if name == "protocol":
        load_protocol(path)
        return f"{path}: a valid protocol ({where} and the loader's checks)"
    if name == "scene":
        load_scene(path)
        return f"{path}: a valid scene ({where} and the loader's checks)"
    if name == "study_database":
        document = database_document(path)
        validate(document, name, str(path))
        return f"{path}: valid against {where} ({len(document['trials'])} trials)"
    if name in TABLE_SCHEMAS:
        size, free = os.stat(path).st_size, available_bytes()
        limit = resource.getrlimit(resource.RLIMIT_AS)[0]  # `ulimit -v`
        if limit != resource.RLIM_INFINITY:
            free = limit if free is None else min(free, limit)
        if free is not None and size * TABLE_MEMORY_FACTOR > free:
            raise InputError(
                f"{path}: {gib(size)} of table needs about {gib(size * TABLE_MEMORY_FACTOR)} of memory to check, "
                f"and {gib(free)} is available"
            )
        bids = name.startswith("bids_") or name.endswith("_tsv")  # tab-separated, n/a missing
        separator, missing = ("\t", ("n/a",)) if bids else (",", ("",))
        try:
            rows = validate_table(path, name, separator, missing)
        except (ValueError, UnicodeDecodeError) as error:  # pandas' parser errors are ValueErrors
            raise InputError(one_line(f"{path}: not a readable {'TSV' if bids else 'CSV'} ({error})")) from None
        return f"{path}: valid against {where} ({len(rows)} rows)"
    content = read_bytes(path, "JSON document", MAX_JSON_BYTES)
    if schema(name).get("type") == "string":  # free text, checked as one string (a BIDS README)
        try:
            document = content.decode("utf-8")
        except UnicodeDecodeError as error:
            raise InputError(one_line(f"{path}: not UTF-8 text ({error})")) from None
        validate(document, name, str(path))
        return f"{path}: valid against {where}"
    try:
        text = content.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(one_line(f"{path}: not JSON (not UTF-8 text: {error})")) from None
    check_nesting(text, str(path))  # before the parser, which recurses once per level
    try:
        document = json.loads(text)
    except (ValueError, RecursionError) as error:
        raise InputError(one_line(f"{path}: not JSON ({str(error)[:200]})")) from None
    validate(document, name, str(path))
    return f"{path}: valid against {where}"
