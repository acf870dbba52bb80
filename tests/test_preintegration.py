"""The pre-integrated table against Engel, Kraus and Ertl's closed form (benchmarks/preintegration.py):
where pre-integration's error comes from."""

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


def test_the_march_ends_not_the_table_make_pre_integration_less_accurate(tmp_path):
    """On the ramp phantom at step 1: the table's part of the error is under 0.1 codes, the
    ends the march leaves out (its first and last partial segments) nearly all of it, and
    more than post-classification's whole error."""
    pre = errors(tmp_path, 1.0, True, 256)
    post = errors(tmp_path, 1.0, False, 4096)
    assert pre["table"] < 0.1 < post["total"] < pre["ends"]
    assert abs(pre["total"] - pre["ends"]) < 0.1 * pre["total"]
