"""The study's commands: ``plan``, ``run``, ``export`` and ``slots`` (registered in ``pyproject.toml``).

Every check that can refuse a command runs before anything is written: the protocol, the
participant ID, the observer model, the volume files, the database (and that it belongs to
this protocol); then the stimuli are prepared; only then is the database created or written.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from renderer.camera import MAX_IMAGE_SIDE
from renderer.errors import InputError

ABBREVIATIONS = {"traditional": "trd", "static": "sta", "thaumatrope": "tha"}
#: Shortest and longest alternation test of ``display-check``, seconds.
CHECK_SECONDS = (1.0, 600.0)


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
    add_display_arguments(parser)
    parser.add_argument(
        "--skip-display-check",
        action="store_true",
        help="run although `thaumatrope display-check` has not passed in this mode on this machine (recorded)",
    )
    parser.add_argument(
        "--stimulus-size",
        metavar="WxH",
        type=parse_size,
        default=None,
        help="render every scene at W x H pixels instead of its own size (piloting, tests; the stimulus hash records it)",
    )
    parser.set_defaults(handler=run_run)


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)``."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WxH (e.g. 640x480)") from None
    if not (1 <= width <= MAX_IMAGE_SIDE and 1 <= height <= MAX_IMAGE_SIDE):
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be 1 to {MAX_IMAGE_SIDE}")
    return width, height


def add_display_arguments(parser) -> None:
    """``--display MODE``, ``--screen``, ``--fullscreen``, the layout settings and ``--override-refresh``."""
    from study.compose import MODES

    parser.add_argument("--display", choices=MODES, default=None, metavar="MODE", help=f"stereo display: {', '.join(MODES)}")
    parser.add_argument("--screen", type=int, default=0, metavar="N", help="monitor number, from 0 (default 0)")
    parser.add_argument("--fullscreen", action="store_true", help="fullscreen on that monitor (else a window of --window-size)")
    parser.add_argument(
        "--window-size", metavar="WxH", type=parse_size, default=(1024, 768), help="window size without --fullscreen (default 1024x768)"
    )
    parser.add_argument(
        "--first-eye", choices=("left", "right"), default="left", help="rows/columns: the eye that sees the first (top, leftmost) line"
    )
    parser.add_argument("--mono-eye", choices=("left", "right"), default="left", help="mono: the eye shown (default left)")
    parser.add_argument("--red-gain", type=float, default=1.0, help="anaglyph: gain of the red (left) channel")
    parser.add_argument("--cyan-gain", type=float, default=1.0, help="anaglyph: gain of the cyan (right) channels")
    parser.add_argument(
        "--override-refresh",
        action="store_true",
        help="accept a refresh rate under 100 Hz frame-sequential (50 Hz per eye) or no vsync (then flips are paced at 60 Hz); recorded",
    )


def open_display(args, needs_alternation: bool):
    """The window, its measured refresh and the overrides taken (InputError if the display cannot serve)."""
    from study.compose import Layout
    from study.display import Window, refresh_problem

    layout = Layout(args.display, args.first_eye, args.mono_eye, args.red_gain, args.cyan_gain)
    window = Window(layout, title=f"thaumatrope {layout.mode}", screen=args.screen, fullscreen=args.fullscreen, size=args.window_size)
    try:
        refresh = window.measure_refresh()
        overrides = {}
        problem = refresh_problem(layout, refresh)
        if problem and needs_alternation and not args.override_refresh:
            raise InputError(f"the thaumatrope condition is refused on this display: {problem}; --override-refresh to run anyway (recorded)")
        if problem and args.override_refresh:
            if not refresh.vsync:
                refresh = window.pace(window.nominal_hz or 60.0)
            overrides["refresh"] = problem
    except BaseException:
        window.close()
        raise
    return window, refresh, overrides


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
        if args.display is None:
            raise InputError(
                "running a person needs the window presenter: add --display MODE (or --simulate MODEL for a simulated participant)"
            )
        return run_person(args)
    if args.simulate_seed < 0 or not 0 <= args.simulate_delay <= 3600:  # NaN fails too
        raise InputError("--simulate-seed must not be negative, and --simulate-delay must be 0 to 3600 seconds")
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


def scaled_protocol(protocol, size: tuple[int, int] | None):
    """``protocol`` with every scene rendered at ``size`` (width, height); unchanged for None."""
    import dataclasses

    if size is None:
        return protocol

    def scaled(study_scene):
        camera = dataclasses.replace(study_scene.scene.camera, width_px=size[0], height_px=size[1])
        return dataclasses.replace(study_scene, scene=dataclasses.replace(study_scene.scene, camera=camera))

    return dataclasses.replace(protocol, scenes=tuple(scaled(s) for s in protocol.scenes))


def run_person(args) -> int:
    """A person at the window: every check, the display, the stimuli cached, then the session."""
    from renderer.cache import default_cache_dir
    from renderer.cli import package_version
    from study.display import passed_check
    from study.presenter import SessionAborted, WindowPresenter, check_fits, create_tables, frame_sizes, prepare_cache
    from study.protocol import load_protocol
    from study.run import run_participant
    from study.stimuli import StudyStimuli, require_volumes
    from study.store import StudyStore, check_participant_id

    protocol = scaled_protocol(load_protocol(args.protocol), args.stimulus_size)
    check_participant_id(args.participant)
    require_volumes(protocol, args.stand_in)
    store = StudyStore.open(args.data) if args.data.exists() else None
    if store is not None:
        store.check_protocol(protocol)
        store.check_simulated(False)
        store.check_can_run(args.participant)
    window, refresh, overrides = open_display(args, "thaumatrope" in protocol.conditions)
    try:
        check = passed_check(window.layout, window.machine())
        if check is None and not args.skip_display_check:
            raise InputError(
                f"no passed display check for {window.layout.describe()} on this machine: run "
                f"`thaumatrope display-check --display {args.display}` first, or --skip-display-check (recorded)"
            )
        overrides["display_check"] = check["checked_utc"] if check else "skipped"
        if args.stimulus_size:
            overrides["stimulus_size"] = "x".join(map(str, args.stimulus_size))
        check_fits(window, [(s.scene.camera.height_px, s.scene.camera.width_px) for s in protocol.scenes])  # before rendering
        stimuli = StudyStimuli(protocol, args.stand_in)
        cached = prepare_cache(stimuli, protocol.conditions, default_cache_dir())
        check_fits(window, frame_sizes(cached))  # the frames themselves, before anything is written
        version = package_version()
        if store is None:
            store = StudyStore.create(args.data, protocol, simulated=False, software_version=version)
            store.check_protocol(protocol)
        create_tables(store.connection)
        presenter = WindowPresenter(window, refresh, stimuli, cached, store.connection, overrides)
        try:
            result = run_participant(protocol, store, stimuli, args.participant, presenter, version)
        except SessionAborted:
            print(
                f"{protocol.name}: {args.participant}: session aborted by the experimenter; the finished trials are kept; "
                "run the same command to resume",
                file=sys.stderr,
            )
            return 3
        except BaseException as error:  # the presentation record, too, never stays without an outcome
            try:
                presenter.finish("interrupted")
            except Exception as ending:
                error.add_note(f"the presentation record could not be marked interrupted either: {ending}")
            raise
        presenter.finish("finished")
        stats = presenter.session_stats()
        print(
            f"{protocol.name}: {args.participant}: {result.written} trials written to {args.data}; {window.layout.describe()} at "
            f"{refresh.measured_hz:.1f} Hz; {stats.dropped} dropped frames of {stats.frames}"
            + (f"; overrides: {', '.join(k for k in overrides if k != 'display_check' or check is None)}" if overrides else "")
        )
        return 0
    finally:
        window.close()
        if store is not None:
            store.close()


def register_display_check(commands) -> None:
    """``thaumatrope display-check --display MODE [--screen N] [--fullscreen] [--seconds S]``."""
    parser = commands.add_parser(
        "display-check",
        help="check a stereo display before a session: which eye sees what, the alternation, refresh and dropped frames",
        description=(
            "Show a large L to the left eye and R to the right (the experimenter confirms with Y, or N if swapped), "
            "then alternate a thaumatrope test pattern on every refresh for a few seconds; report the refresh rate "
            "and the dropped frames, and record a pass for this mode on this machine (run refuses modes without one)."
        ),
    )
    add_display_arguments(parser)
    parser.add_argument(
        "--seconds",
        type=check_seconds,
        default=5.0,
        help=f"length of the alternation test, {CHECK_SECONDS[0]:g} to {CHECK_SECONDS[1]:g} s (default 5)",
    )
    parser.set_defaults(handler=run_display_check)


def check_seconds(text: str) -> float:
    """The length of the display check's alternation test, within :data:`CHECK_SECONDS` (argparse type)."""
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not CHECK_SECONDS[0] <= seconds <= CHECK_SECONDS[1]:  # NaN fails too
        raise argparse.ArgumentTypeError(
            f"{text!r}: give {CHECK_SECONDS[0]:g} to {CHECK_SECONDS[1]:g} seconds (enough refreshes to count dropped frames)"
        )
    return seconds


def run_display_check(args) -> int:
    """Run the check; exit 0 if it passed, 1 if not."""
    from study.display import check_passes, load_checks, record_check
    from study.presenter import display_check
    from study.store import utc_now

    if args.display is None:
        raise InputError("display-check needs --display MODE")
    load_checks()  # a damaged record is reported before the check, not after it
    window, refresh, overrides = open_display(args, needs_alternation=False)
    try:
        confirmed, stats = display_check(window, args.seconds)
        problem = overrides.get("refresh")
        if problem is None:
            from study.display import refresh_problem

            problem = refresh_problem(window.layout, refresh)
        passed = check_passes(confirmed, stats.frames, stats.dropped, problem, args.override_refresh)
        result = {
            "passed": passed,
            "checked_utc": utc_now(),
            "eyes_confirmed": confirmed,
            "refresh": refresh.as_dict(),
            "frame_stats": stats.as_dict(),
            "overrides": overrides,
        }
        path = record_check(window.layout, window.machine(), result)
        print(
            f"display-check {window.layout.describe()} on {window.machine()}: refresh {refresh.measured_hz:.1f} Hz "
            f"(monitor reports {refresh.nominal_hz:g} Hz; vsync {'yes' if refresh.vsync else 'NO'}"
            + (f", paced at {refresh.paced_hz:g} Hz" if refresh.paced_hz else "")
            + f"); {stats.frames} frames, {stats.dropped} dropped (interval mean {stats.mean_s * 1e3:.2f} ms, "
            f"sd {stats.sd_s * 1e3:.2f}, max {stats.max_s * 1e3:.2f}); eyes {'confirmed' if confirmed else 'NOT confirmed'}"
            + (f"; {problem}" + (" (overridden)" if args.override_refresh else "") if problem else "")
            + f": {'PASSED' if passed else 'FAILED'} (recorded in {path})"
        )
        return 0 if passed else 1
    finally:
        window.close()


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
    parser.add_argument(
        "--force", action="store_true", help="replace an existing --csv file that is not an earlier export (never a database or its journal)"
    )
    parser.set_defaults(handler=run_export)


def run_export(args) -> int:
    """Export the database."""
    from study.export import check_bids, check_csv_target, checked_rows, export_bids, export_csv
    from study.store import StudyStore

    if args.csv is None and args.bids is None:
        raise InputError("export: give --csv FILE, --bids DIR, or both")
    store = StudyStore.open(args.data, read_only=True)
    try:  # every check before anything is written
        if args.csv is not None:
            check_csv_target(args.csv, store, args.force)
        labels = check_bids(store, args.bids) if args.bids is not None else None
        checked_rows(store)
        if args.csv is not None:
            rows = export_csv(store, args.csv, args.force)
            print(f"{args.csv}: {rows} trials")
        if args.bids is not None:
            files = export_bids(store, args.bids, labels)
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

    store = StudyStore.open(args.data, read_only=args.give_back is None)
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
