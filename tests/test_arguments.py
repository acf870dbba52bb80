"""The argument types the commands share."""

from __future__ import annotations

import argparse

import pytest

from thaumatrope.arguments import parse_size, seed
from thaumatrope.gl import MAX_IMAGE_SIDE


def test_sizes_are_width_by_height_within_the_gl_s_image_sides():
    assert parse_size("1024x768") == (1024, 768)
    assert parse_size(f"{MAX_IMAGE_SIDE}X1") == (MAX_IMAGE_SIDE, 1)
    for bad in ("3", "0x4", "axb", "4x-1", f"{MAX_IMAGE_SIDE + 1}x1", "1x2x3"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_size(bad)


def test_seeds_are_non_negative_integers():
    assert seed("0") == 0 and seed("42") == 42
    for bad in ("-1", "1.5", "x", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            seed(bad)
