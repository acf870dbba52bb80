"""Pre-integration against Engel, Kraus and Ertl's closed form (benchmarks/preintegration.py): the
table, and the march with the parts of a segment at the chord's ends."""

from __future__ import annotations

import numpy as np

from benchmarks.preintegration import COLOUR, OPACITY, closed_form_opacity, errors, extinction_integral
from renderer.transfer import TransferFunction, preintegration_table


def test_extinction_integral_is_the_integral_of_tau():
    """The analytic T(s) against a fine numerical integral of tau = -ln(1 - a(s)) / d0."""
    s = np.linspace(0.0, 1.0, 200001)
    tau = -np.log1p(-np.interp(s, *zip(*OPACITY))) / 2.0
    numeric = np.concatenate([[0.0], np.cumsum((tau[1:] + tau[:-1]) / 2 * np.diff(s))])
    np.testing.assert_allclose(extinction_integral(s[::1000], 2.0), numeric[::1000], atol=1e-8)


def test_table_entries_agree_with_the_closed_form():
    """Every entry (front f, back b) of the 256-entry table: its opacity within 0.01 of Engel's
    alpha for a segment of one reference step (the most where the opacity ramps from 0.12 to 0.5
    within 0.02 of value, 5 table entries), 5e-4 on average; its colour the one colour times it."""
    points = np.array([[s, *COLOUR, a] for s, a in OPACITY])
    table = preintegration_table(TransferFunction(points), 1.0, 256)
    centres = (np.arange(256) + 0.5) / 256
    front, back = np.meshgrid(centres, centres)  # entry [b, f]
    exact = closed_form_opacity(front, back, 1.0, 1.0)
    difference = np.abs(table[..., 3] - exact)
    assert difference.max() < 0.01 and difference.mean() < 5e-4
    np.testing.assert_allclose(table[..., :3], table[..., 3:4] * COLOUR, atol=1e-12)


def test_pre_integrated_march_is_exact_to_its_table_at_every_step(tmp_path):
    """On the ramp phantom, material meeting the box: the pre-integrated march (the ends'
    parts included) within 0.05 codes of the closed form at steps 1/4 to 4, where
    post-classification errs 0.9 codes and more, and whole segments alone would err more than
    post-classification (the ends are about one step of material per ray)."""
    for step in (0.25, 1.0, 4.0):
        pre = errors(tmp_path, step, True, 256)
        post = errors(tmp_path, step, False, 4096)
        assert pre["total"] < 0.05 and 0.9 < post["total"] < pre["whole_segments_only"], (step, pre, post)


def test_the_caster_is_as_exact_as_the_reference(tmp_path, caster):
    """The shader's march on the ramp phantom (float32): within 0.15 codes of the closed form at
    steps 1/2 and 2, pre-integrated, where post-classification errs 1.8 and 7.6."""
    for step in (0.5, 2.0):
        assert errors(tmp_path, step, True, 256, caster)["total"] < 0.15
