"""The pure parts of the presenter: layouts, scanline retargeting, flip statistics."""

from __future__ import annotations

import numpy as np
import pytest

from renderer.thaumatrope import interleave
from study.presentation.compose import MODES, Layout, compose, eye_lines, frame_stats, retarget_scanlines
from thaumatrope.errors import InputError

LEFT = np.full((2, 4, 3), 200, np.uint8)
RIGHT = np.full((2, 4, 3), 50, np.uint8)


def test_rows_alternate_lines_from_the_first_eye():
    assert compose(LEFT, RIGHT, Layout("rows"), (2, 4))[:, 0, 0].tolist() == [200, 50]
    assert compose(LEFT, RIGHT, Layout("rows", first_eye="right"), (2, 4))[:, 0, 0].tolist() == [50, 200]


def test_columns_alternate_columns():
    assert compose(LEFT, RIGHT, Layout("columns"), (2, 4))[0, :, 0].tolist() == [200, 50, 200, 50]


def test_side_by_side_full_centres_each_eye_in_its_half():
    frame = compose(LEFT[:, :2], RIGHT[:, :2], Layout("side-by-side"), (2, 8))
    assert frame[0, :, 0].tolist() == [0, 200, 200, 0, 0, 50, 50, 0]


def test_side_by_side_half_squeezes_every_other_column():
    left = np.arange(8, dtype=np.uint8).reshape(1, 8, 1).repeat(3, axis=2)
    frame = compose(left, left, Layout("side-by-side-half"), (1, 8))
    assert frame[0, :, 0].tolist() == [0, 2, 4, 6, 0, 2, 4, 6]


def test_top_bottom_puts_the_left_eye_on_top():
    frame = compose(LEFT[:1], RIGHT[:1], Layout("top-bottom"), (2, 4))
    assert frame[:, 0, 0].tolist() == [200, 50]


def test_top_bottom_half_squeezes_every_other_row():
    """Each eye gets half the height: framebuffer row r of its half shows image row 2r."""
    left = np.array([10, 20, 30, 40], np.uint8).reshape(4, 1, 1).repeat(3, axis=2)
    frame = compose(left, left + 100, Layout("top-bottom-half"), (4, 1))
    assert frame[:, 0, 0].tolist() == [10, 30, 110, 130]


def test_eye_lines_of_half_height_and_right_eye_first_displays():
    """The screen line of each eye that shows each image row (-1: the eye never sees the row)."""
    half = eye_lines(Layout("top-bottom-half"), (4, 1), 4)
    assert half["left"].tolist() == half["right"].tolist() == [0, -1, 1, -1]
    right_first = eye_lines(Layout("rows", first_eye="right"), (4, 1), 4)
    assert right_first["left"].tolist() == [-1, 0, -1, 1] and right_first["right"].tolist() == [0, -1, 1, -1]
    content, feature = np.zeros((8, 1, 3)), np.ones((8, 1, 3))
    pair = list(interleave(content, feature, period=3, feature_rows=1))
    first, second = retarget_scanlines(pair, eye_lines(Layout("top-bottom-half"), (8, 1), 8)["left"], 3, 1)
    # the eye's lines 0-3 are image rows 0, 2, 4, 6; one line in three (its line 2: image row 4) is feature
    assert first[:, 0, 0].tolist() == [0, 0, 0, 0, 1, 0, 0, 0]
    np.testing.assert_array_equal(first + second, np.ones_like(first))


def test_anaglyph_takes_red_from_left_and_cyan_from_right_with_gains():
    frame = compose(LEFT, RIGHT, Layout("anaglyph", red_gain=0.5), (2, 4))
    assert frame[0, 0].tolist() == [100, 50, 50]


def test_mono_shows_the_chosen_eye():
    assert compose(LEFT, RIGHT, Layout("mono", mono_eye="right"), (2, 4))[0, 0, 0] == 50


def test_overlay_is_drawn_over_the_stimulus_in_both_eyes():
    overlay = np.zeros((2, 4, 4), np.uint8)
    overlay[0, 0] = (10, 20, 30, 255)
    frame = compose(LEFT, RIGHT, Layout("rows"), (2, 4), overlay)
    assert frame[0, 0].tolist() == [10, 20, 30] and frame[1, 0, 0] == 50


def test_unknown_mode_and_bad_gain_are_refused():
    with pytest.raises(InputError, match="unknown"):
        Layout("wiggle")
    with pytest.raises(InputError, match="gains"):
        Layout("anaglyph", red_gain=2.0)
    assert "quad" in MODES


def test_rows_display_counts_the_lines_each_eye_sees():
    """Period 2 on image rows would give one eye only content: retargeted, each eye alternates on its own lines."""
    rows = 12
    content, feature = np.zeros((rows, 1, 3)), np.ones((rows, 1, 3))
    pair = list(interleave(content, feature, period=2, feature_rows=1))
    layout = Layout("rows")
    lines = eye_lines(layout, (rows, 1), rows)
    assert lines["left"].tolist()[:4] == [0, -1, 1, -1] and lines["right"].tolist()[:4] == [-1, 0, -1, 1]
    for eye in ("left", "right"):
        first, second = retarget_scanlines(pair, lines[eye], period=2, feature_rows=1)
        seen = lines[eye] >= 0
        assert first[seen, 0, 0].tolist() == [0.0, 1.0] * (rows // 4)  # feature on every 2nd line the eye sees
        np.testing.assert_array_equal(first + second, np.ones_like(first))  # frames stay complementary


def test_retargeting_keeps_full_resolution_modes_unchanged():
    content, feature = np.zeros((9, 1, 3)), np.ones((9, 1, 3))
    pair = list(interleave(content, feature))
    lines = eye_lines(Layout("mono"), (9, 1), 9)
    for got, want in zip(retarget_scanlines(pair, lines["left"], 3, 1), pair):
        np.testing.assert_array_equal(got, want)


def test_frame_stats_counts_intervals_over_one_and_a_half_periods():
    flips = np.arange(11) / 60.0
    flips[6:] += 1.6 / 60.0  # one late frame (2.6 periods) and one just under the limit
    flips[9:] += 0.4 / 60.0
    stats = frame_stats(flips, 1 / 60.0)
    assert stats.dropped == 1 and stats.frames == 11
    assert stats.max_s == pytest.approx(2.6 / 60.0)


def test_display_check_verdict_names_what_failed_and_never_reads_passed_when_overridden():
    """At most 1% of the frames dropped (one at least), eyes confirmed, a fit refresh; a FAILED verdict names each
    failed criterion; an overridden refresh reads PASSED (refresh overridden at R Hz), never plain PASSED."""
    from study.presentation.display_check import check_verdict

    assert check_verdict(True, 600, 6, None, False, 60.0) == (True, "PASSED")
    assert check_verdict(True, 600, 7, None, False, 60.0) == (
        False,
        "FAILED: 7 dropped frames of 600, over the 6 allowed (1%)",
    )
    assert check_verdict(True, 50, 1, None, False, 60.0)[0] and not check_verdict(True, 50, 2, None, False, 60.0)[0]
    assert check_verdict(False, 600, 0, None, False, 60.0) == (
        False,
        "FAILED: eyes not confirmed (N or Escape: swapped or both)",
    )
    assert check_verdict(True, 600, 0, "vsync is not in effect", False, 60.0) == (
        False,
        "FAILED: refresh: vsync is not in effect",
    )
    assert check_verdict(True, 600, 0, "vsync is not in effect", True, 4.94) == (
        True,
        "PASSED (refresh overridden at 4.9 Hz)",
    )
    # an override keeps the other criteria
    passed, verdict = check_verdict(False, 600, 0, "vsync is not in effect", True, 4.94)
    assert not passed and verdict.startswith("FAILED: eyes not confirmed") and "refresh" not in verdict


def test_frames_larger_than_the_view_are_refused_from_the_cache_headers(tmp_path):
    """The fit check the run makes before the database: frame sizes read from the cached PNGs."""
    from types import SimpleNamespace

    from PIL import Image

    from study.presentation.presenter import check_fits, frame_sizes

    cached = {}
    for name, (columns, rows) in {"small": (96, 72), "large": (640, 480)}.items():
        folder = tmp_path / name
        folder.mkdir()
        for eye in ("left", "right"):
            Image.new("RGB", (columns, rows)).save(folder / f"{eye}_1.png")
        Image.new("RGB", (2 * columns, rows)).save(folder / "preview.png")  # not a frame
        cached[(name, "traditional")] = folder
    assert sorted(set(frame_sizes(cached))) == [(72, 96), (480, 640)]
    # a 320x240 window, halved
    side_by_side = SimpleNamespace(view=(240, 160), layout=Layout("side-by-side"), fullscreen=False)
    check_fits(side_by_side, frame_sizes({k: v for k, v in cached.items() if k[0] == "small"}))
    with pytest.raises(InputError, match="stimulus 640x480 does not fit the side-by-side view of 160x240 pixels"):
        check_fits(side_by_side, frame_sizes(cached))
    with pytest.raises(InputError, match="stimulus 192x72 does not fit"):
        check_fits(side_by_side, [(72, 192)])
    # --fullscreen given
    with pytest.raises(InputError, match="pixels: use a larger screen or a smaller --stimulus-size$"):
        check_fits(SimpleNamespace(**{**vars(side_by_side), "fullscreen": True}), [(72, 192)])


def test_a_killed_session_s_presentation_record_is_closed_when_the_participant_resumes(tmp_path):
    """A killed process leaves its presentation record without an outcome; the participant's
    next session marks it interrupted, as the store does the session itself, and touches
    neither the new record nor another participant's."""
    from helpers import write_protocol

    from study.data.store import StudyStore
    from study.design.protocol import load_protocol

    store = StudyStore.create(
        tmp_path / "s.db", load_protocol(write_protocol(tmp_path)), simulated=False, software_version="test"
    )
    store.create_presentation_tables()
    connection = store.connection
    rows = [(1, "P01", None), (2, "P02", None), (3, "P01", "finished"), (4, "P01", None)]
    connection.executemany(
        "INSERT INTO presentation_sessions VALUES (?, ?, 'mono', 'm', '{}', '{}', ?, NULL, 't')", rows
    )
    assert store.close_stale_presentations("P01", 4) == 1
    outcomes = dict(connection.execute("SELECT session_id, outcome FROM presentation_sessions"))
    store.close()
    assert outcomes == {1: "interrupted", 2: None, 3: "finished", 4: None}


def test_eyes_of_different_sizes_are_a_programming_error_not_bad_input():
    """Both eyes come from one stimulus: unequal sizes are a broken contract (ValueError), never a user's input."""
    with pytest.raises(ValueError, match="differ in size") as caught:
        compose(np.zeros((4, 6, 3), np.uint8), np.zeros((4, 5, 3), np.uint8), Layout("side-by-side"), (4, 12))
    assert not isinstance(caught.value, InputError)
