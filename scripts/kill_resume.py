#!/usr/bin/env python3
"""Kill simulated study sessions with SIGKILL at random moments, resume each time, check the data.

Runs ``thaumatrope run PROTOCOL --simulate-study --simulate-delay D`` in a subprocess, waits
for the first session to start, kills it with SIGKILL after a random delay, and repeats until
it has killed ``--moments`` times; then lets a last run finish the study. After every kill the
rows already written must still be there, unchanged; at the end there must be one row per
participant and scene, every participant's order as the design says, and every answer the
same as in an uninterrupted run of the same study (the simulated answers are seeded per
trial). Without ``--protocol`` it writes a quick one: the demo's four phantom datasets at a low
resolution, ``--participants`` slots.

    .venv/bin/python scripts/kill_resume.py                 # 50 moments
    .venv/bin/python scripts/kill_resume.py --moments 5 --participants 4
"""

from __future__ import annotations

import argparse
import random
import re
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUICK_SCENES = [
    f"{name}_{setting}" for name in ("shells", "machined_part", "shepp_logan", "marschner_lobb") for setting in "AB"
]
#: Columns that must be the same as in an uninterrupted run (times of day, sessions and onsets differ).
ANSWER_COLUMNS = (
    "participant_id",
    "slot",
    "order_position",
    "scene",
    "condition",
    "stimulus_hash",
    "nearer_probe",
    "rating",
    "rating_rt_s",
    "answer",
    "correct",
    "judgment_rt_s",
)


def write_quick_protocol(folder: Path, participants: int, resolution: int | None = 20) -> Path:
    """A protocol over the shipped phantom scenes at ``resolution`` (None: each scene's own), written into
    ``folder``."""
    (folder / "scenes").mkdir(parents=True, exist_ok=True)
    for name in QUICK_SCENES:
        text = (ROOT / "protocols" / "scenes" / f"{name}.toml").read_text()
        if resolution is not None:
            text = re.sub(r"(?m)^resolution = \d+$", f"resolution = {resolution}", text)
        (folder / "scenes" / f"{name}.toml").write_text(text)
    scenes = ", ".join(f'"scenes/{name}.toml"' for name in QUICK_SCENES)
    path = folder / "quick.toml"
    path.write_text(
        f'name = "kill-resume"\nseed = 11\nparticipants = {participants}\nconditions = ["traditional", "thaumatrope"]\n'
        f'scenes = [{scenes}]\ninstructions = "Rate, then judge."\n\n'
        '[responses]\nrating_keys = ["0", "1", "2", "3", "4", "5"]\nred_key = "r"\ngreen_key = "g"\n\n'
        "[timing]\nfixation_s = 0.5\nmax_viewing_s = 10.0\n"
    )
    return path


def run_command(protocol: Path, db: Path, delay: float = 0.0) -> list[str]:
    """The simulated-study command line."""
    command = [sys.executable, "-m", "thaumatrope", "run", str(protocol), "--simulate-study", "--data", str(db)]
    return command + (["--simulate-delay", str(delay)] if delay else [])


def snapshot(db: Path) -> dict[tuple[str, str], tuple]:
    """(participant, scene) -> the whole trial row, read with plain sqlite3."""
    if not db.exists():
        return {}
    with sqlite3.connect(db) as connection:
        rows = connection.execute("SELECT * FROM trials").fetchall()
        columns = [c[1] for c in connection.execute("PRAGMA table_info(trials)")]
    connection.close()
    pid, scene = columns.index("participant_id"), columns.index("scene")
    return {(row[pid], row[scene]): row for row in rows}


def answers(db: Path) -> list[tuple]:
    """The answer columns of every trial, sorted."""
    with sqlite3.connect(db) as connection:
        rows = connection.execute(
            f"SELECT {', '.join(ANSWER_COLUMNS)} FROM trials ORDER BY participant_id, order_position"
        ).fetchall()
    connection.close()
    return rows


@dataclass(frozen=True)
class Kill:
    """One SIGKILL: when (seconds after the first session started), the run's exit code, the rows before and after."""

    after_s: float
    exit_code: int
    rows_before: int
    rows_after: int
    lost_or_changed: int


def kill_and_resume(
    protocol: Path, db: Path, moments: int, rng: random.Random, delay: float, max_wait_s: float
) -> list[Kill]:
    """Kill ``moments`` runs at random moments during their sessions; then finish the study. Returns the kills."""
    kills = []
    for _ in range(moments):
        before = snapshot(db)
        process = subprocess.Popen(
            run_command(protocol, db, delay), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        while (line := process.stderr.readline()) and ": slot " not in line:
            pass  # wait until a session has started (an empty line: the run ended first)
        wait = rng.uniform(0.0, max_wait_s)
        time.sleep(wait)
        process.send_signal(signal.SIGKILL)
        process.wait()
        process.stderr.close()
        after = snapshot(db)
        changed = sum(1 for key, row in before.items() if after.get(key) != row)
        kills.append(Kill(wait, process.returncode, len(before), len(after), changed))
    final = subprocess.run(run_command(protocol, db), cwd=ROOT, capture_output=True, text=True, check=False)
    if final.returncode != 0:
        raise RuntimeError(f"the finishing run failed ({final.returncode}): {final.stderr.strip()}")
    return kills


def study_problems(protocol_path: Path, db: Path, reference: Path) -> list[str]:
    """What is wrong with the killed-and-resumed study ``db``, against the design and an uninterrupted ``reference``."""
    from study.design.assignment import assign
    from study.design.protocol import load_protocol

    protocol = load_protocol(protocol_path)
    rows = snapshot(db)
    problems = []
    expected = protocol.participants * len(protocol.scenes)
    if len(rows) != expected:
        problems.append(f"{len(rows)} trial rows, expected {expected}")
    with sqlite3.connect(db) as connection:
        trials = connection.execute(
            "SELECT participant_id, slot, scene, condition, order_position FROM trials"
        ).fetchall()
        statuses = connection.execute("SELECT participant_id, status FROM participants").fetchall()
    connection.close()
    if len({(t[0], t[2]) for t in trials}) != len(trials):
        problems.append("a (participant, scene) appears twice")
    by_participant: dict[str, set] = {}
    for pid, slot, scene, condition, position in trials:
        by_participant.setdefault((pid, slot), set()).add((scene, condition, position))
    for (pid, slot), seen in by_participant.items():
        planned = {(a.scene, a.condition, a.position) for a in assign(protocol, slot)}
        if seen != planned:
            problems.append(f"{pid} (slot {slot}): trials differ from the design's order and conditions")
    if any(status != "finished" for _, status in statuses):
        problems.append("not every participant finished")
    if answers(db) != answers(reference):
        problems.append("answers differ from an uninterrupted run")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--moments", type=int, default=50, help="number of SIGKILLs (default 50)")
    parser.add_argument("--participants", type=int, default=24, help="slots of the quick protocol (default 24)")
    parser.add_argument("--protocol", type=Path, default=None, help="protocol to run instead of the quick one")
    parser.add_argument("--delay", type=float, default=0.02, help="seconds per simulated trial (default 0.02)")
    parser.add_argument(
        "--max-wait",
        type=float,
        default=0.12,
        help="longest wait after a session starts before the kill, s (default 0.12)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments (default 0)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        protocol = args.protocol.resolve() if args.protocol else write_quick_protocol(folder, args.participants)
        reference = folder / "reference.db"
        subprocess.run(run_command(protocol, reference), cwd=ROOT, check=True, capture_output=True)
        db = folder / "killed.db"
        start = time.perf_counter()
        kills = kill_and_resume(protocol, db, args.moments, random.Random(args.seed), args.delay, args.max_wait)
        problems = study_problems(protocol, db, reference)
        problems += [
            f"kill {i + 1}: {k.lost_or_changed} finished trial(s) lost or changed"
            for i, k in enumerate(kills)
            if k.lost_or_changed
        ]
        problems += [
            f"kill {i + 1}: the run had already ended (exit code {k.exit_code})"
            for i, k in enumerate(kills)
            if k.exit_code != -signal.SIGKILL
        ]
        progressed = sum(k.rows_after > k.rows_before for k in kills)
        print(
            f"{len(kills)} SIGKILLs in {time.perf_counter() - start:.0f} s; {progressed} of them after at least one "
            "new trial; "
            f"rows after each kill: {' '.join(str(k.rows_after) for k in kills)}; final {len(snapshot(db))} rows"
        )
    for problem in problems:
        print(f"FAIL: {problem}")
    print(
        "OK: no finished trial lost or duplicated, order unchanged, answers as uninterrupted"
        if not problems
        else f"{len(problems)} problem(s)"
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
