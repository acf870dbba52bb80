"""Screens of text for the window, drawn by Pillow into RGBA arrays (uploaded as textures).

>>> image = text_screen("Hello", (100, 200))
>>> image.shape, bool(image[..., 3].any())
((100, 200, 4), True)
"""

from __future__ import annotations

import textwrap
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

#: Fonts tried in order; Pillow's own scalable default when none is installed.
FONT_FILES = ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "LiberationSans-Regular.ttf")


@lru_cache(maxsize=16)
def font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """A sans-serif font of ``size`` pixels."""
    for name in FONT_FILES:
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    return ImageFont.load_default(size)


def text_screen(
    text: str, size: tuple[int, int], where: str = "centre", font_px: int | None = None, colour=(255, 255, 255)
) -> np.ndarray:
    """``text`` (paragraphs wrapped to the width) on a transparent ``(rows, columns)`` RGBA uint8 image.

    ``where`` is ``centre``, ``top`` or ``bottom`` (a band a tenth of the height from the edge).
    """
    rows, columns = size
    face = font(font_px or max(12, rows // 28))
    probe = face.getbbox("M")
    char_width = max(1, probe[2] - probe[0])
    width_chars = max(10, int(columns * 0.8 / char_width))
    paragraphs = [textwrap.fill(" ".join(p.split()), width_chars) for p in text.strip().split("\n\n")]
    body = "\n\n".join(paragraphs)
    image = Image.new("RGBA", (columns, rows), (0, 0, 0, 0))
    draw = ImageDraw.Draw(image)
    left, top, right, bottom = draw.multiline_textbbox((0, 0), body, font=face, align="center")
    x = (columns - (right - left)) // 2 - left
    if where == "top":
        y = rows // 10 - top
    elif where == "bottom":
        y = rows - rows // 10 - (bottom - top) - top
    else:
        y = (rows - (bottom - top)) // 2 - top
    draw.multiline_text((x, y), body, font=face, fill=(*colour, 255), align="center")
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
