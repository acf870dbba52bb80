"""Screens of text for the window, drawn by Pillow into RGBA arrays (uploaded as textures).

Text in any script is laid out in pixels of a font that has all its characters:

- **Font**: the first of the protocol's ``screens.font`` (when given) and :data:`FONT_FILES`
  (DejaVu Sans: Latin, Greek, Cyrillic, Hebrew, Arabic; Noto Sans CJK SC, Debian
  ``fonts-noto-cjk``: Chinese, Japanese, Korean and Latin) whose character map holds every
  character of the screen's text (:func:`font`); none: :class:`~thaumatrope.errors.InputError`
  naming the characters, never boxes ("tofu") on the participant's screen.
- **Line breaks** follow Unicode's line breaking algorithm (UAX #14, PyPI ``uniseg``): between
  words, between Chinese characters (which have no spaces), never before a closing
  punctuation mark such as ``，`` or ``。``. A line is filled while its measured width
  (``getlength``) stays within 80% of the view; a single unit too wide for a line gets a line
  of its own. A no-break space (``\\u00a0``, :func:`glued`) keeps a phrase on one line.
- **Direction and shaping**: each paragraph's direction is that of its first strong character
  (UAX #9): right-to-left for Hebrew and Arabic. Lines are drawn by Pillow's libraqm layout
  (FriBiDi for the bidirectional order, HarfBuzz for shaping: Arabic letters join), and in a
  left-aligned block an RTL line is aligned to the block's right edge.
- **Paragraphs and lists**: a blank line separates paragraphs; a line that starts a list item
  (``1.``, ``2)``, ``-``, ``*``) starts a new line, and its wrapped lines hang under the
  item's text; a line after an item that is not indented past its marker starts a new line
  too; any other line break inside a paragraph is a space (nothing between two wide, East
  Asian, characters).

>>> image = text_screen("Hello", (100, 200))
>>> image.shape, bool(image[..., 3].any())
((100, 200, 4), True)
>>> wrap_text("1. one two three\\n2. four", font(12), 10_000)
['1. one two three', '2. four']
>>> paragraph_direction("שלום, world"), paragraph_direction("1. world")
('rtl', 'ltr')
"""

from __future__ import annotations

import re
import unicodedata
from functools import lru_cache
from pathlib import Path

import numpy as np
from fontTools.ttLib import TTFont
from PIL import Image, ImageDraw, ImageFont, features
from uniseg.linebreak import line_break_units

from thaumatrope.errors import InputError, one_line

#: Fonts tried in order, as (file, face index in a collection): DejaVu Sans (Debian ``fonts-dejavu-core``),
#: then Noto Sans CJK SC (Debian ``fonts-noto-cjk``). Pillow's own scalable default when none is installed.
FONT_FILES = (
    ("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", 0),
    ("/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc", 2),
)
#: The share of the view's width a line of text may take.
TEXT_WIDTH = 0.8
#: A list item's marker: ``1.``, ``12)``, ``-``, ``*`` or a bullet, then a space.
LIST_ITEM = re.compile(r"(\d+[.)]|[-*\u2022])\s")
NO_BREAK = "\u00a0"
#: Whether Pillow lays text out with libraqm (bidirectional text, shaping); without it only left-to-right
#: scripts that need no shaping can be shown.
RAQM = features.check("raqm")


@lru_cache(maxsize=16)
def _characters(path: str, index: int) -> frozenset[int]:
    """The code points a font file's face maps to glyphs (its best cmap)."""
    try:
        with TTFont(path, fontNumber=index, lazy=True) as face:
            return frozenset(face.getBestCmap() or {})
    except Exception as error:  # fontTools raises its own types for a file that is no font
        raise InputError(one_line(f"{path}: not a font file fontTools can read ({error})")) from None


@lru_cache(maxsize=32)
def _face(path: str, index: int, size: int) -> ImageFont.FreeTypeFont:
    layout = ImageFont.Layout.RAQM if RAQM else ImageFont.Layout.BASIC
    try:
        return ImageFont.truetype(path, size, index=index, layout_engine=layout)
    except OSError as error:
        raise InputError(one_line(f"{path}: cannot load the font ({error})")) from None


def _needed(text: str) -> set[int]:
    """The code points of ``text`` that need a glyph (not spaces, not format or control characters)."""
    return {ord(c) for c in text if not c.isspace() and unicodedata.category(c)[0] != "C"}


def font(
    size: int,
    text: str = "",
    preferred: str | Path | None = None,
) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """A sans-serif font of ``size`` pixels with a glyph for every character of ``text``: ``preferred``
    (a font file) if it has them all, else the first of :data:`FONT_FILES` that does."""
    candidates = [(str(preferred), 0)] if preferred else []
    candidates += [(path, index) for path, index in FONT_FILES if Path(path).is_file()]
    if not candidates:
        return ImageFont.load_default(size)
    needed = _needed(text)
    if not RAQM and any(unicodedata.bidirectional(chr(c)) in ("R", "AL") for c in needed):
        raise InputError("right-to-left text needs Pillow with libraqm (bidirectional layout and shaping); "
                         "its wheels bring it, with Debian's libfribidi0")  # fmt: skip
    for path, index in candidates:
        if needed <= _characters(path, index):
            return _face(path, index, size)
    covered = frozenset().union(*(_characters(path, index) for path, index in candidates))
    missing = "".join(sorted(chr(c) for c in needed - covered))[:12]
    fonts = ", ".join(Path(path).name for path, _ in candidates)
    raise InputError(
        f"no font has the characters {missing!r} ({', '.join(f'U+{ord(c):04X}' for c in missing)}; tried {fonts}): "
        "install one that has them (Debian fonts-noto-cjk for Chinese, Japanese, Korean) or name it in the "
        "protocol's screens.font"
    )


def glued(phrase: str) -> str:
    """``phrase`` with its spaces made no-break spaces: it stays on one line."""
    return phrase.replace(" ", NO_BREAK)


def paragraph_direction(text: str) -> str:
    """``rtl`` when the first strong character of ``text`` is right-to-left (Hebrew, Arabic), else ``ltr``."""
    for character in text:
        kind = unicodedata.bidirectional(character)
        if kind == "L":
            return "ltr"
        if kind in ("R", "AL"):
            return "rtl"
    return "ltr"


def _wide(character: str) -> bool:
    return unicodedata.east_asian_width(character) in ("W", "F")


def _join(words: str, line: str) -> str:
    """A paragraph's next source line appended: after a space, or directly between two wide characters."""
    if not words:
        return line
    if line and _wide(words[-1]) and _wide(line[0]):
        return words + line
    return f"{words} {line}"


def _blocks(text: str) -> list[tuple[str, str]]:
    """``(marker, words)`` per paragraph or list item; ``("", "")`` between paragraphs.

    A line under a list item continues it when indented past the item's marker; a line at the
    item's indent or less starts a new line of its own (the text after a list).
    """
    blocks: list[tuple[str, str]] = []
    for number, paragraph in enumerate(re.split(r"\n\s*\n", text.strip())):
        if number:
            blocks.append(("", ""))
        item_indent = None  # the indent of the list item being read
        for raw in paragraph.splitlines():
            line = raw.strip()
            indent = len(raw) - len(raw.lstrip())
            item = LIST_ITEM.match(line)
            if item:
                blocks.append((item.group(1), line[item.end() :].strip()))
                item_indent = indent
            elif blocks and blocks[-1] != ("", "") and (item_indent is None or indent > item_indent):
                marker, words = blocks[-1]
                blocks[-1] = (marker, _join(words, line))
            else:
                blocks.append(("", line))
                item_indent = None
    return blocks


def _length(face, text: str, direction: str) -> float:
    """The advance width of ``text`` in ``face`` laid out in ``direction`` (no-break spaces as spaces)."""
    text = text.replace(NO_BREAK, " ")
    if isinstance(face, ImageFont.FreeTypeFont) and RAQM:
        return face.getlength(text, direction=direction)
    return face.getlength(text)


def _fill(text: str, face, width_px: float, direction: str) -> list[str]:
    """``text`` into lines no wider than ``width_px``, broken only where UAX #14 allows (a single longer
    unit gets a line of its own)."""
    lines: list[str] = []
    current = ""
    for unit in line_break_units(text):
        candidate = current + unit
        if current and _length(face, candidate.rstrip(), direction) > width_px:
            lines.append(current.rstrip())
            current = unit
        else:
            current = candidate
    lines.append(current.rstrip())
    return lines


def layout_lines(text: str, face, width_px: float) -> list[tuple[str, str]]:
    """``text`` as ``(line, direction)`` of at most ``width_px`` pixels in ``face`` (paragraphs and list items
    kept; each line in its paragraph's direction, :func:`paragraph_direction`)."""
    lines: list[tuple[str, str]] = []
    for marker, words in _blocks(text):
        if not marker and not words:
            lines.append(("", "ltr"))
            continue
        direction = paragraph_direction(words or marker)
        prefix = f"{marker} " if marker else ""
        indent = _length(face, prefix, direction)
        filled = _fill(words, face, width_px - indent, direction)
        pad = " " * max(0, round(indent / max(_length(face, " ", direction), 1)))  # hanging indent in spaces
        lines.append((prefix + filled[0], direction))
        lines.extend((pad + line, direction) for line in filled[1:])
    return [(line.replace(NO_BREAK, " "), direction) for line, direction in lines]


def wrap_text(text: str, face, width_px: float) -> list[str]:
    """``text`` as lines of at most ``width_px`` pixels in ``face`` (paragraphs and list items kept)."""
    return [line for line, _ in layout_lines(text, face, width_px)]


def text_screen(
    text: str,
    size: tuple[int, int],
    where: str = "centre",
    font_px: int | None = None,
    colour=(255, 255, 255),
    align: str = "center",
    font_file: str | Path | None = None,
) -> np.ndarray:
    """``text`` (wrapped to 80% of the width) on a transparent ``(rows, columns)`` RGBA uint8 image.

    ``where`` is ``centre``, ``top`` or ``bottom`` (a band a tenth of the height from the edge);
    ``align`` is ``center`` (each line centred) or ``left`` (a block centred in the view, its
    left-to-right lines on its left edge, its right-to-left lines on its right edge).
    ``font_file``: a font tried before :data:`FONT_FILES` (the protocol's ``screens.font``).
    """
    rows, columns = size
    face = font(font_px or max(12, rows // 28), text, font_file)
    lines = layout_lines(text, face, columns * TEXT_WIDTH)
    image = Image.new("RGBA", (columns, rows), (0, 0, 0, 0))
    if not lines:
        return np.asarray(image, dtype=np.uint8)
    widths = [_length(face, line, direction) for line, direction in lines]
    ascent, descent = face.getmetrics() if isinstance(face, ImageFont.FreeTypeFont) else (face.size, 0)
    line_px = ascent + descent
    height = line_px * len(lines)
    block = max(widths)
    left = (columns - block) / 2
    top = {"top": rows // 10, "bottom": rows - rows // 10 - height}.get(where, (rows - height) // 2)
    draw = ImageDraw.Draw(image)
    for number, ((line, direction), width) in enumerate(zip(lines, widths)):
        if not line.strip():
            continue
        if align == "left":
            x = left + (block - width if direction == "rtl" else 0)
        else:
            x = (columns - width) / 2
        options = {"direction": direction} if RAQM and isinstance(face, ImageFont.FreeTypeFont) else {}
        draw.text((round(x), top + number * line_px), line, font=face, fill=(*colour, 255), anchor="la", **options)
    return np.asarray(image, dtype=np.uint8)


def overlay(*images: np.ndarray) -> np.ndarray:
    """RGBA images of one size drawn over each other (the later on top where it is opaque)."""
    result = images[0].copy()
    for image in images[1:]:
        opaque = image[..., 3:] > 0
        result = np.where(opaque, image, result)
    return result


def fixation_cross(size: tuple[int, int], arm_px: int = 12, thickness_px: int = 2) -> np.ndarray:
    """A white ``+`` at the centre of a transparent RGBA image (sharp edges: alpha 0 or 255)."""
    rows, columns = size
    image = np.zeros((rows, columns, 4), dtype=np.uint8)
    cy, cx = rows // 2, columns // 2
    low, high = -(thickness_px // 2), thickness_px - thickness_px // 2
    image[cy + low : cy + high, max(0, cx - arm_px) : cx + arm_px + 1] = 255
    image[max(0, cy - arm_px) : cy + arm_px + 1, cx + low : cx + high] = 255
    return image
