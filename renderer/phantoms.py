"""Procedural analytic phantoms: the embedded default volumes (no download needed).

Each phantom is an analytic function ``<name>_field(x, y, z)`` of continuous normalised
coordinates in ``[-1, 1]^3`` with values in ``[0, 1]``; the generators sample it on a lattice
and return a float32 :class:`~renderer.volume.Volume`.

Sampling convention (all phantoms): *vertex-centred*. Along an axis with ``N`` samples,
sample ``i`` sits at ``x_i = -1 + 2 i / (N - 1)``, so the lattice includes both ends -1 and
+1 (the standard convention of the 41^3 Marschner-Lobb lattice). A resolution is an int
(a cube) or ``(nx, ny, nz)``; the domain stays ``[-1, 1]^3`` either way, so a non-cubic
resolution only changes the per-axis spacing and the object keeps its proportions.

Geometry: normalised coordinate ``u`` is at ``u * PHANTOM_SIZE_MM / 2`` mm, so the first and
last sample centres on every axis are ``PHANTOM_SIZE_MM`` (100 mm) apart at any resolution:
``spacing = PHANTOM_SIZE_MM / (N - 1)`` and the origin (voxel 0) is at -50 mm. Note that
``Volume.extent_mm`` counts ``N`` cells of that spacing, i.e. ``100 * N / (N - 1)`` mm.

>>> vol = make_phantom("marschner_lobb")
>>> vol.shape_xyz, vol.data.dtype.name, float(vol.spacing[0])
((41, 41, 41), 'float32', 2.5)
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from numbers import Integral

import numpy as np

from renderer.volume import Volume, affine_from_spacing
from thaumatrope.errors import InputError

PHANTOM_SIZE_MM = 100.0
"""Distance in mm between the first and last sample on every axis (the span of [-1, 1])."""

DEFAULT_RESOLUTION = 128
MARSCHNER_LOBB_RESOLUTION = 41

# ----------------------------------------------------------------------------- lattice


def parse_resolution(resolution: int | Sequence[int]) -> tuple[int, int, int]:
    """Normalise a resolution (an int, or ``(nx, ny, nz)``) to ``(nx, ny, nz)``, each >= 2.

    >>> parse_resolution(8), parse_resolution((20, 30, 40))
    ((8, 8, 8), (20, 30, 40))
    """
    if isinstance(resolution, (Integral, np.integer)) and not isinstance(resolution, bool):
        dims = (int(resolution),) * 3
    else:
        try:
            items = tuple(resolution)  # type: ignore[arg-type]
        except TypeError:
            raise InputError(
                f"phantom resolution must be an int or (nx, ny, nz), got {resolution!r}"
            ) from None
        if len(items) != 3 or not all(
            isinstance(n, (Integral, np.integer)) and not isinstance(n, bool) for n in items
        ):
            raise InputError(
                f"phantom resolution must be an int or three ints (nx, ny, nz), got {resolution!r}"
            )
        dims = tuple(int(n) for n in items)
    if min(dims) < 2:
        raise InputError(f"phantom resolution must be at least 2 on every axis, got {dims}")
    return dims  # type: ignore[return-value]


def lattice_axes(resolution: int | Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample coordinates ``(x, y, z)`` (float64, 1D) of the vertex-centred lattice.

    ``x[i] = -1 + 2 i / (nx - 1)``; computed as ``(2 i - (n - 1)) / (n - 1)`` so the lattice is
    exactly symmetric (``x[::-1] == -x``).

    >>> x, y, z = lattice_axes((3, 5, 2))
    >>> x.tolist(), y.tolist(), z.tolist()
    ([-1.0, 0.0, 1.0], [-1.0, -0.5, 0.0, 0.5, 1.0], [-1.0, 1.0])
    """
    nx, ny, nz = parse_resolution(resolution)
    return tuple(  # type: ignore[return-value]
        (2.0 * np.arange(n) - (n - 1)) / (n - 1) for n in (nx, ny, nz)
    )


def _grid(
    resolution: int | Sequence[int], dtype: type = np.float64
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lattice coordinates shaped to broadcast to ``(nz, ny, nx)``."""
    x, y, z = lattice_axes(resolution)
    return (
        x.astype(dtype)[None, None, :],
        y.astype(dtype)[None, :, None],
        z.astype(dtype)[:, None, None],
    )


def _volume(data: np.ndarray, name: str) -> Volume:
    nz, ny, nx = data.shape
    spacing = tuple(PHANTOM_SIZE_MM / (n - 1) for n in (nx, ny, nz))
    origin = (-PHANTOM_SIZE_MM / 2.0,) * 3
    out = np.ascontiguousarray(np.clip(data, 0.0, 1.0), dtype=np.float32)
    return Volume(data=out, affine=affine_from_spacing(spacing, origin), name=name)


def _float_inputs(*arrays) -> tuple[np.ndarray, ...]:
    """Arrays as floating point (float32 stays float32, anything else becomes float64)."""
    dtype = np.result_type(*(np.asarray(a) for a in arrays), np.float32)
    if not np.issubdtype(dtype, np.floating):
        dtype = np.float64
    return tuple(np.asarray(a, dtype=dtype) for a in arrays)


# ----------------------------------------------------------------------------- shells

SHELL_RADII = (0.3, 0.55, 0.8)
SHELL_PEAKS = (0.4, 0.6, 0.9)
SHELL_SIGMA = 0.04


def shells_field(x, y, z) -> np.ndarray:
    """Nested translucent spherical shells: a Gaussian radial profile per shell.

    ``sum_k peak_k * exp(-(r - r_k)^2 / (2 sigma^2))`` with radii 0.3, 0.55, 0.8, peaks 0.4,
    0.6, 0.9 and sigma 0.04, so a transfer function can tell the shells apart by value.

    >>> round(float(shells_field(0.0, 0.8, 0.0)), 6), round(float(shells_field(0.0, 0.0, 0.0)), 6)
    (0.9, 0.0)
    """
    x, y, z = _float_inputs(x, y, z)
    r = np.sqrt(x * x + y * y + z * z)
    out = np.zeros(r.shape, dtype=r.dtype)
    inv = 1.0 / (2.0 * SHELL_SIGMA**2)
    for radius, peak in zip(SHELL_RADII, SHELL_PEAKS):
        d = r - radius
        out += peak * np.exp(-inv * d * d)
    return np.minimum(out, 1.0, out=out)


def shells(resolution: int | Sequence[int] = DEFAULT_RESOLUTION) -> Volume:
    """Nested transparent shells, stereo-ambiguous by design (see :func:`shells_field`).

    >>> shells(16).data.shape
    (16, 16, 16)
    """
    return _volume(shells_field(*_grid(resolution, np.float32)), "shells")


# ----------------------------------------------------------------------------- machined part

ALUMINIUM = 0.5
STEEL = 0.9


def _occupancy(sdf: np.ndarray, edge: float) -> np.ndarray:
    """Smooth inside indicator of a signed distance (negative inside)."""
    if edge <= 0.0:
        return (sdf <= 0).astype(sdf.dtype)
    return 0.5 - 0.5 * np.tanh(sdf * (1.0 / edge))


def machined_part_sdfs(x, y, z) -> tuple[np.ndarray, np.ndarray]:
    """Approximate signed distances (negative inside) of the aluminium body and steel insert.

    Body: block ``|x| <= 0.8, |y| <= 0.5, |z| <= 0.35`` with a step cut (``x > 0.3, z > 0.1``
    removed), a 45-degree chamfer along the ``x = -0.8, z = 0.35`` edge, a through-hole along z
    at ``(0.55, 0)`` (r 0.12), two blind bores from the top at ``(-0.42, +-0.25)`` (r 0.08, down
    to z = 0), a blind cross bore along x from the ``x = -0.8`` face at ``(y, z) = (0, -0.15)``
    (r 0.06, to x = -0.35), and a seat for the insert. Insert: a steel bushing along z at
    ``(-0.05, 0)``, outer r 0.16, bore r 0.06, full block height.

    >>> body, insert = machined_part_sdfs(0.0, 0.3, 0.0)
    >>> bool(body < 0), bool(insert > 0)
    (True, True)
    """
    x, y, z = _float_inputs(x, y, z)
    block = np.maximum(np.maximum(np.abs(x) - 0.8, np.abs(y) - 0.5), np.abs(z) - 0.35)
    step = np.minimum(x - 0.3, z - 0.1)  # keep where x <= 0.3 or z <= 0.1
    chamfer = (z - x - 0.95) * np.sqrt(0.5)  # keep where z - x <= 0.95
    through = np.hypot(x - 0.55, y) - 0.12
    bore_a = np.maximum(np.hypot(x + 0.42, y - 0.25) - 0.08, -z)
    bore_b = np.maximum(np.hypot(x + 0.42, y + 0.25) - 0.08, -z)
    cross = np.maximum(np.hypot(y, z + 0.15) - 0.06, x + 0.35)
    insert_r = np.hypot(x + 0.05, y)
    seat = insert_r - 0.16
    body = np.maximum(block, step)
    body = np.maximum(body, chamfer)
    for hole in (through, bore_a, bore_b, cross, seat):
        body = np.maximum(body, -hole)
    insert = np.maximum(np.maximum(seat, np.abs(z) - 0.35), 0.06 - insert_r)
    return body, insert


def machined_part_field(x, y, z, edge: float = 0.01) -> np.ndarray:
    """CT-like machined part: aluminium (0.5) with a steel insert (0.9) in air (0).

    Surfaces are smoothed by ``0.5 - 0.5 tanh(d / edge)`` of the signed distance ``d``
    (``edge = 0`` gives hard edges). Geometry in :func:`machined_part_sdfs`.

    >>> [round(float(machined_part_field(*p)), 3) for p in [(0, 0.3, 0), (-0.05, 0.1, 0), (0.55, 0, 0)]]
    [0.5, 0.9, 0.0]
    """
    body, insert = machined_part_sdfs(x, y, z)
    out = ALUMINIUM * _occupancy(body, edge)
    out += STEEL * _occupancy(insert, edge)
    return out


def machined_part(
    resolution: int | Sequence[int] = DEFAULT_RESOLUTION, *, noise: float = 0.0, seed: int = 0
) -> Volume:
    """The machined part sampled with a tanh edge of about one voxel, plus optional noise.

    The edge parameter is half the coarsest normalised spacing, so the 10-90 % rise spans about
    one voxel. ``noise`` > 0 adds seeded Gaussian noise of that standard deviation (then clips
    to [0, 1]); the same ``seed`` and resolution always give the same volume.

    >>> vol = machined_part((24, 16, 12), noise=0.01, seed=1)
    >>> vol.data.shape, bool(np.array_equal(vol.data, machined_part((24, 16, 12), noise=0.01, seed=1).data))
    ((12, 16, 24), True)
    """
    dims = parse_resolution(resolution)
    edge = 1.0 / (min(dims) - 1)
    data = machined_part_field(*_grid(dims, np.float32), edge=edge)
    if noise < 0 or not np.isfinite(noise):
        raise InputError(f"machined_part: noise must be a finite value >= 0, got {noise!r}")
    if noise > 0:
        rng = np.random.default_rng(seed)
        data += np.float32(noise) * rng.standard_normal(data.shape, dtype=np.float32)
    return _volume(data, "machined_part")


# ----------------------------------------------------------------------------- Shepp-Logan

# Toft's modified 3D Shepp-Logan (higher contrast), as in phantom3d.m and many libraries:
# intensity A, semi-axes a, b, c, centre x0, y0, z0, Euler angles phi, theta, psi (degrees).
SHEPP_LOGAN_ELLIPSOIDS = np.array(
    [
        [1.0, 0.6900, 0.920, 0.810, 0.00, 0.0000, 0.00, 0.0, 0.0, 0.0],
        [-0.8, 0.6624, 0.874, 0.780, 0.00, -0.0184, 0.00, 0.0, 0.0, 0.0],
        [-0.2, 0.1100, 0.310, 0.220, 0.22, 0.0000, 0.00, -18.0, 0.0, 10.0],
        [-0.2, 0.1600, 0.410, 0.280, -0.22, 0.0000, 0.00, 18.0, 0.0, 10.0],
        [0.1, 0.2100, 0.250, 0.410, 0.00, 0.3500, -0.15, 0.0, 0.0, 0.0],
        [0.1, 0.0460, 0.046, 0.050, 0.00, 0.1000, 0.25, 0.0, 0.0, 0.0],
        [0.1, 0.0460, 0.046, 0.050, 0.00, -0.1000, 0.25, 0.0, 0.0, 0.0],
        [0.1, 0.0460, 0.023, 0.050, -0.08, -0.6050, 0.00, 0.0, 0.0, 0.0],
        [0.1, 0.0230, 0.023, 0.020, 0.00, -0.6060, 0.00, 0.0, 0.0, 0.0],
        [0.1, 0.0230, 0.046, 0.020, 0.06, -0.6050, 0.00, 0.0, 0.0, 0.0],
    ]
)
# The modified intensities sum to values in [0, 1] (skull 1, brain 0.2, ventricles 0,
# small features 0.3); the rescale maps this fixed range, not the data's, so it is the
# same at every resolution.
SHEPP_LOGAN_RANGE = (0.0, 1.0)


def _euler_zxz(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation whose rows are the ellipsoid axes in world coordinates (phantom3d.m's)."""
    cf, sf = np.cos(np.radians(phi)), np.sin(np.radians(phi))
    ct, st = np.cos(np.radians(theta)), np.sin(np.radians(theta))
    cp, sp = np.cos(np.radians(psi)), np.sin(np.radians(psi))
    return np.array(
        [
            [cp * cf - ct * sf * sp, cp * sf + ct * cf * sp, sp * st],
            [-sp * cf - ct * sf * cp, -sp * sf + ct * cf * cp, cp * st],
            [st * sf, -st * cf, ct],
        ]
    )


def _inside_ellipsoid(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``q <= 1`` for offsets from the centre; zero matrix terms are skipped so broadcast
    1D axes stay low-dimensional for axis-aligned ellipsoids."""
    dtype = np.result_type(dx, dy, dz)
    rot = _euler_zxz(*row[7:10]).astype(dtype)
    semi = row[1:4].astype(dtype)
    q = None
    for axis in range(3):
        u = None
        for coeff, d in zip(rot[axis], (dx, dy, dz)):
            if abs(coeff) > 1e-15:
                term = coeff * d
                u = term if u is None else u + term
        u = u / semi[axis]
        q = u * u if q is None else q + u * u
    return q <= 1.0


def shepp_logan_field(x, y, z) -> np.ndarray:
    """3D Shepp-Logan head phantom (Toft's modified contrast), rescaled to [0, 1].

    Sum of the intensities of the ellipsoids containing the point (boundary included). Each
    ellipsoid is rotated about its own centre; unlike phantom3d.m, which subtracts the centre
    after rotating the grid, so its two tilted ventricles sit slightly off +-0.22.

    >>> [round(float(shepp_logan_field(*p)), 3) for p in [(0, 0.9, 0), (0, 0, 0), (0.22, 0, 0), (0.8, 0, 0)]]
    [1.0, 0.2, 0.0, 0.0]
    """
    x, y, z = _float_inputs(x, y, z)
    shape = np.broadcast_shapes(x.shape, y.shape, z.shape)
    out = np.zeros(shape, dtype=np.float64)  # sums in float64, like the generator
    centre = SHEPP_LOGAN_ELLIPSOIDS[:, 4:7].astype(x.dtype)
    for row, (x0, y0, z0) in zip(SHEPP_LOGAN_ELLIPSOIDS, centre):
        out += row[0] * _inside_ellipsoid(x - x0, y - y0, z - z0, row)
    lo, hi = SHEPP_LOGAN_RANGE
    return np.clip((out - lo) / (hi - lo), 0.0, 1.0).astype(x.dtype, copy=False)


def shepp_logan(resolution: int | Sequence[int] = DEFAULT_RESOLUTION) -> Volume:
    """The Shepp-Logan head sampled on the lattice (each ellipsoid only in its bounding box).

    >>> vol = shepp_logan(33)
    >>> float(vol.data[16, 16, 16]) == float(np.float32(0.2)), float(vol.data[0, 0, 0])
    (True, 0.0)
    """
    axes = [a.astype(np.float32) for a in lattice_axes(resolution)]
    data = np.zeros((axes[2].size, axes[1].size, axes[0].size), dtype=np.float64)
    for row in SHEPP_LOGAN_ELLIPSOIDS:
        rot = _euler_zxz(*row[7:10])
        half = np.sqrt(((row[1:4, None] * rot) ** 2).sum(axis=0)) + 1e-6  # per world axis
        ranges = []
        for coords, centre, h in zip(axes, row[4:7], half):
            lo = np.searchsorted(coords, centre - h, side="left")
            hi = np.searchsorted(coords, centre + h, side="right")
            ranges.append(slice(int(lo), int(hi)))
        sx, sy, sz = ranges
        if any(s.stop <= s.start for s in ranges):
            continue
        inside = _inside_ellipsoid(
            (axes[0][sx] - np.float32(row[4]))[None, None, :],
            (axes[1][sy] - np.float32(row[5]))[None, :, None],
            (axes[2][sz] - np.float32(row[6]))[:, None, None],
            row,
        )
        data[sz, sy, sx] += row[0] * inside
    lo, hi = SHEPP_LOGAN_RANGE
    data -= lo
    data /= hi - lo
    return _volume(data, "shepp_logan")


# ----------------------------------------------------------------------------- Marschner-Lobb

ML_FM = 6.0
ML_ALPHA = 0.25


def _marschner_lobb_parts(r: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norm = 2.0 * (1.0 + ML_ALPHA)
    rho_r = np.cos(2.0 * np.pi * ML_FM * np.cos(np.pi * r / 2.0))
    return (1.0 - np.sin(np.pi * z / 2.0)) / norm, ML_ALPHA * (1.0 + rho_r) / norm


def marschner_lobb_field(x, y, z) -> np.ndarray:
    """Marschner-Lobb test signal (f_M = 6, a = 0.25), range [0, 1].

    ``rho = (1 - sin(pi z / 2) + a (1 + rho_r(sqrt(x^2 + y^2)))) / (2 (1 + a))``,
    ``rho_r(r) = cos(2 pi f_M cos(pi r / 2))``.

    >>> round(float(marschner_lobb_field(0.0, 0.0, 1.0)), 12), round(float(marschner_lobb_field(0.0, 0.0, -1.0)), 12)
    (0.2, 1.0)
    """
    x, y, z = _float_inputs(x, y, z)
    zt, rt = _marschner_lobb_parts(np.sqrt(x * x + y * y), z)
    return zt + rt


def marschner_lobb(resolution: int | Sequence[int] = MARSCHNER_LOBB_RESOLUTION) -> Volume:
    """Marschner-Lobb on the lattice; the standard test uses the default 41^3.

    Evaluated in float64 (the radial part is 2D, the z part 1D), then stored as float32.

    >>> vol = marschner_lobb()
    >>> vol.data.shape, round(float(vol.data[-1, 20, 20]), 6)
    ((41, 41, 41), 0.2)
    """
    x, y, z = _grid(resolution, np.float64)
    zt, rt = _marschner_lobb_parts(np.sqrt(x * x + y * y), z)
    return _volume(zt.astype(np.float32) + rt.astype(np.float32), "marschner_lobb")


# ----------------------------------------------------------------------------- registry

PHANTOMS: dict[str, Callable[..., Volume]] = {
    "shells": shells,
    "machined_part": machined_part,
    "shepp_logan": shepp_logan,
    "marschner_lobb": marschner_lobb,
}
"""Phantom generators by name; each takes a resolution (and its own keyword options)."""

FIELDS: dict[str, Callable[..., np.ndarray]] = {
    "shells": shells_field,
    "machined_part": machined_part_field,
    "shepp_logan": shepp_logan_field,
    "marschner_lobb": marschner_lobb_field,
}
"""The analytic function of each phantom, on normalised coordinates in [-1, 1]."""


def make_phantom(
    name: str, resolution: int | Sequence[int] | None = None, **options
) -> Volume:
    """Generate phantom ``name``; ``resolution=None`` uses its default (41 for
    marschner_lobb, 128 for the others). ``options`` go to the generator (e.g.
    ``noise``/``seed`` for machined_part). Unknown names and resolutions < 2 raise InputError.

    >>> make_phantom("shells", (8, 6, 4)).data.shape
    (4, 6, 8)
    >>> make_phantom("teapot")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    thaumatrope.errors.InputError: unknown phantom 'teapot'; known phantoms: shells, machined_part, ...
    """
    key = name.strip().lower().replace("-", "_") if isinstance(name, str) else None
    if key not in PHANTOMS:
        raise InputError(f"unknown phantom {name!r}; known phantoms: {', '.join(PHANTOMS)}")
    generator = PHANTOMS[key]
    if resolution is None:
        resolution = MARSCHNER_LOBB_RESOLUTION if key == "marschner_lobb" else DEFAULT_RESOLUTION
    try:
        inspect.signature(generator).bind(resolution, **options)
    except TypeError as exc:  # an option the generator does not take
        raise InputError(f"phantom {key!r}: {exc}") from None
    return generator(resolution, **options)
