"""Screens of text for the window, drawn by Pillow into RGBA arrays (uploaded as textures).

Text is laid out in pixels of the real font: a line is filled word by word while its measured
width (``getlength``) stays within 80% of the view. A blank line separates paragraphs; a line
that starts a list item (``1.``, ``2)``, ``-``, ``*``) starts a new line, and its wrapped lines
hang under the item's text; a line after an item that is not indented past its marker starts
a new line too; any other line break inside a paragraph is a space. A no-break
space (``\\u00a0``) glues a phrase so that it is never split across lines.

>>> image = text_screen("Hello", (100, 200))
>>> image.shape, bool(image[..., 3].any())
((100, 200, 4), True)
>>> wrap_text("1. one two three\\n2. four", font(12), 10_000)
['1. one two three', '2. four']
"""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

#: Fonts tried in order; Pillow's own scalable default when none is installed.
FONT_FILES = ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "LiberationSans-Regular.ttf")
#: The share of the view's width a line of text may take.
TEXT_WIDTH = 0.8
#: A list item's marker: ``1.``, ``12)``, ``-``, ``*`` or a bullet, then a space.
LIST_ITEM = re.compile(r"(\d+[.)]|[-*\u2022])\s")
NO_BREAK = "\u00a0"


@lru_cache(maxsize=16)
def font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """A sans-serif font of ``size`` pixels."""
    for name in FONT_FILES:
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default(size)


def glued(phrase: str) -> str:
    """``phrase`` with its spaces made no-break spaces: it stays on one line."""
    return phrase.replace(" ", NO_BREAK)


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
                blocks[-1] = (marker, f"{words} {line}".strip())
            else:
                blocks.append(("", line))
                item_indent = None
    return blocks


def _fill(words: list[str], face, width_px: float) -> list[str]:
    """Words into lines no wider than ``width_px`` (a single longer word gets a line of its own)."""
    lines: list[str] = []
    for word in words:
        candidate = f"{lines[-1]} {word}" if lines else word
        if lines and face.getlength(candidate.replace(NO_BREAK, " ")) <= width_px:
            lines[-1] = candidate
        else:
            lines.append(word)
    return lines


def wrap_text(text: str, face, width_px: float) -> list[str]:
    """``text`` as lines of at most ``width_px`` pixels in ``face`` (paragraphs and list items kept)."""
    lines: list[str] = []
    for marker, words in _blocks(text):
        if not marker and not words:
            lines.append("")
            continue
        prefix = f"{marker} " if marker else ""
        indent = face.getlength(prefix)
        filled = _fill(words.split(" "), face, width_px - indent) or [""]
        pad = " " * max(0, round(indent / max(face.getlength(" "), 1)))  # hanging indent in spaces
        lines.append(prefix + filled[0])
        lines.extend(pad + line for line in filled[1:])
    return [line.replace(NO_BREAK, " ") for line in lines]


def text_screen(
    text: str,
    size: tuple[int, int],
    where: str = "centre",
    font_px: int | None = None,
    colour=(255, 255, 255),
    align: str = "center",
) -> np.ndarray:
    """``text`` (wrapped to 80% of the width) on a transparent ``(rows, columns)`` RGBA uint8 image.

    ``where`` is ``centre``, ``top`` or ``bottom`` (a band a tenth of the height from the edge);
    ``align`` is ``center`` (each line centred) or ``left`` (a left-aligned block, centred in the view).
    """
    rows, columns = size
    face = font(font_px or max(12, rows // 28))
    body = "\n".join(wrap_text(text, face, columns * TEXT_WIDTH))
    image = Image.new("RGBA", (columns, rows), (0, 0, 0, 0))
    draw = ImageDraw.Draw(image)
    left, top, right, bottom = draw.multiline_textbbox((0, 0), body, font=face, align=align)
    x = (columns - (right - left)) // 2 - left
    if where == "top":
        y = rows // 10 - top
    elif where == "bottom":
        y = rows - rows // 10 - (bottom - top) - top
    else:
        y = (rows - (bottom - top)) // 2 - top
    draw.multiline_text((x, y), body, font=face, fill=(*colour, 255), align=align)
    return np.asarray(image, dtype=np.uint8)


def fixation_cross(size: tuple[int, int], arm_px: int = 12, thickness_px: int = 2) -> np.ndarray:
    """A white ``+`` at the centre of a transparent RGBA image (sharp edges: alpha 0 or 255)."""
    rows, columns = size
    image = np.zeros((rows, columns, 4), dtype=np.uint8)
    cy, cx = rows // 2, columns // 2
    low, high = -(thickness_px // 2), thickness_px - thickness_px // 2
    image[cy + low : cy + high, max(0, cx - arm_px) : cx + arm_px + 1] = 255
    image[max(0, cy - arm_px) : cy + arm_px + 1, cx + low : cx + high] = 255
    return image
