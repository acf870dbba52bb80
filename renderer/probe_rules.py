"""The probe rules: when a red and green probe pair gives the depth task a sure answer, judged
on what is displayed. Every command that shows probes applies these and only these
(``render``, ``stimulus``, ``place-probes``, ``plan``, ``prepare``, ``run``); the numbers are
stated in docs/scene-format.md.

- **in view**: each probe's silhouette lies inside both eyes' images, in front of the eyes;
- **embedded**: the probe's centre, and at least ``EMBEDDED_SHARE`` of its volume, lie in
  material: classified opacity per reference step of the transfer function (its own
  ``opacity_unit_distance``, not the scene's ray step) above ``MATERIAL_OPACITY``, on the kept
  side of every cut. The volume share is that of ``BALL_POINTS``, a regular lattice filling the
  ball. Being judged at the reference step, the verdict does not depend on the ray step;
- **separation**: centres at most ``MAX_SEPARATION`` of the volume width apart (the paper's
  rule; the width is the volume's largest extent on the display);
- **not tied on screen**: the on-screen disparity (right minus left image position) of each
  probe's silhouette centroid, from the exact projection of the sphere (the centre of the
  ellipse its tangent cone cuts from the screen plane: the centroid of the pixels it covers,
  without their quantisation), differs between the far and the near probe by at least
  ``TIE_THRESHOLD_ARCMIN`` as seen from the viewing distance, in the direction of the depth
  truth. Reported in pixels and arc minutes;
- **apart on screen**: in each eye the projected centres are at least ``OVERLAP_GAP`` times
  the two projected radii summed apart;
- **occlusion consistent**: the probes are painted at full colour in every condition, so what
  lies in front of them must let them show: over at least ``1 - OCCLUDED_SHARE`` of the
  probe's disc, in each eye, the opacity accumulated from the eye to the sphere is at most
  ``OCCLUSION_OPACITY``. The disc is sampled by the rays of ``DISC_POINTS`` (a lattice over
  the tangent cone's cross-section), each marched in float64 at half a voxel with the transfer
  function's opacity corrected from its reference step. Placements that break it are refused.

:func:`measure_probes` gives every measured number (recorded in ``render.json``);
:meth:`ProbeMeasures.problems` the refusals, one line each naming the probe, the rule and the
number.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from renderer.camera import EYES, StereoCamera, probe_depth_truth
from renderer.march import PROBE_NAMES
from renderer.reference import trilinear
from renderer.render import PreparedVolume, cut_planes_world, probe_spheres, view_placement
from renderer.scene import Scene
from renderer.transfer import TransferFunction
from thaumatrope.errors import InputError

#: Material: classified opacity per reference step above this (non-zero, past float rounding).
MATERIAL_OPACITY = 1e-3
#: Least share of the probe's volume (of ``BALL_POINTS``) that lies in material.
EMBEDDED_SHARE = 0.75
#: The paper's bound on the distance of the probe centres, as a fraction of the volume width.
MAX_SEPARATION = 0.05
#: Least on-screen disparity difference of the probes, arc minutes at the viewing distance.
#: Stereoacuity of normal adults is 20-60 arcsec (Titmus and Randot put the normal limit at 60);
#: twice that leaves a margin for naive viewers, a translucent surround and a short viewing time.
#: On the default display (345 mm over 1024 pixels at 600 mm) it is 1.04 pixels.
TIE_THRESHOLD_ARCMIN = 2.0
#: The probes overlap on screen when their projected centres are closer than this many
#: projected radii summed (1: the discs touch).
OVERLAP_GAP = 1.0
#: Most accumulated opacity in front of a point of a probe's disc for it to count as seen.
OCCLUSION_OPACITY = 0.5
#: Largest share of a probe's disc (in either eye) allowed behind more than ``OCCLUSION_OPACITY``.
OCCLUDED_SHARE = 0.25
#: Sample spacing of the occlusion march, in voxels (of the smallest spacing).
MARCH_VOXELS = 0.5
#: Samples the march evaluates at once (memory: a few tens of bytes each).
MARCH_CHUNK = 1 << 18


def _lattice_points(cells: int, dims: int) -> np.ndarray:
    """Centres of a ``cells``-per-axis lattice over ``[-1, 1]^dims`` that lie inside the unit ball."""
    axis = (np.arange(cells) + 0.5) / cells * 2.0 - 1.0
    grid = np.stack(np.meshgrid(*[axis] * dims, indexing="ij"), axis=-1).reshape(-1, dims)
    return grid[np.linalg.norm(grid, axis=1) < 1.0]


#: The ball's volume sample (unit radius): 8 lattice cells per axis, 280 points inside.
BALL_POINTS = _lattice_points(8, 3)
#: The disc's sample (unit radius): 9 lattice cells per axis, 69 points inside.
DISC_POINTS = _lattice_points(9, 2)


@dataclass(frozen=True)
class ProbeView:
    """What the rules look at: the windowed volume placed in the world, its classification at the
    reference step, its cuts, the probe spheres and the stereo camera."""

    values: np.ndarray  # float32 (nz, ny, nx), windowed to [0, 1]
    texture_to_world: np.ndarray  # (4, 4)
    transfer: TransferFunction
    reference_step_mm: float  # the length the transfer function's opacities are given for
    voxel_mm: float  # the smallest voxel spacing on the display
    cut_planes: np.ndarray  # (k, 4) world, n.x + w > 0 removed
    probes: np.ndarray  # (2, 4) world centre and radius, red then green
    camera: StereoCamera

    @property
    def width_mm(self) -> float:
        """The volume width: the largest edge of its box on the display."""
        return float(np.linalg.norm(self.texture_to_world[:3, :3], axis=0).max())

    @cached_property
    def world_to_texture(self) -> np.ndarray:
        """Inverse of :attr:`texture_to_world`."""
        return np.linalg.inv(self.texture_to_world)


def probe_view(scene: Scene, prepared: PreparedVolume) -> ProbeView:
    """The scene's probes as ``march_inputs`` places them, with what the rules need of the volume."""
    rotation, texture_to_world, scale = view_placement(scene, prepared.volume)
    voxel_mm = float(prepared.volume.spacing.min()) * scale
    return ProbeView(
        values=prepared.values,
        texture_to_world=texture_to_world,
        transfer=scene.transfer,
        reference_step_mm=scene.opacity_unit_distance * voxel_mm,
        voxel_mm=voxel_mm,
        cut_planes=cut_planes_world(scene, rotation, texture_to_world),
        probes=probe_spheres(scene, texture_to_world),
        camera=scene.camera,
    )


def material_opacity(view: ProbeView, world: np.ndarray) -> np.ndarray:
    """Opacity per reference step of the displayed material at world points ``(k, 3)``: 0 outside
    the volume box and on the removed side of a cut."""
    w2t = view.world_to_texture
    texture = world @ w2t[:3, :3].T + w2t[:3, 3]
    inside = np.all((texture >= 0) & (texture <= 1), axis=1)
    for plane in view.cut_planes:
        inside &= world @ plane[:3] + plane[3] <= 0
    alpha = np.zeros(len(world))
    if np.any(inside):
        alpha[inside] = view.transfer.opacity(trilinear(view.values, texture[inside]))
    return alpha


def embedded_shares(view: ProbeView, centres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Per centre ``(k, 3)``: the material opacity at the centre, and the share of the ball's
    points in material (0 where the centre is not in material)."""
    centre = material_opacity(view, centres)
    share = np.zeros(len(centres))
    idx = np.flatnonzero(centre > MATERIAL_OPACITY)  # the share only matters where the centre is in material
    if idx.size:
        points = (centres[idx, None, :] + radius * BALL_POINTS[None, :, :]).reshape(-1, 3)
        share[idx] = np.mean(material_opacity(view, points).reshape(idx.size, -1) > MATERIAL_OPACITY, axis=1)
    return centre, share


def silhouette_centres(camera: StereoCamera, eye: str, centres: np.ndarray, radius: float) -> np.ndarray:
    """Screen position (mm, x right, y up) of the centre of each sphere's silhouette ``(k, 2)``.

    The tangent cone from the eye, ``((X - E).a)^2 = cos^2(t) |X - E|^2`` with ``a`` the unit
    axis and ``sin t = r / |C - E|``, cuts the screen plane in an ellipse; with
    ``X - E = (u, v, -D)`` its centre solves ``M2 (u, v) = D m`` (``M = a a^T - cos^2(t) I``,
    ``M2`` its upper-left block, ``m`` the first two entries of its last column). NaN for a
    sphere that reaches behind the eye's screen-parallel plane (no ellipse).
    """
    origin = camera.eye_position(eye)
    distance = origin[2] - camera.screen_z_mm
    towards = centres - origin
    length = np.linalg.norm(towards, axis=1)
    axis = towards / length[:, None]
    cos2 = 1.0 - (radius / length) ** 2
    out = np.full((len(centres), 2), np.nan)
    for k in range(len(centres)):
        if -towards[k, 2] <= radius:
            continue
        matrix = np.outer(axis[k], axis[k]) - cos2[k] * np.eye(3)
        out[k] = origin[:2] + distance * np.linalg.solve(matrix[:2, :2], matrix[:2, 2])
    return out


def silhouette_outline(camera: StereoCamera, eye: str, centre: np.ndarray, radius: float, points: int = 16):
    """Screen positions (mm) of ``points`` rays along the sphere's tangent cone ``(points, 2)``."""
    origin = camera.eye_position(eye)
    axis, side, up, tangent = _cone_frame(origin, centre, radius)
    angles = np.arange(points) * 2 * np.pi / points
    directions = axis + tangent * (np.cos(angles)[:, None] * side + np.sin(angles)[:, None] * up)
    scale = (camera.screen_z_mm - origin[2]) / directions[:, 2]
    return origin[:2] + directions[:, :2] * scale[:, None]


def _cone_frame(origin: np.ndarray, centre: np.ndarray, radius: float):
    """Unit axis from the eye to the centre, two unit vectors across it, and the cone's tangent."""
    towards = centre - origin
    length = float(np.linalg.norm(towards))
    axis = towards / length
    side = np.cross(axis, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, axis)
    return axis, side, up, radius / np.sqrt(max(length**2 - radius**2, 1e-12))


def to_pixels(camera: StereoCamera, screen_mm: np.ndarray) -> np.ndarray:
    """Screen positions (mm, ``(..., 2)``) as continuous pixel coordinates (column, row), as
    :meth:`renderer.camera.StereoCamera.project` gives them."""
    column = (screen_mm[..., 0] / camera.screen_width_mm + 0.5) * camera.width_px
    row = (0.5 - screen_mm[..., 1] / camera.screen_height_mm) * camera.height_px
    return np.stack([column, row], axis=-1)


def arcmin_at_viewing_distance(camera: StereoCamera, screen_mm: np.ndarray) -> np.ndarray:
    """The angle an on-screen length subtends at the viewing distance, arc minutes."""
    return np.degrees(np.arctan(np.asarray(screen_mm) / camera.viewing_distance_mm)) * 60.0


def front_opacity(view: ProbeView, origin: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Opacity accumulated from ``origin`` to each world point of ``targets`` ``(k, 3)``: marched in
    float64 at ``MARCH_VOXELS`` voxels or finer, from where the rays can first meet the volume box,
    with the reference-step opacity corrected for the sample spacing."""
    corners = np.array(list(np.ndindex(2, 2, 2)), dtype=np.float64)
    box = corners @ view.texture_to_world[:3, :3].T + view.texture_to_world[:3, 3]
    centre = box.mean(axis=0)
    bound = float(np.linalg.norm(box - centre, axis=1).max())
    towards = targets - origin
    length = np.linalg.norm(towards, axis=1)
    direction = towards / length[:, None]
    start = np.clip(direction @ (centre - origin) - bound, 0.0, length)
    span = length - start
    count = max(1, int(np.ceil(span.max() / (MARCH_VOXELS * view.voxel_mm))))
    spacing = span / count
    log_transmittance = np.zeros(len(targets))
    rays = max(1, MARCH_CHUNK // count)
    for first in range(0, len(targets), rays):  # every sample of a chunk of rays at once
        part = slice(first, first + rays)
        along = start[part, None] + (np.arange(count) + 0.5) * spacing[part, None]
        points = (origin + along[..., None] * direction[part, None, :]).reshape(-1, 3)
        alpha = np.minimum(material_opacity(view, points), 1 - 1e-12).reshape(along.shape)
        log_transmittance[part] = np.log1p(-alpha).sum(axis=1) * spacing[part] / view.reference_step_mm
    return 1.0 - np.exp(log_transmittance)


def disc_front_opacity(view: ProbeView, eye: str, centre: np.ndarray, radius: float) -> np.ndarray:
    """Opacity in front of each of the ``DISC_POINTS`` of the sphere's disc as the eye sees it:
    along the ray through that point of the tangent cone's cross-section, up to the sphere."""
    origin = view.camera.eye_position(eye)
    axis, side, up, tangent = _cone_frame(origin, centre, radius)
    directions = axis + tangent * (DISC_POINTS[:, :1] * side + DISC_POINTS[:, 1:] * up)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    towards = centre - origin
    along = directions @ towards
    hit = along - np.sqrt(np.maximum(along**2 - (towards @ towards - radius**2), 0.0))
    return front_opacity(view, origin, origin + hit[:, None] * directions)


@dataclass
class ProbeMeasures:
    """Every number the probe rules judge, for one placed pair (see the module docstring)."""

    camera: StereoCamera
    width_mm: float
    centre_opacity: dict[str, float]
    embedded_share: dict[str, float]
    separation: float  # fraction of the volume width
    in_view: dict[str, bool]  # "red left", ...
    centroid_px: dict[str, list[float] | None]  # "red left": (column, row) of the silhouette centre
    disparity_px: dict[str, float | None]  # per probe, right minus left
    nearer: str
    disparity_difference_px: float | None  # far probe's minus near probe's (the truth's direction)
    disparity_difference_arcmin: float | None
    screen_gap: dict[str, float]  # per eye, in projected radii summed
    occluded_share: dict[str, float] | None  # "red left": share of the disc behind more than the level
    material_checked: bool = True

    def record(self) -> dict:
        """The measures as JSON-ready values (``render.json`` ``probe_rules``)."""
        return {
            "material_checked": self.material_checked,
            "centre_opacity": self.centre_opacity if self.material_checked else None,
            "embedded_share": self.embedded_share if self.material_checked else None,
            "separation_of_width": self.separation,
            "in_view": self.in_view,
            "silhouette_centroid_px": self.centroid_px,
            "disparity_px": self.disparity_px,
            "nearer": self.nearer,
            "disparity_difference_px": self.disparity_difference_px,
            "disparity_difference_arcmin": self.disparity_difference_arcmin,
            "screen_gap": self.screen_gap,
            "occluded_share": self.occluded_share,
            "thresholds": {
                "material_opacity": MATERIAL_OPACITY,
                "embedded_share": EMBEDDED_SHARE,
                "max_separation": MAX_SEPARATION,
                "tie_arcmin": TIE_THRESHOLD_ARCMIN,
                "overlap_gap": OVERLAP_GAP,
                "occlusion_opacity": OCCLUSION_OPACITY,
                "occluded_share": OCCLUDED_SHARE,
            },
        }

    def problems(self) -> list[str]:
        """One line per broken rule and probe (or pair): the probe, the rule, the measured number, the fix."""
        lines = []
        for key, seen in self.in_view.items():
            if not seen:
                name, eye = key.split()
                lines.append(f"{name} probe: in view: its silhouette leaves the {eye} image; move it into view")
        if self.material_checked:
            for name in PROBE_NAMES:
                centre, share = self.centre_opacity[name], self.embedded_share[name]
                if centre <= MATERIAL_OPACITY or share < EMBEDDED_SHARE:
                    lines.append(
                        f"{name} probe: embedded: opacity {centre:.4f} per reference step at its centre, "
                        f"{share:.0%} of its volume in material (centre above {MATERIAL_OPACITY:g} and at least "
                        f"{EMBEDDED_SHARE:.0%} needed); move it into the object"
                    )
        if self.separation > MAX_SEPARATION:
            lines.append(
                f"red and green probes: separation: centres {self.separation:.1%} of the volume width "
                f"({self.separation * self.width_mm:.1f} mm) apart, at most {MAX_SEPARATION:.0%}; move them closer"
            )
        arcmin = self.disparity_difference_arcmin
        if arcmin is not None and not arcmin >= TIE_THRESHOLD_ARCMIN:
            direction = "" if arcmin >= 0 else " (against the depth order)"
            lines.append(
                f"red and green probes: tied on screen: their on-screen disparities differ by "
                f"{self.disparity_difference_px:.2f} px, {arcmin:.2f} arcmin at {self.camera.viewing_distance_mm:g} mm"
                f"{direction}, under {TIE_THRESHOLD_ARCMIN:g} arcmin; move one along the viewing axis"
            )
        for eye, gap in self.screen_gap.items():
            if not gap >= OVERLAP_GAP:
                lines.append(
                    f"red and green probes: apart on screen: in the {eye} eye their centres are {gap:.2f} of their "
                    f"radii summed apart (at least {OVERLAP_GAP:g}); move them apart across the view"
                )
        for key, share in (self.occluded_share or {}).items():
            if share > OCCLUDED_SHARE:
                name, eye = key.split()
                lines.append(
                    f"{name} probe: occlusion: in the {eye} eye {share:.0%} of its disc lies behind more than "
                    f"{OCCLUSION_OPACITY:g} opacity (at most {OCCLUDED_SHARE:.0%}), yet it is painted over that "
                    "material; move it nearer the viewer or out from behind it"
                )
        return lines


def measure_probes(view: ProbeView, material: bool = True) -> ProbeMeasures:
    """Every number of the rules for the two probes of ``view``; ``material=False`` leaves out the
    rules that read the volume's material (embedded, occlusion: a stand-in's material is not the scan's)."""
    camera = view.camera
    centres, radius = view.probes[:, :3], float(view.probes[0, 3])
    width = view.width_mm
    if material:
        centre_alpha, shares = embedded_shares(view, centres, radius)
    else:
        centre_alpha, shares = np.zeros(2), np.zeros(2)
    in_view, centroid_px, screen = {}, {}, {}
    for eye in EYES:
        screen[eye] = silhouette_centres(camera, eye, centres, radius)
        for index, name in enumerate(PROBE_NAMES):
            key = f"{name} {eye}"
            if np.isnan(screen[eye][index, 0]):
                in_view[key], centroid_px[key] = False, None
                continue
            outline = to_pixels(camera, silhouette_outline(camera, eye, centres[index], radius))
            in_view[key] = bool(
                np.all((outline >= 0) & (outline <= [camera.width_px, camera.height_px]))
            )
            centroid_px[key] = to_pixels(camera, screen[eye][index]).tolist()
    disparity_mm = screen["right"][:, 0] - screen["left"][:, 0]
    pixel_mm = camera.screen_width_mm / camera.width_px
    disparity_px = {
        name: None if np.isnan(d) else float(d / pixel_mm) for name, d in zip(PROBE_NAMES, disparity_mm)
    }
    truth = probe_depth_truth(camera, centres[0], centres[1])
    if np.any(np.isnan(disparity_mm)):
        difference_px = difference_arcmin = None
    else:
        far, near = (0, 1) if truth["nearer"] == "green" else (1, 0)
        difference_mm = 0.0 if truth["nearer"] == "tie" else disparity_mm[far] - disparity_mm[near]  # no order: tied
        difference_px = float(difference_mm / pixel_mm)
        difference_arcmin = float(arcmin_at_viewing_distance(camera, difference_mm))
    gaps = {eye: float(screen_gap_radii(camera, eye, centres[0], centres[1], radius)) for eye in EYES}
    occluded = None
    if material:
        occluded = {}
        for name, centre in zip(PROBE_NAMES, centres):
            for eye in EYES:
                if in_view[f"{name} {eye}"]:
                    opacity = disc_front_opacity(view, eye, centre, radius)
                    occluded[f"{name} {eye}"] = float(np.mean(opacity > OCCLUSION_OPACITY))
    return ProbeMeasures(
        camera=camera,
        width_mm=width,
        centre_opacity=dict(zip(PROBE_NAMES, map(float, centre_alpha))),
        embedded_share=dict(zip(PROBE_NAMES, map(float, shares))),
        separation=float(np.linalg.norm(centres[0] - centres[1]) / width),
        in_view=in_view,
        centroid_px=centroid_px,
        disparity_px=disparity_px,
        nearer=truth["nearer"],
        disparity_difference_px=difference_px,
        disparity_difference_arcmin=difference_arcmin,
        screen_gap=gaps,
        occluded_share=occluded,
        material_checked=material,
    )


def screen_gap_radii(
    camera: StereoCamera, eye: str, first: np.ndarray, second: np.ndarray, radius: float
) -> np.ndarray:
    """Distance of two spheres' projected centres on the screen, in projected radii summed
    (broadcasts over points ``(..., 3)``)."""
    origin = camera.eye_position(eye)
    depth_to_screen = origin[2] - camera.screen_z_mm

    def projected(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        scale = depth_to_screen / (origin[2] - points[..., 2])
        return origin[:2] + (points[..., :2] - origin[:2]) * scale[..., None], radius * scale

    (a, ra), (b, rb) = projected(np.asarray(first)), projected(np.asarray(second))
    return np.linalg.norm(a - b, axis=-1) / (ra + rb)


def probe_problems(view: ProbeView, material: bool = True) -> list[str]:
    """The broken rules of the view's probe pair, one line each; empty when it passes (or has no pair)."""
    if view.probes.shape[0] != 2:
        return []
    return measure_probes(view, material).problems()


def scene_probe_problems(scene: Scene, prepared: PreparedVolume, material: bool = True) -> list[str]:
    """:func:`probe_problems` of a scene as it is displayed (at its camera's size)."""
    if scene.probes is None:
        return []
    return probe_problems(probe_view(scene, prepared), material)


def check_scene_probes(scene: Scene, prepared: PreparedVolume, where: str) -> ProbeMeasures | None:
    """Raise one :class:`InputError` listing every broken probe rule of the scene; else its
    measures (None without probes)."""
    if scene.probes is None:
        return None
    measures = measure_probes(probe_view(scene, prepared))
    if problems := measures.problems():
        raise InputError(f"{where}: [probes]: {problems_summary(problems)}; {place_probes_hint(where)}")
    return measures


def problems_summary(problems: list[str]) -> str:
    """``"2 probe problems: ...; ..."``."""
    return f"{len(problems)} probe problem{'s' if len(problems) > 1 else ''}: " + "; ".join(problems)


def place_probes_hint(scene_file: str) -> str:
    """The command that finds a placement passing every rule."""
    return f"`thaumatrope place-probes {scene_file} --red-nearer` (or --green-nearer) finds a placement that passes"
