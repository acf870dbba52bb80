"""The fuzz suite's machinery (this module holds no tests): cases, an isolated run of each, its outcome.

A case is a category, input files and one ``thaumatrope`` command. It runs in a child forked
from a warm server (``multiprocessing`` forkserver: the platform imported once), inside
``jail/case/`` with the inputs under ``in/`` and the outputs under ``out/``; a sibling file
``jail/outside`` and every input are hashed before and after. Outcomes:

- ``one-line``: exit 2 and one ``thaumatrope: error: ...`` line on stderr;
- ``success``: exit 0;
- ``traceback``, ``hang`` (no end within the time limit), ``other`` (any other exit);
- ``wrong-success``: exit 0 for a case built to be refused;
- ``wrote-outside``: a file changed or appeared outside ``out/`` (the inputs aside);
- ``changed-input``: an input file changed (its bytes, or its mode);
- ``left-over``: a staging file or lock of a writer (``.NAME.PID.partial``, ``.NAME.lock``, ...)
  is left in the case folder, or a file the case lists as ``absent`` exists (written by a
  command that then failed).

The first two are good; :func:`bad_outcomes` lists the rest.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import re
import resource
import shutil
import signal
import stat
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

GOOD = ("one-line", "success")
OUTCOMES = ("one-line", "success", "traceback", "hang", "other", "wrong-success", "wrote-outside", "changed-input",
            "left-over")
#: What a writer stages beside an output while it writes (thaumatrope/output.py), or its lock.
STAGED = re.compile(r"\..+\.(\d+\.(partial|creating|merging|staging)(-journal|-wal|-shm)?|lock)")
#: Seconds a case may run before it counts as a hang (the slowest good case takes about 10 s on one busy core).
HANG_S = 60.0


@dataclass
class Case:
    """One input and one command: ``files`` maps a path under ``in/`` to bytes, or to ``"fifo"``
    or ``"link:TARGET"``; ``{in}`` and ``{out}`` in ``command`` are the two folders."""

    category: str
    name: str
    files: dict[str, bytes | str]
    command: list[str]
    refuse: bool = False  #: built to be refused: a success is a wrong success
    #: entries made first, under ``out/`` unless the name starts with ``in/``: "dir:NAME", "link:NAME=TARGET",
    #: "copy:NAME=SOURCE" (SOURCE under the case folder), "hardlink:NAME=SOURCE", "chmod:NAME=OCTAL",
    #: "sparse:NAME=BYTES" (a file of that size, holding no blocks)
    setup: list[str] = field(default_factory=list)
    limits: dict[str, int] = field(default_factory=dict)  #: "as": the address-space limit (``ulimit -v``), bytes
    absent: list[str] = field(default_factory=list)  #: paths under the case folder that must not exist afterwards


def _child(case_dir: str, command: list[str], limits: dict[str, int] | None = None) -> None:
    """Run the command in ``case_dir`` with stdout and stderr into files; exit with its code."""
    os.chdir(case_dir)
    if limits and "as" in limits:
        resource.setrlimit(resource.RLIMIT_AS, (limits["as"], resource.getrlimit(resource.RLIMIT_AS)[1]))
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    out = os.open("stdout", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    err = os.open("stderr", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(out, 1)
    os.dup2(err, 2)
    sys.stdout = os.fdopen(1, "w", buffering=1)
    sys.stderr = os.fdopen(2, "w", buffering=1)
    from thaumatrope.cli import main

    try:
        code = main(command)
    except SystemExit as stop:
        code = stop.code if isinstance(stop.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


_CONTEXT = None


def context():
    """The forkserver context, its server warmed with the platform's modules."""
    global _CONTEXT
    if _CONTEXT is None:
        _CONTEXT = multiprocessing.get_context("forkserver")
        _CONTEXT.set_forkserver_preload(
            [
                "fuzz_harness",
                "renderer.cli",
                "study.cli",
                "analysis.cli",
                "numpy",
                "pandas",
                "jsonschema",
                "renderer.render",
                "study.design.stimuli",
                "study.data.export",
                "analysis.data",
            ]
        )
    return _CONTEXT


def _hashes(folder: Path, skip: Path | None = None) -> dict[str, str]:
    """Path -> content hash (or kind) of everything under ``folder`` but ``skip``, links not followed."""
    found = {}
    for root, dirs, files in os.walk(folder):
        root_path = Path(root)
        if skip is not None and (root_path == skip or skip in root_path.parents):
            dirs[:] = []
            continue
        for name in dirs + files:
            path = root_path / name
            if skip is not None and path == skip:
                continue
            mode = os.lstat(path).st_mode
            if stat.S_ISREG(mode) and os.lstat(path).st_blocks == 0 and os.lstat(path).st_size > 2**20:
                found[str(path)] = f"sparse {os.lstat(path).st_size} {oct(mode)}"  # never read: it is gigabytes
            elif stat.S_ISREG(mode):
                found[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest() + " " + oct(mode)
            elif stat.S_ISLNK(mode):
                found[str(path)] = "link:" + os.readlink(path)
            else:
                found[str(path)] = "dir" if stat.S_ISDIR(mode) else "special"
    return found


def _materialise(case: Case, case_dir: Path) -> None:
    inputs, out = case_dir / "in", case_dir / "out"
    inputs.mkdir(parents=True)
    out.mkdir()
    for relative, content in case.files.items():
        path = inputs / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        if content == "fifo":
            os.mkfifo(path)
        elif isinstance(content, str) and content.startswith("link:"):
            path.symlink_to(
                content.removeprefix("link:").replace("{in}", str(inputs)).replace("{jail}", str(case_dir.parent))
            )
        else:
            path.write_bytes(content if isinstance(content, bytes) else content.encode())
    for entry in case.setup:
        kind, _, rest = entry.partition(":")
        name, _, value = rest.partition("=")
        path = case_dir / name if name.startswith("in/") else out / name
        value = value.replace("{jail}", str(case_dir.parent)).replace("{in}", str(inputs)).replace("{out}", str(out))
        if kind == "dir":
            path.mkdir(parents=True)
        elif kind == "link":
            path.symlink_to(value)
        elif kind == "copy":
            shutil.copyfile(case_dir / value, path)
        elif kind == "hardlink":
            os.link(case_dir / value, path)
        elif kind == "chmod":
            path.chmod(int(value, 8))
        elif kind == "sparse":
            with open(path, "wb") as handle:
                handle.truncate(int(value))


def run_case(case: Case, jail: Path) -> str:
    """Run ``case`` in a fresh ``jail`` folder; return its outcome."""
    shutil.rmtree(jail, ignore_errors=True)
    case_dir = jail / "case"
    case_dir.mkdir(parents=True)
    (jail / "outside").write_text("a file outside the case: never written\n")
    _materialise(case, case_dir)
    inputs, out = case_dir / "in", case_dir / "out"
    before_inputs = _hashes(inputs)
    before_rest = _hashes(jail, skip=out)
    command = [part.replace("{in}", str(inputs)).replace("{out}", str(out)) for part in case.command]
    process = context().Process(target=_child, args=(str(case_dir), command, case.limits))
    process.start()
    process.join(HANG_S)
    if process.is_alive():
        process.kill()
        process.join()
        return "hang"
    stderr = (case_dir / "stderr").read_text(errors="replace")
    if _hashes(inputs) != before_inputs:
        return "changed-input"
    after_rest = {p: h for p, h in _hashes(jail, skip=out).items() if Path(p).name not in ("stdout", "stderr")}
    if after_rest != {p: h for p, h in before_rest.items() if Path(p).name not in ("stdout", "stderr")}:
        return "wrote-outside"
    if "Traceback (most recent call last)" in stderr:
        return "traceback"
    staged = [name for _, dirs, files in os.walk(case_dir) for name in dirs + files if STAGED.fullmatch(name)]
    if staged or any(os.path.lexists(case_dir / name) for name in case.absent):
        return "left-over"
    lines = stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("thaumatrope: error: ")]
    if (
        process.exitcode == 2
        and len(errors) == 1
        and lines[-1] == errors[0]
        and not any("warning" in x.lower() for x in lines)
    ):
        return "one-line"
    if process.exitcode == 0:
        return "wrong-success" if case.refuse else "success"
    return "other"


def run_cases(cases: list[Case], jail: Path) -> tuple[Counter, list[tuple[Case, str, str]]]:
    """Run every case; the counts by (category, outcome) and the bad cases with their stderr's end."""
    counts: Counter = Counter()
    bad = []
    for index, case in enumerate(cases):
        folder = jail / f"j{index % 2}"
        outcome = run_case(case, folder)
        counts[(case.category, outcome)] += 1
        if outcome not in GOOD:
            stderr = folder / "case" / "stderr"
            tail = stderr.read_text(errors="replace")[-600:] if stderr.exists() else ""
            bad.append((case, outcome, tail))
    return counts, bad


def format_counts(counts: Counter) -> list[str]:
    """A Markdown table: one row per category, a column per outcome."""
    outcomes = list(OUTCOMES)
    categories = sorted({c for c, _ in counts})
    lines = ["| category | cases | " + " | ".join(outcomes) + " |", "|---" * (len(outcomes) + 2) + "|"]
    for category in categories:
        row = [counts[(category, o)] for o in outcomes]
        lines.append(f"| {category} | {sum(row)} | " + " | ".join(map(str, row)) + " |")
    total = [sum(counts[(c, o)] for c in categories) for o in outcomes]
    lines.append(f"| all | {sum(total)} | " + " | ".join(map(str, total)) + " |")
    return lines


if __name__ == "__main__":  # python tests/fuzz_harness.py REPORT.json ...: the summed counts as a table
    import json

    summed: Counter = Counter()
    for report in sys.argv[1:]:
        for category, outcome, n in json.loads(Path(report).read_text()):
            summed[(category, outcome)] += n
    print("\n".join(format_counts(summed)))
