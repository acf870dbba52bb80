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
import re
import sqlite3
import tomllib
from pathlib import Path

from data_schema import SCHEMA_DIR, schema, typed_cell, validate, validate_table
from renderer.scene import load_scene
from study.design.protocol import load_protocol
from thaumatrope.errors import InputError, one_line
from thaumatrope.output import SQLITE_MAGIC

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


def infer_schema(path: Path) -> str:
    """The schema of a file the platform writes, from its name (and, for a CSV, its header)."""
    if path.suffix in (".db", ".sqlite") or path.read_bytes()[:16] == SQLITE_MAGIC:
        return "study_database"
    for pattern, name in NAMED:
        if re.fullmatch(pattern, path.name):
            return name
    if path.suffix == ".toml":
        try:
            document = tomllib.loads(path.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise InputError(one_line(f"{path}: not TOML ({error})")) from None
        return "protocol" if "scenes" in document else "scene"  # a protocol lists scenes
    if path.suffix == ".csv":
        header = path.read_text(errors="replace").split("\n", 1)[0]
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
    if not path.is_file():
        raise InputError(f"{path}: no such file")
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
        bids = name.startswith("bids_") or name.endswith("_tsv")  # tab-separated, n/a missing
        separator, missing = ("\t", ("n/a",)) if bids else (",", ("",))
        try:
            rows = validate_table(path, name, separator, missing)
        except (ValueError, UnicodeDecodeError) as error:  # pandas' parser errors are ValueErrors
            raise InputError(one_line(f"{path}: not a readable {'TSV' if bids else 'CSV'} ({error})")) from None
        return f"{path}: valid against {where} ({len(rows)} rows)"
    if schema(name).get("type") == "string":  # free text, checked as one string (a BIDS README)
        try:
            document = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as error:
            raise InputError(one_line(f"{path}: not UTF-8 text ({error})")) from None
        validate(document, name, str(path))
        return f"{path}: valid against {where}"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as error:
        raise InputError(one_line(f"{path}: not JSON ({error})")) from None
    validate(document, name, str(path))
    return f"{path}: valid against {where}"
