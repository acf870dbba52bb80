"""Fuzzing: generated scenes, protocols, trial CSVs and study databases, and hand-written hostile
files, each run through a command in isolation (:mod:`fuzz_harness`); every outcome must be one
line and exit 2, or a success (never for a case built to be refused), with no traceback, no
hang, no write outside the output folder and no input changed.

Size: ``FUZZ_CASES`` generated cases per category (default 8, the CI size); with
``FUZZ_REPORT=FILE`` the counts per category and outcome are written to FILE as a Markdown
table. ``docs/fuzzing.md`` gives the command and the counts at the CI and a larger size.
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
    action = data.draw(st.sampled_from(["cell", "cell", "cell", "drop-column", "duplicate-row", "cut"]))
    if action == "cell":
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
        value = float(value) if isinstance(value, int) and abs(value) > 2**63 - 1 else value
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
