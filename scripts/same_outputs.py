"""Prove that a change of code changes no output: capture every command's outputs, then compare two captures.

``produce OUTDIR`` runs the ``thaumatrope`` command line (and nothing else: no project module is
imported, so the script works on any layout of the packages) on the shipped scenes and protocols:
``render`` (with ``--float``), ``stimulus`` for the three conditions, ``figures``, a simulated study
of ``protocols/demo.toml`` and ``protocols/experiment1.toml`` (``--stand-in`` for its missing
scans), ``export`` (CSV and BIDS) and ``analyze``. Every command line, exit code, stdout and stderr
goes to ``OUTDIR/commands.json``. The inputs are copied to ``OUTDIR/inputs/`` first and every
command runs in ``OUTDIR`` with relative paths, so no output names the folder it was written to.

``compare BEFORE AFTER`` walks both trees, compares every file byte for byte and, where the bytes
differ, by kind with the noise set aside (and named in the report): JSON, CSV/TSV, SQLite, PNG/NPY/
NPZ, text. Exit status 1 when any file differs (or is in one tree only), else 0.

Run it with the project's interpreter, e.g.::

    .venv/bin/python scripts/same_outputs.py produce /work/before_outputs
    .venv/bin/python scripts/same_outputs.py compare /work/before_outputs /work/after_outputs
"""

from __future__ import annotations

import argparse
import difflib
import io
import json
import math
import os
import re
import shutil
import sqlite3
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image

#: The float64 reference's tolerance of the GPU caster, per channel in [0, 1] units
#: (``TOLERANCE`` in tests/test_raycast.py: "a quarter of an 8-bit level").
FLOAT_TOLERANCE = 1e-3

CONDITIONS = ("traditional", "static", "thaumatrope")
#: Figures are drawn at this size (same before and after) to keep the whole run within minutes.
FIGURE_SIZE = (512, 384)
#: Scenes of ``--quick``: one phantom, one scan.
QUICK_SCENES = ("shells_A", "head_A")
#: Folder of OUTDIR with the run's own working state (stimulus cache, display config); not compared.
WORK_DIR = "_work"

# --- noise: what may differ between two runs of the same code, and why --------------------------

#: JSON keys whose value (a number or a string, not a folder of values such as a BIDS sidecar's
#: column description) is dropped wherever they occur, by why.
NOISE_KEYS = {
    "clock": re.compile(r"(^|_)(utc|time|timestamp|date|created)$"),
    "duration": re.compile(r"(^|_)(duration|elapsed|seconds|wall_s)$"),
    "version": re.compile(r"(^|_)(software_version|package_version|version|git_commit|commit)$"),
    "host": re.compile(r"(^|_)(host|hostname|gl_renderer|python|platform|thaumatrope_path)$"),
}
#: JSON keys dropped whatever their value: the measured durations of a command's stages.
TIMINGS_KEY = re.compile(r"^timings(_s)?$")
#: Keys whose value is the stimulus cache key: it hashes the renderer's source files, so any code
#: edit changes it by design.
CODE_HASH_KEY = re.compile(r"^(cache_key|stimulus_hash)$")
#: Table columns set aside: clocks, the software version, and the code-derived stimulus hash.
NOISE_COLUMN = re.compile(r"(_utc|_time|timestamp|software_version|stimulus_hash|GeneratedBy)$", re.IGNORECASE)
#: A clock reading inside text (a line of stdout, Markdown, HTML, a JSON string): masked in place.
TIMESTAMP = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(:\d{2}(\.\d+)?)?(Z|[+-]\d{2}:?\d{2})?")
#: A duration in a command's stdout or stderr ("in 3.2 s", "12 ms"): masked in place.
DURATION = re.compile(r"\b\d+(\.\d+)?\s?(s|ms|sec|seconds|min)\b")
#: Element ids matplotlib draws from a random salt (``svg.hashsalt`` unset): renumbered in order.
SVG_ID = re.compile(r"\b([a-z])([0-9a-f]{10})\b")


#: Every subcommand, whose ``--help`` (its arguments, defaults and texts) is an output too.
HELP_COMMANDS = (
    "analyze",
    "brightness",
    "check",
    "display-check",
    "export",
    "figures",
    "merge",
    "place-probes",
    "plan",
    "power",
    "prepare",
    "render",
    "run",
    "slots",
    "stimulus",
    "tune",
)


def noise_key(key: str, value: Any) -> str | None:
    """Why a JSON key and its value are noise (``None``: they are not)."""
    if TIMINGS_KEY.match(key):
        return "durations"
    if isinstance(value, (dict, list)):
        return None
    if CODE_HASH_KEY.match(key):
        return "code-derived hash"
    return next((why for why, pattern in NOISE_KEYS.items() if pattern.search(key.lower())), None)


# --- produce -------------------------------------------------------------------------------------


@dataclass
class Recorder:
    """Runs one thaumatrope command in the output folder and returns its record."""

    outdir: Path
    executable: Path
    env: dict[str, str]

    def __call__(self, *args: str) -> dict[str, Any]:
        started = time.perf_counter()
        result = subprocess.run(
            [str(self.executable), *args], cwd=self.outdir, env=self.env, capture_output=True, text=True, check=False
        )
        seconds = time.perf_counter() - started
        print(f"[{seconds:6.1f}s rc={result.returncode}] thaumatrope {' '.join(args)}", flush=True)
        return {
            "argv": ["thaumatrope", *args],
            "returncode": result.returncode,
            "stdout": result.stdout,
            "stderr": result.stderr,
            "seconds": round(seconds, 2),
        }


def repository_of(executable: Path) -> Path:
    """The repository whose ``.venv/bin`` holds ``executable`` (where ``protocols/`` lies)."""
    for parent in executable.absolute().parents:
        if (parent / "protocols" / "scenes").is_dir():
            return parent
    raise SystemExit(f"same_outputs: error: no protocols/scenes above {executable}")


def scene_volume(scene: Path, volumes: Path) -> Path | None:
    """The volume file a scene reads (``None``: a procedural phantom)."""
    text = tomllib.loads(scene.read_text()).get("volume", {}).get("path")
    if text is None:
        return None
    path = Path(text.replace("{volumes}", str(volumes)))
    return path if path.is_absolute() else scene.parent / path


def produce(args: argparse.Namespace) -> int:
    """Run every command into a new, empty OUTDIR."""
    outdir: Path = args.outdir.absolute()
    if outdir.exists() and any(outdir.iterdir()):
        print(f"same_outputs: error: {outdir} is not empty (a capture needs a fresh folder)", file=sys.stderr)
        return 2
    executable = args.thaumatrope.absolute()
    if not executable.exists():
        print(f"same_outputs: error: {executable}: no such executable (--thaumatrope)", file=sys.stderr)
        return 2
    repo = repository_of(executable)
    volumes = (args.volumes or repo.parent / "shared" / "volumes").resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    shutil.copytree(repo / "protocols", outdir / "inputs" / "protocols")
    env = dict(
        os.environ,
        THAUMATROPE_CACHE=str(outdir / WORK_DIR / "cache"),
        THAUMATROPE_CONFIG=str(outdir / WORK_DIR / "config"),
        THAUMATROPE_VOLUMES=str(volumes),
        TZ="UTC",
        LC_ALL="C.UTF-8",
        COLUMNS="100",
    )  # COLUMNS: argparse wraps --help to it
    run = Recorder(outdir, executable, env)
    started = time.perf_counter()

    scenes, skipped = [], []
    for scene in sorted((outdir / "inputs" / "protocols" / "scenes").glob("*.toml")):
        volume = scene_volume(scene, volumes)
        if volume is not None and not volume.exists():
            skipped.append({"scene": scene.stem, "missing_volume": str(volume)})
        elif not args.quick or scene.stem in QUICK_SCENES:
            scenes.append(scene.relative_to(outdir).as_posix())
    chains: list[list[list[str]]] = []  # each chain runs in order; chains run side by side
    studies = [("demo", [])] if args.quick else [("demo", []), ("experiment1", ["--stand-in"])]
    (outdir / "study").mkdir()
    for study, extra in studies:  # first: the longest chains
        protocol = f"inputs/protocols/{study}.toml"
        database = f"study/{study}.db"
        chains.append(
            [
                ["plan", protocol],
                ["run", protocol, "--simulate-study", "--simulate-seed", "0", *extra, "--data", database],
                ["export", database, "--csv", f"study/{study}.csv", "--bids", f"study/{study}_bids"],
                ["analyze", database, "--out", f"analysis/{study}"],
            ]
        )
    chains.append([["analyze", "--paper-check"]])
    chains.append([["--help"], *([command, "--help"] for command in HELP_COMMANDS)])  # the command line itself
    width, height = FIGURE_SIZE
    for scene in scenes:
        name = Path(scene).stem
        chains.append([["render", scene, "--float", "--out", f"render/{name}"]])
        for condition in CONDITIONS:
            (outdir / "stimulus" / name / condition).mkdir(parents=True)
            chains.append([["stimulus", scene, "--condition", condition, "--out", f"stimulus/{name}/{condition}"]])
        chains.append([["figures", scene, "--out", f"figures/{name}", "--width", str(width), "--height", str(height)]])
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(lambda chain: [run(*command) for command in chain], chains))
    commands = [record for chain in results for record in chain]

    record = {
        "thaumatrope_path": str(executable),
        "version": subprocess.run(
            [str(executable), "--version"], capture_output=True, text=True, check=False
        ).stdout.strip(),
        "git_commit": git_commit(repo),
        "quick": args.quick,
        "figure_size": list(FIGURE_SIZE),
        "volumes": str(volumes),
        "skipped_scenes": skipped,
        "commands": commands,
        "seconds": round(time.perf_counter() - started, 1),
    }
    (outdir / "commands.json").write_text(json.dumps(record, indent=2) + "\n")
    failed = [c for c in commands if c["returncode"] != 0]
    print(
        f"{len(commands)} commands ({len(failed)} failed) in {record['seconds']} s; "
        f"{len(skipped)} scene(s) skipped for a missing volume: {', '.join(s['scene'] for s in skipped) or 'none'}"
    )
    return 0


def git_commit(repo: Path) -> str:
    """The repository's commit (with ``+dirty`` for uncommitted changes), or ``""``."""
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    dirty = subprocess.run(
        ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
        check=False,
    )
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


# --- compare -------------------------------------------------------------------------------------


@dataclass
class Verdict:
    """How one file pair compares: ``same`` (noise aside), ``close`` (floats within tolerance) or ``different``."""

    outcome: str
    set_aside: list[str] = field(default_factory=list)  # the noise that differed, named
    detail: str = ""


def float_close(a: float, b: float, tolerance: float) -> bool:
    """Equal within ``tolerance`` absolute for values up to 1, relative above (NaN equals NaN)."""
    if math.isnan(a) and math.isnan(b):
        return True
    return abs(a - b) <= tolerance * max(1.0, abs(a), abs(b))


class TreeDiff:
    """Compares two normalised structures: equal, equal but for floats (largest difference), or not."""

    def __init__(self, tolerance: float) -> None:
        self.tolerance = tolerance
        self.max_float_diff = 0.0
        self.first_difference: str | None = None

    def walk(self, a: Any, b: Any, where: str = "") -> None:
        if self.first_difference is not None:
            return
        if isinstance(a, dict) and isinstance(b, dict):
            if a.keys() != b.keys():
                self.first_difference = f"{where or '/'}: keys {sorted(set(a) ^ set(b))} in one only"
                return
            for key in a:
                self.walk(a[key], b[key], f"{where}/{key}")
        elif isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                self.first_difference = f"{where or '/'}: {len(a)} vs {len(b)} items"
                return
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                self.walk(x, y, f"{where}[{i}]")
        elif isinstance(a, float) and isinstance(b, (int, float)) or isinstance(b, float) and isinstance(a, int):
            if a != b and not (math.isnan(a) and math.isnan(b)):
                diff = abs(a - b)
                self.max_float_diff = max(self.max_float_diff, diff)
                if not float_close(a, b, self.tolerance):
                    self.first_difference = f"{where}: {a!r} vs {b!r}"
        elif a != b or type(a) is not type(b):
            self.first_difference = f"{where}: {str(a)[:120]!r} vs {str(b)[:120]!r}"

    def verdict(self, set_aside: list[str]) -> Verdict:
        if self.first_difference is not None:
            return Verdict("different", set_aside, self.first_difference)
        if self.max_float_diff > 0:
            return Verdict("close", set_aside, f"max float difference {self.max_float_diff:.3g}")
        return Verdict("same", set_aside)


def mask(text: str, durations: bool = False) -> tuple[str, list[str]]:
    """``text`` with its clock readings (and with ``durations``, its durations) masked, and what was masked."""
    masked: list[str] = []

    def note(kind: str) -> Any:
        def replace(match: re.Match[str]) -> str:
            masked.append(match.group(0))
            return f"<{kind}>"

        return replace

    text = TIMESTAMP.sub(note("timestamp"), text)
    if durations:
        text = DURATION.sub(note("duration"), text)
    return text, masked


def renumber_svg_ids(text: str) -> str:
    """Matplotlib's salted element ids replaced by ``id1``, ``id2``, ... in order of first use."""
    names: dict[str, str] = {}
    return SVG_ID.sub(lambda m: names.setdefault(m.group(0), f"{m.group(1)}id{len(names) + 1}"), text)


def strip_json(value: Any, dropped: dict[str, Any], where: str = "", durations: bool = False) -> Any:
    """``value`` without its noise keys (collected in ``dropped``), clock readings in strings masked."""
    if isinstance(value, dict):
        kept = {}
        for key, item in value.items():
            if (why := noise_key(str(key), item)) is not None:
                dropped[f"{where}/{key} ({why})"] = item
            else:
                kept[key] = strip_json(item, dropped, f"{where}/{key}", durations)
        return kept
    if isinstance(value, list):
        return [strip_json(item, dropped, f"{where}[{i}]", durations) for i, item in enumerate(value)]
    if isinstance(value, str):
        text, masked = mask(value, durations)
        if masked:
            dropped[f"{where} (clock readings{' and durations' if durations else ''} in the text)"] = masked
        return text
    return value


def differing(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Names of the noise items whose values differ between the two runs (generalised over indices)."""
    names = {re.sub(r"\[\d+\]", "[]", k) for k in set(a) | set(b) if a.get(k) != b.get(k)}
    return sorted(names)


def compare_json(a: bytes, b: bytes, tolerance: float, durations: bool = False) -> Verdict:
    dropped_a: dict[str, Any] = {}
    dropped_b: dict[str, Any] = {}
    left = strip_json(json.loads(a), dropped_a, durations=durations)
    right = strip_json(json.loads(b), dropped_b, durations=durations)
    diff = TreeDiff(tolerance)
    diff.walk(left, right)
    return diff.verdict(differing(dropped_a, dropped_b))


def frame_records(frame: pd.DataFrame) -> tuple[list[str], list[list[Any]]]:
    """A table's columns and rows, NaN as ``None``."""
    rows = frame.astype(object).where(frame.notna(), None).values.tolist()
    return list(frame.columns), rows


def compare_tables(
    left: pd.DataFrame, right: pd.DataFrame, tolerance: float, label: str = "", sort: bool = False
) -> Verdict:
    """Two tables: the same columns in the same order, rows equal with the noise columns set aside.

    With ``sort`` (database tables, whose row order is not an output) rows are compared in sorted order.
    """
    if list(left.columns) != list(right.columns):
        return Verdict("different", detail=f"{label}columns differ: {list(left.columns)} vs {list(right.columns)}")
    noise = [c for c in left.columns if NOISE_COLUMN.search(str(c))]
    set_aside = [f"{label}column {c}" for c in noise if not left[c].equals(right[c])]
    kept, rows = zip(*(frame_records(frame.drop(columns=noise)) for frame in (left, right)), strict=True)
    if sort:
        rows = tuple(sorted(r, key=lambda row: [(v is None, str(v)) for v in row]) for r in rows)
    diff = TreeDiff(tolerance)
    diff.walk(*([dict(zip(kept[0], row, strict=True)) for row in r] for r in rows), f"{label}row")
    return diff.verdict(set_aside)


def compare_delimited(a: bytes, b: bytes, tolerance: float, sep: str) -> Verdict:
    def read(data: bytes) -> pd.DataFrame:
        return pd.read_csv(io.BytesIO(data), sep=sep, keep_default_na=False, na_values=[""])

    return compare_tables(read(a), read(b), tolerance)


def sqlite_tables(path: Path) -> dict[str, pd.DataFrame]:
    """Every table of a database, and its schema as the table ``(schema)``."""
    with closing(sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)) as connection:  # writes nothing
        names = [n for (n,) in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
        tables = {name: pd.read_sql_query(f'SELECT * FROM "{name}"', connection) for name in names}
        tables["(schema)"] = pd.read_sql_query(
            "SELECT type, name, tbl_name, sql FROM sqlite_master ORDER BY name", connection
        )
    return tables


def compare_sqlite(a: Path, b: Path, tolerance: float) -> Verdict:
    left, right = sqlite_tables(a), sqlite_tables(b)
    if left.keys() != right.keys():
        return Verdict("different", detail=f"tables differ: {sorted(set(left) ^ set(right))}")
    verdicts = [compare_tables(left[t], right[t], tolerance, f"{t}.", sort=True) for t in left]
    return merge_verdicts(verdicts)


def merge_verdicts(verdicts: list[Verdict]) -> Verdict:
    """The worst of several verdicts, with every set-aside name."""
    set_aside = sorted({name for v in verdicts for name in v.set_aside})
    for outcome in ("different", "close"):
        details = [v.detail for v in verdicts if v.outcome == outcome]
        if details:
            return Verdict(outcome, set_aside, "; ".join(details))
    return Verdict("same", set_aside)


def load_array(path: Path) -> dict[str, np.ndarray]:
    """The pixels or arrays of an image / .npy / .npz file, by name."""
    if path.suffix == ".npy":
        return {"": np.load(path, allow_pickle=False)}
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as archive:
            return {name: archive[name] for name in archive.files}
    with Image.open(path) as image:
        return {"": np.asarray(image), "(mode)": np.array(image.mode)}


def level_tolerance(dtype: np.dtype, tolerance: float) -> int:
    """Integer pixels: a float in [0, 1] that moves by ``tolerance`` moves its rounding by this many levels
    (1 in 8 bits for 1e-3)."""
    return math.ceil(tolerance * np.iinfo(dtype).max)


def compare_arrays(a: Path, b: Path, float_tolerance: float) -> Verdict:
    left, right = load_array(a), load_array(b)
    if left.keys() != right.keys():
        return Verdict("different", detail=f"arrays differ: {sorted(set(left) ^ set(right))}")
    worst: list[str] = []
    within = True
    for name in left:
        x, y = left[name], right[name]
        if x.shape != y.shape or x.dtype != y.dtype:
            return Verdict("different", detail=f"{name or 'array'}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}")
        if np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
            continue
        if x.dtype.kind not in "fiu":
            return Verdict("different", detail=f"{name}: values differ")
        diff = float(np.nanmax(np.abs(x.astype(np.float64) - y.astype(np.float64))))
        if x.dtype.kind == "f":
            worst.append(f"{name or 'array'} max |diff| {diff:.3g} (float)")
            within &= diff <= float_tolerance and bool((np.isnan(x) == np.isnan(y)).all())
        else:
            worst.append(f"{name or 'pixels'} max |diff| {diff:.0f} level(s) of {np.iinfo(x.dtype).max}")
            within &= diff <= level_tolerance(x.dtype, float_tolerance)
    if not worst:
        return Verdict("same", ["image metadata/compression"] if a.suffix == ".png" else ["array container bytes"])
    return Verdict("close" if within else "different", detail="; ".join(worst))


def compare_text(a: bytes, b: bytes, svg: bool) -> Verdict:
    left, masked_a = mask(a.decode("utf-8", errors="replace"))
    right, masked_b = mask(b.decode("utf-8", errors="replace"))
    set_aside = ["clock readings"] if masked_a != masked_b else []
    if svg and left != right:
        left, right = renumber_svg_ids(left), renumber_svg_ids(right)
        set_aside.append("matplotlib's salted SVG element ids (renumbered in order of first use)")
    if left == right:
        return Verdict("same", set_aside)
    lines = difflib.unified_diff(left.splitlines(), right.splitlines(), lineterm="", n=0)
    diff = [line for line in lines if not line.startswith(("---", "+++"))]
    return Verdict("different", detail=" | ".join(diff[:6])[:600])


def compare_commands(a: bytes, b: bytes, tolerance: float) -> Verdict:
    """``commands.json``: same commands, exit codes, stdout and stderr (timing lines masked), run facts aside."""
    left, right = json.loads(a), json.loads(b)
    dropped = [k for k in ("thaumatrope_path", "version", "git_commit", "seconds") if left.get(k) != right.get(k)]
    verdict = compare_json(
        json.dumps(left["commands"]).encode(), json.dumps(right["commands"]).encode(), tolerance, durations=True
    )
    rest = [
        k
        for k in set(left) | set(right)
        if k not in ("thaumatrope_path", "version", "git_commit", "seconds", "commands")
    ]
    if verdict.outcome != "different":
        for key in rest:
            if left.get(key) != right.get(key):
                return Verdict("different", detail=f"/{key}: {left.get(key)!r} vs {right.get(key)!r}")
    verdict.set_aside = [f"/{k} (run facts)" for k in dropped] + [f"/commands{n}" for n in verdict.set_aside]
    return verdict


TEXT_SUFFIXES = {".md", ".html", ".htm", ".txt", ".tex", ".svg", ".sha256", ".toml", ".log", ".csl", ""}


def compare_file(path: str, a: Path, b: Path, args: argparse.Namespace) -> tuple[str, Verdict]:
    """The file's kind and how it compares, bytes first."""
    data_a, data_b = a.read_bytes(), b.read_bytes()
    suffix = a.suffix.lower()
    if data_a == data_b:
        return "bytes", Verdict("same")
    try:
        if path == "commands.json":
            return "commands", compare_commands(data_a, data_b, args.tolerance)
        if suffix == ".json":
            return "JSON", compare_json(data_a, data_b, args.tolerance)
        if suffix in (".csv", ".tsv"):
            return "CSV/TSV", compare_delimited(data_a, data_b, args.tolerance, "\t" if suffix == ".tsv" else ",")
        if data_a.startswith(b"SQLite format 3\x00"):
            return "SQLite", compare_sqlite(a, b, args.tolerance)
        if suffix in (".png", ".npy", ".npz"):
            return "image/array", compare_arrays(a, b, args.tolerance)
        if suffix in TEXT_SUFFIXES:
            return "text", compare_text(data_a, data_b, suffix == ".svg")
    except (ValueError, sqlite3.Error, OSError, pd.errors.ParserError) as error:
        return "unreadable", Verdict("different", detail=f"could not compare by kind: {error}")
    return "binary", Verdict("different", detail=f"bytes differ ({len(data_a)} vs {len(data_b)} bytes)")


def files_of(root: Path) -> set[str]:
    """Every file below ``root`` (relative, POSIX), the run's own working folder aside."""
    return {
        p.relative_to(root).as_posix()
        for p in root.rglob("*")
        if p.is_file() and p.relative_to(root).parts[0] != WORK_DIR
    }


def compare(args: argparse.Namespace) -> int:
    """Compare two captures; print the report; 1 if anything differs."""
    for root in (args.before, args.after):
        if not (root / "commands.json").is_file():
            print(f"same_outputs: error: {root}: not a capture (no commands.json)", file=sys.stderr)
            return 2
    before, after = files_of(args.before), files_of(args.after)
    identical: list[str] = []
    noise: dict[str, list[str]] = {}  # kind -> files
    noise_names: dict[str, set[str]] = {}  # kind -> what was set aside
    close: list[tuple[str, str]] = []
    different: list[tuple[str, str]] = [(p, "only in BEFORE") for p in sorted(before - after)]
    different += [(p, "only in AFTER") for p in sorted(after - before)]
    for path in sorted(before & after):
        kind, verdict = compare_file(path, args.before / path, args.after / path, args)
        if verdict.outcome == "different":
            different.append((path, f"{kind}: {verdict.detail}"))
        elif verdict.outcome == "close":
            aside = f" (set aside: {', '.join(verdict.set_aside)})" if verdict.set_aside else ""
            close.append((path, f"{kind}: {verdict.detail}{aside}"))
        elif kind == "bytes":
            identical.append(path)
        else:
            noise.setdefault(kind, []).append(path)
            names = noise_names.setdefault(kind, set())
            names.update(re.sub(r"/(sub-[^/]+|[a-z]+_[AB])(?=/|$)", "/*", n) for n in verdict.set_aside)

    print(
        f"Compared {args.before} (BEFORE) with {args.after} (AFTER): {len(before | after)} files "
        f"(the run's working folder {WORK_DIR}/ aside: stimulus cache, keyed by a hash of the source files, "
        "whose frames are the stimulus/ copies, and the empty display config)"
    )
    for label, root in (("BEFORE", args.before), ("AFTER", args.after)):
        record = json.loads((root / "commands.json").read_text())
        failed = [
            " ".join(c["argv"][:2] + c["argv"][2:3]) + f" (exit {c['returncode']})"
            for c in record["commands"]
            if c["returncode"] != 0
        ]
        print(
            f"  {label}: {len(record['commands'])} commands by {record.get('thaumatrope_path')} at "
            f"{record.get('git_commit') or '?'} in {record.get('seconds')} s; "
            f"non-zero exits: {', '.join(failed) or 'none'}; "
            f"scenes skipped (volume missing): {', '.join(s['scene'] for s in record['skipped_scenes']) or 'none'}"
        )
    print(f"  {len(identical)} identical byte for byte")
    print(f"  {sum(map(len, noise.values()))} equal with noise set aside")
    for kind in sorted(noise):
        print(f"    {kind}: {len(noise[kind])} file(s); set aside: {', '.join(sorted(noise_names[kind])) or '-'}")
    print(
        f"  {len(close)} within float tolerance ({args.tolerance:g} per channel in [0, 1] units / relative above 1, "
        f"{level_tolerance(np.dtype(np.uint8), args.tolerance)} level(s) in 8 bits: "
        "the float64 reference's TOLERANCE in tests/test_raycast.py)"
    )
    for path, detail in close:
        print(f"    {path}: {detail}")
    print(f"  {len(different)} DIFFERENT")
    for path, detail in different:
        print(f"    {path}: {detail}")
    return 1 if different else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="same_outputs", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    default_exe = Path(sys.executable).parent / "thaumatrope"
    produce_parser = commands.add_parser("produce", help="run every command into a new, empty OUTDIR")
    produce_parser.add_argument("outdir", type=Path)
    produce_parser.add_argument(
        "--thaumatrope", type=Path, default=default_exe, help=f"executable (default {default_exe})"
    )
    produce_parser.add_argument(
        "--volumes",
        type=Path,
        default=None,
        help="folder {volumes} stands for (default: ../shared/volumes of the executable's repository)",
    )
    produce_parser.add_argument(
        "--quick", action="store_true", help=f"smoke test: scenes {', '.join(QUICK_SCENES)}, demo study only"
    )
    produce_parser.add_argument("--jobs", type=int, default=4, help="commands run side by side (default 4)")
    produce_parser.set_defaults(handler=produce)
    compare_parser = commands.add_parser("compare", help="compare two captures (exit 1 if any file differs)")
    compare_parser.add_argument("before", type=Path)
    compare_parser.add_argument("after", type=Path)
    compare_parser.add_argument(
        "--tolerance",
        type=float,
        default=FLOAT_TOLERANCE,
        help=f"float tolerance (default {FLOAT_TOLERANCE:g}, tests/test_raycast.py TOLERANCE)",
    )
    compare_parser.set_defaults(handler=compare)
    args = parser.parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
