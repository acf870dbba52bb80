"""Placing the two depth probes as the paper did, and checking a placement.

Sec. 4.1: the probes sit inside the volume, not on a feature, less than 5% of the volume's
width apart, and both are visible. "Inside" is read as embedded in the object: along the ray
from each eye some material lies in front of the probe and some behind it.

:func:`probe_problems` is what ``render``, ``stimulus`` and ``plan`` refuse: probes tied in
depth (disparity difference under ``TIE_THRESHOLD_ARCMIN``), in empty space, hidden from an
eye, or overlapping on screen. :func:`suggest_probes` (``place-probes``) searches a lattice of
candidates over the volume systematically, scores them, and returns the best pair that
passes those checks, with why the others were rejected. Visibility is the transmittance from
each eye to the probe, marched in float64 with the renderer's classification.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import distance_transform_edt

from renderer.camera import StereoCamera
from renderer.march import PROBE_NAMES, MarchInputs
from renderer.reference import trilinear
from renderer.render import HIDDEN_PROBE_VISIBILITY, PreparedVolume, march_inputs
from renderer.scene import Scene
from thaumatrope.errors import InputError

#: The paper's bound on the probe distance, as a fraction of the volume width.
MAX_SEPARATION = 0.05
#: Material at a probe centre must be more transparent than this per step ("not on a feature").
FEATURE_OPACITY = 0.02
#: A probe counts as embedded in the object when at least this opacity lies in front of it
#: and behind it along the cyclopean ray.
EMBEDDED_OPACITY = 0.03


def step_opacity(inputs: MarchInputs, values: np.ndarray) -> np.ndarray:
    """Opacity of one step (``inputs.step_mm``) of material with the given windowed values."""
    table = inputs.classification[:, 3] if not inputs.preintegrated else np.diagonal(inputs.classification[..., 3])
    size = table.shape[0]
    return np.interp(np.clip(values * size - 0.5, 0, size - 1), np.arange(size), table)


def transmittance_to(inputs: MarchInputs, eye: np.ndarray, targets: np.ndarray, samples: int = 400) -> np.ndarray:
    """Fraction of light from each world point ``targets`` (k, 3) that reaches ``eye``."""
    w2t = inputs.world_to_texture
    transmittance = np.ones(len(targets))
    lengths = np.linalg.norm(targets - eye, axis=1) / samples
    for k in range(samples):
        points = eye + ((k + 0.5) / samples) * (targets - eye)
        p = points @ w2t[:3, :3].T + w2t[:3, 3]
        inside = np.all((p >= 0) & (p <= 1), axis=1)
        for plane in inputs.cut_planes:  # material on the removed side does not attenuate
            inside &= points @ plane[:3] + plane[3] <= 0
        if np.any(inside):
            alpha = step_opacity(inputs, trilinear(inputs.values, p[inside]))
            transmittance[inside] *= np.power(1 - np.minimum(alpha, 1 - 1e-12), lengths[inside] / inputs.step_mm)
    return transmittance


@dataclass
class ProbePlacement:
    """The best probe pair a search found, how it scored, and why the other candidates failed."""

    red: np.ndarray  # volume coordinates
    green: np.ndarray
    score: float
    disparity_arcmin: float
    visibility: dict[str, float]  # "red left", ...: transmittance to the front of each probe
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> candidates
    candidates: int = 0
    valid_pairs: int = 0

    def report(self) -> list[str]:
        """Lines that say what was searched, what was chosen and why the rest was not."""
        lines = [
            (
                f"searched {self.candidates} probe centres on a lattice over the volume; "
                f"{self.valid_pairs} valid pairs; best score {self.score:.3f}"
            ),
            f"chosen: disparity difference {self.disparity_arcmin:.2f} arcmin; visibility "
            + ", ".join(f"{k} {v:.2f}" for k, v in self.visibility.items()),
        ]
        lines += [f"rejected: {count} {reason}" for reason, count in self.rejected.items() if count]
        return lines


#: Candidate first probes per axis of the lattice (the region of each axis the search covers).
LATTICE = 14
#: Best first probes whose partners are searched.
FIRST_PROBES = 120


def suggest_probes(
    inputs: MarchInputs,
    camera: StereoCamera,
    red_nearer: bool,
    seed: int = 0,
    separation: tuple[float, float] = (0.03, 0.048),
    min_visibility: float = 0.5,
    region: tuple[float, float] = (0.1, 0.9),
    probe_radius: float = 0.012,
) -> ProbePlacement:
    """The best red and green centres (volume coordinates) that pass :func:`probe_problems`,
    with the paper's conditions: inside the volume, off features, under 5% of its width apart.

    Systematic, not the first random hit: every centre of a lattice over ``region`` (offset
    within a cell by ``seed``: another seed, another lattice) is tested on its own (off a
    feature, material nearby, on screen and visible from both eyes with transmittance at least
    ``min_visibility``) and scored: its least visibility, plus 0.5 when it is embedded
    (material in front and behind along the cyclopean ray, as the paper's "inside"). The
    ``FIRST_PROBES`` best get partners at 26 directions and two distances in ``separation``;
    a pair must be apart on screen and differ in disparity by 1.25 times the tie threshold, and
    scores the lesser of its probes' scores plus up to 0.5 for disparity (full at twice the
    threshold). The best pair that passes :func:`probe_problems` is returned, with a count of
    why the other candidates failed. Raises :class:`InputError` (with those counts) when none does.
    """
    rng = np.random.default_rng(seed)
    t2w, w2t = inputs.texture_to_world, inputs.world_to_texture
    width = _volume_width_world(t2w)
    radius = probe_radius * width
    threshold = TIE_THRESHOLD_ARCMIN
    near_material = _material_distance(inputs)
    rejected: dict[str, int] = {}

    def point_scores(points: np.ndarray, label: str, embedded: bool) -> np.ndarray:
        """Score of each texture point (-1: rejected, counted under ``label``)."""
        world = points @ t2w[:3, :3].T + t2w[:3, 3]
        score = np.full(len(points), -1.0)
        ok = np.all((points > 0.02) & (points < 0.98), axis=1)
        _count(rejected, f"{label} outside the volume", ~ok)
        feature = step_opacity(inputs, trilinear(inputs.values, points)) >= FEATURE_OPACITY
        _count(rejected, f"{label} on a feature (opacity per step >= {FEATURE_OPACITY})", ok & feature)
        ok &= ~feature
        air = near_material(world) > NEIGHBOURHOOD * width
        _count(rejected, f"{label} in empty space", ok & air)
        ok &= ~air
        visibility = np.ones(len(points))
        for eye in ("left", "right"):
            screen = np.array([on_screen(camera, eye, w) for w in world])
            _count(rejected, f"{label} outside the {eye} image", ok & ~screen)
            ok &= screen
            idx = np.flatnonzero(ok)
            if idx.size:
                origin = camera.eye_position(eye)
                towards = (world[idx] - origin) / np.linalg.norm(world[idx] - origin, axis=1, keepdims=True)
                visibility[idx] = np.minimum(
                    visibility[idx], transmittance_to(inputs, origin, world[idx] - radius * towards, samples=200)
                )
        hidden = visibility < min_visibility
        _count(rejected, f"{label} hidden (transmittance under {min_visibility})", ok & hidden)
        ok &= ~hidden
        idx = np.flatnonzero(ok)
        score[idx] = visibility[idx]
        if embedded and idx.size:
            score[idx] += 0.5 * _embedded(inputs, camera, world[idx], width)
        return score

    cell = (region[1] - region[0]) / LATTICE
    axis = region[0] + cell * (np.arange(LATTICE) + rng.uniform(0.0, 1.0, size=(3, 1)))
    first = np.stack(np.meshgrid(*axis, indexing="ij"), axis=-1).reshape(-1, 3)
    first_score = point_scores(first, "first probe:", embedded=True)
    order = np.argsort(-first_score)[:FIRST_PROBES]
    order = order[first_score[order] >= 0]
    directions = np.array([d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)], dtype=np.float64) - 1.0
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    distances = np.linspace(separation[0], separation[1], 2) * width
    offsets = (directions[None, :, :] * distances[:, None, None]).reshape(-1, 3)  # world
    pairs_first = np.repeat(order, len(offsets))
    first_world = first @ t2w[:3, :3].T + t2w[:3, 3]
    second_world = first_world[pairs_first] + np.tile(offsets, (len(order), 1))
    second = second_world @ w2t[:3, :3].T + w2t[:3, 3]
    second_score = point_scores(second, "partner:", embedded=True) if len(second) else np.zeros(0)
    disparity = (
        np.abs(vergence_arcmin(camera, first_world[pairs_first]) - vergence_arcmin(camera, second_world))
        if len(second)
        else np.zeros(0)
    )
    ok = second_score >= 0
    tied = disparity < 1.25 * threshold
    _count(rejected, f"pair: tied in depth (disparity difference under 1.25 x {threshold:.2f} arcmin)", ok & tied)
    ok &= ~tied
    for eye in ("left", "right"):
        apart = np.ones(len(second), dtype=bool)
        idx = np.flatnonzero(ok)
        if idx.size:
            apart[idx] = _screen_gap(camera, eye, first_world[pairs_first[idx]], second_world[idx], radius) > 1.5
        _count(rejected, f"pair: overlapping on screen in the {eye} eye", ok & ~apart)
        ok &= apart
    pair_score = np.where(
        ok,
        np.minimum(first_score[pairs_first], second_score) + 0.5 * np.minimum(1.0, disparity / (2 * threshold)),
        -1.0,
    )
    valid = int(ok.sum())
    for index in np.argsort(-pair_score)[: min(valid, 50)]:
        a, b = first[pairs_first[index]], second[index]
        a_nearer = first_world[pairs_first[index], 2] > second_world[index, 2]
        red, green = (a, b) if a_nearer == red_nearer else (b, a)
        centres = np.array([t2w[:3, :3] @ c + t2w[:3, 3] for c in (red, green)])
        placed = dataclasses.replace(inputs, probes=np.column_stack([centres, np.full(2, radius)]))
        if failed := probe_problems(placed, camera):
            for line in failed:
                _count(
                    rejected,
                    "pair, exact check: " + line.split(":")[0].replace("red ", "").replace("green ", ""),
                    np.ones(1, dtype=bool),
                )
            continue
        visibility = {
            f"{name} {eye}": disc_visibility(placed, camera, eye, c, radius)
            for name, c in zip(PROBE_NAMES, centres)
            for eye in ("left", "right")
        }
        return ProbePlacement(
            red, green, float(pair_score[index]), float(disparity[index]), visibility, rejected, len(first), valid
        )
    reasons = "; ".join(f"{count} {reason}" for reason, count in rejected.items() if count)
    raise InputError(
        f"no probe placement passes the checks among {len(first)} lattice centres and their partners ({reasons}); "
        "lower --min-visibility, or make the transfer function show more material"
    )


def _count(rejected: dict[str, int], reason: str, failed: np.ndarray) -> None:
    rejected[reason] = rejected.get(reason, 0) + int(np.count_nonzero(failed))


def _material_distance(inputs: MarchInputs, block: int = 4):
    """A function: world points -> a lower bound on their distance to material (per-step
    opacity >= ``MATERIAL_OPACITY``), from a grid ``block`` times coarser (any material voxel
    makes its block material), minus the block's half-diagonal."""
    nz, ny, nx = inputs.values.shape
    material = step_opacity(inputs, inputs.values.ravel()).reshape(inputs.values.shape) >= MATERIAL_OPACITY
    pads = [(0, (-n) % block) for n in material.shape]
    padded = np.pad(material, pads)
    bz, by, bx = (n // block for n in padded.shape)
    coarse = padded.reshape(bz, block, by, block, bx, block).any(axis=(1, 3, 5))
    cell_world = np.linalg.norm(
        inputs.texture_to_world[:3, :3] @ np.diag(block / np.array([nx, ny, nz])), axis=0
    )  # x, y, z
    if not coarse.any():
        return lambda world: np.full(len(world), np.inf)
    distance = distance_transform_edt(~coarse, sampling=cell_world[::-1])
    slack = 0.5 * float(np.linalg.norm(cell_world))
    w2t = inputs.world_to_texture

    def lookup(world: np.ndarray) -> np.ndarray:
        texture = world @ w2t[:3, :3].T + w2t[:3, 3]
        index = np.clip(np.floor(texture * np.array([nx, ny, nz]) / block).astype(int), 0, np.array([bx, by, bz]) - 1)
        return np.maximum(distance[index[:, 2], index[:, 1], index[:, 0]] - slack, 0.0)

    return lookup


def _embedded(inputs: MarchInputs, camera: StereoCamera, points: np.ndarray, width: float) -> np.ndarray:
    """1 where material lies in front of and behind the point along the cyclopean ray, else 0."""
    eye = camera.eye_position("cyclopean")
    in_front = transmittance_to(inputs, eye, points, samples=200)
    direction = (points - eye) / np.linalg.norm(points - eye, axis=1, keepdims=True)
    through = transmittance_to(inputs, eye, points + 2 * width * direction, samples=400)
    behind = 1 - through / np.maximum(in_front, 1e-12)
    return ((in_front <= 1 - EMBEDDED_OPACITY) & (behind >= EMBEDDED_OPACITY)).astype(np.float64)


def _screen_gap(camera: StereoCamera, eye: str, first: np.ndarray, second: np.ndarray, radius: float) -> np.ndarray:
    """Distance of the two probes' projected centres on the screen, in projected diameters."""
    origin = camera.eye_position(eye)
    depth_to_screen = origin[2] - camera.screen_z_mm

    def on_screen(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        scale = depth_to_screen / (origin[2] - points[:, 2])
        return origin[:2] + (points[:, :2] - origin[:2]) * scale[:, None], radius * scale

    (a, ra), (b, rb) = on_screen(first), on_screen(second)
    return np.linalg.norm(a - b, axis=1) / (ra + rb)


def _volume_width_world(texture_to_world: np.ndarray) -> float:
    """Largest edge of the volume box in world units."""
    return float(np.linalg.norm(texture_to_world[:3, :3], axis=0).max())


# --- checks every command that shows probes runs (render, stimulus, plan) --------------------

#: Least disparity difference between the probes, arc minutes. Stereoacuity of normal adults
#: is 20-60 arcsec (Titmus and Randot norms put the normal limit at 60); twice that limit
#: leaves a margin for naive viewers, a translucent surround and a short viewing time, and is
#: about one pixel of the default display (345 mm over 1024 pixels at 600 mm: 1.93 arcmin),
#: so that the difference reaches the screen (probes are drawn without antialiasing).
TIE_THRESHOLD_ARCMIN = 2.0
#: A probe's neighbourhood: a ball of this fraction of the volume width (the paper's bound on the
#: probe distance), in which some material must lie.
NEIGHBOURHOOD = 0.05
#: Material: a voxel whose opacity per ray step is at least this.
MATERIAL_OPACITY = 0.01
#: The probes overlap on screen when their projected centres are closer than this many
#: projected radii summed (1: the discs touch).
OVERLAP_GAP = 1.0


def vergence_arcmin(camera: StereoCamera, points: np.ndarray) -> np.ndarray:
    """Angle between the two eyes' lines of sight to each world point ``(k, 3)``, arc minutes.

    The difference of two points' angles is their relative (angular) disparity.
    """
    points = np.atleast_2d(points)
    to_left = points - camera.eye_position("left")
    to_right = points - camera.eye_position("right")
    cosine = np.sum(to_left * to_right, axis=1) / (np.linalg.norm(to_left, axis=1) * np.linalg.norm(to_right, axis=1))
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))) * 60.0


def material_within(inputs: MarchInputs, centre_world: np.ndarray, radius_world: float) -> float:
    """Largest per-step opacity of the voxels whose cells reach within ``radius_world`` of the point
    (centre nearer than the radius plus half the cell's diagonal: on a coarse volume a ball
    smaller than a cell may hold no voxel centre at all)."""
    nz, ny, nx = inputs.values.shape
    t2w = inputs.texture_to_world[:3, :3]
    centre = inputs.world_to_texture[:3, :3] @ centre_world + inputs.world_to_texture[:3, 3]
    half_cell = 0.5 * float(np.linalg.norm(t2w @ (1.0 / np.array([nx, ny, nz]))))
    reach = (radius_world + half_cell) * np.linalg.norm(np.linalg.inv(t2w), axis=1)  # texture half-extent per axis
    ranges = []
    for axis, n in zip(range(3), (nx, ny, nz)):
        low = int(np.clip(np.floor((centre[axis] - reach[axis]) * n - 0.5), 0, n - 1))
        high = int(np.clip(np.ceil((centre[axis] + reach[axis]) * n - 0.5), 0, n - 1))
        ranges.append(np.arange(low, high + 1))
    if any(r.size == 0 for r in ranges):
        return 0.0
    ix, iy, iz = np.meshgrid(*ranges, indexing="ij")
    texture = np.stack([(ix + 0.5) / nx, (iy + 0.5) / ny, (iz + 0.5) / nz], axis=-1).reshape(-1, 3)
    inside = (
        np.linalg.norm((texture - centre) @ t2w.T, axis=1) <= radius_world + half_cell
    )  # cells that reach into the ball
    if not np.any(inside):
        return 0.0
    values = inputs.values[iz.ravel()[inside], iy.ravel()[inside], ix.ravel()[inside]]
    return float(step_opacity(inputs, values).max())


def disc_visibility(
    inputs: MarchInputs, camera: StereoCamera, eye: str, centre_world: np.ndarray, radius_world: float
) -> float:
    """Best transmittance from the eye to the front of a probe sphere: its centre's front point
    and six points at 0.7 of its radius around it."""
    eye_position = camera.eye_position(eye)
    axis = centre_world - eye_position
    axis /= np.linalg.norm(axis)
    side = np.cross(axis, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, axis)
    angles = np.arange(6) * np.pi / 3
    offsets = np.concatenate(
        [[np.zeros(3)], 0.7 * radius_world * (np.cos(angles)[:, None] * side + np.sin(angles)[:, None] * up)]
    )
    front = (
        centre_world
        + offsets
        - axis * radius_world * np.sqrt(1 - np.sum(offsets**2, axis=1, keepdims=True) / radius_world**2)
    )
    return float(transmittance_to(inputs, eye_position, front).max())


def on_screen(camera: StereoCamera, eye: str, point_world: np.ndarray) -> bool:
    """Whether the point projects into the eye's image."""
    column, row = camera.project(point_world, eye)
    return bool(
        0 <= column < camera.width_px and 0 <= row < camera.height_px and point_world[2] < camera.eye_position(eye)[2]
    )


def probe_problems(inputs: MarchInputs, camera: StereoCamera) -> list[str]:
    """What makes the depth task of a placed probe pair unanswerable, one line each (naming the
    probe and the fix); empty when there is nothing. ``inputs`` holds the probes (centres and
    radius, world) and the content's classification.

    - tied: their disparities differ by less than ``TIE_THRESHOLD_ARCMIN`` at the viewing distance;
    - in empty space: no material (per-step opacity >= ``MATERIAL_OPACITY``) within
      ``NEIGHBOURHOOD`` of the volume width, so there is no transparency to resolve;
    - hidden from an eye: off its image, or no point of its disc with transmittance
      ``renderer.render.HIDDEN_PROBE_VISIBILITY`` (the renderer's hidden-probe warning);
    - overlapping on screen in an eye.
    """
    if inputs.probes.shape[0] != 2:
        return []
    problems = []
    centres, radius = inputs.probes[:, :3], float(inputs.probes[0, 3])
    width = _volume_width_world(inputs.texture_to_world)
    disparity = abs(float(np.diff(vergence_arcmin(camera, centres))[0]))
    threshold = TIE_THRESHOLD_ARCMIN
    if disparity < threshold:
        problems.append(
            f"red and green probes are tied in depth: their disparities differ by {disparity:.2f} arcmin, under the "
            f"{threshold:.2f} arcmin a viewer resolves at {camera.viewing_distance_mm:g} mm; "
            "move one along the viewing "
            f"axis (about {threshold / max(disparity, 1e-9):.1f} times their depth difference)"
        )
    for name, centre in zip(PROBE_NAMES, centres):
        if material_within(inputs, centre, NEIGHBOURHOOD * width) < MATERIAL_OPACITY:
            problems.append(
                f"{name} probe lies in empty space: no material within {NEIGHBOURHOOD * width:.1f} mm "
                f"({NEIGHBOURHOOD:.0%} of the volume width), "
                "so there is no transparency to judge; move it into the object"
            )
    for name, centre in zip(PROBE_NAMES, centres):
        for eye in ("left", "right"):
            if not on_screen(camera, eye, centre):
                problems.append(
                    f"{name} probe is hidden from the {eye} eye: it lies outside the image; move it into view"
                )
                continue
            visibility = disc_visibility(inputs, camera, eye, centre, radius)
            if visibility < HIDDEN_PROBE_VISIBILITY:
                problems.append(
                    f"{name} probe is hidden from the {eye} eye: "
                    f"at most {visibility:.2f} of it shows through the material "
                    f"in front (at least {HIDDEN_PROBE_VISIBILITY} needed); move it nearer the viewer"
                )
    for eye in ("left", "right"):
        gap = float(_screen_gap(camera, eye, centres[:1], centres[1:], radius)[0])
        if gap < OVERLAP_GAP:
            problems.append(
                f"red and green probes overlap on screen in the {eye} "
                f"eye (centres {gap:.2f} of their radii summed apart); "
                f"move them apart across the view"
            )
    return problems


def scene_probe_problems(scene: Scene, prepared: PreparedVolume) -> list[str]:
    """:func:`probe_problems` of a scene as it would be rendered (the content's classification)."""
    if scene.probes is None:
        return []
    unshaded = dataclasses.replace(
        scene, shading=dataclasses.replace(scene.shading, enabled=False)
    )  # the light is not needed
    return probe_problems(march_inputs(unshaded, prepared), scene.camera)


def check_scene_probes(scene: Scene, prepared: PreparedVolume, where: str) -> None:
    """Raise one :class:`InputError` listing every problem of the scene's probe placement."""
    problems = scene_probe_problems(scene, prepared)
    if problems:
        count = f"{len(problems)} probe problem{'s' if len(problems) > 1 else ''}"
        raise InputError(f"{where}: [probes]: {count}: " + "; ".join(problems) + f"; {place_probes_hint(where)}")


def place_probes_hint(scene_file: str) -> str:
    """The command that finds a placement passing every check."""
    return f"`thaumatrope place-probes {scene_file} --red-nearer` (or --green-nearer) finds a placement that passes"
