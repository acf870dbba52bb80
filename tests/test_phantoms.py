"""Tests for the procedural analytic phantoms (renderer/phantoms.py)."""

from __future__ import annotations

import doctest

import numpy as np
import pytest

from renderer import phantoms
from renderer.phantoms import (
    FIELDS,
    PHANTOMS,
    machined_part,
    machined_part_field,
    make_phantom,
    marschner_lobb,
    shells_field,
    shepp_logan,
    shepp_logan_field,
)
from thaumatrope.errors import InputError

NAMES = ["shells", "machined_part", "shepp_logan", "marschner_lobb"]
NON_CUBIC = (20, 30, 40)  # (nx, ny, nz)


def axis(n: int) -> np.ndarray:
    """Vertex-centred lattice, written out independently of the module."""
    return -1.0 + 2.0 * np.arange(n) / (n - 1)


def mesh(resolution) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z float64 arrays of shape (nz, ny, nx)."""
    nx, ny, nz = resolution
    z, y, x = np.meshgrid(axis(nz), axis(ny), axis(nx), indexing="ij")
    return x, y, z


def index_of(coord: float, n: int) -> int:
    i = (coord + 1.0) * (n - 1) / 2.0
    assert abs(i - round(i)) < 1e-9, "test point must be on the lattice"
    return int(round(i))


# ----------------------------------------------------------------------------- all phantoms


def test_registry_lists_the_four_phantoms():
    assert list(PHANTOMS) == NAMES
    assert set(FIELDS) == set(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_range_dtype_and_non_cubic_shape(name):
    vol = make_phantom(name, NON_CUBIC)
    assert vol.name == name
    assert vol.data.dtype == np.float32
    assert vol.data.shape == (40, 30, 20)  # (nz, ny, nx)
    assert vol.shape_xyz == NON_CUBIC
    assert vol.data.flags.c_contiguous
    assert np.all(np.isfinite(vol.data))
    assert vol.data.min() >= 0.0 and vol.data.max() <= 1.0
    assert vol.data.max() > 0.5  # not empty


@pytest.mark.parametrize("name", NAMES)
def test_lattice_samples_the_field_in_axis_order(name):
    vol = make_phantom(name, NON_CUBIC)
    x, y, z = mesh(NON_CUBIC)
    kwargs = {"edge": 1.0 / (min(NON_CUBIC) - 1)} if name == "machined_part" else {}
    expected = FIELDS[name](x, y, z, **kwargs)
    assert expected.shape == vol.data.shape
    mismatch = np.abs(vol.data - expected) > 1e-5
    # Shepp-Logan has hard edges: float32 vs float64 may flip a sample that sits on a surface.
    allowed = 1e-3 if name == "shepp_logan" else 0.0
    assert mismatch.mean() <= allowed


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("resolution", [17, 41, NON_CUBIC])
def test_physical_extent_is_independent_of_resolution(name, resolution):
    vol = make_phantom(name, resolution)
    n = np.asarray(vol.shape_xyz, dtype=np.float64)
    np.testing.assert_allclose(vol.spacing * (n - 1), 100.0)
    np.testing.assert_allclose(vol.affine @ [0, 0, 0, 1], [-50, -50, -50, 1])
    np.testing.assert_allclose(vol.affine @ np.append(n - 1, 1), [50, 50, 50, 1])
    np.testing.assert_allclose(vol.affine[:3, :3], np.diag(vol.spacing))


def test_cubic_resolution_gives_isotropic_spacing():
    vol = make_phantom("shells", 33)
    np.testing.assert_allclose(vol.spacing, [100 / 32] * 3)


def test_default_resolutions():
    assert make_phantom("marschner_lobb").data.shape == (41, 41, 41)
    assert marschner_lobb().data.shape == (41, 41, 41)
    for name in ["shells", "machined_part", "shepp_logan"]:
        assert make_phantom(name).data.shape == (128, 128, 128)


def test_unknown_name_lists_known_names():
    with pytest.raises(InputError) as info:
        make_phantom("teapot")
    message = str(info.value)
    assert "teapot" in message
    for name in NAMES:
        assert name in message


@pytest.mark.parametrize("resolution", [1, 0, -3, (2, 1, 3), (4, 4), (4, 4, 4, 4), 2.5, "big", True])
def test_bad_resolution_is_input_error(resolution):
    with pytest.raises(InputError):
        make_phantom("shells", resolution)


def test_unknown_option_is_input_error():
    with pytest.raises(InputError):
        make_phantom("shells", 8, noise=0.1)


def test_smallest_resolution_is_the_corners():
    vol = make_phantom("marschner_lobb", 2)
    assert vol.data.shape == (2, 2, 2)
    np.testing.assert_allclose(vol.spacing, [100.0] * 3)


def test_docstring_examples_run():
    result = doctest.testmod(phantoms, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


# ----------------------------------------------------------------------------- Marschner-Lobb


def marschner_lobb_reference(x, y, z, f_m=6.0, a=0.25):
    """Marschner and Lobb's formula (1994), in float64, written out independently."""
    r = np.sqrt(x**2 + y**2)
    rho_r = np.cos(2.0 * np.pi * f_m * np.cos(np.pi * r / 2.0))
    return (1.0 - np.sin(np.pi * z / 2.0) + a * (1.0 + rho_r)) / (2.0 * (1.0 + a))


@pytest.mark.parametrize("resolution", [(41, 41, 41), NON_CUBIC])
def test_marschner_lobb_matches_the_formula(resolution):
    vol = make_phantom("marschner_lobb", resolution)
    expected = marschner_lobb_reference(*mesh(resolution))
    np.testing.assert_allclose(vol.data, expected, rtol=0, atol=1e-6)


def test_marschner_lobb_range_and_closed_form_points():
    data = marschner_lobb().data
    assert data.min() >= 0.0 and data.max() <= 1.0
    # x = y = 0: rho_r(0) = cos(12 pi) = 1
    assert data[40, 20, 20] == pytest.approx(0.2, abs=1e-7)  # z = +1: (0 + 0.5) / 2.5
    assert data[0, 20, 20] == pytest.approx(1.0, abs=1e-7)  # z = -1: (2 + 0.5) / 2.5, the max
    assert data[20, 20, 20] == pytest.approx(0.6, abs=1e-7)  # z = 0: (1 + 0.5) / 2.5
    assert data.max() == pytest.approx(1.0, abs=1e-7)
    # r = 1 (x = 1, y = 0): cos(pi / 2) = 0, rho_r = 1; z = 1 gives 0.2 again
    assert data[40, 20, 40] == pytest.approx(0.2, abs=1e-7)
    f = phantoms.marschner_lobb_field
    # the minimum 0: z = 1 and rho_r = -1, i.e. cos(pi r / 2) = 11/12
    r_min = 2.0 / np.pi * np.arccos(11.0 / 12.0)
    assert float(f(r_min, 0.0, 1.0)) == pytest.approx(0.0, abs=1e-12)
    assert float(f(0.0, r_min, 1.0)) == pytest.approx(0.0, abs=1e-12)


def test_marschner_lobb_z_dependence_is_on_axis_0():
    data = make_phantom("marschner_lobb", NON_CUBIC).data
    # the 1 - sin(pi z / 2) term: the mean over each z slice falls strictly with z (axis 0)
    assert np.all(np.diff(data.mean(axis=(1, 2))) < 0)
    # and rho(z) + rho(-z) does not depend on z at all
    total = data.astype(np.float64) + data[::-1]
    np.testing.assert_allclose(total, np.broadcast_to(total[:1], total.shape), atol=1e-6)


# ----------------------------------------------------------------------------- shells


def test_shells_peak_at_their_radii_and_vanish_between():
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(50, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    peaks = []
    for radius, peak in zip(phantoms.SHELL_RADII, phantoms.SHELL_PEAKS):
        p = radius * directions
        np.testing.assert_allclose(shells_field(*p.T), peak, atol=1e-6)
        # a peak: lower just inside and just outside
        assert np.all(shells_field(*(p * 1.05).T) < peak)
        assert np.all(shells_field(*(p * 0.95).T) < peak)
        peaks.append(peak)
    assert len(set(peaks)) == 3
    for r in [0.0, 0.425, 0.675, 1.0, np.sqrt(3.0)]:  # centre, midway, outside
        p = r * directions
        assert np.all(shells_field(*p.T) < 0.012)


def test_shell_radius_lands_on_every_axis():
    resolution = (11, 21, 41)  # all contain 0 and 0.8 exactly
    data = make_phantom("shells", resolution).data
    nx, ny, nz = resolution
    cx, cy, cz = index_of(0.0, nx), index_of(0.0, ny), index_of(0.0, nz)
    assert data[cz, cy, index_of(0.8, nx)] == pytest.approx(0.9, abs=1e-5)
    assert data[cz, index_of(-0.8, ny), cx] == pytest.approx(0.9, abs=1e-5)
    assert data[index_of(0.8, nz), cy, cx] == pytest.approx(0.9, abs=1e-5)
    assert data[cz, index_of(0.7, ny), cx] < 0.05  # between 0.55 and 0.8 on a 0.1 grid
    assert data[cz, cy, cx] < 1e-6


# ----------------------------------------------------------------------------- Shepp-Logan


def inside_outer(x, y, z):
    return (x / 0.69) ** 2 + (y / 0.92) ** 2 + (z / 0.81) ** 2 <= 1.0


def test_shepp_logan_background_zero_and_outer_contains_the_rest():
    res = (49, 61, 55)
    data = shepp_logan(res).data
    x, y, z = mesh(res)
    outer = inside_outer(x, y, z)
    assert np.all(data[~outer] == 0.0)
    assert np.all(data[outer & (data == 0)] == 0)  # ventricles are 0 too, but inside
    # each inner ellipsoid's extreme points (centre +- semi-axis along its rotated axes) lie
    # inside the outer one
    for row in phantoms.SHEPP_LOGAN_ELLIPSOIDS[1:]:
        rot = phantoms._euler_zxz(*row[7:10])
        for axis_ in range(3):
            for sign in (-1, 1):
                p = row[4:7] + sign * row[1 + axis_] * rot[axis_]
                assert inside_outer(*p)


def test_shepp_logan_values_and_axis_extents():
    assert float(shepp_logan_field(0.0, 0.0, 0.0)) == pytest.approx(0.2)  # brain: 1 - 0.8
    assert float(shepp_logan_field(0.0, 0.9, 0.0)) == pytest.approx(1.0)  # skull
    assert float(shepp_logan_field(0.22, 0.0, 0.0)) == pytest.approx(0.0)  # ventricle
    assert float(shepp_logan_field(0.0, 0.35, -0.15)) == pytest.approx(0.3)  # ellipsoid 5
    assert float(shepp_logan_field(0.0, 0.0, 0.9)) == 0.0
    # the head is longest along y (0.92), then z (0.81), then x (0.69): check on each axis
    res = (81, 101, 91)
    data = shepp_logan(res).data
    for ax_data, ax_len, n in [(2, 0.69, 81), (1, 0.92, 101), (0, 0.81, 91)]:
        others = tuple(a for a in range(3) if a != ax_data)
        profile = data.max(axis=others)
        coords = axis(n)[profile > 0]
        assert coords.max() <= ax_len + 1e-9
        assert coords.max() > ax_len - 2.0 / (n - 1) - 1e-9
        assert coords.min() == pytest.approx(-coords.max())


def test_shepp_logan_mirror_symmetry_above_the_ventricles():
    res = (64, 64, 65)
    data = shepp_logan(res).data
    z = axis(65)
    upper = z > 0.31  # above every ellipsoid except the outer two, which are symmetric in x
    assert upper.sum() > 10
    np.testing.assert_array_equal(data[upper], data[upper][:, :, ::-1])
    # the full phantom is not x-symmetric (ventricles of different sizes)
    assert not np.array_equal(data, data[:, :, ::-1])


def test_shepp_logan_generator_matches_field_exactly_in_float32():
    res = (33, 34, 35)
    x, y, z = (a.astype(np.float32) for a in mesh(res))
    np.testing.assert_array_equal(shepp_logan(res).data, shepp_logan_field(x, y, z))


# ----------------------------------------------------------------------------- machined part


@pytest.mark.parametrize(
    "point, value",
    [
        ((0.0, 0.3, 0.0), 0.5),  # aluminium body
        ((0.75, 0.0, -0.2), 0.5),  # +x end, below the step
        ((0.75, 0.0, 0.25), 0.0),  # step cut on the +x top
        ((-0.3, 0.0, 0.25), 0.5),  # full height on the -x side
        ((-0.75, 0.0, 0.3), 0.0),  # chamfer on the -x top edge
        ((-0.75, 0.0, -0.3), 0.5),  # no chamfer at the bottom
        ((0.55, 0.0, 0.0), 0.0),  # through-hole
        ((0.55, 0.0, -0.3), 0.0),
        ((-0.42, 0.25, 0.2), 0.0),  # blind bore
        ((-0.42, 0.25, -0.2), 0.5),  # below the blind bore
        ((-0.6, 0.0, -0.15), 0.0),  # cross bore
        ((-0.05, 0.1, 0.0), 0.9),  # steel insert
        ((-0.05, 0.0, 0.0), 0.0),  # its bore
        ((0.0, 0.7, 0.0), 0.0),  # air beyond y
        ((0.0, 0.0, 0.5), 0.0),  # air beyond z
        ((0.9, 0.0, 0.0), 0.0),  # air beyond x
    ],
)
def test_machined_part_features(point, value):
    assert float(machined_part_field(*point, edge=0.0)) == value
    assert float(machined_part_field(*point, edge=0.005)) == pytest.approx(value, abs=1e-3)


def test_machined_part_extent_per_axis():
    # the block is 1.6 x 1.0 x 0.7: check each extent lands on its own axis
    data = machined_part(NON_CUBIC).data
    for ax_data, half, n in [(2, 0.8, 20), (1, 0.5, 30), (0, 0.35, 40)]:
        others = tuple(a for a in range(3) if a != ax_data)
        profile = data.max(axis=others)
        coords = axis(n)
        spacing = 2.0 / (n - 1)
        solid = coords[profile > 0.25]
        assert solid.max() == pytest.approx(half, abs=spacing)
        assert solid.min() == pytest.approx(-half, abs=spacing)
        assert np.all(profile[np.abs(coords) > half + 0.15] < 0.01)


def test_machined_part_edges_are_smooth_and_values_bounded():
    data = machined_part(64).data
    assert data.max() <= 0.9 + 1e-6
    # the tanh edge: some intermediate values, but not a blur of the whole part
    mid = (data > 0.05) & (data < 0.45)
    assert 0 < mid.mean() < 0.1


def test_machined_part_noise_is_deterministic():
    a = machined_part(24, noise=0.02, seed=3).data
    b = make_phantom("machined_part", 24, noise=0.02, seed=3).data
    c = machined_part(24, noise=0.02, seed=4).data
    clean = machined_part(24).data
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.min() >= 0.0 and a.max() <= 1.0
    assert 0.005 < np.std(a - clean) < 0.03
    with pytest.raises(InputError):
        machined_part(8, noise=-1.0)
