"""The window presenter: the :class:`~study.session.trial.Responder` a person answers, frame by frame.

Per trial: the stimulus is read from the stimulus cache and uploaded as textures (on a
``rows`` / ``top-bottom-half`` display the thaumatrope pair is first re-interleaved so its
scanline pattern counts the lines each eye sees); then, with nothing rendered or uploaded any
more, the window shows the screen due before the trial (the instructions at a participant's
first trial, the resume screen at the first trial of a resumed session, the end of practice,
a break every ``breaks.every`` trials), the fixation cross, and the stimulus with the rating
prompt, then the depth prompt, for at most the protocol's maximum viewing time while the
prompts stay. A practice trial's fixation, stimulus and prompts carry the practice label at the
top; with ``practice.feedback`` its depth judgment is followed by a correct / not correct screen for
``practice.feedback_s``. After the last trial the end screen stays until the continue key.

Frames alternate on every flip; every flip is timestamped; RTs count from the onset flip
(the first flip showing the stimulus); ``onset_s`` counts from the session's zero, the first
flip after the continue key left the instructions (a participant's first session) or the
resume screen (a resumed one), stored on the monotonic clock and in UTC
(``session_clocks``, :class:`~study.presentation.clock.SessionZero`). Dropped frames count
against the refresh the study requires (``timing.eye_hz``, per eye), never the one measured.
Every screen takes only keys stamped at or after its own onset flip: earlier ones (queued
while the window was busy, or pressed before the screen appeared) are dropped and counted in
the row (``dropped_keys``). Keys before their prompt, auto-repeats and keys outside the
mapping are ignored and counted. Every key press is logged (``key_events``): its stamp, the
screen it fell on and what became of it (:data:`KEY_FATES`). With ``run --lsl`` the screens,
onsets and keys go out as Lab Streaming Layer markers too (:mod:`study.presentation.markers`).
Escape blanks the screen and asks for confirmation: Y aborts (:class:`SessionAborted`); any other key goes on, and a
trial interrupted at its fixation or stimulus restarts from its fixation, so its times are
those of an uninterrupted showing; each dialog is a row of ``pause_events``.

What the trial row has no column for (ignored keys, each trial's flip intervals, the
session's interval statistics, the refresh measurement, any override, the Escape dialogs)
goes to the study database's presentation tables, through the store
(:data:`study.data.store.PRESENTATION_TABLES`): ``presentation_sessions``,
``presentation_trials``, ``pause_events``, ``session_clocks`` and ``key_events``. The session is
the one the session loop enrolled (:attr:`TrialStimulus.session_id <study.session.trial.TrialStimulus>`).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from study.data.store import StudyStore
from study.design.protocol import Protocol
from study.design.stimuli import StudyStimuli
from study.presentation.clock import SessionZero, clock_offset
from study.presentation.compose import FRAME_SEQUENTIAL, FrameStats, eye_lines, frame_stats, retarget_scanlines
from study.presentation.display import Refresh, Window
from study.presentation.keys import Key
from study.presentation.markers import LslMarkers
from study.presentation.text import fixation_cross, font, glued, overlay, text_screen
from study.session.trial import TrialResponse, TrialStimulus
from thaumatrope.errors import InputError

#: What became of a key press (``key_events.fate``): an answer (``rating``, ``judgment``), ``continue``
#: (left a text screen), ``escape`` (opened the dialog), ``abort`` / ``resume`` (answered it),
#: ``before_onset`` (stamped before the onset flip of the screen that read it: dropped), ``repeat``,
#: ``before_prompt`` (a response key before its prompt: during the fixation, a judgment before the
#: rating), ``unmapped`` (no key of the screen), ``after_answer`` (read with the key that ended its
#: screen), ``rating_restarted`` (a rating of a showing the dialog interrupted: the trial restarted).
KEY_FATES = ("rating", "judgment", "continue", "escape", "abort", "resume", "before_onset", "repeat",
             "before_prompt", "unmapped", "after_answer", "rating_restarted")  # fmt: skip
#: The screen up before the session's first: "Checking the display", "Preparing the stimuli", "Starting".
BEFORE_SESSION = "checking_display"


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
    """Counts and flips of one trial (its last showing's flips; the counts over every screen of the trial)."""

    flips: list[float] = field(default_factory=list)
    dropped: int = 0
    early: int = 0
    repeat: int = 0
    unmapped: int = 0
    pauses: int = 0


class Paused(Exception):
    """The Escape dialog interrupted a trial and the experimenter went on: the trial restarts from its fixation."""


def key_label(name: str) -> str:
    """How a key is named to the participant: ``R``, ``3``, ``the space bar``, ``Return``."""
    return {"space": "the space bar", "return": "Return"}.get(name, name.upper())


def rating_prompt(protocol: Protocol) -> str:
    """The rating prompt: the question, then every key, each phrase kept on one line."""
    keys = [key_label(k) for k in protocol.rating_keys]
    return " ".join(
        glued(phrase)
        for phrase in (
            "Stereoscopic quality:",
            f"press {', '.join(keys[:-1])} or {keys[-1]}",
            f"({keys[0]} = worst, {keys[-1]} = best)",
        )
    )


def judgment_prompt(protocol: Protocol) -> str:
    """The depth prompt: the question, then the two keys, each phrase kept on one line."""
    red, green = key_label(protocol.red_key), key_label(protocol.green_key)
    return f"{glued('Which point is closer?')} {glued(f'Press {red} (red)')} {glued(f'or {green} (green)')}"


def screen_texts(protocol: Protocol) -> dict[str, str]:
    """Every text screen of a session: the protocol's text (or the default) with the key that leaves it.

    The lines the platform adds are the protocol's where it gives them (``screens.begin``, ``go_on``,
    ``close``, ``rating_prompt``, ``judgment_prompt``: a study in another language translates them), else
    English naming the keys."""
    go_on = key_label(protocol.continue_key)
    screens = protocol.screens
    begin = screens.get("begin", f"Press {go_on} to begin.")
    return {
        "instructions": f"{protocol.instructions}\n\n{begin}",
        "resume": screens.get("resume", "Welcome back: the session continues where it stopped."),
        "practice_done": f"{screens.get('practice_done', 'The practice is over: the study begins now.')}\n\n{begin}",
        "break": screens.get("break", "Time for a short break. Rest your eyes."),
        "end": f"{screens.get('end', 'The session is over. Thank you!')}\n\n"
               f"{screens.get('close', f'Press {go_on} to close.')}",
        "go_on": screens.get("go_on", f"Press {go_on} to go on."),
        "rating": screens.get("rating_prompt", rating_prompt(protocol)),
        "judgment": screens.get("judgment_prompt", judgment_prompt(protocol)),
        "practice_label": screens.get("practice_label", "Practice"),
        "correct": screens.get("correct", "Correct."),
        "wrong": screens.get("wrong", "Not correct."),
        "next_trial": screens.get("next_trial", "Next: trial {position} of {total}."),
        "next_practice": screens.get("next_practice", "Next: practice trial {position} of {total}."),
    }


def check_screen_texts(protocol: Protocol) -> None:
    """InputError unless an installed font (or ``screens.font``) has every character of each screen's text,
    naming the protocol's field: checked before the window opens, never at a participant's first screen."""
    for name, text in screen_texts(protocol).items():
        try:
            font(12, text, protocol.font)
        except InputError as error:
            field = "instructions" if name == "instructions" else f"screens.{SCREEN_FIELDS.get(name, name)}"
            raise InputError(f"{protocol.path}: {field}: {error}") from None


#: The ``[screens]`` field of each text of :func:`screen_texts` whose name differs.
SCREEN_FIELDS = {"rating": "rating_prompt", "judgment": "judgment_prompt"}


#: The Escape dialog (for the experimenter; each answer one phrase, never split across lines).
ABORT_TEXT = f"Abort the session?\n\nExperimenter: {glued('Y = abort,')} {glued('any other key = go on')}"


def progress_text(protocol: Protocol, name: str, practice: bool, position: int, total: int) -> str:
    """The resume or break screen's text: the protocol's (or the default), the next trial (``{position}`` and
    ``{total}`` of ``screens.next_trial`` or ``next_practice`` filled in), the key that goes on."""
    texts = screen_texts(protocol)
    following = texts["next_practice" if practice else "next_trial"]
    following = following.replace("{position}", str(position)).replace("{total}", str(total))
    return f"{texts[name]}\n\n{following}\n\n{texts['go_on']}"


class WindowPresenter:
    """Shows trials in a :class:`~study.presentation.display.Window` and reads the participant's keys."""

    simulated = False
    observer_model = None
    display_check: str | None = None  # the verdict every trial row carries (set by the command that checked)

    def __init__(
        self,
        window: Window,
        refresh: Refresh,
        stimuli: StudyStimuli,
        cached: dict[tuple[str, str], Path],
        store: StudyStore,
        overrides: dict,
        lsl: bool = False,
    ) -> None:
        """``lsl``: send markers on a Lab Streaming Layer outlet (:class:`~study.presentation.markers.LslMarkers`)."""
        self.window = window
        self.refresh = refresh
        self.period_s = 1.0 / refresh.measured_hz  # until the protocol's required refresh is known
        self.lsl = lsl
        self.markers: LslMarkers | None = None
        self.zero: SessionZero | None = None
        #: The flips' clock to the monotonic clock (s), measured once: both are CLOCK_MONOTONIC on Linux.
        self.to_monotonic_s, _ = clock_offset(window.clock, time.monotonic)
        self.shown: list[tuple[float, str]] = [(float("-inf"), BEFORE_SESSION)]  # (onset flip, screen) in order
        self.pending_keys: list[dict] = []
        self.trial: TrialStimulus | None = None  # the trial whose screens are up (None: the end screen)
        self.stimuli = stimuli
        self.cached = cached
        self.store = store
        self.overrides = overrides
        self.session_id: int | None = None
        self.intervals: list[np.ndarray] = []
        self.clock_zero: float | None = None
        self.protocol: Protocol | None = None
        self.last_practice = False
        view = window.view
        self.screens: dict[str, object] = {}
        self.texts = {
            "fixation": fixation_cross(view),
            "abort": text_screen(ABORT_TEXT, view),
        }

    def _screen(self, name: str, text: str | None = None, where: str = "centre", align: str = "center"):
        """The overlay texture ``name`` (made once per session, before any trial)."""
        if name not in self.screens:
            image = self.texts.get(name)
            if image is None:
                image = text_screen(text, self.window.view, where, align=align, font_file=self._font())
            self.screens[name] = self.window.texture(image)
        return self.screens[name]

    def prepare_screens(self, protocol: Protocol) -> None:
        """Every fixed text screen of the session, as textures."""
        self.protocol = protocol
        texts = screen_texts(protocol)
        for name in ("instructions", "practice_done", "end"):
            self._screen(name, texts[name], align="left")
        self._screen("rating", texts["rating"], "bottom")
        self._screen("judgment", texts["judgment"], "bottom")
        self._screen("fixation")
        self._screen("abort")
        if protocol.practice_trials:
            self._practice_screens(protocol, texts)

    def _font(self) -> Path | None:
        return self.protocol.font if self.protocol is not None else None

    def _practice_screens(self, protocol: Protocol, texts: dict[str, str]) -> None:
        """The practice trial's screens: fixation and prompts with the practice label at the top, and the
        feedback screens (``practice.feedback``)."""
        view, font_file = self.window.view, self._font()
        label = text_screen(texts["practice_label"], view, "top", font_file=font_file)
        images = {"fixation": self.texts["fixation"]}
        images.update({name: text_screen(texts[name], view, "bottom", font_file=font_file)
                       for name in ("rating", "judgment")})  # fmt: skip
        if protocol.practice_feedback:
            images.update({name: text_screen(texts[name], view, font_file=font_file) for name in ("correct", "wrong")})
        for name, image in images.items():
            self.screens[f"{name}_practice"] = self.window.texture(overlay(image, label))

    @staticmethod
    def _labelled(screen: str, trial: TrialStimulus) -> str:
        """The screen's name for ``trial``: its practice-labelled form in a practice trial."""
        return f"{screen}_practice" if trial.practice else screen

    def _feedback(self, trial: TrialStimulus, judgment_key: str) -> None:
        """A practice trial's feedback: correct or not, for ``practice.feedback_s`` (Escape: the dialog)."""
        protocol = trial.protocol
        answer = "red" if judgment_key == protocol.red_key else "green"
        screen = "correct_practice" if answer == trial.nearer_probe else "wrong_practice"
        log = TrialLog()
        onset = flip = self._flip(None, screen)
        while flip < onset + protocol.practice_feedback_s - self.period_s / 2:
            if any(key.name == "escape" for key in self._keys(onset, log)):
                self._dialog(trial, "feedback", onset, log)
                return
            flip = self._flip(None, screen)

    def _progress_screen(self, name: str, trial: TrialStimulus) -> str:
        """The resume or break screen for ``trial`` (made anew: it says where the session stands); its name."""
        total = trial.protocol.practice_trials if trial.practice else trial.trials
        self.screens.pop(name, None)
        self._screen(name, progress_text(trial.protocol, name, trial.practice, trial.position, total), align="left")
        return name

    def _pairs(self, trial: TrialStimulus) -> list[tuple]:
        """The trial's frames as texture pairs, retargeted to the eye's lines where the layout needs it."""
        frames = load_frames(self.cached[(trial.scene, trial.condition)])
        if len(frames["left"]) == 2:
            pipeline = self.stimuli.scenes[trial.scene].scene.pipeline
            lines = eye_lines(self.window.layout, self.window.framebuffer, frames["left"][0].shape[0])
            frames = {
                eye: retarget_scanlines(frames[eye], lines[eye], pipeline.period, pipeline.feature_rows)
                for eye in frames
            }
        check_fits(self.window, [frames["left"][0].shape[:2]])
        return [
            (self.window.texture(left), self.window.texture(right))
            for left, right in zip(frames["left"], frames["right"])
        ]

    def _start_session(self, trial: TrialStimulus, log: TrialLog) -> None:
        """The session's record, then the instructions (first trial of a participant) or the resume screen;
        the session's zero is the first flip after it."""
        self.session_id = trial.session_id
        self.participant_id = trial.participant_id
        protocol = trial.protocol
        self.period_s = 1.0 / required_hz(protocol.eye_hz, self.window.layout.mode)
        self.prepare_screens(protocol)
        self.store.close_stale_presentations(self.participant_id, self.session_id)
        self._write_session(None)
        if self.lsl:
            self.markers = LslMarkers(protocol.name, self.participant_id, self.session_id, self.window.clock)
        first = trial.position == 1 and (trial.practice or protocol.practice_trials == 0)
        left = "instructions" if first else "resume"
        self._wait_for("instructions" if first else self._progress_screen("resume", trial), trial, log)
        self.clock_zero = self.window.flip()
        self.zero = SessionZero.at(self.clock_zero, self.to_monotonic_s, self.window.clock)
        self.store.write_session_clock(
            self.session_id,
            self.participant_id,
            f"the first flip after the continue key left the {left} screen",
            self.zero.utc,
            self.zero.monotonic_s,
            self.zero.flip_clock_s,
            self.window.key_backend,
            self.window.key_clock,
            self.markers.source_id if self.markers else None,
            self.markers.offset_s if self.markers else None,
        )
        self._mark({"event": "zero"}, self.clock_zero)

    def _between(self, trial: TrialStimulus, log: TrialLog) -> None:
        """The screen before a trial, where one is due: the end of practice, or a break every
        ``breaks.every`` trials."""
        protocol = trial.protocol
        if self.last_practice and not trial.practice:
            self._wait_for("practice_done", trial, log)
        elif (
            not trial.practice
            and protocol.break_every
            and trial.position > 1
            and (trial.position - 1) % protocol.break_every == 0
        ):
            self._wait_for(self._progress_screen("break", trial), trial, log)

    def _flip(self, pair, screen: str) -> float:
        """Draw ``pair`` (or nothing) under the overlay ``screen`` and flip; the flip's time. A flip that
        changes what is shown is the new screen's onset (:attr:`shown`, a marker)."""
        self.window.draw(pair, self._screen(screen))
        flip = self.window.flip()
        name = screen_name(screen, pair is not None)
        if name != self.shown[-1][1]:
            self.shown.append((flip, name))
            trial = self.trial
            self._mark({"event": "screen", "screen": name, "trial": trial.position if trial else None,
                        "practice": trial.practice if trial else None}, flip)  # fmt: skip
        return flip

    def _mark(self, marker: dict, flip_clock_s: float) -> None:
        """An LSL marker (where ``--lsl``)."""
        if self.markers is not None:
            self.markers.send(marker, flip_clock_s)

    def _keys(self, since: float, log: TrialLog) -> list[Key]:
        """The keys pressed at or after ``since`` (the onset flip of the screen up), without auto-repeats;
        earlier keys are dropped and counted (and logged, as every key the caller is given must be:
        :meth:`_log_key`)."""
        keys = []
        for key in self.window.take_keys():
            if key.time_s < since:
                log.dropped += 1
                self._log_key(key, "before_onset")
            elif key.repeat:
                log.repeat += 1
                self._log_key(key, "repeat")
            else:
                keys.append(key)
        return keys

    def _log_key(self, key: Key, fate: str) -> None:
        """Log ``key`` (:data:`KEY_FATES`) with the screen up at its stamp, for ``key_events`` and a marker."""
        screen = next(name for onset, name in reversed(self.shown) if onset <= key.time_s)
        trial = self.trial
        entry = {
            "order_position": trial.position if trial else None,
            "practice": trial.practice if trial else None,
            "screen": screen,
            "key": key.name,
            "flip_clock_s": key.time_s,
            "fate": fate,
        }
        self.pending_keys.append(entry)
        self._mark({"event": "key", "key": key.name, "fate": fate, "screen": screen,
                    "trial": entry["order_position"], "practice": entry["practice"]}, key.time_s)  # fmt: skip

    def _log_rest(self, keys: list[Key], answered: Key) -> None:
        """The keys read after ``answered`` in the same batch: their screen had ended."""
        for key in keys[keys.index(answered) + 1:]:
            self._log_key(key, "after_answer")

    def _wait_for(self, screen: str, trial: TrialStimulus | None, log: TrialLog, abortable: bool = True) -> None:
        """Show the overlay ``screen`` until the continue key is pressed after its onset flip
        (Escape: the dialog, then the screen again with a new onset)."""
        go_on = self.protocol.continue_key
        onset = self._flip(None, screen)
        while True:
            keys = self._keys(onset, log)
            for key in keys:
                if key.name == "escape" and abortable:
                    self._log_key(key, "escape")
                    self._dialog(trial, screen, onset, log, after=keys[keys.index(key) + 1:])
                    onset = self._flip(None, screen)
                    break
                if key.name == go_on or key.name == "escape":
                    self._log_key(key, "continue")
                    self._log_rest(keys, key)
                    return
                log.unmapped += 1
                self._log_key(key, "unmapped")
            else:
                self._flip(None, screen)

    def _dialog(
        self, trial: TrialStimulus | None, interrupted: str, since: float, log: TrialLog, after: list[Key] = ()
    ) -> None:
        """The Escape dialog on a blank screen (no stimulus behind it); a pause event either way.

        Y aborts (:class:`SessionAborted`); any other key pressed after the dialog's onset goes on.
        ``after``: the keys read with the Escape (stamped before the dialog's onset: dropped).
        """
        onset = self._flip(None, "abort")
        for key in after:
            log.dropped += 1
            self._log_key(key, "before_onset")
        while True:
            keys = self._keys(onset, log)
            for key in keys:
                outcome = "aborted" if key.name == "y" else "resumed"
                self._log_key(key, "abort" if outcome == "aborted" else "resume")
                self._log_rest(keys, key)
                self._write_pause(trial, interrupted, onset - since, onset, key.time_s - onset, outcome)
                log.pauses += 1
                if outcome == "aborted":
                    self._write_session("aborted")
                    raise SessionAborted
                return
            self._flip(None, "abort")

    def present(self, trial: TrialStimulus) -> TrialResponse:
        """Fixation, stimulus with the two prompts, and the answers (times from the onset flip).

        An Escape dialog answered "go on" restarts the trial from its fixation: the interrupted
        showing is a pause event (``pause_events``), and the trial's times are its last showing's.
        """
        pairs = self._pairs(trial)
        log = TrialLog()
        self.trial = trial
        if self.session_id is None:
            self._start_session(trial, log)
        else:
            self._between(trial, log)
        self.last_practice = trial.practice
        while True:
            try:
                response = self._showing(trial, pairs, log)
            except Paused:
                continue
            if trial.practice and trial.protocol.practice_feedback:
                self._feedback(trial, response.judgment_key)
            return response

    def _showing(self, trial: TrialStimulus, pairs: list[tuple], log: TrialLog) -> TrialResponse:
        """One showing of a trial: fixation, then the stimulus with its prompts; :class:`Paused`
        after an Escape dialog."""
        protocol, window = trial.protocol, self.window
        start = flip = self._flip(None, self._labelled("fixation", trial))
        while flip < start + protocol.fixation_s - self.period_s / 2:
            keys = self._keys(start, log)
            for key in keys:
                if key.name == "escape":
                    self._log_key(key, "escape")
                    self._dialog(trial, "fixation", start, log, after=keys[keys.index(key) + 1:])
                    raise Paused
                log.early += 1  # no prompt yet
                self._log_key(key, "before_prompt")
            flip = self._flip(None, self._labelled("fixation", trial))
        flips: list[float] = []
        rating = judgment = None
        onset = offset = prompt_onset = shown = None
        frame = 0
        while judgment is None:
            visible = onset is None or flips[-1] < onset + protocol.max_viewing_s
            pair = pairs[frame % len(pairs)] if visible else None
            prompt = "rating" if rating is None else "judgment"
            flip = self._flip(pair, self._labelled(prompt, trial))
            frame += 1
            if visible:
                flips.append(flip)
                if onset is None:
                    onset = flip
                    self._mark({"event": "onset", "trial": trial.position, "practice": trial.practice,
                                "scene": trial.scene, "condition": trial.condition}, onset)  # fmt: skip
            elif offset is None:
                offset = flip
            if prompt != shown:
                prompt_onset, shown = flip, prompt  # the onset flip of the prompt now up
            keys = self._keys(prompt_onset, log)
            for key in keys:
                if key.name == "escape":
                    if rating is not None:  # the answer given before the dialog is dropped: the trial restarts
                        answered = next(e for e in reversed(self.pending_keys) if e["fate"] == "rating")
                        answered["fate"] = "rating_restarted"
                    self._log_key(key, "escape")
                    self._dialog(trial, "stimulus" if visible else "prompt", onset, log,
                                 after=keys[keys.index(key) + 1:])  # fmt: skip
                    raise Paused
                elif rating is None and key.name in protocol.rating_keys:
                    rating = key
                    self._log_key(key, "rating")
                elif rating is not None and prompt == "judgment" and key.name in (protocol.red_key, protocol.green_key):
                    judgment = key
                    self._log_key(key, "judgment")
                    self._log_rest(keys, key)
                    break
                elif key.name in (*protocol.rating_keys, protocol.red_key, protocol.green_key):
                    log.early += 1
                    self._log_key(key, "before_prompt")
                else:
                    log.unmapped += 1
                    self._log_key(key, "unmapped")
        log.flips = flips
        end = offset if offset is not None else judgment.time_s
        stats = frame_stats(flips, self.period_s)
        self.intervals.append(np.diff(flips))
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
            dropped_keys=log.dropped,
            pauses=log.pauses,
            key_backend=window.key_backend,
            key_clock=window.key_clock,
        )

    def session_stats(self) -> FrameStats:
        """Interval statistics over every stimulus frame of the session (gaps between trials excluded)."""
        intervals = np.concatenate(self.intervals) if self.intervals else np.zeros(0)
        flips = np.concatenate([[0.0], np.cumsum(intervals)])
        return frame_stats(flips, self.period_s)

    def _write_session(self, outcome: str | None) -> None:
        if self.session_id is None:
            return
        self.store.write_presentation_session(
            self.session_id,
            self.participant_id,
            self.window.layout.describe(),
            self.window.machine(),
            self.refresh.as_dict(),
            self.overrides,
            outcome,
            self.session_stats().as_dict(),
        )

    def _write_keys(self) -> None:
        """The keys logged since the last write, to ``key_events`` (times on the session clock and the monotonic)."""
        if not self.pending_keys or self.session_id is None:
            return
        zero = self.clock_zero
        self.store.write_key_events(
            self.participant_id,
            self.session_id,
            [
                {
                    **{k: v for k, v in entry.items() if k != "flip_clock_s"},
                    "onset_s": None if zero is None else round(entry["flip_clock_s"] - zero, 6),
                    "monotonic_s": round(entry["flip_clock_s"] + self.to_monotonic_s, 6),
                }
                for entry in self.pending_keys
            ],
        )
        self.pending_keys = []
        self.shown = self.shown[-1:]  # a later key falls on the screen up now or a later one

    def _write_trial(self, trial: TrialStimulus, log: TrialLog, stats: FrameStats) -> None:
        self._write_keys()
        self.store.write_presentation_trial(
            trial.participant_id,
            trial.position,
            trial.practice,
            self.session_id,
            log.early,
            log.repeat,
            log.unmapped,
            stats.as_dict(),
            np.round(np.diff(log.flips), 6).tolist(),
        )

    def finish(self, outcome: str) -> None:
        """Record the session's outcome and interval statistics; after the last trial, the end screen
        until the continue key (or Escape)."""
        self._write_session(outcome)
        if outcome == "finished" and self.protocol is not None:
            self.trial = None
            self._wait_for("end", None, TrialLog(), abortable=False)
        self._write_keys()
        if self.markers is not None:
            self.markers.close()
            self.markers = None

    def _write_pause(
        self,
        trial: TrialStimulus | None,
        screen: str,
        shown_s: float,
        dialog_onset: float,
        dialog_s: float,
        outcome: str,
    ) -> None:
        """One Escape dialog: which trial and screen it interrupted, for how long each was up, and its answer."""
        self._write_keys()
        self.store.write_pause_event(
            self.participant_id,
            self.session_id,
            trial.position if trial is not None else None,
            trial.practice if trial is not None else None,
            screen,
            None if self.clock_zero is None else round(dialog_onset - self.clock_zero, 6),
            round(shown_s, 6),
            round(dialog_s, 6),
            outcome,
        )


def required_hz(eye_hz: float, mode: str) -> float:
    """Flips per second the study requires: ``eye_hz`` per eye, twice that where the eyes take turns (``quad``).

    >>> required_hz(60.0, "quad"), required_hz(60.0, "side-by-side")
    (120.0, 60.0)
    """
    return eye_hz * (2 if mode in FRAME_SEQUENTIAL else 1)


def screen_name(overlay: str, stimulus: bool) -> str:
    """What a frame shows, as logged: the overlay's name (``fixation``, ``instructions``, ``rating``: a
    prompt alone), ``stimulus+rating`` with the stimulus behind a prompt, ``dialog`` for the Escape dialog."""
    name = "dialog" if overlay == "abort" else overlay
    return f"stimulus+{name}" if stimulus else name


def check_fits(window: Window, sizes: Iterable[tuple[int, int]]) -> None:
    """InputError unless every ``(rows, columns)`` image fits the window's view (one eye's)."""
    for rows, columns in sizes:
        if rows > window.view[0] or columns > window.view[1]:
            raise InputError(
                f"stimulus {columns}x{rows} does not fit the {window.layout.mode} view of "
                f"{window.view[1]}x{window.view[0]} pixels: use "
                + (
                    "a larger screen or a smaller --stimulus-size"
                    if window.fullscreen
                    else "--fullscreen, a larger screen, a larger --window-size, or --stimulus-size"
                )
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
