"""The study's commands: ``plan``, ``run``, ``prepare``, ``display-check``, ``export`` and ``slots``
(registered in ``pyproject.toml``).

Every check that can refuse a command runs before anything is written: the protocol, the
participant ID, the observer model, the volume files, the database (and that it belongs to
this protocol); for a person also the display (all the reasons reported together); then the
stimuli are prepared; only then is the database created or written. ``run``'s sequence, for a
simulated participant and a person alike, is :mod:`study.session.checks`.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from thaumatrope.arguments import parse_size
from thaumatrope.errors import InputError, warn

if TYPE_CHECKING:
    from study.presentation.display import Refresh, Window

ABBREVIATIONS = {"traditional": "trd", "static": "sta", "thaumatrope": "tha"}
#: Shortest and longest alternation test of ``display-check``, seconds.
CHECK_SECONDS = (1.0, 600.0)


def register_plan(commands) -> None:
    """``thaumatrope plan PROTOCOL``."""
    parser = commands.add_parser(
        "plan",
        help="print a study's design (participant x scene -> condition, order) and check its balance",
        description="Print the whole design of a protocol: "
                    "for every slot and scene the condition and the order position; then check the balance.",
    )
    parser.add_argument("protocol", type=Path, help="protocol file (TOML)")
    parser.add_argument(
        "--stations",
        type=int,
        default=None,
        metavar="N",
        help="divide the slots among N stations (laptops), "
             "each a block balanced on its own (default: the protocol's stations)",
    )
    parser.add_argument(
        "--first-slot",
        type=int,
        default=0,
        metavar="S",
        help="divide only slots S.. (even): stations added later, the blocks handed out before kept",
    )
    parser.set_defaults(handler=run_plan)


def format_plan(protocol, plan: list) -> list[str]:
    """The design as text lines: a header, one line per slot, the per-scene counts."""
    from study.design.assignment import condition_counts

    names = [s.name for s in protocol.scenes]
    width = max(7, *(len(n) for n in names))
    first, second = protocol.conditions
    legend = ", ".join(f"{ABBREVIATIONS[c]} = {c}" for c in protocol.conditions)
    lines = [
        f"{protocol.name}: {protocol.title}",
        (
            f"{protocol.participants} participants x {len(names)} scenes; "
            f"{legend}; seed {protocol.seed}; protocol sha256 {protocol.sha256[:16]}"
        ),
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
    from renderer.probe_rules import place_probes_hint
    from study.design.assignment import balance_problems, design
    from study.design.protocol import load_protocol
    from study.design.stimuli import missing_volume_files, protocol_probe_problems

    protocol = load_protocol(args.protocol)
    stations = protocol.stations if args.stations is None else args.stations
    blocks = requested_blocks(protocol, stations, args.first_slot)  # refused before anything is printed
    problems = protocol_probe_problems(protocol)
    if problems:  # every scene's, in one error: the depth task of these scenes has no sure answer
        count = f"{len(problems)} probe problem{'s' if len(problems) > 1 else ''}"
        raise InputError(f"{protocol.path}: {count}: " + "; ".join(problems) + f"; {place_probes_hint('SCENE')}")
    plan = design(protocol)
    for line in format_plan(protocol, plan):
        print(line)
    half = len(protocol.scenes) // 2
    print(
        f"per participant: {half} {protocol.conditions[0]} + {half} {protocol.conditions[1]}; "
        "the two scenes of each dataset in different conditions"
    )
    for path, scenes in missing_volume_files(protocol).items():
        print(
            f"volume missing: {path} (scenes {', '.join(s.name for s in scenes)}): "
            "supply it before the study, or run with --stand-in for a dry run"
        )
    problems = balance_problems(protocol, plan)
    if problems:
        print(f"balanced: NO ({len(problems)} problems): " + "; ".join(problems))
        return 1
    print(
        "balanced: yes (each participant sees every scene once, half in each condition, "
        "a dataset's two scenes in different conditions; every scene's condition counts differ by at most one)"
    )
    if args.stations is not None or stations > 1 or args.first_slot:
        return print_station_blocks(protocol, plan, blocks, args.first_slot)
    return 0


def requested_blocks(protocol, stations: int, first_slot: int) -> list[tuple[int, int]]:
    """The station blocks ``plan --stations N --first-slot S`` asks for (InputError if there cannot be such)."""
    from study.design.assignment import station_blocks

    try:
        return station_blocks(protocol.participants, stations, first_slot)
    except ValueError as error:
        raise InputError(f"plan --stations {stations} --first-slot {first_slot}: {error}") from None


def print_station_blocks(protocol, plan: list, blocks: list[tuple[int, int]], first_slot: int) -> int:
    """Print each station's block, its balance and its run command; exit 1 if a block is unbalanced."""
    from study.design.assignment import balance_problems, block_plan, condition_counts

    stations = len(blocks)
    first, second = protocol.conditions
    names = [s.name for s in protocol.scenes]
    print()
    print(
        f"{stations} station blocks of whole complementary pairs, slots {first_slot}-{protocol.participants - 1}"
        + (f" (slots 0-{first_slot - 1} stay with the stations they were handed to)" if first_slot else "")
    )
    unbalanced = 0
    for number, (start, last) in enumerate(blocks, start=1):
        block = block_plan(plan, start, last)
        counts = condition_counts(block)
        problems = balance_problems(protocol, block)
        unbalanced += bool(problems)
        name = str(number) if not first_slot else f"s{start}"  # never the name of a station planned before
        print(
            f"station {name}: slots {start}-{last} ({last - start + 1} slots); "
            f"per scene ({ABBREVIATIONS[first]}/{ABBREVIATIONS[second]}): "
            + ", ".join(f"{n} {counts[n][first]}/{counts[n][second]}" for n in names)
            + ("; balanced: yes" if not problems else f"; balanced: NO: {'; '.join(problems)}")
        )
        print(
            f"    thaumatrope run {protocol.path} --station {name} --slots {start}-{last} --data station-{name}.db ..."
        )
    covered = sorted(slot for start, last in blocks for slot in range(start, last + 1))
    whole = covered == list(range(first_slot, protocol.participants))
    print(
        f"union: slots {first_slot}-{protocol.participants - 1}, "
        + (
            "each in one block: " + ("the full design" if not first_slot else "the rest of the design")
            if whole
            else "NOT covered once"
        )
    )
    return 1 if unbalanced or not whole else 0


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
        help="dry run: replace each missing volume by a procedural "
             "phantom of the size the protocol states (marked in every row)",
    )
    parser.add_argument(
        "--simulate-delay", type=float, default=0.0, help=argparse.SUPPRESS
    )  # seconds per simulated trial, for kill tests
    parser.add_argument(
        "--station",
        metavar="NAME",
        default=None,
        help="run as this station (laptop) of the study: --data is the station's own database, merged later",
    )
    parser.add_argument(
        "--slots",
        metavar="A-B",
        type=parse_slots,
        default=None,
        help="the station's block of slots, "
             "as `thaumatrope plan --stations N` prints it (default: the protocol's block NAME)",
    )
    add_display_arguments(parser)
    parser.add_argument(
        "--skip-display-check",
        action="store_true",
        help="run although `thaumatrope display-check` has not passed in this mode on this machine (recorded)",
    )
    parser.add_argument(
        "--override-brightness",
        action="store_true",
        help="show stimuli whose static or thaumatrope brightness lies outside tolerance (recorded in every trial row)",
    )
    parser.add_argument(
        "--lsl",
        action="store_true",
        help="send trial markers (screens, stimulus onsets, keys) on a Lab Streaming Layer outlet "
             "(pip install 'thaumatrope[lsl]')",
    )
    parser.add_argument(
        "--stimulus-size",
        metavar="WxH",
        type=parse_size,
        default=None,
        help="render every scene at W x H pixels instead of its own size (piloting, "
             "tests; the stimulus hash records it)",
    )
    parser.set_defaults(handler=run_run)


def parse_slots(text: str) -> tuple[int, int]:
    """``"12-23"`` -> ``(12, 23)``."""
    try:
        first, last = (int(v) for v in text.split("-"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not A-B (e.g. 0-11)") from None
    return first, last


def add_display_arguments(parser) -> None:
    """``--display MODE``, ``--screen``, ``--fullscreen``, the layout settings and ``--override-refresh``."""
    from study.presentation.compose import MODES

    parser.add_argument(
        "--display", choices=MODES, default=None, metavar="MODE", help=f"stereo display: {', '.join(MODES)}"
    )
    parser.add_argument("--screen", type=int, default=0, metavar="N", help="monitor number, from 0 (default 0)")
    parser.add_argument(
        "--fullscreen", action="store_true", help="fullscreen on that monitor (else a window of --window-size)"
    )
    parser.add_argument(
        "--window-size",
        metavar="WxH",
        type=parse_size,
        default=(1024, 768),
        help="window size without --fullscreen (default 1024x768)",
    )
    parser.add_argument(
        "--first-eye",
        choices=("left", "right"),
        default="left",
        help="rows/columns: the eye that sees the first (top, leftmost) line",
    )
    parser.add_argument(
        "--mono-eye", choices=("left", "right"), default="left", help="mono: the eye shown (default left)"
    )
    parser.add_argument("--red-gain", type=float, default=1.0, help="anaglyph: gain of the red (left) channel")
    parser.add_argument("--cyan-gain", type=float, default=1.0, help="anaglyph: gain of the cyan (right) channels")
    parser.add_argument(
        "--override-refresh",
        action="store_true",
        help="accept a refresh rate under 100 Hz frame-sequential (50 Hz per eye) "
             "or no vsync (then flips are paced at 60 Hz); recorded",
    )
    parser.add_argument(
        "--keys",
        choices=("auto", "psychtoolbox", "glfw"),  # study.presentation.keys.KEY_BACKENDS (not imported: glfw)
        default="auto",
        help="what stamps the keys: psychtoolbox's keyboard queue (X server event times), glfw's key callback, "
             "or auto (default): the queue where psychtoolbox loads, else the callback (each trial row names it)",
    )


def display_layout(args):
    """The :class:`~study.presentation.compose.Layout` the display arguments name."""
    from study.presentation.compose import Layout

    return Layout(args.display, args.first_eye, args.mono_eye, args.red_gain, args.cyan_gain)


def open_window(args, layout):
    """The window (InputError if it cannot open), showing what it does until the first screen."""
    from study.presentation.display import Window

    return Window(
        layout,
        title=f"thaumatrope {layout.mode}",
        screen=args.screen,
        fullscreen=args.fullscreen,
        size=args.window_size,
        first_text="Checking the display",
        key_backend=args.keys,
    )


def measure_display(window: Window, args) -> tuple[Refresh, dict, str | None]:
    """The window's refresh, the overrides taken, and why it cannot alternate frames (None: it can,
    or it was overridden)."""
    from study.presentation.display import refresh_problem
    from study.presentation.text import text_screen

    overlay = window.texture(text_screen("Checking the display", window.view))
    try:
        refresh = window.measure_refresh(overlay=overlay)
        overrides = {}
        problem = refresh_problem(window.layout, refresh)
        if problem and args.override_refresh:
            if not refresh.vsync:
                refresh = window.pace(window.nominal_hz or 60.0, overlay)
            overrides["refresh"] = problem
            problem = None
    finally:
        overlay.release()
    return refresh, overrides, problem


def run_run(args) -> int:
    """Check everything, prepare the stimuli, then run the participant(s)."""
    from study.data.store import check_participant_id
    from study.design.protocol import load_protocol
    from study.design.stimuli import StudyStimuli, require_volumes
    from study.observers.simulate import SimulatedObserver, load_model
    from study.session.checks import Checks, check_store, create_store
    from study.session.run import run_participant, run_simulated_study
    from thaumatrope.version import package_version

    simulating = args.simulate_study or args.simulate is not None
    if not simulating:
        if args.display is None:
            raise InputError(
                "running a person needs the window presenter: "
                "add --display MODE (or --simulate MODEL for a simulated participant)"
            )
        return run_person(args)
    if args.simulate_seed < 0 or not 0 <= args.simulate_delay <= 3600:  # NaN fails too
        raise InputError("--simulate-seed must not be negative, and --simulate-delay must be 0 to 3600 seconds")
    checks = Checks(collect=False)  # a simulated run stops at the first reason
    protocol = load_protocol(args.protocol)
    if args.participant is not None:
        checks.run(check_participant_id, args.participant)
    model = load_model(args.simulate or "paper")
    model.check_covers(protocol)
    require_volumes(protocol, args.stand_in)
    store, station = check_store(
        checks, args.data, protocol, True, args.participant, args.station, args.slots, station_first=True
    )
    stimuli = StudyStimuli(protocol, args.stand_in, args.override_brightness, seen=False)  # simulated observers
    if warning := stimuli.red_nearer_warning():
        warn(warning)
    version = package_version()
    store = create_store(store, args.data, protocol, True, version, station)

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
        f"{protocol.name}: {written} trials written now; {total} trials in {args.data}, "
        f"{finished} of {protocol.participants} slots finished{notes}"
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


def shown_protocol(protocol, args, layout, reasons: list[str] | None = None):
    """The protocol as the display will show it, and what was fitted: ``--stimulus-size`` if given, else every scene
    larger than one eye's view fitted to it (:func:`study.design.stimuli.fitted_protocol`).

    A ``--stimulus-size`` that does not fit the view is a reason to refuse (added to ``reasons``).
    Without a display (``prepare`` without ``--display``) the scenes keep their size.
    """
    from study.design.stimuli import fitted_protocol
    from study.presentation.display import eye_view, planned_framebuffer

    framebuffer = planned_framebuffer(args.screen, args.fullscreen, args.window_size) if layout is not None else None
    if args.stimulus_size is not None:
        protocol = scaled_protocol(protocol, args.stimulus_size)
        if framebuffer is not None and reasons is not None:
            rows, columns = eye_view(layout.mode, framebuffer)
            width, height = args.stimulus_size
            if width > columns or height > rows:
                hint = "a larger screen or a smaller --stimulus-size" if args.fullscreen else (
                    "--fullscreen, a larger screen, a larger --window-size, or --stimulus-size"
                )
                reasons.append(
                    f"stimulus {width}x{height} does not fit the {layout.mode} view of {columns}x{rows} pixels: "
                    f"use {hint}"
                )
        return protocol, {}
    if framebuffer is None:
        return protocol, {}
    return fitted_protocol(protocol, eye_view(layout.mode, framebuffer))


def run_person(args) -> int:
    """A person at the window: every check (all reasons to refuse at once, the window-free ones before it
    opens), the stimuli rendered where not prepared (progress in the window and the terminal), then the session."""
    from renderer.cache import default_cache_dir
    from study.data.store import check_participant_id
    from study.design.protocol import load_protocol
    from study.design.stimuli import StudyStimuli, describe_fits
    from study.presentation.display import interleave_problem
    from study.presentation.display_check import display_check_verdict, passed_check
    from study.presentation.markers import lsl_problem
    from study.presentation.presenter import (
        SessionAborted,
        WindowPresenter,
        check_fits,
        check_screen_texts,
        frame_sizes,
    )
    from study.session.checks import Checks, check_store, create_store
    from study.session.run import run_participant
    from thaumatrope.version import package_version

    protocol = load_protocol(args.protocol)
    layout = display_layout(args)
    checks = Checks(collect=True)  # a person's run names every reason at once
    checks.run(check_participant_id, args.participant)
    checks.run(check_screen_texts, protocol)  # a font for every character, before the window opens
    if problem := interleave_problem(layout, args.fullscreen):
        checks.add(problem)
    if args.lsl and (problem := lsl_problem()):
        checks.add(problem)
    protocol, fits = shown_protocol(protocol, args, layout, checks.reasons)
    stimuli = checks.run(StudyStimuli, protocol, args.stand_in, args.override_brightness)  # volumes, probes
    store, station = check_store(checks, args.data, protocol, False, args.participant, args.station, args.slots)
    window = None
    try:
        window = checks.run(open_window, args, layout)
        if window is None:  # it could not open: refused with the reasons so far
            checks.raise_if_any()
        if window.key_fallback:
            print(f"thaumatrope: keys: {window.key_backend}, since {window.key_fallback}", file=sys.stderr)
        checks.run(check_fits, window, [(s.scene.camera.height_px, s.scene.camera.width_px) for s in protocol.scenes])
        refresh, overrides, problem = measure_display(window, args)
        if problem and "thaumatrope" in protocol.conditions:
            checks.add(
                "the thaumatrope condition is refused on this display: "
                f"{problem}; --override-refresh to run anyway (recorded)"
            )
        check = passed_check(window.layout, window.machine())
        if check is None and not args.skip_display_check:
            checks.add(
                f"no passed display check for {window.layout.describe()} on this machine: run "
                "`thaumatrope display-check --display "
                f"{args.display}{' --fullscreen' if args.fullscreen else ''}` first, "
                "or --skip-display-check (recorded)"
            )
        checks.raise_if_any()
        overrides["display_check"] = check["checked_utc"] if check else "skipped"
        if args.stimulus_size:
            overrides["stimulus_size"] = "x".join(map(str, args.stimulus_size))
        if fits:
            overrides["stimulus_fit"] = f"fitted to the {window.view[1]}x{window.view[0]} view: {describe_fits(fits)}"
        try:
            cached = prepare_with_progress(stimuli, protocol.conditions, default_cache_dir(), window)
        except KeyboardInterrupt:
            print(
                f"{protocol.name}: {args.participant}: interrupted while preparing the stimuli; nothing was written "
                "(the stimuli rendered so far are cached); run the same command to go on",
                file=sys.stderr,
            )
            return 130
        if args.override_brightness:
            overrides["brightness"] = "override-brightness"
        check_fits(window, frame_sizes(cached))  # the frames themselves, before anything is written
        window.show_text("Starting")
        version = package_version()
        store = create_store(store, args.data, protocol, False, version, station)
        store.create_presentation_tables()
        presenter = WindowPresenter(window, refresh, stimuli, cached, store, overrides, lsl=args.lsl)
        presenter.display_check = display_check_verdict(check, overrides.get("refresh"), refresh)
        resume = "the finished trials are kept; run the same command to resume"
        try:
            result = run_participant(protocol, store, stimuli, args.participant, presenter, version)
        except SessionAborted:
            print(
                f"{protocol.name}: {args.participant}: session aborted by the experimenter; {resume}", file=sys.stderr
            )
            return 3
        except BaseException as error:  # the presentation record, too, never stays without an outcome
            try:
                presenter.finish("interrupted")
            except Exception as ending:
                error.add_note(f"the presentation record could not be marked interrupted either: {ending}")
            if isinstance(error, KeyboardInterrupt):
                print(f"{protocol.name}: {args.participant}: session interrupted (Ctrl-C); {resume}", file=sys.stderr)
                return 130
            raise
        presenter.finish("finished")
        stats = presenter.session_stats()
        print(
            f"{protocol.name}: {args.participant}: "
            f"{result.written} trials written to {args.data}; {window.layout.describe()} at "
            f"{refresh.measured_hz:.1f} Hz measured ({1 / presenter.period_s:g} Hz required); display check "
            f"{presenter.display_check}; {stats.dropped} dropped frames of {stats.frames} "
            f"(against the {1 / presenter.period_s:g} Hz required)"
            + (
                f"; overrides: {', '.join(k for k in overrides if k != 'display_check' or check is None)}"
                if overrides
                else ""
            )
        )
        return 0
    finally:
        if window is not None:
            window.close()
        if store is not None:
            store.close()


def progress_lines_due(done: int, total: int, last: int) -> bool:
    """Whether ``done`` of ``total`` rendered deserves a line of its own in a log, the previous line having
    said ``last``: every stimulus up to 10, else every tenth of them, and the last one.

    >>> [d for d in range(1, 31) if progress_lines_due(d, 30, d - 1 - (d - 1) % 3)]
    [3, 6, 9, 12, 15, 18, 21, 24, 27, 30]
    """
    return done > last and (done == total or total <= 10 or done * 10 // total > last * 10 // total)


def prepare_with_progress(stimuli, conditions, cache_dir: Path, window=None, log: bool = False) -> dict:
    """:func:`study.design.stimuli.prepare_stimuli` with a progress bar on the terminal (tqdm) and,
    given a window, a text screen in it. With ``log`` and standard error not a terminal (a log file, a pipe),
    where tqdm stays silent: a line per stimulus rendered (per tenth of them beyond 10) with the time left."""
    from tqdm import tqdm

    from study.design.stimuli import prepare_stimuli, time_left

    bars = []
    logged = [0]
    log = log and not sys.stderr.isatty()

    def progress(done: int, total: int, elapsed_s: float) -> None:
        if not bars:
            bars.append(tqdm(total=total, desc="stimuli", unit="stimulus", file=sys.stderr, disable=None))
        bars[0].update(done - bars[0].n)
        if log and progress_lines_due(done, total, logged[0]):
            logged[0] = done
            state = time_left(done, total, elapsed_s) if done < total else f"done in {elapsed_s:.0f} s"
            print(f"stimuli: {done} of {total} rendered, {state}", file=sys.stderr, flush=True)
        if window is not None:
            state = f"{time_left(done, total, elapsed_s)}" if done < total else "done"
            window.show_text(f"Preparing the stimuli: {done} of {total} rendered, {state}\n\nPlease wait.")

    try:
        return prepare_stimuli(stimuli, conditions, cache_dir, progress)
    finally:
        if bars:
            bars[0].close()


def register_prepare(commands) -> None:
    """``thaumatrope prepare PROTOCOL [--stand-in] [--display MODE ...] [--stimulus-size WxH]``."""
    parser = commands.add_parser(
        "prepare",
        help="render and cache every stimulus of a study ahead of time, so that `run` starts at once",
        description=(
            "Render every (scene, condition) stimulus of a protocol into the stimulus cache ($THAUMATROPE_CACHE), "
            "with a progress bar and an estimate of the time left (where standard error is not a terminal: a line "
            "per stimulus, or per tenth of them, with the time left). Give the display arguments `run` will get: "
            "scenes larger than one eye's view are fitted to it, and the fitted stimuli are the ones prepared."
        ),
    )
    parser.add_argument("protocol", type=Path, help="protocol file (TOML)")
    parser.add_argument(
        "--stand-in",
        action="store_true",
        help="replace each missing volume by its procedural phantom, as run --stand-in does",
    )
    parser.add_argument(
        "--stimulus-size",
        metavar="WxH",
        type=parse_size,
        default=None,
        help="render every scene at W x H pixels, as run --stimulus-size does",
    )
    add_display_arguments(parser)
    parser.set_defaults(handler=run_prepare)


def run_prepare(args) -> int:
    """Render what the cache lacks; report what is ready."""
    from renderer.cache import default_cache_dir
    from renderer.tune import sampling_warning
    from study.design.protocol import load_protocol
    from study.design.stimuli import StudyStimuli, describe_fits, stimuli_to_render
    from study.session.checks import Checks

    protocol = load_protocol(args.protocol)
    for study_scene in protocol.scenes:  # as the scene file sets it: a fit to the view changes only the size
        if (note := sampling_warning(study_scene.scene)) is not None:
            warn(f"{study_scene.scene.name}: {note}")
    layout = display_layout(args) if args.display is not None else None
    checks = Checks(collect=True)
    protocol, fits = shown_protocol(protocol, args, layout, checks.reasons)
    checks.raise_if_any()
    stimuli = StudyStimuli(protocol, args.stand_in)
    cache_dir = default_cache_dir()
    todo = len(stimuli_to_render(stimuli, protocol.conditions, cache_dir))
    prepare_with_progress(stimuli, protocol.conditions, cache_dir, log=True)
    total = len(stimuli.scenes) * len(protocol.conditions)
    where = f" for {layout.describe()}" if layout is not None else ""
    print(
        f"{protocol.name}: {total} stimuli ready in {cache_dir}{where} ({todo} rendered now, "
        f"{total - todo} already cached)"
        + (f"; fitted to one eye's view: {describe_fits(fits)}" if fits else "")
    )
    return 0


def register_display_check(commands) -> None:
    """``thaumatrope display-check --display MODE [--screen N] [--fullscreen] [--seconds S]``."""
    parser = commands.add_parser(
        "display-check",
        help=(
            "check a stereo display before a session: which eye sees what, the alternation, "
            "refresh and dropped frames"
        ),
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
            f"{text!r}: "
            f"give {CHECK_SECONDS[0]:g} to {CHECK_SECONDS[1]:g} seconds (enough refreshes to count dropped frames)"
        )
    return seconds


def run_display_check(args) -> int:
    """Run the check; exit 0 if it passed, 1 if not.

    The result line gives one refresh rate: the one measured over the alternation test (its
    median flip interval), which the refresh criterion judges too.
    """
    from study.data.store import utc_now
    from study.presentation.display import Refresh, interleave_problem, refresh_problem
    from study.presentation.display_check import check_verdict, display_check, load_checks, record_check
    from study.session.checks import Checks

    if args.display is None:
        raise InputError("display-check needs --display MODE")
    layout = display_layout(args)
    checks = Checks(collect=True)
    checks.run(load_checks)  # a damaged record is reported before the check, not after it
    if problem := interleave_problem(layout, args.fullscreen):
        checks.add(problem)
    checks.raise_if_any()
    window = open_window(args, layout)
    try:
        measured, overrides, _ = measure_display(window, args)
        confirmed, stats = display_check(window, args.seconds)
        refresh = Refresh.from_rate(1.0 / max(stats.period_s, 1e-6), measured.nominal_hz, measured.paced_hz)
        problem = refresh_problem(window.layout, refresh)
        if problem and args.override_refresh:
            overrides["refresh"] = problem
        passed, verdict = check_verdict(
            confirmed, stats.frames, stats.dropped, problem, args.override_refresh, refresh.measured_hz
        )
        result = {
            "passed": passed,
            "verdict": verdict,
            "checked_utc": utc_now(),
            "eyes_confirmed": confirmed,
            "refresh": refresh.as_dict(),
            "frame_stats": stats.as_dict(),
            "overrides": overrides,
        }
        path = record_check(window.layout, window.machine(), result)
        if refresh.vsync:
            timing = "vsync yes: the monitor's rate"
        elif refresh.paced_hz:
            timing = "vsync NO: flips paced by a software clock"
        else:
            timing = "vsync NO"
        print(
            f"display-check {window.layout.describe()} on {window.machine()}: "
            f"refresh {refresh.measured_hz:.1f} Hz ({timing}); "
            f"{stats.frames} frames, "
            f"{stats.dropped} dropped (longest interval {stats.max_s / max(stats.period_s, 1e-9):.2f} refreshes); "
            f"eyes {'confirmed' if confirmed else 'NOT confirmed'}"
            + (f"; {problem}" if problem and passed else "")
            + f": {verdict} (recorded in {path})"
        )
        return 0 if passed else 1
    finally:
        window.close()


def register_export(commands) -> None:
    """``thaumatrope export DB [--csv FILE] [--bids DIR]``."""
    parser = commands.add_parser(
        "export",
        help="export a study database as CSV (one row per trial) and/or a BIDS behavioural dataset",
        description="Write every trial of a study database to a CSV file and/or a "
                    "BIDS folder (events.tsv with a JSON sidecar per participant).",
    )
    parser.add_argument("data", type=Path, help="study database (SQLite)")
    parser.add_argument("--csv", type=Path, default=None, metavar="FILE", help="CSV file, one row per trial")
    parser.add_argument("--bids", type=Path, default=None, metavar="DIR", help="BIDS dataset folder")
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace an existing --csv file that is not an earlier export (never a database or its journal)",
    )
    parser.set_defaults(handler=run_export)


def run_export(args) -> int:
    """Export the database."""
    from study.data.export import (
        PAUSES_HEADER,
        check_bids,
        check_csv_target,
        checked_rows,
        export_bids,
        export_csv,
        pauses_path,
    )
    from study.data.store import StudyStore

    if args.csv is None and args.bids is None:
        raise InputError("export: give --csv FILE, --bids DIR, or both")
    store = StudyStore.open(args.data, read_only=True)
    # the CSV may go into the BIDS folder this command makes; any other folder must exist
    inside = args.csv is not None and args.bids is not None and args.csv.absolute().parent == args.bids.absolute()
    try:  # every check before anything is written
        if args.csv is not None:
            check_csv_target(args.csv, store, args.force, create_folder=inside)
            check_csv_target(pauses_path(args.csv), store, args.force, PAUSES_HEADER, inside)
        labels = check_bids(store, args.bids) if args.bids is not None else None
        checked_rows(store)
        if args.csv is not None:
            rows = export_csv(store, args.csv, args.force, inside)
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
        description="List who holds which design slot. --give-back ID withdraws an unfinished participant "
                    "(their rows stay, marked) and frees the slot for the next new participant.",
    )
    parser.add_argument("data", type=Path, help="study database (SQLite)")
    parser.add_argument(
        "--give-back", metavar="ID", default=None, help="withdraw this unfinished participant and free their slot"
    )
    parser.add_argument(
        "--hand-over",
        metavar="SLOT",
        type=int,
        default=None,
        help="at a station: give this free slot of its block to the station --to names",
    )
    parser.add_argument(
        "--take-over",
        metavar="SLOT",
        type=int,
        default=None,
        help="at a station: run this slot of the station --from names (which hands it over)",
    )
    parser.add_argument(
        "--as-station",
        metavar="NAME",
        default=None,
        help="make this single-database study the station of slots 0-B (--slots 0-B); "
             "other laptops take the slots after it",
    )
    parser.add_argument("--slots", metavar="0-B", type=parse_slots, default=None, help="with --as-station: its block")
    parser.add_argument(
        "--to", metavar="STATION", default=None, help="with --hand-over: the station that runs the slot"
    )
    parser.add_argument(
        "--from", dest="from_station", metavar="STATION", default=None, help="with --take-over: the slot's station"
    )
    parser.set_defaults(handler=run_slots)


def run_slots(args) -> int:
    """List the slots, or give one back."""
    from study.data.store import StudyStore

    if (args.hand_over is None) != (args.to is None) or (args.take_over is None) != (args.from_station is None):
        raise InputError("slots: --hand-over SLOT goes with --to STATION, --take-over SLOT with --from STATION")
    if sum(a is not None for a in (args.give_back, args.hand_over, args.take_over, args.as_station)) > 1:
        raise InputError("slots: give one of --give-back, --hand-over, --take-over, --as-station")
    if (args.as_station is None) != (args.slots is None):
        raise InputError("slots: --as-station NAME goes with --slots 0-B")
    reassigning = args.hand_over is not None or args.take_over is not None or args.as_station is not None
    store = StudyStore.open(args.data, read_only=args.give_back is None and not reassigning)
    try:
        if reassigning:
            return reassign_slot(store, args)
        if args.give_back is not None:
            slot = store.give_back(args.give_back)
            print(
                f"slot {slot} given back: {args.give_back} is withdrawn (their trials stay, "
                f"marked); the next new participant gets slot {slot}"
            )
            return 0
        kind = "simulated" if store.simulated else "people"
        print(f"{store.name}: {store.participants} slots ({kind})")
        for row in store.station_rows():
            print(
                f"station {row['station']}: slots {row['first_slot']}-{row['last_slot']}, "
                f"{row['participants']} participants, "
                f"{row['trials']} trials"
                + (f" (merged {row['merged_utc']})" if row["merged_utc"] else " (this station's database)")
            )
        holders = {p["slot"]: p for p in store.participant_rows() if p["status"] != "withdrawn"}
        withdrawn = [p for p in store.participant_rows() if p["status"] == "withdrawn"]
        ours = store.station_slots()
        for slot in range(store.participants):
            holder = holders.get(slot)
            free = "free" if ours is None or slot in ours else "another station's"
            print(
                f"{slot:4d}  "
                + (f"{holder['participant_id']}  {holder['status']}  {holder['trials']} trials" if holder else free)
            )
        for participant in withdrawn:
            print(
                f"      {participant['participant_id']}  withdrawn from "
                f"slot {participant['slot']}  {participant['trials']} trials"
            )
    finally:
        store.close()
    return 0


def reassign_slot(store, args) -> int:
    """``slots DB --hand-over SLOT --to STATION`` or ``--take-over SLOT --from STATION`` (one end of a
    reassignment), or ``--as-station NAME --slots 0-B``."""
    if args.as_station is not None:
        from study.data.store import Station
        from study.design.assignment import block_problem

        if problem := block_problem(store.participants, *args.slots):
            raise InputError(f"--slots {args.slots[0]}-{args.slots[1]}: {problem}")
        store.become_station(Station(args.as_station, *args.slots))
        rest = args.slots[1] + 1
        print(
            f"{store.path}: is now the database of {store.station.describe()}; "
            + (
                f"the other stations take slots {rest}-{store.participants - 1} "
                f"(`thaumatrope plan PROTOCOL --stations N --first-slot {rest}`)"
                if rest < store.participants
                else "it holds every slot of the study"
            )
        )
    elif args.hand_over is not None:
        store.hand_over(args.hand_over, args.to)
        print(
            f"slot {args.hand_over} handed over to station {args.to}: {store.station.describe()} no longer runs it; "
            f"at station {args.to}: `thaumatrope slots ITS.db --take-over {args.hand_over} --from {store.station.name}`"
        )
    else:
        store.take_over(args.take_over, args.from_station)
        print(
            f"slot {args.take_over} taken over from station {args.from_station}: "
            "the next new participant here may get it; "
            "merge accepts it once that station has handed it over"
        )
    return 0


def register_merge(commands) -> None:
    """``thaumatrope merge STATION.db ... --out STUDY.db``."""
    parser = commands.add_parser(
        "merge",
        help="merge the databases of a study's stations (laptops) into one study database",
        description=(
            "Copy every participant, session, trial and presentation record of each station's database into one study "
            "database, which analyze, export and slots read as any other. Refuses another protocol or study, the same "
            "participant ID at two stations, a slot held twice, a damaged file. Merging again adds only what is new; "
            "the station files are never written; --out is replaced atomically."
        ),
    )
    parser.add_argument(
        "stations", type=Path, nargs="+", metavar="STATION.db", help="station databases (run --station)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="STUDY.db",
        help="merged study database (created or brought up to date)",
    )
    parser.set_defaults(handler=run_merge)


def run_merge(args) -> int:
    """Merge; print what each station added."""
    from study.data.merge import merge_stations

    changes = merge_stations(args.stations, args.out)
    for change in changes:
        print(
            f"station {change.station} ({change.source}): "
            + (
                f"{change.participants} participants, {change.trials} trials ({change.new_trials:+d} trials)"
                if change.changed
                else "nothing new"
            )
        )
    if not any(c.changed for c in changes):
        print(f"{args.out}: unchanged")
        return 0
    from study.data.store import StudyStore

    store = StudyStore.open(args.out, read_only=True)
    try:
        rows = store.station_rows()
        participants = store.participant_rows()
    finally:
        store.close()
    print(
        f"{args.out}: {len(rows)} stations ({', '.join(r['station'] for r in rows)}), "
        f"{len(participants)} participants, "
        f"{sum(p['trials'] for p in participants)} trials"
    )
    return 0
