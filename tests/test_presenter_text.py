"""Text screens: wrapping in measured pixels, paragraphs and lists kept, prompts that name their keys and never
split a phrase."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT

from study.design.protocol import load_protocol
from study.presentation.presenter import judgment_prompt, rating_prompt, screen_texts
from study.presentation.text import font, text_screen, wrap_text

PARAGRAPH = (
    "You will see several stereoscopic volume renderings, one at a time, through the glasses, and answer two "
    "questions about each of them as soon as you are sure of your answer."
)


def test_lines_are_filled_to_the_measured_width():
    face = font(14)
    for width in (150, 256, 400):
        lines = wrap_text(PARAGRAPH, face, width)
        assert " ".join(lines) == PARAGRAPH
        words = [line.split(" ") for line in lines]
        for line, following in zip(lines, words[1:]):
            assert face.getlength(line) <= width
            assert face.getlength(f"{line} {following[0]}") > width  # the next word did not fit
        assert face.getlength(lines[-1]) <= width


def test_a_paragraph_spans_most_of_the_view():
    """Lines fill 80% of the view's width: the text's ink spans well over half of it."""
    image = text_screen(PARAGRAPH, (240, 320))
    columns = np.flatnonzero(image[..., 3].any(axis=0))
    assert 0.7 * 320 < columns[-1] - columns[0] + 1 <= 0.8 * 320


def test_paragraphs_and_numbered_lists_are_kept():
    instructions = load_protocol(ROOT / "protocols/experiment1.toml").instructions
    lines = wrap_text(instructions, font(14), 10_000)
    assert lines == [
        "You will see twelve stereoscopic volume renderings, one at a time, through the 3D glasses. For each one:",
        "1. Rate its stereoscopic quality from 0 (worst) to 5 (best) with the keys 0 to 5.",
        "2. Say which of the two points is closer to you: R for the red point, G for the green point.",
        "There are no right or wrong ratings. Please answer as soon as you are sure.",
    ]
    wrapped = wrap_text(
        "Intro.\n\n1. a b c d e f g h\n   i j\n2. k\n\nEnd.", font(14), font(14).getlength("1. a b c d")
    )
    assert wrapped[:2] == ["Intro.", ""] and wrapped[-2:] == ["", "End."]
    item = wrapped[2 : wrapped.index("2. k")]
    assert item[0].startswith("1. a") and all(line.startswith("   ") for line in item[1:])  # hanging under the text
    assert " ".join(line.strip() for line in item) == "1. a b c d e f g h i j"


@pytest.mark.parametrize("width", range(90, 640, 15))
def test_prompts_name_their_keys_and_never_split_a_phrase(width):
    protocol = load_protocol(ROOT / "protocols/demo.toml")
    phrases = {
        "rating": ["Stereoscopic quality:", "press 0, 1, 2, 3, 4 or 5", "(0 = worst, 5 = best)"],
        "judgment": ["Which point is closer?", "Press R (red)", "or G (green)"],
    }
    prompts = {"rating": rating_prompt(protocol), "judgment": judgment_prompt(protocol)}
    assert screen_texts(protocol)["rating"] == prompts["rating"]
    for name, prompt in prompts.items():
        lines = wrap_text(prompt, font(12), width)
        assert " ".join(lines) == " ".join(phrases[name])
        for line in lines:  # each line is whole phrases
            assert any(line == " ".join(phrases[name][i:j]) for i in range(3) for j in range(i + 1, 4)), line
