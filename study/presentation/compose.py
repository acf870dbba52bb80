"""Stereo layouts as pure NumPy: where each eye's image lands in the framebuffer, per display mode.

Everything here is integer pixel arithmetic on arrays, so the GLSL composer
(``study/presentation/compose.frag.glsl``) can match it pixel for pixel. Conventions:

- Images are ``(rows, columns, 3)`` ``uint8`` arrays, row 0 at the top of the screen; the
  framebuffer is returned the same way (a GL read-back is bottom row first: flip it).
- Each eye has a *view*: the part of the screen it sees, ``view_size`` pixels. The stimulus
  sits centred in it at one image pixel per screen pixel; in the ``-half`` modes the view is
  a full-size virtual screen squeezed 2:1 (the display stretches it back), sampled at every
  other column (``side-by-side-half``) or row (``top-bottom-half``).
- ``rows`` / ``columns``: framebuffer line (column) 0 belongs to ``first_eye``, then they
  alternate; each eye sees its own lines of the image at their screen place.
- ``side-by-side``: the left eye's view is the left half; ``top-bottom``: the top half.
- ``anaglyph``: red = ``red_gain`` x left red; green, blue = ``cyan_gain`` x right green, blue.
- ``mono`` shows ``mono_eye`` only; ``quad`` shows each eye full-screen in its own back buffer
  (here: the left eye's buffer, for reading back).
- An overlay (text, fixation cross: RGBA, the size of a view) is the same in both eyes
  (zero disparity) and drawn over the stimulus with its alpha.

>>> left = np.full((2, 2, 3), 200, np.uint8); right = np.full((2, 2, 3), 50, np.uint8)
>>> compose(left, right, Layout("rows"), (2, 2))[:, 0, 0].tolist()
[200, 50]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from renderer.thaumatrope import feature_row_pattern
from thaumatrope.errors import InputError

MODES = (
    "quad",
    "rows",
    "columns",
    "side-by-side",
    "side-by-side-half",
    "top-bottom",
    "top-bottom-half",
    "anaglyph",
    "mono",
)
#: Mode -> the integer the shader switches on.
MODE_CODES = {mode: code for code, mode in enumerate(MODES)}
#: Modes that show the eyes one after the other in time (the refresh rate is shared by the eyes).
FRAME_SEQUENTIAL = frozenset({"quad"})


@dataclass(frozen=True)
class Layout:
    """A display mode and its settings."""

    mode: str
    first_eye: str = "left"  # rows/columns: the eye that sees framebuffer line (column) 0
    mono_eye: str = "left"
    red_gain: float = 1.0  # anaglyph
    cyan_gain: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InputError(f"display mode {self.mode!r} unknown: use one of {', '.join(MODES)}")
        for name in ("first_eye", "mono_eye"):
            if getattr(self, name) not in ("left", "right"):
                raise InputError(f"{name} must be 'left' or 'right', got {getattr(self, name)!r}")
        if not (0 <= self.red_gain <= 1 and 0 <= self.cyan_gain <= 1):
            raise InputError(f"anaglyph gains must lie in [0, 1], got {self.red_gain}, {self.cyan_gain}")

    def describe(self) -> str:
        """The mode with the settings that matter for it (the trial rows' ``display_mode``)."""
        if self.mode in ("rows", "columns"):
            return f"{self.mode} ({self.first_eye} eye first)"
        if self.mode == "mono":
            return f"mono ({self.mono_eye} eye)"
        if self.mode == "anaglyph":
            return f"anaglyph (red {self.red_gain:g}, cyan {self.cyan_gain:g})"
        return self.mode


def view_size(mode: str, framebuffer: tuple[int, int]) -> tuple[int, int]:
    """``(rows, columns)`` of one eye's view on a framebuffer of ``(rows, columns)``."""
    height, width = framebuffer
    if mode == "side-by-side":
        return height, width // 2
    if mode == "top-bottom":
        return height // 2, width
    return height, width


def eye_and_view_coordinates(layout: Layout, framebuffer: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per framebuffer pixel: the eye (0 left, 1 right) and the view pixel it shows (row, column).

    In the ``-half`` modes the view coordinate is that of the unsqueezed virtual screen.
    """
    height, width = framebuffer
    y, x = np.mgrid[0:height, 0:width]
    first = 0 if layout.first_eye == "left" else 1
    mode = layout.mode
    if mode == "rows":
        return (y % 2) ^ first, y, x
    if mode == "columns":
        return (x % 2) ^ first, y, x
    if mode in ("side-by-side", "side-by-side-half"):
        half = width // 2
        eye = (x >= half).astype(int)
        column = x - eye * half
        return eye, y, (2 * column if mode == "side-by-side-half" else column)
    if mode in ("top-bottom", "top-bottom-half"):
        half = height // 2
        eye = (y >= half).astype(int)
        row = y - eye * half
        return eye, (2 * row if mode == "top-bottom-half" else row), x
    eye = np.full_like(y, 1 if mode == "mono" and layout.mono_eye == "right" else 0)
    return eye, y, x


def image_offset(layout: Layout, framebuffer: tuple[int, int], image: tuple[int, int]) -> tuple[int, int]:
    """``(row, column)`` of the image's top-left pixel in view coordinates (centred; may be negative)."""
    rows, columns = framebuffer if layout.mode.endswith("-half") else view_size(layout.mode, framebuffer)
    return (rows - image[0]) // 2, (columns - image[1]) // 2


def _sample(image: np.ndarray, rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """``image[rows, columns]`` where inside, black outside."""
    inside = (rows >= 0) & (rows < image.shape[0]) & (columns >= 0) & (columns < image.shape[1])
    out = np.zeros(rows.shape + image.shape[2:], dtype=np.float64)
    out[inside] = image[rows[inside], columns[inside]]
    return out


def compose(
    left: np.ndarray | None,
    right: np.ndarray | None,
    layout: Layout,
    framebuffer: tuple[int, int],
    overlay: np.ndarray | None = None,
) -> np.ndarray:
    """The framebuffer ``(rows, columns, 3)`` uint8 showing ``left`` and ``right`` (uint8 RGB) in ``layout``.

    ``left``/``right`` None shows no stimulus (only the overlay, e.g. instructions).
    ``overlay`` is RGBA uint8 of one view's size (the virtual screen's in ``-half`` modes).
    """
    eye, view_row, view_column = eye_and_view_coordinates(layout, framebuffer)
    colour = np.zeros(eye.shape + (3,), dtype=np.float64)
    if left is not None:
        if left.shape != right.shape:
            raise ValueError(f"left {left.shape} and right {right.shape} images differ in size")
        top, side = image_offset(layout, framebuffer, left.shape[:2])
        rows, columns = view_row - top, view_column - side
        samples = [_sample(np.asarray(image, np.float64) / 255.0, rows, columns) for image in (left, right)]
        if layout.mode == "anaglyph":
            colour[..., 0] = layout.red_gain * samples[0][..., 0]
            colour[..., 1:] = layout.cyan_gain * samples[1][..., 1:]
        else:
            colour = np.where(eye[..., None] == 0, samples[0], samples[1])
    if overlay is not None:
        text = _sample(np.asarray(overlay, np.float64) / 255.0, view_row, view_column)
        alpha = text[..., 3:4]
        colour = colour * (1.0 - alpha) + text[..., :3] * alpha
    return np.clip(np.rint(colour * 255.0), 0, 255).astype(np.uint8)


def eye_lines(layout: Layout, framebuffer: tuple[int, int], image_rows: int) -> dict[str, np.ndarray]:
    """Per eye, per image row: the index of the screen line of that eye showing it (-1: not shown).

    An eye's lines are counted in the order it sees them: on a ``rows`` display each eye sees
    every other framebuffer line, so its line ``k`` is framebuffer line ``2k`` (or ``2k + 1``).
    """
    top, _ = image_offset(layout, framebuffer, (image_rows, 1))
    view_row = np.arange(image_rows) + top
    lines = {}
    for index, eye in enumerate(("left", "right")):
        if layout.mode == "rows":
            parity = index ^ (0 if layout.first_eye == "left" else 1)
            line = np.where(view_row % 2 == parity, view_row // 2, -1)
        elif layout.mode == "top-bottom-half":
            line = np.where(view_row % 2 == 0, view_row // 2, -1)
        else:
            line = view_row
        lines[eye] = np.where((view_row >= 0) & (view_row < framebuffer[0]), line, -1)
    return lines


def retarget_scanlines(
    frames: list[np.ndarray], lines: np.ndarray, period: int, feature_rows: int
) -> list[np.ndarray]:
    """A thaumatrope pair re-interleaved so the scanline pattern counts the lines the eye sees.

    ``frames`` is the pair :func:`renderer.thaumatrope.interleave` made on image rows (frame 1
    shows the feature on the rows of ``feature_row_pattern``, frame 2 the complement);
    ``lines`` is :func:`eye_lines` for that eye. Returns the pair with frame 1 showing the
    feature on the image rows whose eye line is in the pattern (rows not shown: content).

    >>> content, feature = np.zeros((4, 1, 3)), np.ones((4, 1, 3))
    >>> from renderer.thaumatrope import interleave
    >>> pair = interleave(content, feature, period=2)
    >>> retarget_scanlines(list(pair), np.array([0, -1, 1, -1]), 2, 1)[0][:, 0, 0].tolist()
    [0.0, 0.0, 1.0, 0.0]
    """
    first, second = frames
    on_image_rows = feature_row_pattern(first.shape[0], period, feature_rows)[:, None, None]
    content = np.where(on_image_rows, second, first)
    feature = np.where(on_image_rows, first, second)
    shown = lines >= 0
    on_eye_lines = np.zeros(first.shape[0], dtype=bool)
    on_eye_lines[shown] = (
        feature_row_pattern(int(lines.max()) + 1, period, feature_rows)[lines[shown]] if shown.any() else []
    )
    on_eye_lines = on_eye_lines[:, None, None]
    return [np.where(on_eye_lines, feature, content), np.where(on_eye_lines, content, feature)]


@dataclass(frozen=True)
class FrameStats:
    """Flip-interval statistics of one stretch of frames (seconds)."""

    frames: int
    period_s: float
    mean_s: float
    sd_s: float
    min_s: float
    max_s: float
    dropped: int

    def as_dict(self) -> dict:
        """JSON-ready."""
        return dict(self.__dict__)


def frame_stats(flips: list[float] | np.ndarray, period_s: float | None = None) -> FrameStats:
    """Interval statistics of flip timestamps; an interval over 1.5 periods counts as one dropped frame.

    ``period_s`` is the refresh period (default: the median interval).

    >>> frame_stats([0.0, 0.01, 0.02, 0.05, 0.06]).dropped
    1
    """
    intervals = np.diff(np.asarray(flips, dtype=np.float64))
    if intervals.size == 0:
        return FrameStats(len(flips), period_s or 0.0, 0.0, 0.0, 0.0, 0.0, 0)
    period = float(np.median(intervals)) if period_s is None else period_s
    return FrameStats(
        frames=len(flips),
        period_s=period,
        mean_s=float(intervals.mean()),
        sd_s=float(intervals.std()),
        min_s=float(intervals.min()),
        max_s=float(intervals.max()),
        dropped=int(np.count_nonzero(intervals > 1.5 * period)),
    )
