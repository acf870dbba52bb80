"""Text screens: wrapping in measured pixels, paragraphs and lists kept, prompts that name their keys and never
split a phrase."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from PIL import Image, ImageDraw, ImageFont, features
from scipy.ndimage import binary_dilation
from scipy.signal import correlate2d

from study.design.protocol import load_protocol
from study.presentation import text
from study.presentation.display_check import EYES_QUESTION
from study.presentation.presenter import ABORT_TEXT, check_screen_texts, judgment_prompt, rating_prompt, screen_texts
from study.presentation.text import font, text_screen, wrap_text
from thaumatrope.errors import InputError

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


# Other scripts: checked against Unicode's own rules and Pillow's basic (unshaped, left-to-right) layout.
CHINESE = (
    "您将通过3D眼镜逐一观看若干立体体积渲染图像，并回答关于每幅图像的两个问题。"
    "请在确定答案后尽快作答（没有对错之分）。"
)
DEJAVU = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
NOTO_CJK = "/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc"
#: UAX #14 classes CL, CP, EX, IS, NS among these: never at the start of a line; OP: never at its end.
CLOSING, OPENING = "，。、：；！？）」』", "（「『"


def ink(image: np.ndarray) -> np.ndarray:
    """The bright pixels of a greyscale or RGBA image, cropped to their bounding box."""
    mask = (image[..., 3] if image.ndim == 3 else image) > 127
    rows, columns = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return mask[rows[0] : rows[-1] + 1, columns[0] : columns[-1] + 1]


def overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks placed at their top-left corners."""
    shape = (max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1]))
    big_a, big_b = np.zeros(shape, bool), np.zeros(shape, bool)
    big_a[: a.shape[0], : a.shape[1]], big_b[: b.shape[0], : b.shape[1]] = a, b
    return float((big_a & big_b).sum() / (big_a | big_b).sum())


def drawn(face, text: str, **options) -> np.ndarray:
    image = Image.new("L", (60 * max(1, len(text)), 100))
    ImageDraw.Draw(image).text((10, 10), text, font=face, fill=255, **options)
    return ink(np.asarray(image))


def test_fonts_for_every_script_are_installed():
    missing = [path for path in (DEJAVU, NOTO_CJK) if not Path(path).is_file()]
    assert not missing, f"{missing} missing: apt-get install -y fonts-dejavu-core fonts-noto-cjk"
    assert features.check("raqm"), "Pillow lacks libraqm: apt-get install -y libfribidi0 (its wheels bring raqm)"


@pytest.mark.parametrize("width", [120, 200, 333])
def test_chinese_breaks_between_characters_by_unicode_rules(width):
    face = font(16, CHINESE)
    assert face.getname()[0] == "Noto Sans CJK SC"
    lines = wrap_text(CHINESE, face, width)
    assert len(lines) > 1 and "".join(lines) == CHINESE  # nothing added, nothing lost, no spaces
    for line, following in pairwise(lines):
        assert face.getlength(line) <= width
        assert following[0] not in CLOSING and line[-1] not in OPENING, (line, following)
        assert not (line[-1].isascii() and following[0].isascii())  # "3D" is not split
        unit = following[: 2 if following[1:2] in tuple(CLOSING) else 1]  # no break before closing punctuation
        assert face.getlength(line + unit) > width  # the next unit did not fit


def test_a_chinese_screen_fits_the_view():
    image = text_screen(f"{CHINESE}\n\n{CHINESE}", (240, 320))
    columns = np.flatnonzero(image[..., 3].any(axis=0))
    assert 0.6 * 320 < columns[-1] - columns[0] + 1 <= 0.8 * 320 + 2


@pytest.mark.parametrize("text", [CHINESE, "ولكل صورة سؤالان", "שתי שאלות על כל אחת"])
def test_every_glyph_is_drawn_not_the_missing_glyph_box(text):
    """Each character is drawn with a glyph of its own: never the font's .notdef box (a code point no font has),
    which DejaVu Sans draws for every Chinese character."""
    face = font(24, text)
    notdef = drawn(face, "\U0010fffd")
    for character in set(text) - {" ", "，", "。"}:
        assert overlap(drawn(face, character), notdef) < 0.9, character
    dejavu = ImageFont.truetype(DEJAVU, 24)
    assert all(overlap(drawn(dejavu, c), drawn(dejavu, "\U0010fffd")) == 1.0 for c in "您将通过")


def test_a_text_no_font_has_is_one_clear_error(monkeypatch):
    monkeypatch.setattr(text, "FONT_FILES", ((DEJAVU, 0),))
    with pytest.raises(InputError, match=r"no font has the characters '您' \(U\+60A8.*fonts-noto-cjk"):
        text_screen("您", (100, 200))


def agreement(a: np.ndarray, b: np.ndarray) -> float:
    """The smaller share of either mask's pixels within a pixel of the other's (placed at their top-left
    corners): 1.0 for the same glyphs at advances rounded differently."""
    shape = (max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1]))
    big_a, big_b = np.zeros(shape, bool), np.zeros(shape, bool)
    big_a[: a.shape[0], : a.shape[1]], big_b[: b.shape[0], : b.shape[1]] = a, b
    return float(min((big_a & binary_dilation(big_b)).sum() / big_a.sum(),
                     (big_b & binary_dilation(big_a)).sum() / big_b.sum()))  # fmt: skip


@pytest.mark.parametrize("size", [20, 28])
@pytest.mark.parametrize(
    ("logical", "visual"),
    [
        ("שלום", "םולש"),  # Hebrew: right to left
        ("كتب", "\ufe90\ufe98\ufedb"),  # Arabic: right to left, and joined (final beh, medial teh, initial kaf)
    ],
)
def test_right_to_left_text_is_ordered_and_shaped(logical, visual, size):
    """The screen's word equals its visual order drawn glyph by glyph, left to right, by Pillow's basic layout
    (no bidi, no shaping; Arabic letters as the presentation forms their joining gives); the logical order
    drawn so does not."""
    basic = ImageFont.truetype(DEJAVU, size, layout_engine=ImageFont.Layout.BASIC)
    screen = ink(text_screen(logical, (100, 400), font_px=size))
    assert agreement(screen, drawn(basic, visual)) > 0.97
    assert agreement(screen, drawn(basic, logical)) < 0.8


def test_a_right_to_left_paragraph_keeps_latin_and_numbers_left_to_right():
    """UAX #9: in a Hebrew paragraph "abc 12" is one left-to-right run (W7: the number follows the Latin),
    placed left of the Hebrew word that comes first: clusters found where each, drawn alone, matches best."""
    line = text_screen("שלום abc 12", (100, 400), font_px=28)[..., 3] / 255.0
    found = {}
    for part in ("שלום", "abc", "12"):
        template = text_screen(part, (100, 400), font_px=28)[..., 3] / 255.0
        rows, columns = np.flatnonzero(template.any(axis=1)), np.flatnonzero(template.any(axis=0))
        template = template[rows[0] : rows[-1] + 1, columns[0] : columns[-1] + 1]
        scores = correlate2d(line, template, mode="valid") / (template**2).sum()
        found[part] = np.unravel_index(scores.argmax(), scores.shape)[1]
        assert scores.max() > 0.95, part
    assert found["abc"] < found["12"] < found["שלום"], found


def test_right_to_left_lines_of_a_left_aligned_block_end_on_its_right_edge():
    image = text_screen("Press the space bar to go on, please.\n\nשתי שאלות", (200, 400), align="left")
    rows = np.flatnonzero(image[..., 3].any(axis=1))
    gap = np.flatnonzero(np.diff(rows) > 1)[0]
    latin, hebrew = image[: rows[gap] + 1, :, 3] > 0, image[rows[gap + 1] :, :, 3] > 0
    latin_columns, hebrew_columns = np.flatnonzero(latin.any(axis=0)), np.flatnonzero(hebrew.any(axis=0))
    assert abs(hebrew_columns[-1] - latin_columns[-1]) <= 3  # the Hebrew line ends where the block does
    assert hebrew_columns[0] > latin_columns[0] + 100


def test_a_protocols_font_is_used_when_it_has_the_characters():
    assert font(20, "abc", DEJAVU).getname()[0] == "DejaVu Sans"
    assert font(20, "您好", DEJAVU).getname()[0] == "Noto Sans CJK SC"  # the protocol's font lacks them


@pytest.mark.parametrize("width", range(90, 640, 25))
def test_dialogs_never_split_an_answer(width):
    """The Escape dialog and the display check's question: each answer stays on one line at any width."""
    for dialog, phrases in (
        (ABORT_TEXT, ["Y = abort,", "any other key = go on"]),
        (EYES_QUESTION, ["Left eye: L only.", "Right eye: R only.", "Y = right,", "N = wrong (swapped or both)"]),
    ):
        lines = wrap_text(dialog, font(12), width)
        for phrase in phrases:
            assert any(phrase in line for line in lines), (phrase, lines)


def test_a_protocol_text_no_font_has_is_refused_naming_its_field(tmp_path):
    """Linear B (U+10000) is in no installed font: the protocol's field is named before any window opens."""
    text = (ROOT / "protocols/demo.toml").read_text().replace('"scenes/', f'"{ROOT / "protocols"}/scenes/')
    path = tmp_path / "p.toml"
    path.write_text(text + '\n[screens]\nbreak = "Rest \U00010000."\n')
    with pytest.raises(InputError, match=r"p\.toml: screens\.break: no font has the characters '\U00010000'"):
        check_screen_texts(load_protocol(path))
    check_screen_texts(load_protocol(ROOT / "protocols/demo_zh.toml"))  # every glyph: passes


def test_screens_font_is_a_font_file_beside_the_protocol_or_one_clear_error(tmp_path):
    text = (ROOT / "protocols/demo.toml").read_text().replace('"scenes/', f'"{ROOT / "protocols"}/scenes/')
    (tmp_path / "fonts").mkdir()
    (tmp_path / "fonts" / "own.ttf").write_bytes(Path(DEJAVU).read_bytes())
    (tmp_path / "fonts" / "notes.ttf").write_text("not a font")
    path = tmp_path / "p.toml"
    path.write_text(text + '\n[screens]\nfont = "fonts/own.ttf"\n')
    assert load_protocol(path).font == tmp_path / "fonts" / "own.ttf"
    for name, problem in (("fonts/notes.ttf", "is not a TrueType or OpenType font file"),
                          ("fonts/none.ttf", "cannot read 'fonts/none.ttf' \\(No such file"),
                          ("fonts", "cannot read 'fonts' \\(Is a directory"),
                          ("a\\u0000b.ttf", "cannot read 'a\\\\x00b.ttf'")):  # fmt: skip
        path.write_text(text + f'\n[screens]\nfont = "{name}"\n')
        with pytest.raises(InputError, match=rf"p\.toml: screens\.font: .*{problem}"):
            load_protocol(path)
