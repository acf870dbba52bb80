"""Argument types the commands share (argparse ``type=`` callables)."""

from __future__ import annotations

import argparse

from thaumatrope.gl import MAX_IMAGE_SIDE


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> ``(640, 480)`` (argparse type; sides 1 to ``MAX_IMAGE_SIDE``)."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WxH (e.g. 640x480)") from None
    if not (1 <= width <= MAX_IMAGE_SIDE and 1 <= height <= MAX_IMAGE_SIDE):
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be 1 to {MAX_IMAGE_SIDE}")
    return width, height


def seed(text: str) -> int:
    """A non-negative integer seed (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value
