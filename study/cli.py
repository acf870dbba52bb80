"""The study's commands: ``plan``, ``run``, ``export`` and ``slots`` (registered in ``pyproject.toml``).

Every check that can refuse a command runs before anything is written: the protocol, the
participant ID, the observer model, the volume files, the database (and that it belongs to
this protocol); then the stimuli are prepared; only then is the database created or written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from renderer.errors import InputError

ABBREVIATIONS = {"traditional": "trd", "static": "sta", "thaumatrope": "tha"}


def register_plan(commands) -> None:
    """``thaumatrope plan PROTOCOL``."""
    parser = commands.add_parser(
        "plan",
        help="print a study's design (participant x scene -> condition, order) and check its balance",
        description="Print the whole design of a protocol: for every slot and scene the condition and the order position; then check the balance.",
    )
    parser.add_argument("protocol", type=Path, help="protocol file (TOML)")
    parser.set_defaults(handler=run_plan)


def format_plan(protocol, plan: list) -> list[str]:
    """The design as text lines: a header, one line per slot, the per-scene counts."""
    from study.design import condition_counts

    names = [s.name for s in protocol.scenes]
    width = max(7, *(len(n) for n in names))
    first, second = protocol.conditions
    legend = ", ".join(f"{ABBREVIATIONS[c]} = {c}" for c in protocol.conditions)
    lines = [
        f"{protocol.name}: {protocol.title}",
        f"{protocol.participants} participants x {len(names)} scenes; {legend}; seed {protocol.seed}; protocol sha256 {protocol.sha256[:16]}",
        "each cell: condition and order position (1 = first)",
        "",
        "slot  " + " ".join(n.rjust(width) for n in names),
    ]
    for trials in plan:
        by_scene = {t.scene: t for t in trials}
        cells = [f"{ABBREVIATIONS[by_scene[n].condition]} {by_scene[n].position:2d}".rjust(width) for n in names]
        lines.append(f"{trials[0].slot:4d}  " + " ".join(cells))
    counts = condition_counts(plan)
    lines.append("")
    lines.append(
        f"per scene ({ABBREVIATIONS[first]}/{ABBREVIATIONS[second]}): "
        + ", ".join(f"{n} {counts[n][first]}/{counts[n][second]}" for n in names)
    )
    return lines


def run_plan(args) -> int:
    """Print the design; exit 1 if it is not balanced (it always should be)."""
    from study.design import balance_problems, design
    from study.protocol import load_protocol
    from study.stimuli import missing_volume_files

    protocol = load_protocol(args.protocol)
    plan = design(protocol)
    for line in format_plan(protocol, plan):
        print(line)
    half = len(protocol.scenes) // 2
    print(
        f"per participant: {half} {protocol.conditions[0]} + {half} {protocol.conditions[1]}; the two scenes of each dataset in different conditions"
    )
    for path, scenes in missing_volume_files(protocol).items():
        print(
            f"volume missing: {path} (scenes {', '.join(s.name for s in scenes)}): supply it before the study, or run with --stand-in for a dry run"
        )
    problems = balance_problems(protocol, plan)
    if problems:
        print(f"balanced: NO ({len(problems)} problems): " + "; ".join(problems))
        return 1
    print(
        "balanced: yes (each participant sees every scene once, half in each condition, a dataset's two scenes in different conditions; every scene's condition counts differ by at most one)"
    )
    return 0


def register_run(commands) -> None:
    """``thaumatrope run PROTOCOL --data DB (--participant ID | --simulate-study) [--simulate MODEL] [--stand-in]``."""
    parser = commands.add_parser(
        "run",
        help="run a participant (or, simulated, a whole study) and write the trials to the study database",
        description=(
            "Run one participant's session, or resume it at the first unfinished trial, writing each trial to the "
            "study database in its own transaction. --simulate MODEL answers with a simulated observer "
            "(preset: paper, null; or a model file); --simulate-study runs every slot of the protocol that way."
        ),
    )
    parser.add_argument("protocol", type=Path, help="protocol file (TOML)")
    parser.add_argument("--data", type=Path, required=True, help="study database (SQLite); created on first use")
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--participant", metavar="ID", help="pseudonymous participant ID ([A-Za-z0-9_-], at most 32)")
    who.add_argument(
        "--simulate-study", action="store_true", help="run every slot with simulated participants sim-01, sim-02, ..."
    )
    parser.add_argument(
        "--simulate",
        metavar="MODEL",
        help="simulated observer: a preset (paper, null) or a model file (default for --simulate-study: paper)",
    )
    parser.add_argument(
        "--simulate-seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of the simulated observers, with the study seed (default 0)",
    )
    parser.add_argument(
        "--stand-in",
        action="store_true",
        help="dry run: replace each missing volume by a procedural phantom of the size the protocol states (marked in every row)",
    )
    parser.add_argument(
        "--simulate-delay", type=float, default=0.0, help=argparse.SUPPRESS
    )  # seconds per simulated trial, for kill tests
    parser.set_defaults(handler=run_run)


def run_run(args) -> int:
    """Check everything, prepare the stimuli, then run the participant(s)."""
    from renderer.cli import package_version
    from study.protocol import load_protocol
    from study.run import run_participant, run_simulated_study
    from study.simulate import SimulatedObserver, load_model
    from study.stimuli import StudyStimuli, require_volumes
    from study.store import StudyStore, check_participant_id

    simulating = args.simulate_study or args.simulate is not None
    if not simulating:
        raise InputError(
            "running a person needs the window presenter, which this version does not have yet; add --simulate MODEL for a simulated participant"
        )
    if args.simulate_seed < 0 or args.simulate_delay < 0:
        raise InputError("--simulate-seed and --simulate-delay must not be negative")
    protocol = load_protocol(args.protocol)
    if args.participant is not None:
        check_participant_id(args.participant)
    model = load_model(args.simulate or "paper")
    model.check_covers(protocol)
    require_volumes(protocol, args.stand_in)
    store = StudyStore.open(args.data) if args.data.exists() else None
    if store is not None:
        store.check_protocol(protocol)
        store.check_simulated(True)
        if args.participant is not None:
            store.check_can_run(args.participant)
    stimuli = StudyStimuli(protocol, args.stand_in)
    if warning := stimuli.red_nearer_warning():
        print(f"thaumatrope: warning: {warning}", file=sys.stderr)
    version = package_version()
    if store is None:
        store = StudyStore.create(args.data, protocol, simulated=True, software_version=version)
        store.check_protocol(protocol)  # another process may have created it a moment ago

    def observer() -> SimulatedObserver:
        return SimulatedObserver(model, protocol, seed=args.simulate_seed, pace_s=args.simulate_delay)

    try:
        if args.simulate_study:
            results = run_simulated_study(protocol, store, stimuli, observer, version)
        else:
            results = [run_participant(protocol, store, stimuli, args.participant, observer(), version)]
        written = sum(r.written for r in results)
        participants = store.participant_rows()
        finished = sum(p["status"] == "finished" for p in participants)
        total = sum(p["trials"] for p in participants)
    finally:
        store.close()
    stand_ins = stimuli.stand_in_datasets()
    notes = f"; SIMULATED (model {model.name})" + (
        f"; stand-in phantoms for {', '.join(stand_ins)}" if stand_ins else ""
    )
    print(
        f"{protocol.name}: {written} trials written now; {total} trials in {args.data}, {finished} of {protocol.participants} slots finished{notes}"
    )
    return 0


def register_export(commands) -> None:
    """``thaumatrope export DB [--csv FILE] [--bids DIR]``."""
    parser = commands.add_parser(
        "export",
        help="export a study database as CSV (one row per trial) and/or a BIDS behavioural dataset",
        description="Write every trial of a study database to a CSV file and/or a BIDS folder (events.tsv with a JSON sidecar per participant).",
    )
    parser.add_argument("data", type=Path, help="study database (SQLite)")
    parser.add_argument("--csv", type=Path, default=None, metavar="FILE", help="CSV file, one row per trial")
    parser.add_argument("--bids", type=Path, default=None, metavar="DIR", help="BIDS dataset folder")
    parser.set_defaults(handler=run_export)


def run_export(args) -> int:
    """Export the database."""
    from study.export import export_bids, export_csv
    from study.store import StudyStore

    if args.csv is None and args.bids is None:
        raise InputError("export: give --csv FILE, --bids DIR, or both")
    store = StudyStore.open(args.data)
    try:
        if args.csv is not None:
            rows = export_csv(store, args.csv)
            print(f"{args.csv}: {rows} trials")
        if args.bids is not None:
            files = export_bids(store, args.bids)
            print(f"{args.bids}: {len(files)} participants with trials")
    finally:
        store.close()
    return 0


def register_slots(commands) -> None:
    """``thaumatrope slots DB [--give-back ID]``."""
    parser = commands.add_parser(
        "slots",
        help="list a study's slots, or give back an aborted participant's slot",
        description="List who holds which design slot. --give-back ID withdraws an unfinished participant (their rows stay, marked) and frees the slot for the next new participant.",
    )
    parser.add_argument("data", type=Path, help="study database (SQLite)")
    parser.add_argument(
        "--give-back", metavar="ID", default=None, help="withdraw this unfinished participant and free their slot"
    )
    parser.set_defaults(handler=run_slots)


def run_slots(args) -> int:
    """List the slots, or give one back."""
    from study.store import StudyStore

    store = StudyStore.open(args.data)
    try:
        if args.give_back is not None:
            slot = store.give_back(args.give_back)
            print(
                f"slot {slot} given back: {args.give_back} is withdrawn (their trials stay, marked); the next new participant gets slot {slot}"
            )
            return 0
        kind = "simulated" if store.simulated else "people"
        print(f"{store.name}: {store.participants} slots ({kind})")
        holders = {p["slot"]: p for p in store.participant_rows() if p["status"] != "withdrawn"}
        withdrawn = [p for p in store.participant_rows() if p["status"] == "withdrawn"]
        for slot in range(store.participants):
            holder = holders.get(slot)
            print(
                f"{slot:4d}  "
                + (f"{holder['participant_id']}  {holder['status']}  {holder['trials']} trials" if holder else "free")
            )
        for participant in withdrawn:
            print(
                f"      {participant['participant_id']}  withdrawn from slot {participant['slot']}  {participant['trials']} trials"
            )
    finally:
        store.close()
    return 0
