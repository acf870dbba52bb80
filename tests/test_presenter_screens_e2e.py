"""End to end under Xvfb, keys typed by xdotool, screens read back from the X server: queued keys,
the Escape dialog, practice, breaks, resume and end screens (protocols/demo.toml, 320x240 mono)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, THAUMATROPE, answer, coloured, database_document, grab, pilot_session, xdotool

from analysis.check import infer_schema
from data_schema import validate, validate_table
from study.data.store import StudyStore
from study.design.protocol import load_protocol
from study.presentation.keys import KBQUEUE_BACKEND
from study.presentation.presenter import ABORT_TEXT, progress_text, screen_texts
from study.presentation.text import font, text_screen

VIEW = (240, 320)
ANSWERS = [("3", "g"), ("5", "r"), ("0", "r"), ("2", "g")]


def shows(image: np.ndarray, text: str, where: str = "centre", align: str = "center", band: int = 0) -> bool:
    """Whether the bright pixels of ``image`` (of its bottom ``band`` rows, where given) are those of
    ``text`` drawn as the presenter draws it (intersection over union above 0.9)."""
    want = text_screen(text, VIEW, where, align=align)[-band:, :, 3] > 127
    got = image[-band:].min(axis=2) > 127
    return bool((want & got).sum() > 0.9 * (want | got).sum())


@pytest.fixture(scope="module")
def cache(tmp_path_factory, xvfb):
    """A stimulus cache filled by a first session (aborted), so that each test's session starts at once."""
    folder = tmp_path_factory.mktemp("screens")
    env = {**os.environ, "THAUMATROPE_CACHE": str(folder / "cache"), "THAUMATROPE_CONFIG": str(folder / "config")}
    process = start(study(folder, ""), "P00", folder / "warm.sqlite", env)
    time.sleep(1.0)
    xdotool("key", "Escape")
    time.sleep(0.5)
    xdotool("key", "y")
    process.communicate(timeout=60)
    return folder / "cache"


def study(folder: Path, extra: str, base: str = "demo") -> Path:
    """``protocols/<base>.toml`` plus ``extra`` TOML, its scene paths absolute."""
    text = (ROOT / f"protocols/{base}.toml").read_text().replace('"scenes/', f'"{ROOT / "protocols"}/scenes/')
    path = folder / f"study{abs(hash((extra, base)))}.toml"
    path.write_text(text + "\n" + extra)
    return path


def start(protocol: Path, participant: str, data: Path, env: dict, before_ready=None) -> subprocess.Popen:
    """``thaumatrope run`` (mono, 320x240, 96x72 stimuli); ``before_ready`` runs once the window is up,
    before the stimuli are ready; returns once they are."""
    if shutil.which("xdotool") is None:
        pytest.fail("xdotool is missing: apt-get install -y xvfb xdotool", pytrace=False)
    command = pilot_session(protocol, participant, data)
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    if before_ready is not None:
        xdotool("search", "--sync", "--onlyvisible", "--name", "thaumatrope")
        before_ready()
    line = process.stderr.readline()
    assert "trials" in line, line + process.stderr.read()
    return process


def environment(tmp_path: Path, cache: Path) -> dict:
    return {**os.environ, "THAUMATROPE_CACHE": str(cache), "THAUMATROPE_CONFIG": str(tmp_path / "config")}


def test_keys_pressed_before_the_instructions_are_dropped_and_counted(tmp_path, cache):
    """Space, a rating and a judgment key typed while the window measures its refresh: the instructions
    still come and wait; the keys are counted in trial 1's row, and every answer lands on its trial."""
    data = tmp_path / "early.sqlite"
    protocol = load_protocol(ROOT / "protocols/demo.toml")
    process = start(study(tmp_path, ""), "P10", data, environment(tmp_path, cache),
                    before_ready=lambda: xdotool("key", "space", "3", "g"))  # fmt: skip
    try:
        time.sleep(1.5)
        assert shows(grab(), screen_texts(protocol)["instructions"], align="left")
        xdotool("key", "space")
        time.sleep(0.2)
        assert not shows(grab(), screen_texts(protocol)["instructions"], align="left")  # the fixation
        for rating, judgment in ANSWERS:
            answer(rating, judgment)
        time.sleep(1.0)
        xdotool("key", "space")  # the end screen
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    store = StudyStore.open(data)
    try:
        rows = sorted(store.trial_rows(), key=lambda r: r["order_position"])
    finally:
        store.close()
    assert [(r["rating_key"], r["judgment_key"]) for r in rows] == ANSWERS
    assert rows[0]["dropped_keys"] == 3 and [r["dropped_keys"] for r in rows[1:]] == [0, 0, 0]
    for row in rows:
        validate(row, "trial", "trial row")
        assert row["key_backend"] == KBQUEUE_BACKEND and row["key_clock"] == "glfw.get_time (s)"
        assert row["practice"] is False and row["pauses"] == 0
    early = database_document(data)["key_events"][:3]  # logged where they fell, and why they were dropped
    assert [(k["key"], k["screen"], k["fate"], k["order_position"]) for k in early] == [
        (key, "checking_display", "before_onset", 1) for key in ("space", "3", "g")
    ]


def test_escape_blanks_the_stimulus_and_the_trial_restarts_with_clean_times(tmp_path, cache):
    """Escape during trial 1's stimulus: the dialog is on a blank screen; after 'go on' (N) the trial
    restarts from its fixation; its RTs, duration and flips hold no dialog time; the pause is an event."""
    data = tmp_path / "pause.sqlite"
    protocol = load_protocol(ROOT / "protocols/demo.toml")
    texts = screen_texts(protocol)
    process = start(study(tmp_path, ""), "P11", data, environment(tmp_path, cache))
    try:
        time.sleep(1.0)
        xdotool("key", "space")
        time.sleep(1.0)  # trial 1's stimulus is up
        before = grab()
        xdotool("key", "Escape")
        time.sleep(0.5)
        dialog = grab()
        time.sleep(2.0)  # the experimenter thinks it over
        xdotool("key", "n")
        time.sleep(0.2)
        restarted = grab()  # the fixation again
        for rating, judgment in ANSWERS:
            answer(rating, judgment)
        time.sleep(1.0)
        xdotool("key", "space")
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert coloured(before) > 50 and shows(before, texts["rating"], "bottom", band=60)  # the stimulus, its prompt
    assert coloured(dialog) == 0 and shows(dialog, ABORT_TEXT)
    assert coloured(restarted) == 0 and (restarted.min(axis=2) > 127).sum() < 200  # the cross alone
    document = database_document(data)
    validate(document, "study_database", str(data))
    rows = sorted(document["trials"], key=lambda r: r["order_position"])
    assert [(r["rating_key"], r["judgment_key"]) for r in rows] == ANSWERS
    first = rows[0]
    assert first["pauses"] == 1 and [r["pauses"] for r in rows[1:]] == [0, 0, 0]
    (pause,) = document["pause_events"]
    assert (pause["order_position"], pause["screen"], pause["outcome"]) == (1, "stimulus", "resumed")
    assert pause["dialog_s"] > 2.0 and 0.1 < pause["shown_s"] < 2.0
    # Times from the showing after the dialog: nothing of the dialog's 2.5 s in them.
    assert first["onset_s"] > pause["onset_s"] + pause["dialog_s"]
    assert first["rating_rt_s"] < 2.0 and first["judgment_rt_s"] < 2.3 and first["duration_s"] < 2.3
    flips = json.loads(next(t for t in document["presentation_trials"] if t["order_position"] == 1)["flip_intervals"])
    assert max(flips) < 1.0  # no interval spans the dialog
    # The exports carry the pause: a CSV beside the trials', a pause row in the session's BIDS events.
    exported = subprocess.run([THAUMATROPE, "export", str(data), "--csv", str(tmp_path / "trials.csv"), "--bids",
                               str(tmp_path / "bids")], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert exported.returncode == 0, exported.stderr
    assert infer_schema(tmp_path / "trials_pauses.csv") == "pauses_csv"  # `thaumatrope check` finds its schema
    (csv_pause,) = validate_table(tmp_path / "trials_pauses.csv", "pauses_csv")
    assert csv_pause["dialog_s"] == pytest.approx(pause["dialog_s"]) and csv_pause["screen"] == "stimulus"
    events_file = tmp_path / "bids/sub-P11/beh/sub-P11_task-depth_run-1_events.tsv"
    events = validate_table(events_file, "bids_events", "\t", ("n/a",))
    events = [e for e in events if e["trial_type"] != "key"]  # the key presses among them: their own test
    assert [e["trial_type"] == "pause" for e in events] == [True, False, False, False, False]  # by onset: then trial 1
    assert events[0]["duration"] == pytest.approx(pause["dialog_s"]) and events[0]["pause_outcome"] == "resumed"
    assert events[0]["order_position"] == 1 and events[1]["onset"] > events[0]["onset"] + events[0]["duration"]


def test_practice_break_resume_and_end_screens(tmp_path, cache):
    """One practice trial, a break after every two trials: the screens come in order; Escape-Y at the
    break, and the resumed session says it continues (not the instructions); practice never analysed."""
    from analysis.data import load_trials

    data = tmp_path / "protocol.sqlite"
    path = study(tmp_path, '[practice]\ntrials = 1\n\n[breaks]\nevery = 2\n\n[screens]\nend = "All done. Thank you!"\n')
    protocol = load_protocol(path)
    texts = screen_texts(protocol)
    env = environment(tmp_path, cache)
    seen = {}
    process = start(path, "P12", data, env)
    try:
        time.sleep(1.0)
        seen["instructions"] = shows(grab(), texts["instructions"], align="left")
        xdotool("key", "space")
        answer("1", "r")  # the practice trial
        time.sleep(0.8)
        seen["practice_done"] = shows(grab(), texts["practice_done"], align="left")
        xdotool("key", "space")
        for rating, judgment in ANSWERS[:2]:
            answer(rating, judgment)
        time.sleep(0.8)
        seen["break"] = shows(grab(), progress_text(protocol, "break", False, 3, 4), align="left")
        xdotool("key", "Escape")
        time.sleep(0.5)
        xdotool("key", "y")
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 3, err
    process = start(path, "P12", data, env)
    try:
        time.sleep(1.0)
        seen["resume"] = shows(grab(), progress_text(protocol, "resume", False, 3, 4), align="left")
        xdotool("key", "space")
        for rating, judgment in ANSWERS[2:]:
            answer(rating, judgment)
        time.sleep(0.8)
        seen["end"] = shows(grab(), texts["end"], align="left")
        xdotool("key", "space")
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, err
    assert seen == dict.fromkeys(["instructions", "practice_done", "break", "resume", "end"], True)
    assert "All done. Thank you!" in texts["end"]
    document = database_document(data)
    validate(document, "study_database", str(data))
    rows = document["trials"]
    practice = [r for r in rows if r["practice"]]
    assert [(r["order_position"], r["rating_key"], r["judgment_key"]) for r in practice] == [(1, "1", "r")]
    main = sorted((r for r in rows if not r["practice"]), key=lambda r: r["order_position"])
    assert [(r["rating_key"], r["judgment_key"]) for r in main] == ANSWERS
    pause = document["pause_events"]
    assert [(p["screen"], p["outcome"]) for p in pause] == [("break", "aborted")]
    trials = load_trials(data)
    assert len(trials.frame) == 4 and not trials.frame["practice"].any()
    store = StudyStore.open(data)
    try:
        assert [p["trials"] for p in store.participant_rows()] == [4]  # practice rows are not trials written
    finally:
        store.close()



def test_practice_trials_are_labelled_and_give_feedback(tmp_path, cache):
    """Two practice trials with feedback, both answered R (red nearer in the first scene, green in the second):
    the label at the top of their fixation and prompts, then 'Correct.' or 'Not correct.' as the session
    loop scores the answer; the main trial after them has no label and no feedback."""
    data = tmp_path / "feedback.sqlite"
    path = study(tmp_path, "[practice]\ntrials = 2\nfeedback = true\nfeedback_s = 1.5\n")
    texts = screen_texts(load_protocol(path))
    top = slice(0, VIEW[0] // 4)
    label = text_screen(texts["practice_label"], VIEW, "top")[top, :, 3] > 127

    def labelled(image: np.ndarray) -> bool:
        got = image[top].min(axis=2) > 127
        return bool((label & got).sum() > 0.9 * (label | got).sum())

    def feedback(image: np.ndarray) -> str | None:
        return next((name for name in ("correct", "wrong") if shows(image, texts[name], band=VIEW[0] * 3 // 4)),
                    None)  # fmt: skip

    def fixation_up() -> np.ndarray:
        """The screen as soon as the fixation cross is up (its vertical arm white, nothing coloured)."""
        deadline = time.monotonic() + 5
        while True:
            image = grab()
            arm = image[VIEW[0] // 2 - 12 : VIEW[0] // 2 + 13, VIEW[1] // 2].min(axis=1) > 127
            if (coloured(image) == 0 and arm.all()) or time.monotonic() > deadline:
                return image
            time.sleep(0.02)

    process = start(path, "P13", data, environment(tmp_path, cache))
    seen = []
    try:
        time.sleep(1.0)
        xdotool("key", "space")
        for _ in range(2):
            fixation = fixation_up()
            time.sleep(0.8)
            xdotool("key", "2")
            time.sleep(0.3)
            prompt = grab()
            xdotool("key", "r")
            time.sleep(0.5)
            shown = grab()
            seen.append((labelled(fixation), labelled(prompt), labelled(shown), feedback(shown)))
            time.sleep(0.8)  # the feedback's 1.5 s are nearly over
        deadline = time.monotonic() + 5
        while not shows(grab(), texts["practice_done"], align="left") and time.monotonic() < deadline:
            time.sleep(0.05)
        xdotool("key", "space")  # the end of practice
        main_fixation = fixation_up()
        time.sleep(0.8)
        main_prompt = grab()
        xdotool("key", "Escape")
        time.sleep(0.5)
        xdotool("key", "y")
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 3, err
    rows = sorted((r for r in database_document(data)["trials"] if r["practice"]), key=lambda r: r["order_position"])
    assert [r["correct"] for r in rows] == [True, False]  # scored by the session loop
    assert seen == [(True, True, True, "correct"), (True, True, True, "wrong")]
    assert not labelled(main_fixation) and not labelled(main_prompt) and coloured(main_prompt) > 50


@pytest.mark.parametrize(("language", "font_name"), [("zh", "Noto Sans CJK SC"), ("ar", "DejaVu Sans")])
def test_a_session_in_chinese_or_arabic_shows_its_own_script(tmp_path, cache, language, font_name):
    """protocols/demo_zh.toml and demo_ar.toml in a real session: the instructions (every line of them,
    the one to begin included, in the protocol's language) and the rating prompt are on screen as drawn in a
    font that has every glyph; no line leaves 80% of the view; the Arabic block ends on its right edge."""
    path = study(tmp_path, "", f"demo_{language}")
    protocol = load_protocol(path)
    texts = screen_texts(protocol)
    assert font(12, texts["instructions"] + texts["rating"]).getname()[0] == font_name
    process = start(path, f"P{language}", tmp_path / f"{language}.sqlite", environment(tmp_path, cache))
    try:
        time.sleep(1.0)
        instructions = grab()
        xdotool("key", "space")
        time.sleep(1.0)
        prompt = grab()
        xdotool("key", "Escape")
        time.sleep(0.5)
        xdotool("key", "y")
        _, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 3, err
    assert all(not line.isascii() for line in texts["instructions"].splitlines() if line.strip())
    assert shows(instructions, texts["instructions"], align="left")
    assert shows(prompt, texts["rating"], "bottom", band=60) and coloured(prompt) > 50
    columns = np.flatnonzero((instructions.min(axis=2) > 127).any(axis=0))
    assert columns[-1] - columns[0] + 1 <= 0.8 * VIEW[1] + 2
    if language == "ar":  # right to left: most lines end on the block's right edge (hanging ones under their
        # item's text), their starts vary
        lit = instructions.min(axis=2) > 127
        rows = np.flatnonzero(lit.any(axis=1))
        groups = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
        lines = [np.flatnonzero(lit[group].any(axis=0)) for group in groups]
        ends, starts = [int(c[-1]) for c in lines], [int(c[0]) for c in lines]
        assert sum(end >= max(ends) - 2 for end in ends) >= 5 and max(starts) - min(starts) > 100, (starts, ends)
