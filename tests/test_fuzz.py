"""Fuzzing: generated scenes, protocols, trial CSVs and study databases, and hand-written hostile
files, each run through a command in isolation (:mod:`fuzz_harness`); every outcome must be one
line and exit 2, or a success (never for a case built to be refused), with no traceback, no
hang, no write outside the output folder and no input changed.

Size: ``FUZZ_CASES`` generated cases per category (default 8, the CI size; ``FUZZ_CASES_MERGE``
and the like per category); the hand-written cases of merge, stations, check, export and tune
--write (:func:`surface_cases`) run a sample of 11 unless ``FUZZ_FULL=1``; with
``FUZZ_REPORT=FILE`` the counts per category and outcome are written to FILE as a Markdown
table. ``docs/fuzzing.md`` gives the commands and the counts at the CI and larger sizes
(``scripts/fuzz_large.sh``, ``scripts/fuzz_surfaces.sh``).
"""

from __future__ import annotations

import csv
import io
import json
import os
import sqlite3
import tempfile
from collections import Counter
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from fuzz_harness import GOOD, Case, run_case
from helpers import protocol_document, run_cli, to_toml, write_protocol
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

CASES = int(os.environ.get("FUZZ_CASES", "8"))
REPORT = os.environ.get("FUZZ_REPORT")
COUNTS: Counter = Counter()


def fuzz_settings(category: str) -> settings:
    """``FUZZ_CASES_<CATEGORY>`` examples (``FUZZ_CASES_TRIALS_CSV``), else ``FUZZ_CASES``; reproducible."""
    cases = int(os.environ.get(f"FUZZ_CASES_{category.upper().replace('-', '_')}", CASES))
    return settings(
        max_examples=cases, derandomize=True, database=None, deadline=None, suppress_health_check=list(HealthCheck)
    )


SCENE = {
    "name": "fz",
    "dataset": "Shells",
    "setting": "A",
    "volume": {"phantom": "shells", "resolution": 8},
    "render": {"width": 16, "height": 12, "step": 0.5},
    "view": {"azimuth": 10.0, "volume_width_mm": 200.0},
    "stereo": {"interocular_mm": 63.0, "viewing_distance_mm": 600.0},
    "transfer_function": {"points": [[0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0, 0.4]], "table_size": 256},
    "shading": {"enabled": True, "blur_sigma": 1.0},
    "thaumatrope": {"period": 3, "mask_kernel": 7, "white": 2.0},
    "probes": {"red": [0.4, 0.5, 0.5], "green": [0.6, 0.5, 0.5]},
}

HOSTILE_NUMBERS = [
    0,
    -1,
    1,
    2,
    3.0,
    64.0,
    1e300,
    -1e300,
    1e-300,
    float("nan"),
    float("inf"),
    float("-inf"),
    10**12,
    2**63,
    10**400,
    1000000001,
    0.5,
    True,
]
HOSTILE_TEXT = [
    "",
    " ",
    "..",
    "../../ESCAPED",
    "a/b",
    "/dev/zero",
    "x" * 300,
    "nul\x00byte",
    "é",
    "{volumes}/nothing",
    "%s%n",
    "'; DROP TABLE trials; --",
    "\n",
    "NaN",
]
values = st.recursive(
    st.one_of(
        st.sampled_from(HOSTILE_NUMBERS),
        st.sampled_from(HOSTILE_TEXT),
        st.integers(),
        st.booleans(),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=40),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.sampled_from(["a", "path", "x"]), inner, max_size=3)
    ),
    max_leaves=8,
)


def record(category: str, outcome: str) -> None:
    COUNTS[(category, outcome)] += 1


@pytest.fixture(scope="module", autouse=True)
def report():
    yield
    if REPORT:
        Path(REPORT).write_text(json.dumps([[c, o, n] for (c, o), n in sorted(COUNTS.items())]) + "\n")


@pytest.fixture(scope="module")
def jail(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def check(case: Case, jail: Path) -> None:
    outcome = run_case(case, jail / "j")
    record(case.category, outcome)
    stderr = jail / "j" / "case" / "stderr"
    assert outcome in GOOD, (
        f"{case.category}/{case.name}: {outcome}: "
        f"{stderr.read_text(errors='replace')[-800:] if stderr.exists() else ''}"
    )


@st.composite
def mutated(draw, document: dict) -> tuple[dict, str]:
    """``document`` with 1 to 3 fields (or tables) replaced, removed or added; and what changed."""
    document = {k: (dict(v) if isinstance(v, dict) else v) for k, v in document.items()}
    changes = []
    for _ in range(draw(st.integers(1, 3))):
        table = draw(st.sampled_from(sorted(document)))
        action = draw(st.sampled_from(["replace", "replace", "replace", "remove", "add"]))
        if isinstance(document[table], dict) and document[table] and action != "add":
            key = draw(st.sampled_from(sorted(document[table])))
            if action == "remove":
                document[table].pop(key)
            else:
                document[table][key] = draw(values)
            changes.append(f"{action} {table}.{key}")
        elif action == "add":
            document[draw(st.sampled_from(["extra", "name", "title", "seed"]))] = draw(values)
            changes.append("add")
        elif action == "remove":
            document.pop(table)
            changes.append(f"remove {table}")
        else:
            document[table] = draw(values)
            changes.append(f"replace {table}")
    return document, ", ".join(changes)


def toml_text(document: dict) -> bytes:
    try:
        return to_toml(document).encode("utf-8", "surrogatepass")
    except (TypeError, ValueError):
        return b"not = [toml"


@fuzz_settings("scene")
@given(data=st.data())
def test_generated_scenes(data, jail):
    document, changes = data.draw(mutated(SCENE))
    command = data.draw(
        st.sampled_from(
            [
                ["render", "{in}/scene.toml", "--out", "{out}"],
                ["stimulus", "{in}/scene.toml", "--condition", "thaumatrope", "--out", "{out}"],
            ]
        )
    )
    check(Case("scene", changes, {"scene.toml": toml_text(document)}, command), jail)


@cache
def protocol_files() -> dict[str, bytes]:
    """A valid protocol's scene files (relative path -> bytes), made once."""
    with tempfile.TemporaryDirectory() as folder:
        write_protocol(Path(folder))
        return {
            str(p.relative_to(folder)): p.read_bytes()
            for p in Path(folder).rglob("*.toml")
            if p.name != "protocol.toml"
        }


@fuzz_settings("protocol")
@given(data=st.data())
def test_generated_protocols(data, jail):
    scenes = sorted(protocol_files())
    document, changes = data.draw(mutated(protocol_document(scenes, participants=2)))
    command = data.draw(
        st.sampled_from(
            [["plan", "{in}/protocol.toml"], ["run", "{in}/protocol.toml", "--simulate-study", "--data", "{out}/s.db"]]
        )
    )
    files = {**protocol_files(), "protocol.toml": toml_text(document)}
    check(Case("protocol", changes, files, command), jail)


@cache
def study_files() -> tuple[bytes, str]:
    """A finished simulated study's database and its CSV export, made once."""
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        protocol = write_protocol(folder, participants=4)
        assert run_cli("run", protocol, "--simulate-study", "--data", folder / "s.db")[0] == 0
        assert run_cli("export", folder / "s.db", "--csv", folder / "t.csv")[0] == 0
        return (folder / "s.db").read_bytes(), (folder / "t.csv").read_text()


CELL = st.one_of(st.sampled_from([str(v) for v in HOSTILE_NUMBERS] + HOSTILE_TEXT), st.text(max_size=30))


@fuzz_settings("trials-csv")
@given(data=st.data())
def test_generated_trial_csvs(data, jail):
    rows = list(csv.reader(io.StringIO(study_files()[1])))
    action = data.draw(st.sampled_from(["cell", "cell", "cell", "label", "drop-column", "duplicate-row", "cut"]))
    if action == "label":  # a label column's cell set to another row's label, or to one pandas reads as a position
        name = data.draw(st.sampled_from(["dataset", "setting", "scene", "condition", "participant_id"]))
        column = rows[0].index(name)
        labels = sorted({r[column] for r in rows[1:]}) + ["0", "1", "-1", "nan", "dataset", "scene", "condition"]
        for _ in range(data.draw(st.integers(1, 3))):
            rows[data.draw(st.integers(1, len(rows) - 1))][column] = data.draw(st.sampled_from(labels))
    elif action == "cell":
        for _ in range(data.draw(st.integers(1, 4))):
            row, column = data.draw(st.integers(0, len(rows) - 1)), data.draw(st.integers(0, len(rows[0]) - 1))
            rows[row][column] = data.draw(CELL).replace("\x00", "")
    elif action == "drop-column":
        column = data.draw(st.integers(0, len(rows[0]) - 1))
        rows = [r[:column] + r[column + 1 :] for r in rows]
    elif action == "duplicate-row":
        rows.append(rows[data.draw(st.integers(1, len(rows) - 1))])
    buffer = io.StringIO()
    csv.writer(buffer).writerows(rows)
    text = buffer.getvalue()
    if action == "cut":
        text = text[: data.draw(st.integers(0, len(text)))]
    check(Case("trials-csv", action, {"t.csv": text.encode()}, ["analyze", "{in}/t.csv", "--out", "{out}"]), jail)


DATABASE_COLUMNS = {
    "study": ["name", "title", "participants", "conditions", "seed", "store_format", "protocol_text"],
    "participants": ["participant_id", "slot", "status", "simulated"],
    "sessions": ["participant_id", "outcome", "stand_in_datasets"],
    "trials": [
        "study",
        "participant_id",
        "rating",
        "correct",
        "scene",
        "dataset",
        "session_id",
        "onset_s",
        "refresh_hz",
        "simulated",
        "observer_model",
        "stand_in",
        "order_position",
    ],
}


@fuzz_settings("database")
@given(data=st.data())
def test_generated_databases(data, jail):
    content = bytearray(study_files()[0])
    action = data.draw(st.sampled_from(["update", "update", "update", "bytes", "cut"]))
    if action == "update":
        table = data.draw(st.sampled_from(sorted(DATABASE_COLUMNS)))
        column = data.draw(st.sampled_from(DATABASE_COLUMNS[table]))
        value = data.draw(
            st.one_of(st.sampled_from(HOSTILE_NUMBERS[:-3] + HOSTILE_TEXT), st.binary(max_size=8), st.none())
        )
        if isinstance(value, int) and abs(value) > 2**63 - 1:  # SQLite's integers are 64-bit: the nearest it stores
            value = float(value) if abs(value) < 2**1023 else str(value)
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "s.db"
            path.write_bytes(bytes(content))
            connection = sqlite3.connect(path)
            try:
                connection.execute(
                    f"UPDATE {table} SET {column} = ? WHERE rowid = (SELECT MIN(rowid) FROM {table})", (value,)
                )
                connection.commit()
            except sqlite3.Error:
                pass  # a NOT NULL or CHECK constraint: the unchanged database is a case too
            finally:
                connection.close()
            content = bytearray(path.read_bytes())
        action = f"update {table}.{column}"
    elif action == "bytes":
        for _ in range(data.draw(st.integers(1, 4))):
            offset = data.draw(st.integers(0, len(content) - 1))
            content[offset] = data.draw(st.integers(0, 255))
    else:
        content = content[: data.draw(st.integers(0, len(content)))]
    command = data.draw(
        st.sampled_from(
            [
                ["slots", "{in}/s.db"],
                ["export", "{in}/s.db", "--csv", "{out}/t.csv", "--bids", "{out}/bids"],
                ["analyze", "{in}/s.db", "--out", "{out}"],
            ]
        )
    )
    check(Case("database", action, {"s.db": bytes(content)}, command), jail)


def hostile_cases() -> list[Case]:
    """Hand-written: pipes, devices, links, huge and deep values, headers that lie."""
    scene = toml_text(SCENE)
    with_volume = lambda body: to_toml({**SCENE, "volume": body}).encode()
    render = ["render", "{in}/scene.toml", "--out", "{out}"]
    npy = io.BytesIO()
    np.save(npy, np.zeros((4, 4, 4), dtype=np.uint8))
    cut_npy = npy.getvalue()[:-10]
    db, table = study_files()
    cases = [
        Case("hostile", "scene is a fifo", {"scene.toml": "fifo"}, render, refuse=True),
        Case("hostile", "scene is /dev/zero", {"scene.toml": "link:/dev/zero"}, render, refuse=True),
        Case("hostile", "scene is a link loop", {"scene.toml": "link:{in}/scene.toml"}, render, refuse=True),
        Case(
            "hostile",
            "scene nested 1000 deep",
            {"scene.toml": b"x = " + b"[" * 1000 + b"]" * 1000},
            render,
            refuse=True,
        ),
        Case(
            "hostile",
            "scene with a 5000-digit integer",
            {"scene.toml": scene.replace(b'"width" = 16', b'"width" = ' + b"9" * 5000)},
            render,
            refuse=True,
        ),
        Case("hostile", "scene of 6 MiB", {"scene.toml": scene + b"#" * (6 * 2**20)}, render, refuse=True),
        Case(
            "hostile",
            "volume is a fifo",
            {
                "scene.toml": with_volume({"path": "v.raw", "format": "raw", "dtype": "uint8", "slice_shape": [4, 4]}),
                "v.raw": "fifo",
            },
            render,
            refuse=True,
        ),
        Case(
            "hostile",
            "volume is /dev/zero",
            {
                "scene.toml": with_volume(
                    {"path": "/dev/zero", "format": "raw", "dtype": "uint8", "slice_shape": [4, 4]}
                )
            },
            render,
            refuse=True,
        ),
        Case(
            "hostile",
            "npy cut short",
            {"scene.toml": with_volume({"path": "v.npy"}), "v.npy": cut_npy},
            render,
            refuse=True,
        ),
        Case(
            "hostile",
            "nrrd sizes lie",
            {
                "scene.toml": with_volume({"path": "v.nrrd"}),
                "v.nrrd": b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 100000 100000 100000\nencoding: raw\n\n\x00",
            },
            render,
            refuse=True,
        ),
        Case(
            "hostile",
            "nifti header lies",
            {"scene.toml": with_volume({"path": "v.nii"}), "v.nii": b"\x5c\x01" + b"\x00" * 400},
            render,
            refuse=True,
        ),
        Case(
            "hostile",
            "sqlite header lies",
            {"s.db": db[:16] + b"\x00\x03" + db[18:]},
            ["slots", "{in}/s.db"],
            refuse=True,
        ),
        Case("hostile", "database is a fifo", {"s.db": "fifo"}, ["slots", "{in}/s.db"], refuse=True),
        Case("hostile", "csv is a fifo", {"t.csv": "fifo"}, ["analyze", "{in}/t.csv", "--out", "{out}"], refuse=True),
        Case("hostile", "protocol is a fifo", {"p.toml": "fifo"}, ["plan", "{in}/p.toml"], refuse=True),
        Case(
            "hostile",
            "left.png links outside",
            {"scene.toml": scene},
            render,
            refuse=True,
            setup=["link:left.png={jail}/outside"],
        ),
        Case(
            "hostile",
            "csv onto a link outside",
            {"s.db": db},
            ["export", "{in}/s.db", "--csv", "{out}/t.csv"],
            refuse=True,
            setup=["link:t.csv={jail}/outside"],
        ),
        Case(
            "hostile",
            "csv onto the database's wal",
            {"s.db": db},
            ["export", "{in}/s.db", "--csv", "{in}/s.db-wal"],
            refuse=True,
        ),
        Case(
            "hostile",
            "analyze into its input's folder",
            {"t.csv": table},
            ["analyze", "{in}/t.csv", "--out", "{in}"],
            refuse=True,
        ),
        Case(
            "hostile",
            "out is a file",
            {"scene.toml": scene, "f": b"x"},
            ["render", "{in}/scene.toml", "--out", "{in}/f"],
            refuse=True,
        ),
    ]
    return cases


HOSTILE_CASES = 20


@pytest.mark.parametrize("index", range(HOSTILE_CASES))
def test_hostile_files(index, jail):
    cases = hostile_cases()
    assert len(cases) == HOSTILE_CASES
    assert b"9" * 5000 in cases[4].files["scene.toml"]
    check(cases[index], jail)


# ---------------------------------------------------------------------------- merge, stations, check, export, tune


@cache
def station_files() -> tuple[bytes, bytes, bytes]:
    """Two finished stations' databases of one 4-slot simulated study (a: slots 0-1, b: slots 2-3),
    and the study merged from station a alone; made once."""
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        protocol = write_protocol(folder, participants=4)
        for name, block in (("a", "0-1"), ("b", "2-3")):
            command = ("run", protocol, "--simulate-study", "--station", name, "--slots", block)
            assert run_cli(*command, "--data", folder / f"{name}.db")[0] == 0
        assert run_cli("merge", folder / "a.db", "--out", folder / "m.db")[0] == 0
        return tuple((folder / f"{name}.db").read_bytes() for name in ("a", "b", "m"))


@cache
def bids_description() -> bytes:
    """The dataset_description.json of a BIDS export of :func:`study_files`' database (an earlier export)."""
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        (folder / "s.db").write_bytes(study_files()[0])
        assert run_cli("export", folder / "s.db", "--bids", folder / "b")[0] == 0
        return (folder / "b" / "dataset_description.json").read_bytes()


#: Columns of a station's database that merge, slots and check read, by table.
STATION_COLUMNS = {
    "stations": ["station", "first_slot", "last_slot", "created_utc", "merged_utc"],
    "slot_transfers": ["slot", "from_station", "to_station", "recorded_by"],
    "participants": ["participant_id", "slot", "status"],
    "sessions": ["session_id", "participant_id"],
    "trials": ["participant_id", "rating", "scene", "order_position", "session_id", "practice", "correct"],
    "study": ["protocol_text", "scene_files", "conditions", "participants", "name"],
}
STATION_VALUES = st.one_of(
    st.sampled_from([*HOSTILE_NUMBERS[:-3], *HOSTILE_TEXT, 10**12, -(10**12), 9999, "a", "b", "x", 99]),
    st.binary(max_size=8),
    st.none(),
)
#: Deeply nested text, as a hostile editor writes it (JSON and TOML alike).
DEEP = st.integers(33, 20000).map(lambda n: "x = " + "[" * n + "]" * n)


def sql_edit(content: bytes, statements: list[tuple[str, tuple]]) -> bytes:
    """``content`` (a database) with ``statements`` applied; a statement SQLite refuses (a constraint) is skipped."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "s.db"
        path.write_bytes(content)
        connection = sqlite3.connect(path)
        for sql, parameters in statements:
            try:
                connection.execute(sql, parameters)
                connection.commit()
            except sqlite3.Error:
                connection.rollback()
        connection.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        connection.close()
        return path.read_bytes()


@st.composite
def damaged_database(draw, content: bytes, columns: dict[str, list[str]]) -> tuple[bytes, str]:
    """``content`` with a cell set to a hostile value, a table dropped or added (a name with a
    quote), stored text nested deep, bytes overwritten or the file cut; and what was done."""
    action = draw(st.sampled_from(["update", "update", "update", "update", "drop", "table", "deep", "bytes", "cut"]))
    if action == "update":
        table = draw(st.sampled_from(sorted(columns)))
        column = draw(st.sampled_from(columns[table]))
        value = draw(STATION_VALUES)
        if isinstance(value, int) and abs(value) > 2**63 - 1:  # SQLite's integers are 64-bit: the nearest it stores
            value = float(value) if abs(value) < 2**1023 else str(value)
        rows = draw(st.sampled_from(["(SELECT MIN(rowid) FROM {t})", "(SELECT MAX(rowid) FROM {t})"]))
        sql = f'UPDATE "{table}" SET "{column}" = ? WHERE rowid = {rows.format(t=table)}'
        return sql_edit(content, [(sql, (value,))]), f"update {table}.{column} = {value!r:.40}"
    if action == "drop":
        table = draw(st.sampled_from(["slot_transfers", "stations", "station_participants", "sessions"]))
        return sql_edit(content, [(f"DROP TABLE {table}", ())]), f"drop {table}"
    if action == "table":
        name = draw(st.sampled_from(['odd"name', "x'y", "a b", "[t]", 'q""q', "participants2"]))
        kind = draw(st.sampled_from(["participant_id TEXT", "session_id INTEGER", "v TEXT"]))
        quoted = '"' + name.replace('"', '""') + '"'
        statements = [(f"CREATE TABLE {quoted} ({kind})", ()), (f"INSERT INTO {quoted} VALUES (?)", ("sim-01",))]
        return sql_edit(content, statements), f"add table {name!r} ({kind})"
    if action == "deep":
        column = draw(st.sampled_from(["protocol_text", "scene_files", "conditions"]))
        return sql_edit(content, [(f"UPDATE study SET {column} = ?", (draw(DEEP),))]), f"deep study.{column}"
    data = bytearray(content)
    if action == "bytes":
        for _ in range(draw(st.integers(1, 6))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        return bytes(data), "bytes"
    return bytes(data[: draw(st.integers(0, len(data)))]), "cut"


#: ``--out`` names of merge, mostly plain; the hostile ones are refused.
OUT_NAMES = ["m.db"] * 6 + ["m.db-journal", "a.db-wal", "b.db-shm", "", "no/m.db", "."]


@fuzz_settings("merge")
@given(data=st.data())
def test_generated_merges(data, jail):
    a, b, merged = station_files()
    damaged, changes = data.draw(damaged_database(b, STATION_COLUMNS))
    out = data.draw(st.sampled_from(OUT_NAMES))
    into = out == "m.db" and data.draw(st.booleans())  # into a merged study that holds station a already
    setup = ["copy:m.db=in/m0.db"] if into else []
    command = ["merge", "{in}/a.db", "{in}/b.db", "--out", "{out}/" + out]
    case = Case("merge", f"{changes}; --out {out!r}{' (merged before)' * into}", {"a.db": a, "b.db": damaged,
                "m0.db": merged}, command, refuse=out != "m.db", setup=setup)  # fmt: skip
    check(case, jail)


@fuzz_settings("stations")
@given(data=st.data())
def test_generated_stations(data, jail):
    damaged, changes = data.draw(damaged_database(station_files()[0], STATION_COLUMNS))
    command = data.draw(
        st.sampled_from(
            [
                ["slots", "{in}/a.db"],
                ["slots", "{out}/a.db", "--hand-over", "1", "--to", "b"],  # these write: a copy under out/
                ["slots", "{out}/a.db", "--take-over", "2", "--from", "b"],
                ["slots", "{out}/a.db", "--give-back", "sim-01"],
                ["check", "{in}/a.db"],
                ["export", "{in}/a.db", "--csv", "{out}/t.csv"],
            ]
        )
    )
    check(Case("stations", changes, {"a.db": damaged}, command, setup=["copy:a.db=in/a.db"]), jail)


#: File names ``check`` infers a schema from, and what it reads them as.
CHECK_NAMES = ["render.json", "stimulus.json", "display-checks.json", "figures.json", "dataset_description.json",
               "participants.json", "sub-01_task-depth_events.tsv", "participants.tsv", "table2.csv", "t.csv",
               "scene.toml", "protocol.toml", "s.db", "x.bin"]  # fmt: skip


@st.composite
def check_input(draw) -> tuple[str, bytes, str]:
    """A file for ``check``: a generated JSON value, text nested deep, a damaged study database or CSV."""
    name = draw(st.sampled_from(CHECK_NAMES))
    kind = draw(st.sampled_from(["value", "value", "deep", "deep-object", "text", "database", "csv"]))
    if kind == "value":
        content = json.dumps(draw(values), allow_nan=True).encode()
    elif kind in ("deep", "deep-object"):
        depth = draw(st.integers(33, 100000))
        opener, closer = ("[", "]") if kind == "deep" else ('{"a":', "}")
        body = opener * depth + "1" + closer * depth
        content = (("x = " + body.replace('{"a":', "{a=")) if name.endswith(".toml") else body).encode()
    elif kind == "text":
        content = draw(st.text(max_size=200)).encode("utf-8", "surrogatepass")
    elif kind == "database":
        content = draw(damaged_database(study_files()[0], DATABASE_COLUMNS))[0]
    else:
        rows = study_files()[1].splitlines()
        cut = draw(st.integers(0, len(rows)))
        content = "\n".join(rows[:cut] + [draw(st.text(max_size=60)).replace("\x00", "")]).encode("utf-8", "replace")
    return name, content, kind


@fuzz_settings("check")
@given(data=st.data())
def test_generated_checks(data, jail):
    name, content, kind = data.draw(check_input())
    schema = data.draw(st.sampled_from([None, None, "render", "stimulus", "trials_csv", "study_database", "scene"]))
    command = ["check", "{in}/" + name] + (["--schema", schema] if schema else [])
    check(Case("check", f"{kind} {name} --schema {schema}", {name: content}, command), jail)


#: Hostile targets of ``export --csv``: (name, setup, refused).
EXPORT_TARGETS = [
    ("t.csv", [], False),
    ("t.csv", ["link:t_pauses.csv={jail}/outside"], True),
    ("t.csv", ["link:t_pauses.csv={jail}/missing"], True),
    ("t.csv", ["link:t.csv={jail}/missing"], True),
    ("t.csv", ["dir:t_pauses.csv"], True),
    ("t.csv", ["link:t.csv=t.csv"], True),
    ("", [], True),
    ("no/t.csv", [], True),
    ("s.db-journal", [], True),
    ("x.db-wal", [], True),
    ("x.db-shm", [], True),
    (".", [], True),
    ("dir", ["dir:dir"], True),
]


@fuzz_settings("export")
@given(data=st.data())
def test_generated_exports(data, jail):
    name, setup, refused = data.draw(st.sampled_from(EXPORT_TARGETS))
    bids = data.draw(st.sampled_from([None, None, "b", "b-link-sub", "b-link"]))
    command = ["export", "{in}/s.db", "--csv", "{out}/" + name]
    files = {"s.db": study_files()[0], "dd.json": bids_description()}
    if bids:  # b-link-sub: an earlier export whose subject folder was replaced by a link
        command += ["--bids", "{out}/b"]
        earlier = ["dir:b", "copy:b/dataset_description.json=in/dd.json", "link:b/sub-sim01={jail}"]
        setup = setup + {"b": [], "b-link": ["link:b={jail}"], "b-link-sub": earlier}[bids]
        refused = refused or bids != "b"
    changes = "valid"
    if data.draw(st.integers(0, 3)) == 0:
        files["s.db"], changes = data.draw(damaged_database(study_files()[0], DATABASE_COLUMNS))
        refused = refused or None  # a damaged database may still export
    absent = ["out/t.csv"] if refused and name == "t.csv" and "link:t.csv" not in " ".join(setup) else []
    case = Case("export", f"{changes}; --csv {name!r} {setup} --bids {bids}", files, command,
                refuse=bool(refused), setup=setup, absent=absent)  # fmt: skip
    check(case, jail)


@cache
def tunable_scene() -> bytes:
    """A shipped scene made small enough that ``tune`` measures it in seconds (and names no record)."""
    text = (Path(__file__).resolve().parent.parent / "protocols" / "scenes" / "shells_A.toml").read_text()
    lines = [line for line in text.splitlines() if not line.startswith("tuning")]
    return "\n".join("resolution = 64" if line.startswith("resolution") else line for line in lines).encode() + b"\n"


#: ``tune --write`` targets, each refused before any measuring: (what, setup, scene path).
TUNE_TARGETS = [
    ("scene a link", ["copy:real.toml=in/scene.toml", "link:scene.toml=real.toml"], "scene.toml"),
    ("scene a dangling link", ["link:scene.toml={jail}/missing.toml"], "scene.toml"),
    ("scene read-only", ["copy:scene.toml=in/scene.toml", "chmod:scene.toml=0444"], "scene.toml"),
    ("record a link", ["copy:scene.toml=in/scene.toml", "link:scene.tune.json={jail}/outside"], "scene.toml"),
    ("record a folder", ["copy:scene.toml=in/scene.toml", "dir:scene.tune.json"], "scene.toml"),
    ("record a database", ["copy:scene.toml=in/scene.toml", "copy:scene.tune.json=in/s.db"], "scene.toml"),
    ("scene a fifo", [], "{in}/fifo.toml"),
    ("scene a journal name", ["copy:scene.toml-journal=in/scene.toml"], "scene.toml-journal"),
]


@fuzz_settings("tune-write")
@given(data=st.data())
def test_generated_tune_writes(data, jail):
    what, setup, scene = data.draw(st.sampled_from(TUNE_TARGETS))
    document, changes = data.draw(st.one_of(st.just((None, "valid")), mutated(SCENE)))
    scene_text = tunable_scene() if document is None else toml_text(document)
    files = {"scene.toml": scene_text, "s.db": study_files()[0], "fifo.toml": "fifo"}
    path = scene if scene.startswith("{in}") else "{out}/" + scene
    command = ["tune", path, "--out", "{out}/t", "--write", "--size", "16x12", "--rays", "16"]
    check(Case("tune-write", f"{what}; {changes}", files, command, refuse=True, setup=setup), jail)


def surface_cases() -> list[Case]:
    """Hand-written, one per hostile input found on merge, stations, check, export and tune --write."""
    a, b, merged = station_files()
    db = study_files()[0]
    stations = {"a.db": a, "b.db": b}
    merge = ["merge", "{in}/a.db", "{in}/b.db", "--out"]

    def station_b(*statements: tuple[str, tuple]) -> dict[str, bytes]:
        return {"a.db": a, "b.db": sql_edit(b, list(statements))}

    def study(*statements: tuple[str, tuple]) -> dict[str, bytes]:
        return {"s.db": sql_edit(db, list(statements))}

    tune_write = ["tune", "{out}/scene.toml", "--out", "{out}/t", "--write", "--size", "16x12", "--rays", "16"]
    deep_protocol = ("UPDATE study SET protocol_text = ?", ("x = " + "[" * 100000 + "]" * 100000,))
    blob_protocol = ("UPDATE study SET protocol_text = ?", (b"\x00\xff" * 8,))
    cases = [
        *(Case("merge", f"--out {name}", stations, [*merge, "{in}/" + name], refuse=True)
          for name in ("ref.db-journal", "a.db-wal", "b.db-shm")),
        Case("merge", "--out a dangling link", stations, [*merge, "{out}/m.db"], refuse=True,
             setup=["link:m.db={jail}/made-outside.db"]),
        Case("merge", "--out a link loop", stations, [*merge, "{out}/m.db"], refuse=True, setup=["link:m.db=m.db"]),
        Case("merge", "a station a link loop", {"a.db": "link:{in}/a.db", "b.db": b}, [*merge, "{out}/m.db"],
             refuse=True),
        Case("merge", "--out in a missing folder", stations, [*merge, "{out}/no/m.db"], refuse=True),
        Case("merge", "--out ''", stations, [*merge, ""], refuse=True),
        Case("merge", "last_slot 10^12", station_b(("UPDATE stations SET last_slot = ?", (10**12,))),
             [*merge, "{out}/m.db"], refuse=True),
        Case("merge", "first_slot 'x'", station_b(("UPDATE stations SET first_slot = 'x'", ())),
             [*merge, "{out}/m.db"], refuse=True),
        Case("merge", "a station claiming 10000 slots", station_b(("UPDATE stations SET last_slot = 10001", ())),
             [*merge, "{out}/m.db"], refuse=True),
        Case("merge", "slot_transfers dropped", station_b(("DROP TABLE slot_transfers", ())),
             [*merge, "{out}/m.db"], refuse=True),
        Case("merge", "a table named with a quote, at both stations",
             {name: sql_edit(content, [('CREATE TABLE "x""y" (v TEXT)', ()), ('INSERT INTO "x""y" VALUES (1)', ())])
              for name, content in stations.items()}, [*merge, "{out}/m.db"]),
        Case("merge", "rating 99", station_b(("UPDATE trials SET rating = 99 WHERE rowid = 3", ())),
             [*merge, "{out}/m.db"], refuse=True),
        Case("merge", "a trial of an unknown participant",
             station_b(("UPDATE trials SET participant_id = 'nobody' WHERE rowid = 2", ())),
             [*merge, "{out}/m.db"], refuse=True),
        Case("merge", "a stored protocol nested 100000 deep", station_b(deep_protocol), [*merge, "{out}/m.db"],
             refuse=True),
        Case("merge", "into a merged study, rating 99",
             {**station_b(("UPDATE trials SET rating = 99", ())), "m0.db": merged}, [*merge, "{out}/m.db"],
             refuse=True, setup=["copy:m.db=in/m0.db"]),
        Case("merge", "valid, into a merged study", {**stations, "m0.db": merged}, [*merge, "{out}/m.db"],
             setup=["copy:m.db=in/m0.db"]),
        Case("stations", "slots: last_slot 10^12", {"a.db": sql_edit(a, [("UPDATE stations SET last_slot = ?",
             (10**12,))])}, ["slots", "{in}/a.db"], refuse=True),
        Case("stations", "check: last_slot 10^12", {"a.db": sql_edit(a, [("UPDATE stations SET last_slot = ?",
             (10**12,))])}, ["check", "{in}/a.db"], refuse=True),
        Case("stations", "check: a blob station name", {"a.db": sql_edit(a, [("UPDATE stations SET station = ?",
             (b"\x00a",))])}, ["check", "{in}/a.db"], refuse=True),
        Case("stations", "run --data a dangling link", {"p.toml": b"x"}, ["slots", "{out}/s.db"], refuse=True,
             setup=["link:s.db={jail}/missing.db"]),
        Case("stations", "analyze: a stored protocol nested 100000 deep", study(deep_protocol),
             ["analyze", "{in}/s.db", "--out", "{out}"], refuse=True),
        Case("stations", "analyze: a stored protocol that is a blob", study(blob_protocol),
             ["analyze", "{in}/s.db", "--out", "{out}"], refuse=True),
        *(Case("check", f"{name} nested 5000 deep", {name: b"[" * 5000 + b"]" * 5000}, ["check", "{in}/" + name],
               refuse=True) for name in ("render.json", "stimulus.json", "display-checks.json")),
        Case("check", "TOML nested 100000 deep", {"p.toml": b"x = " + b"[" * 100000 + b"]" * 100000},
             ["check", "{in}/p.toml"], refuse=True),
        Case("check", "a 6 GB CSV under a 4 GiB address space", {}, ["check", "{in}/t.csv"], refuse=True,
             setup=["sparse:in/t.csv=6000000000"], limits={"as": 4 * 2**30}),
        Case("check", "a 6 GB database", {}, ["check", "{in}/s.db"], refuse=True,
             setup=["sparse:in/s.db=6000000000"], limits={"as": 4 * 2**30}),
        Case("check", "a 6 GB render.json", {}, ["check", "{in}/render.json"], refuse=True,
             setup=["sparse:in/render.json=6000000000"], limits={"as": 4 * 2**30}),
        Case("check", "a 6 GB scene", {}, ["check", "{in}/scene.toml"], refuse=True,
             setup=["sparse:in/scene.toml=6000000000"], limits={"as": 4 * 2**30}),
        Case("export", "--csv ''", {"s.db": db}, ["export", "{in}/s.db", "--csv", ""], refuse=True),
        Case("export", "--csv into a missing folder", {"s.db": db}, ["export", "{in}/s.db", "--csv", "{out}/no/t.csv"],
             refuse=True, absent=["out/no"]),
        Case("export", "the pauses file a link", {"s.db": db}, ["export", "{in}/s.db", "--csv", "{out}/t.csv"],
             refuse=True, setup=["link:t_pauses.csv={jail}/outside"], absent=["out/t.csv"]),
        Case("export", "a BIDS subject folder a link", {"s.db": db, "dd.json": bids_description()},
             ["export", "{in}/s.db", "--bids", "{out}/b"], refuse=True,
             setup=["dir:b", "copy:b/dataset_description.json=in/dd.json", "link:b/sub-sim01={jail}"]),
        Case("export", "a stored protocol that is a blob", study(blob_protocol),
             ["export", "{in}/s.db", "--bids", "{out}/b"], refuse=True),
        Case("tune-write", "a symbolic link to the scene", {"scene.toml": tunable_scene()},
             tune_write, refuse=True,
             setup=["copy:real.toml=in/scene.toml", "link:scene.toml=real.toml"], absent=["out/scene.tune.json"]),
        Case("tune-write", "a read-only scene", {"scene.toml": tunable_scene()},
             tune_write, refuse=True,
             setup=["copy:scene.toml=in/scene.toml", "chmod:scene.toml=0444"], absent=["out/scene.tune.json"]),
        Case("scene", "a 5000-point transfer function with a bad point",
             {"scene.toml": toml_text({**SCENE, "transfer_function": {"points": [[0.0, 0.0, 0.0, 0.0, 0.0]] * 4999
                                       + [[2.0, 1.0, 1.0, 1.0, 9.0]]}})},
             ["render", "{in}/scene.toml", "--out", "{out}"], refuse=True),
        Case("scene", "view.volume_width_mm 1e-300", {"scene.toml": toml_text({**SCENE, "view": {"volume_width_mm":
             1e-300}})}, ["render", "{in}/scene.toml", "--out", "{out}"], refuse=True),
        Case("scene", "stimulus: a missing tune record, then an error",
             {"scene.toml": toml_text({**SCENE, "render": {**SCENE["render"], "tuning": "missing.tune.json"}})},
             ["stimulus", "{in}/scene.toml", "--condition", "thaumatrope", "--out", "{in}/scene.toml"], refuse=True),
    ]
    return cases


#: Every case of :func:`surface_cases` runs with ``FUZZ_FULL=1``; otherwise every fourth (the CI sample, 11).
SURFACE_CASES = 42
SURFACE_RUN = range(SURFACE_CASES) if os.environ.get("FUZZ_FULL") else range(0, SURFACE_CASES, 4)


def test_surface_cases_are_all_listed():
    assert len(surface_cases()) == SURFACE_CASES


@pytest.mark.parametrize("index", SURFACE_RUN)
def test_surface_cases(index, jail):
    check(surface_cases()[index], jail)
