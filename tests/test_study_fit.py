"""Fitting a scene to one eye's view: the largest size of its aspect, the physical geometry kept."""

from __future__ import annotations

import dataclasses

import pytest
from helpers import ROOT

from study.design.protocol import load_protocol
from study.design.stimuli import fit_size, fitted_protocol


def largest_by_search(size: tuple[int, int], view: tuple[int, int]) -> tuple[int, int]:
    """Every width from the view's down: the first whose exact height at the aspect fits (then rounded)."""
    width, height = size
    rows, columns = view
    if width <= columns and height <= rows:
        return size
    for candidate in range(min(columns, width), 0, -1):
        if candidate * height <= rows * width:  # integers: no rounding in the test
            return candidate, min(rows, max(1, round(candidate * height / width)))
    raise AssertionError("no size fits")


@pytest.mark.parametrize(
    ("size", "view"),
    [((1024, 768), (1080, 960)), ((1024, 768), (540, 1920)), ((1024, 768), (768, 1024)), ((640, 480), (1080, 960)),
     ((1000, 10), (5, 3000)), ((333, 777), (500, 200)), ((1920, 1080), (1080, 960)), ((7, 1), (1, 3))],
)  # fmt: skip
def test_fit_size_is_the_largest_size_of_the_aspect_that_fits(size, view):
    fitted = fit_size(size, view)
    assert fitted == largest_by_search(size, view)
    assert fitted[0] <= max(view[1], size[0]) and fitted[1] <= max(view[0], size[1])


def test_fitted_protocol_keeps_the_physical_geometry_and_names_what_it_changed():
    """Side by side on 1920x1080 (a 960x1080 view): the shipped 1024x768 scenes become 960x720, the same
    millimetres on the screen and the same eyes; scenes that fit are left as they are."""
    protocol = load_protocol(ROOT / "protocols/demo.toml")
    fitted, fits = fitted_protocol(protocol, (1080, 960))
    assert fits == {s.name: ((1024, 768), (960, 720)) for s in protocol.scenes}
    for before, after in zip(protocol.scenes, fitted.scenes):
        old, new = before.scene.camera, after.scene.camera
        assert (new.width_px, new.height_px) == (960, 720)
        assert dataclasses.replace(new, width_px=old.width_px, height_px=old.height_px) == old  # nothing else changed
        assert new.screen_height_mm == pytest.approx(old.screen_height_mm)  # the aspect, so the height in mm, kept
    unchanged, none = fitted_protocol(protocol, (1080, 1920))
    assert none == {} and unchanged.scenes == protocol.scenes
