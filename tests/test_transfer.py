"""Classification tables against closed forms and brute-force integration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from renderer.transfer import (
    TransferFunction,
    classification_table,
    correct_opacity,
    lookup_table,
    nearest_entry,
    preintegration_table,
    visible_value_ranges,
)
from thaumatrope.errors import InputError

TF = TransferFunction.from_points(
    [
        [0.0, 0, 0, 0, 0],
        [0.2, 1.0, 0.5, 0.0, 0.0],
        [0.4, 0.2, 0.9, 1.0, 0.6],
        [0.7, 1.0, 1.0, 0.5, 0.1],
        [1.0, 0.3, 0.3, 1.0, 0.95],
    ]
)


def test_evaluate_is_piecewise_linear_and_clamped():
    np.testing.assert_allclose(TF.evaluate(np.array([0.3])), [[0.6, 0.7, 0.5, 0.3]])
    np.testing.assert_allclose(TF.evaluate(np.array([-1.0, 2.0])), [[0, 0, 0, 0], [0.3, 0.3, 1.0, 0.95]])


@given(st.floats(0, 1), st.floats(0.01, 8), st.floats(0.01, 8))
def test_opacity_correction_composes(alpha, d1, d2):
    """Two steps d1 and d2 attenuate like one step d1 + d2."""
    a1, a2 = correct_opacity(np.array(alpha), d1), correct_opacity(np.array(alpha), d2)
    combined = 1 - (1 - a1) * (1 - a2)
    np.testing.assert_allclose(combined, correct_opacity(np.array(alpha), d1 + d2), atol=1e-12)


def test_classification_table_corrects_only_opacity():
    table = classification_table(TF, 0.5, size=64)
    plain = lookup_table(TF, size=64)
    np.testing.assert_array_equal(table[:, :3], plain[:, :3])
    np.testing.assert_allclose(table[:, 3], 1 - (1 - plain[:, 3]) ** 0.5)


@pytest.mark.parametrize("size", [256, 4096])
def test_nearest_entry_is_within_half_an_entry_of_the_exact_function(size):
    """Read at the nearest entry, the table errs by at most max |slope| / (2 size): closed form."""
    values = np.linspace(0.0, 1.0, 400_001)
    near = lookup_table(TF, size)[nearest_entry(values, size)]
    points = TF.points
    slope = np.abs(np.diff(points[:, 1:], axis=0) / np.diff(points[:, :1], axis=0)).max(axis=0)
    error = np.abs(near - TF.evaluate(values)).max(axis=0)
    assert np.all(error <= slope / (2 * size) + 1e-12)
    assert np.all(error >= 0.9 * slope / (2 * size))  # the bound is reached: the read is truly nearest


def test_nearest_entry_is_floor_clamped():
    np.testing.assert_array_equal(
        nearest_entry(np.array([-0.1, 0.0, 0.2499, 0.25, 0.999, 1.0, 1.5]), 4), [0, 0, 0, 1, 3, 3, 3]
    )


def test_nearest_entry_is_what_the_caster_s_table_texture_reads(caster):
    """The caster's own table texture, read on the GPU at values across and beyond [0, 1],
    gives the entries ``nearest_entry`` names (the reference's read)."""
    import moderngl

    values = np.array([-0.1, 0.0, 0.1, 0.2499, 0.2501, 0.5, 0.7499, 0.7501, 0.999, 1.0, 1.5], dtype=np.float32)
    table = np.zeros((4, 4))
    table[:, 0] = np.arange(4)  # each entry's red channel holds its index
    texture = caster._table_texture(table)
    program = caster.ctx.program(
        vertex_shader="#version 430\nvoid main() { vec2 c = vec2(float((gl_VertexID << 1) & 2), "
        "float(gl_VertexID & 2)); gl_Position = vec4(c * 2.0 - 1.0, 0.0, 1.0); }",
        fragment_shader="#version 430\nuniform sampler2D table; uniform float values[11]; out vec4 colour;\n"
        "void main() { colour = textureLod(table, vec2(values[int(gl_FragCoord.x)], 0.5), 0.0); }",
    )
    program["values"].write(values.tobytes())
    target = caster.ctx.texture((values.size, 1), 4, dtype="f4")
    fbo = caster.ctx.framebuffer(color_attachments=[target])
    try:
        fbo.use()
        caster.ctx.viewport = (0, 0, values.size, 1)
        texture.use(0)
        program["table"].value = 0
        vao = caster.ctx.vertex_array(program, [])
        vao.render(moderngl.TRIANGLES, vertices=3)
        read = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(-1, 4)[:, 0]
        vao.release()
    finally:
        for resource in (fbo, target, texture, program):
            resource.release()
    np.testing.assert_array_equal(read, nearest_entry(values, 4))


def brute_force_segment(front: float, back: float, step_ratio: float, size: int, substeps: int = 4000):
    """Composite a linear value ramp in many tiny post-classified steps, float64."""
    table = lookup_table(TF, size)
    index = np.arange(size)
    values = front + (back - front) * (np.arange(substeps) + 0.5) / substeps
    x = np.clip(values * size - 0.5, 0, size - 1)
    rgba = np.stack([np.interp(x, index, table[:, c]) for c in range(4)], -1)
    alpha = correct_opacity(rgba[:, 3], step_ratio / substeps)
    colour, opacity = np.zeros(3), 0.0
    for c, a in zip(rgba[:, :3], alpha):
        colour += (1 - opacity) * a * c
        opacity += (1 - opacity) * a
    return np.append(colour, opacity)


@pytest.mark.parametrize("front_index, back_index", [(10, 10), (40, 120), (200, 30), (0, 255), (100, 101)])
@pytest.mark.parametrize("step_ratio", [0.25, 1.0, 3.0])
def test_preintegration_matches_brute_force(front_index, back_index, step_ratio):
    size = 256
    table = preintegration_table(TF, step_ratio, size)
    front, back = (front_index + 0.5) / size, (back_index + 0.5) / size
    expected = brute_force_segment(front, back, step_ratio, size)
    got = table[back_index, front_index]
    np.testing.assert_allclose(got, expected, atol=1e-3)


def test_preintegration_diagonal_equals_post_classification():
    table = preintegration_table(TF, 0.7, 64)
    post = classification_table(TF, 0.7, 64)
    diagonal = table[np.arange(64), np.arange(64)]
    np.testing.assert_allclose(diagonal[:, 3], post[:, 3], atol=1e-9)
    np.testing.assert_allclose(diagonal[:, :3], post[:, :3] * post[:, 3:4], atol=1e-9)


def test_visible_value_ranges_is_conservative():
    size = 256
    opacity = np.zeros(size)
    opacity[100] = 0.5  # a single non-zero entry: a thin feature
    lows = np.array([0.0, 0.3, 100.6 / size, 101.6 / size, 99.0 / size])
    highs = np.array([0.3, 0.38, 100.7 / size, 1.0, 99.4 / size])
    # Entry 100 sits at value 100.5/256 and is touched by values in (99.5, 101.5) / 256.
    assert visible_value_ranges(opacity, lows, highs).tolist() == [False, False, True, False, False]
    values = np.linspace(0, 1, 20001)
    x = np.clip(values * size - 0.5, 0, size - 1)
    touched = np.interp(x, np.arange(size), opacity) > 0
    for value, visible in zip(values[touched], visible_value_ranges(opacity, values[touched], values[touched])):
        assert visible, value


@settings(max_examples=100)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0, 1)), min_size=1, max_size=6), st.floats(0, 40))
@example(rows=[(0.0, 0.0, 0.0), (5e-324, 0.0, 1.0)], factor=2.0)  # a crossing closer than a float can split
def test_scaled_opacity_is_the_scaled_function_clamped(rows, factor):
    """min(1, factor * alpha(v)) everywhere, not only at the control points; colours kept."""
    values = np.sort([row[0] for row in rows])
    points = [[value, row[1], 1 - row[1], 0.5, row[2]] for value, row in zip(values, rows)]
    tf = TransferFunction.from_points(points)
    scaled = tf.scaled_opacity(factor)
    grid = np.linspace(0.0, 1.0, 2001)
    np.testing.assert_allclose(scaled.opacity(grid), np.minimum(factor * tf.opacity(grid), 1.0), atol=1e-9)
    np.testing.assert_allclose(scaled.evaluate(grid)[..., :3], tf.evaluate(grid)[..., :3], atol=1e-9)


def test_scaled_opacity_reaches_one_where_the_ramp_does():
    """A ramp from 0 to 0.5 scaled by 20 is opaque from a tenth of the way on."""
    scaled = TransferFunction.from_points([[0, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]]).scaled_opacity(20.0)
    np.testing.assert_allclose(scaled.opacity(np.array([0.05, 0.1, 0.2, 1.0])), [0.5, 1.0, 1.0, 1.0])


@pytest.mark.parametrize(
    "points, message",
    [
        ([[0, 0, 0, 0]], "rows of"),
        ([[0.5, 0, 0, 0, 0], [0.2, 0, 0, 0, 0]], "ascending"),
        ([[0, 2, 0, 0, 0]], "[0, 1]"),
        ([[0, float("nan"), 0, 0, 0]], "non-finite"),
    ],
)
def test_bad_transfer_functions(points, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        TransferFunction.from_points(points)


def test_opacity_alone_is_evaluate_s_last_channel():
    values = np.random.default_rng(6).uniform(-0.2, 1.2, size=(50, 3))
    np.testing.assert_array_equal(TF.opacity(values), TF.evaluate(values)[..., 3])
