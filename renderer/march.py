"""Everything one ray march needs, as plain arrays: shared by the GPU caster and the reference.

The scene layer (``renderer.scene``) turns a scene file into :class:`MarchInputs`; the GLSL
caster (``renderer.raycast``) and the float64 NumPy reference (``renderer.reference``) both
consume it, so they integrate the same classification along the same rays.

Coordinates: *texture* coordinates ``p`` in ``[0, 1]^3`` (voxel ``i`` has its centre at
``(i + 0.5) / n``), *world* coordinates in display millimetres (see ``renderer.camera``).
Samples lie on a grid anchored at the ray's entry into the volume box:
``t_k = t_box + (k + offset) * step``. Without jitter the offset is 0.5 for post-classification
(each sample stands for the segment around it: the midpoint rule) and 0 for pre-integration
(segments run between samples, from the box face on); with jitter it is a seeded per-pixel
value in [0, 1). A sample counts when it lies inside the box (up to ``END_TOLERANCE`` steps
past the end, so that rounding never drops the last one), outside every cut, and in front of
the nearer probe.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_cdt

from renderer.transfer import visible_value_ranges
from thaumatrope.errors import InputError

#: Edge of an empty-space-skipping brick, in voxels; ``COARSE_BRICK_SIZE`` from steps of ``COARSE_STEP`` voxels on.
BRICK_SIZE = 4
COARSE_BRICK_SIZE = 8
COARSE_STEP = 2.0
#: Fraction of a step by which a sample may pass the ray's end and still count.
END_TOLERANCE = 1e-3
#: Cutting planes the shader takes (``cut_planes[4]`` in ``raycast.frag.glsl``).
MAX_CUTS = 4

#: The two probes, in the order of ``MarchInputs.probes`` and of the probe ids (1, 2) painted into a stimulus.
PROBE_NAMES = ("red", "green")
PROBE_COLOURS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class CuePass:
    """A second classification marched along the content's samples (the thaumatrope's additional
    cue): it shares the content's volume, sampling, cuts and empty space, and has no probes."""

    classification: np.ndarray  # shaped as the content's: (N, 4) or (N, N, 4)
    light_occlusion: np.ndarray | None = None  # its own light volume, present exactly when the content's is


@dataclass(frozen=True)
class MarchInputs:
    """One fully specified emission-absorption march (see module docstring)."""

    values: np.ndarray  # float32 (nz, ny, nx), windowed to [0, 1]
    texture_to_world: np.ndarray  # (4, 4)
    step_mm: float  # sample distance in world units
    classification: np.ndarray  # (N, 4) post-classified or (N, N, 4) pre-integrated
    preintegrated: bool
    occupancy: np.ndarray  # uint8 (bz, by, bx): 1 where a brick can be visible
    brick_size: int = BRICK_SIZE  # voxels per brick edge of ``occupancy``
    termination_opacity: float = 0.99
    light_occlusion: np.ndarray | None = None  # float32 (nz, ny, nx), 0 = fully lit
    light_offset: np.ndarray = field(
        default_factory=lambda: np.zeros(3)
    )  # texture xyz: a sample at p reads the light at p + this
    ambient: float = 0.35
    diffuse: float = 0.65
    cut_planes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # n.x + w > 0 removed
    probes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # centre xyz, radius (world)
    jitter_seed: int | None = None
    cue: CuePass | None = None  # marched with the content by ``GpuRayCaster.render_with_cue``

    @property
    def world_to_texture(self) -> np.ndarray:
        """Inverse of :attr:`texture_to_world`."""
        return np.linalg.inv(self.texture_to_world)

    @property
    def grid_offset(self) -> float:
        """Sample offset within a step when there is no jitter (see module docstring)."""
        return 0.0 if self.preintegrated else 0.5

    @property
    def max_steps(self) -> int:
        """Upper bound on samples per ray: the box's edge lengths summed, over the step, plus slack."""
        edges = np.linalg.norm(self.texture_to_world[:3, :3], axis=0).sum()  # bounds any chord of the box
        return int(np.ceil(edges / self.step_mm)) + 4


def rotation_matrix(azimuth_deg: float, elevation_deg: float, roll_deg: float) -> np.ndarray:
    """View rotation: roll about z, then elevation about x, then azimuth about y (degrees)."""
    az, el, ro = np.radians([azimuth_deg, elevation_deg, roll_deg])
    ry = np.array([[np.cos(az), 0, np.sin(az)], [0, 1, 0], [-np.sin(az), 0, np.cos(az)]])
    rx = np.array([[1, 0, 0], [0, np.cos(el), -np.sin(el)], [0, np.sin(el), np.cos(el)]])
    rz = np.array([[np.cos(ro), -np.sin(ro), 0], [np.sin(ro), np.cos(ro), 0], [0, 0, 1]])
    return ry @ rx @ rz


def placement(
    affine: np.ndarray,
    shape_xyz: tuple[int, int, int],
    rotation: np.ndarray,
    display_width_mm: float,
) -> tuple[np.ndarray, float]:
    """Texture-to-world matrix and the physical-to-display scale.

    The volume's physical geometry (spacing and orientation from ``affine``) is kept; its
    centre goes to the world origin, it is rotated by ``rotation`` and scaled so that its
    largest physical extent spans ``display_width_mm`` on the display.
    """
    dims = np.asarray(shape_xyz, dtype=np.float64)
    linear = affine[:3, :3]
    extent = np.linalg.norm(linear, axis=0) * dims
    scale = display_width_mm / float(extent.max())
    texture_to_index = np.eye(4)
    texture_to_index[:3, :3] = np.diag(dims)
    texture_to_index[:3, 3] = -0.5
    centre = affine @ np.append((dims - 1) / 2.0, 1.0)
    to_centre = np.eye(4)
    to_centre[:3, 3] = -centre[:3]
    world = np.eye(4)
    world[:3, :3] = scale * rotation
    return world @ to_centre @ affine @ texture_to_index, scale


def brick_size_for(step_voxels: float) -> int:
    """The brick edge for a sample step: ``BRICK_SIZE``, or ``COARSE_BRICK_SIZE`` at coarse steps.

    A visible brick costs one test (a texel fetch and a box exit) before its samples; from
    2-voxel steps on a 4-voxel brick holds one or two samples, and 8-voxel bricks measured
    15-32% faster (Engine, Marschner-Lobb at 512x384, steps 2 and 4). At finer steps the
    4-voxel bricks' tighter fit wins (8 was 4% slower on the Engine at 1024x768, step 0.5).
    """
    return COARSE_BRICK_SIZE if step_voxels >= COARSE_STEP else BRICK_SIZE


def coarser_ranges(lows: np.ndarray, highs: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-brick value ranges for bricks ``factor`` times larger, from the finer ones.

    A coarse brick's samples touch exactly the voxels its fine bricks' samples touch, so its
    range is the least of their lows and the greatest of their highs.
    """
    if factor == 1:
        return lows, highs
    pads = [(0, (-n) % factor) for n in lows.shape]
    return _block_reduce(np.pad(lows, pads, mode="edge"), factor, np.min), _block_reduce(
        np.pad(highs, pads, mode="edge"), factor, np.max
    )


def brick_value_ranges(values: np.ndarray, brick: int = BRICK_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Min and max per brick over the voxels trilinear sampling inside it can touch.

    Bricks are laid on the trilinear cells: brick ``b`` spans voxel coordinates ``[b*B, (b+1)*B]``
    (voxel centres, see :func:`brick_bounds`), so its samples interpolate voxels ``b*B`` to
    ``(b+1)*B``: ``B + 1`` voxels a side, hence the one-voxel dilation towards higher indices
    before the reduction. (Bricks cut between voxel centres would need ``B + 2``.)
    """
    lo = hi = values
    for axis in range(3):
        lo = _extend_up(lo, axis, np.minimum)
        hi = _extend_up(hi, axis, np.maximum)
    return _block_reduce(lo, brick, np.min), _block_reduce(hi, brick, np.max)


def brick_bounds(first: np.ndarray, last: np.ndarray, brick: int, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Texture-space box ``(low, high)`` of the bricks ``first`` to ``last`` (x, y, z indices).

    Brick ``b`` spans voxel coordinates ``[b*B, (b+1)*B]``, texture ``[(b*B + 0.5) / n, ((b+1)*B + 0.5) / n]``;
    the first brick reaches down to the box face at 0 and the last up to 1, where clamped
    sampling sees the outer voxels. ``raycast.frag.glsl``'s ``bricks_exit`` is the same box.
    """
    first, last = np.asarray(first), np.asarray(last)
    low = np.where(first <= 0, 0.0, (first * brick + 0.5) / dims)
    high = np.minimum(((last + 1) * brick + 0.5) / dims, 1.0)
    return low, high


def _extend_up(a: np.ndarray, axis: int, op) -> np.ndarray:
    """``op`` of each voxel and its neighbour at the next index along ``axis`` (the last kept)."""
    padded = np.pad(a, [(0, 1) if i == axis else (0, 0) for i in range(3)], mode="edge")
    n = a.shape[axis]
    return op(np.take(padded, np.arange(n), axis=axis), np.take(padded, np.arange(1, n + 1), axis=axis))


def _block_reduce(a: np.ndarray, brick: int, op) -> np.ndarray:
    pads = [(0, (-s) % brick) for s in a.shape]
    a = np.pad(a, pads, mode="edge")
    nz, ny, nx = (s // brick for s in a.shape)
    return op(a.reshape(nz, brick, ny, brick, nx, brick), axis=(1, 3, 5))


def occupancy_grid(brick_lows: np.ndarray, brick_highs: np.ndarray, classification: np.ndarray) -> np.ndarray:
    """1 for bricks whose value range meets non-zero opacity, else 0 (uint8)."""
    if classification.ndim == 3:  # pre-integrated: opacity of a constant segment, the diagonal
        opacity = np.diagonal(classification[..., 3]).copy()
    else:
        opacity = classification[:, 3]
    return visible_value_ranges(opacity, brick_lows, brick_highs).astype(np.uint8)


#: Largest empty-cube half-side :func:`octant_distances` looks for: cubes of up to 18 bricks
#: (a reach of 16, cubes of up to 34, measured no faster on the benchmark scans, and its
#: distance transform of the padded grid costs twice as much).
MAX_EMPTY_REACH = 8


def octant_distances(occupancy: np.ndarray) -> np.ndarray:
    """Per ray octant and brick, the side of a large empty cube ahead; 0 for a visible brick.

    A ray whose direction has signs ``s`` (octant ``(s_x < 0) + 2 (s_y < 0) + 4 (s_z < 0)``) only
    moves forward, so from brick ``b`` it may jump to the exit of an empty cube that has ``b``
    as its corner and extends along ``s``: the anisotropic Chebyshev distance map of Deakin and
    Knackstedt (Computational Visual Media, 2020), which jumps about twice as far as the cube
    centred on ``b``. The cube of side ``2r + 1`` is centred on ``b + r s``, so it is empty
    exactly when the chessboard distance from there to the nearest visible brick exceeds ``r``
    (``r`` up to ``MAX_EMPTY_REACH``); the cube of side ``2r + 2`` is empty when the eight odd
    cubes it is the union of are. The side stored is the largest empty cube's, up to
    ``2 * MAX_EMPTY_REACH + 2``. Beyond the grid there is nothing to see. Returned as
    ``(bz, by, 2 * bx, 4)`` uint8 (an RGBA texture twice the grid's width, not eight times, so
    that it fits wherever the volume does): octant ``o`` in channel ``o % 4`` of columns
    ``(o // 4) * bx`` to ``(o // 4 + 1) * bx - 1``.
    """
    reach = MAX_EMPTY_REACH
    nz, ny, nx = occupancy.shape
    if not np.any(occupancy):
        return np.full((nz, ny, 2 * nx, 4), 2 * reach + 2, dtype=np.uint8)
    empty = np.pad(occupancy == 0, reach, constant_values=True)
    distance = np.minimum(distance_transform_cdt(empty, metric="chessboard"), reach + 1).astype(np.uint8)
    octants = []
    for octant in range(8):
        signs = [-1 if octant & bit else 1 for bit in (4, 2, 1)]  # z, y, x
        count = np.zeros((nz, ny, nx), dtype=np.uint8)  # radii 0.. whose cube is empty (a run: monotone)
        for r in range(reach + 1):
            centres = distance[
                tuple(slice(reach + r * sign, reach + r * sign + n) for sign, n in zip(signs, (nz, ny, nx)))
            ]
            grows = centres > r
            if not grows.any():
                break
            count += grows
        # The cube of side 2m is the union of the 8 cubes of side 2m - 1 at b + e s, e in {0, 1}^3:
        # empty when every one of them is. Past the grid's forward faces every cube is empty.
        ahead = np.pad(count, [(1, 0) if sign < 0 else (0, 1) for sign in signs], constant_values=reach + 1)
        corners = [ahead[tuple(slice(step, step + n) if sign > 0 else slice(1 - step, 1 - step + n)
                               for step, sign, n in zip(steps, signs, (nz, ny, nx)))]
                   for steps in np.ndindex(2, 2, 2)]
        even = 2 * np.minimum.reduce(corners).astype(np.int16)
        octants.append(np.maximum(np.where(count > 0, 2 * count.astype(np.int16) - 1, 0), even).astype(np.uint8))
    return np.concatenate([np.stack(octants[:4], axis=-1), np.stack(octants[4:], axis=-1)], axis=2)


def proxy_box(inputs: MarchInputs) -> tuple[np.ndarray, np.ndarray] | None:
    """Texture-space box ``(low, high)`` around every visible brick and every probe sphere.

    A ray that misses it meets only transparent samples and no probe, so its pixel stays clear:
    the caster rasterises this box instead of the whole screen. Padded by a voxel, so that
    float32 rounding at its silhouette never drops a ray that grazes a visible brick. None
    when nothing can be seen.
    """
    nz, ny, nx = inputs.values.shape
    dims = np.array([nx, ny, nz], dtype=np.float64)
    lows, highs = [], []
    visible = np.argwhere(inputs.occupancy)[:, ::-1]  # (x, y, z) brick indices
    if len(visible):
        low, high = brick_bounds(visible.min(axis=0), visible.max(axis=0), inputs.brick_size, dims)
        lows.append(low - 1.0 / dims)
        highs.append(high + 1.0 / dims)
    if len(inputs.probes):
        to_texture = inputs.world_to_texture
        centres = inputs.probes[:, :3] @ to_texture[:3, :3].T + to_texture[:3, 3]
        # A world sphere of radius r spans r * |row i| along texture axis i.
        reach = inputs.probes[:, 3:4] * np.linalg.norm(to_texture[:3, :3], axis=1)
        lows.append((centres - reach).min(axis=0) - 1.0 / dims)
        highs.append((centres + reach).max(axis=0) + 1.0 / dims)
    if not lows:
        return None
    return np.min(lows, axis=0), np.max(highs, axis=0)


def check_inputs(inputs: MarchInputs) -> None:
    """Fail with one clear line on inputs no march can use."""
    if not inputs.step_mm > 0 or not np.isfinite(inputs.step_mm):
        raise InputError(f"step must be a positive finite length, got {inputs.step_mm}")
    if not 0 < inputs.termination_opacity <= 1:
        raise InputError(f"early termination opacity must lie in (0, 1], got {inputs.termination_opacity}")
    if inputs.probes.shape[0] > 2:
        raise InputError("at most two probes (red, green)")
    expected = tuple(-(-n // inputs.brick_size) for n in inputs.values.shape)
    if inputs.occupancy.shape != expected:
        raise ValueError(
            f"occupancy {inputs.occupancy.shape} does not match "
            f"bricks of {inputs.brick_size} over {inputs.values.shape}"
        )
    if inputs.cut_planes.shape[0] > MAX_CUTS:
        raise InputError(f"at most {MAX_CUTS} cutting planes, got {inputs.cut_planes.shape[0]}")
    cue = inputs.cue
    if cue is not None:
        content_kind = (inputs.classification.ndim, inputs.light_occlusion is None)
        if (cue.classification.ndim, cue.light_occlusion is None) != content_kind:
            raise ValueError("the cue pass must be classified (post or pre-integrated) and lit as the content is")
