"""The window presenter: the :class:`~study.trial.Responder` a person answers, frame by frame.

Per trial: the stimulus is read from the stimulus cache and uploaded as textures (on a
``rows`` / ``top-bottom-half`` display the thaumatrope pair is first re-interleaved so its
scanline pattern counts the lines each eye sees); then, with nothing rendered or uploaded any
more, the window shows the instructions (first trial of a session), the fixation cross, and
the stimulus with the rating prompt, then the depth prompt, for at most the protocol's
maximum viewing time while the prompts stay. Frames alternate on every flip; every flip is
timestamped; RTs count from the onset flip (the first flip showing the stimulus). Keys
before their prompt, auto-repeats and keys outside the mapping are ignored and counted.
Escape asks for confirmation (Y aborts: :class:`SessionAborted`; any other key goes on).

What the trial row has no column for (ignored keys, each trial's flip intervals, the
session's interval statistics, the refresh measurement and any override) goes to two tables
of the study database this module owns: ``presentation_sessions`` and ``presentation_trials``.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from renderer.errors import InputError
from study.compose import FrameStats, eye_lines, frame_stats, retarget_scanlines
from study.display import Key, Refresh, Window
from study.stimuli import StudyStimuli
from study.store import utc_now
from study.text import fixation_cross, text_screen
from study.trial import TrialResponse, TrialStimulus

PRESENTATION_TABLES = """
CREATE TABLE IF NOT EXISTS presentation_sessions (
    session_id INTEGER PRIMARY KEY,
    participant_id TEXT NOT NULL,
    display_mode TEXT NOT NULL,
    machine TEXT NOT NULL,
    refresh TEXT NOT NULL,
    overrides TEXT NOT NULL,
    outcome TEXT,
    frame_stats TEXT,
    updated_utc TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS presentation_trials (
    participant_id TEXT NOT NULL,
    order_position INTEGER NOT NULL,
    session_id INTEGER NOT NULL,
    ignored_early INTEGER NOT NULL,
    ignored_repeat INTEGER NOT NULL,
    ignored_unmapped INTEGER NOT NULL,
    frame_stats TEXT NOT NULL,
    flip_intervals TEXT NOT NULL,
    PRIMARY KEY (participant_id, order_position, session_id)
);
"""


class SessionAborted(KeyboardInterrupt):
    """The experimenter confirmed Escape: the finished trials stay, the session ends, it can be resumed."""


def load_frames(folder: Path) -> dict[str, list[np.ndarray]]:
    """A cached stimulus's frames per eye (``left_1.png``, ... as uint8 RGB)."""
    frames: dict[str, list[np.ndarray]] = {}
    for eye in ("left", "right"):
        paths = sorted(folder.glob(f"{eye}_*.png"))
        if not paths:
            raise InputError(f"{folder}: cached stimulus has no {eye} frames")
        frames[eye] = [np.asarray(Image.open(p).convert("RGB")) for p in paths]
    return frames


@dataclass
class TrialLog:
    """Counts and flips of one trial."""

    flips: list[float] = field(default_factory=list)
    early: int = 0
    repeat: int = 0
    unmapped: int = 0


class WindowPresenter:
    """Shows trials in a :class:`~study.display.Window` and reads the participant's keys."""

    simulated = False
    observer_model = None

    def __init__(
        self,
        window: Window,
        refresh: Refresh,
        stimuli: StudyStimuli,
        cached: dict[tuple[str, str], Path],
        connection: sqlite3.Connection,
        overrides: dict,
    ) -> None:
        self.window = window
        self.refresh = refresh
        self.period_s = 1.0 / refresh.measured_hz
        self.stimuli = stimuli
        self.cached = cached
        self.connection = connection
        self.overrides = overrides
        self.session_id: int | None = None
        self.intervals: list[np.ndarray] = []
        self.clock_zero: float | None = None
        view = window.view
        self.screens: dict[str, object] = {}
        self.texts = {
            "fixation": fixation_cross(view),
            "abort": text_screen("Abort the session?\n\nExperimenter: Y = abort, any other key = go on", view),
        }

    def _screen(self, name: str, text: str | None = None, where: str = "centre"):
        """The overlay texture ``name`` (made once per session, before any trial)."""
        if name not in self.screens:
            image = self.texts.get(name)
            self.screens[name] = self.window.texture(image if image is not None else text_screen(text, self.window.view, where))
        return self.screens[name]

    def prepare_screens(self, protocol) -> None:
        """Every text screen of the session, as textures."""
        keys = protocol.rating_keys
        self._screen("instructions", protocol.instructions.strip() + "\n\nPress the space bar to begin.")
        self._screen("rating", f"Stereoscopic quality: {keys[0]} (worst) to {keys[-1]} (best)", "bottom")
        self._screen(
            "judgment", f"Which point is closer? {protocol.red_key.upper()} = red, {protocol.green_key.upper()} = green", "bottom"
        )
        self._screen("fixation")
        self._screen("abort")

    def _pairs(self, trial: TrialStimulus) -> list[tuple]:
        """The trial's frames as texture pairs, retargeted to the eye's lines where the layout needs it."""
        frames = load_frames(self.cached[(trial.scene, trial.condition)])
        if len(frames["left"]) == 2:
            pipeline = self.stimuli.scenes[trial.scene].scene.pipeline
            lines = eye_lines(self.window.layout, self.window.framebuffer, frames["left"][0].shape[0])
            frames = {
                eye: retarget_scanlines(frames[eye], lines[eye], pipeline.period, pipeline.feature_rows) for eye in frames
            }
        check_fits(self.window, [frames["left"][0].shape[:2]])
        return [(self.window.texture(left), self.window.texture(right)) for left, right in zip(frames["left"], frames["right"])]

    def _start_session(self, trial: TrialStimulus) -> None:
        row = self.connection.execute(
            "SELECT MAX(session_id) FROM sessions WHERE participant_id = ?", (trial.participant_id,)
        ).fetchone()
        self.session_id = row[0]
        self.participant_id = trial.participant_id
        self.prepare_screens(trial.protocol)
        close_stale_presentations(self.connection, self.participant_id, self.session_id)
        self._write_session(None)
        self._wait_for("instructions", {"space"})
        self.clock_zero = self.window.flip()

    def _wait_for(self, screen: str, names: set[str]) -> str:
        """Show an overlay until one of ``names`` is pressed (Escape asks to abort)."""
        while True:
            self.window.draw(None, self._screen(screen))
            self.window.flip()
            for key in self.window.take_keys():
                if key.name == "escape" and not key.repeat:
                    self._confirm_abort(None)
                elif key.name in names and not key.repeat:
                    return key.name

    def _confirm_abort(self, pair) -> None:
        """Ask the experimenter; raise :class:`SessionAborted` on Y."""
        while True:
            self.window.draw(pair, self._screen("abort"))
            self.window.flip()
            for key in self.window.take_keys():
                if key.repeat:
                    continue
                if key.name == "y":
                    self._write_session("aborted")
                    raise SessionAborted
                return

    def present(self, trial: TrialStimulus) -> TrialResponse:
        """Fixation, stimulus with the two prompts, and the answers (times from the onset flip)."""
        protocol = trial.protocol
        pairs = self._pairs(trial)
        if self.session_id is None:
            self._start_session(trial)
        window, log = self.window, TrialLog()
        start = None
        while True:
            window.draw(None, self._screen("fixation"))
            flip = window.flip()
            start = flip if start is None else start
            if flip >= start + protocol.fixation_s - self.period_s / 2:
                break
        log.early += len(window.take_keys())
        rating = judgment = None
        onset = offset = None
        frame = 0
        while judgment is None:
            visible = onset is None or log.flips[-1] < onset + protocol.max_viewing_s
            pair = pairs[frame % len(pairs)] if visible else None
            window.draw(pair, self._screen("rating" if rating is None else "judgment"))
            flip = window.flip()
            frame += 1
            if visible:
                log.flips.append(flip)
                onset = flip if onset is None else onset
            elif offset is None:
                offset = flip
            for key in window.take_keys():
                if key.repeat:
                    log.repeat += 1
                elif key.name == "escape":
                    self._confirm_abort(pair)
                elif rating is None and key.name in protocol.rating_keys:
                    rating = key
                elif rating is not None and key.name in (protocol.red_key, protocol.green_key):
                    judgment = key
                    break
                elif key.name in (*protocol.rating_keys, protocol.red_key, protocol.green_key):
                    log.early += 1
                else:
                    log.unmapped += 1
        end = offset if offset is not None else judgment.time_s
        stats = frame_stats(log.flips, self.period_s)
        self.intervals.append(np.diff(log.flips))
        self._write_trial(trial, log, stats)
        return TrialResponse(
            rating_key=rating.name,
            rating_rt_s=_rt(rating, onset),
            judgment_key=judgment.name,
            judgment_rt_s=_rt(judgment, onset),
            onset_s=onset - self.clock_zero,
            duration_s=end - onset,
            dropped_frames=stats.dropped,
            display_mode=window.layout.describe(),
            refresh_hz=self.refresh.measured_hz,
        )

    def session_stats(self) -> FrameStats:
        """Interval statistics over every stimulus frame of the session (gaps between trials excluded)."""
        intervals = np.concatenate(self.intervals) if self.intervals else np.zeros(0)
        flips = np.concatenate([[0.0], np.cumsum(intervals)])
        return frame_stats(flips, self.period_s)

    def _write_session(self, outcome: str | None) -> None:
        if self.session_id is None:
            return
        with self.connection:
            self.connection.execute(
                "INSERT OR REPLACE INTO presentation_sessions VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    self.session_id,
                    self.participant_id,
                    self.window.layout.describe(),
                    self.window.machine(),
                    json.dumps(self.refresh.as_dict()),
                    json.dumps(self.overrides),
                    outcome,
                    json.dumps(self.session_stats().as_dict()),
                    utc_now(),
                ),
            )

    def _write_trial(self, trial: TrialStimulus, log: TrialLog, stats: FrameStats) -> None:
        with self.connection:
            self.connection.execute(
                "INSERT OR REPLACE INTO presentation_trials VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    trial.participant_id,
                    trial.position,
                    self.session_id,
                    log.early,
                    log.repeat,
                    log.unmapped,
                    json.dumps(stats.as_dict()),
                    json.dumps(np.round(np.diff(log.flips), 6).tolist()),
                ),
            )

    def finish(self, outcome: str) -> None:
        """Record the session's outcome and interval statistics."""
        self._write_session(outcome)


def close_stale_presentations(connection: sqlite3.Connection, participant_id: str, session_id: int) -> int:
    """Mark ``interrupted`` the participant's earlier presentation records still without an
    outcome (their process was killed), as ``StudyStore.enrol`` does their sessions on resume;
    return how many."""
    with connection:
        cursor = connection.execute(
            "UPDATE presentation_sessions SET outcome = 'interrupted', updated_utc = ? "
            "WHERE participant_id = ? AND session_id != ? AND outcome IS NULL",
            (utc_now(), participant_id, session_id),
        )
    return cursor.rowcount


def check_fits(window: Window, sizes: Iterable[tuple[int, int]]) -> None:
    """InputError unless every ``(rows, columns)`` image fits the window's view (one eye's)."""
    for rows, columns in sizes:
        if rows > window.view[0] or columns > window.view[1]:
            raise InputError(
                f"stimulus {columns}x{rows} does not fit the {window.layout.mode} view of "
                f"{window.view[1]}x{window.view[0]} pixels: use --fullscreen, a larger screen, a larger --window-size, "
                "or --stimulus-size"
            )


def frame_sizes(cached: dict[tuple[str, str], Path]) -> list[tuple[int, int]]:
    """``(rows, columns)`` of every cached stimulus's frames (read from the PNG headers)."""
    sizes = []
    for folder in cached.values():
        for path in (*folder.glob("left_*.png"), *folder.glob("right_*.png")):
            with Image.open(path) as image:  # the header only: no pixels are decoded
                sizes.append((image.height, image.width))
    return sizes


def _rt(key: Key, onset: float) -> float:
    """Response time from the onset flip, at least a microsecond (a key polled with the onset flip)."""
    return max(key.time_s - onset, 1e-6)


def create_tables(connection: sqlite3.Connection) -> None:
    """The presenter's tables (if missing) in a study database."""
    with connection:
        for statement in PRESENTATION_TABLES.split(";"):
            if statement.strip():
                connection.execute(statement)


def prepare_cache(stimuli: StudyStimuli, conditions: tuple[str, ...], cache_dir: Path) -> dict[tuple[str, str], Path]:
    """Every (scene, condition) stimulus in the stimulus cache, built where missing; its folder.

    A stimulus out of brightness tolerance (its stimulus.json ``brightness.within_tolerance``)
    is refused, all of them named in one line, unless ``stimuli.brightness_override``; the
    stimuli stay cached either way.
    """
    from renderer.cli import package_version
    from renderer.raycast import GpuRayCaster
    from renderer.stimulus import cached_stimulus

    casters: list[GpuRayCaster] = []

    def caster() -> GpuRayCaster:  # one caster, made only if something must be rendered
        if not casters:
            casters.append(GpuRayCaster())
        return casters[0]

    folders = {}
    outside = []
    for name, prepared in stimuli.scenes.items():
        for condition in conditions:
            key = stimuli.stimulus_hash(name, condition)
            folders[(name, condition)], built = cached_stimulus(
                prepared.scene, condition, key, cache_dir, caster, None, {"software_version": package_version(), "scene_file": str(prepared.scene.source)},
            )
            record = built.record if built is not None else json.loads((folders[(name, condition)] / "stimulus.json").read_text())
            if not record["brightness"]["within_tolerance"]:
                outside.append(f"{name} {condition}: {brightness_miss(record['brightness'])}")
    if outside and not stimuli.brightness_override:
        raise InputError(
            f"{len(outside)} stimuli out of brightness tolerance: {'; '.join(outside)}; a scene in mode paper can ask for "
            "[thaumatrope] brightness = \"linear\", a small --stimulus-size matches worse; or run with --override-brightness (recorded in every trial row)"
        )
    return folders


def brightness_miss(brightness: dict) -> str:
    """How a stimulus.json ``brightness`` misses its tolerance, in a few words."""
    ratio, tolerance = brightness["luminance_ratio"], brightness["tolerance"]
    shown = "n/a" if ratio is None else f"{ratio:.3f}"
    return (f"luminance {shown} of the traditional (within {tolerance['luminance']:.0%}), "
            f"{brightness['clipped_share']:.1%} clipped (at most {tolerance['clipped_share']:.0%}), mode {brightness['mode']}")


def eye_letters(size: tuple[int, int]) -> dict[str, np.ndarray]:
    """A large ``L`` for the left eye and ``R`` for the right (uint8 RGB, ``size`` rows x columns)."""
    letters = {}
    for eye, letter in (("left", "L"), ("right", "R")):
        screen = text_screen(letter, size, font_px=max(24, size[0] // 2))
        letters[eye] = np.ascontiguousarray(screen[..., :3] * (screen[..., 3:] / 255.0)).astype(np.uint8)
    return letters


def test_pattern(size: tuple[int, int], period: int = 3, feature_rows: int = 1) -> list[np.ndarray]:
    """A thaumatrope pair on a grey ramp: frame 1 has white lines on the pattern's rows, frame 2 the rest."""
    from renderer.thaumatrope import interleave

    rows, columns = size
    ramp = np.broadcast_to(np.linspace(0.2, 0.6, columns)[None, :, None], (rows, columns, 3))
    feature = np.ones((rows, columns, 3))
    return [np.rint(f * 255).astype(np.uint8) for f in interleave(ramp, feature, period, feature_rows)]


def display_check(window: Window, seconds: float) -> tuple[bool, FrameStats]:
    """Which eye sees what (the experimenter answers Y or N), then ``seconds`` of alternation; its flip statistics."""
    view = window.view
    letters = eye_letters(view)
    pair = (window.texture(letters["left"]), window.texture(letters["right"]))
    ask = window.texture(
        text_screen("Left eye: L only. Right eye: R only.\nExperimenter: Y = right, N = wrong (swapped or both)", view, "bottom")
    )
    confirmed = None
    while confirmed is None:
        window.draw(pair, ask)
        window.flip()
        for key in window.take_keys():
            if not key.repeat and key.name in ("y", "n", "escape"):
                confirmed = key.name == "y"
    size = (min(view[0], 480), min(view[1], 640))
    lines = eye_lines(window.layout, window.framebuffer, size[0])
    frames = {eye: retarget_scanlines(test_pattern(size), lines[eye], 3, 1) for eye in ("left", "right")}
    pairs = [(window.texture(frames["left"][i]), window.texture(frames["right"][i])) for i in range(2)]
    flips = [window.flip()]
    while flips[-1] < flips[0] + seconds:
        window.draw(pairs[len(flips) % 2])
        flips.append(window.flip())
    window.take_keys()
    return confirmed, frame_stats(flips, float(np.median(np.diff(flips))))
