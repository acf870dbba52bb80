"""Placing the two depth probes as the paper did (``place-probes``).

Sec. 4.1: the probes are embedded in the volume, placed without regard to its features, less
than 5% of the volume's width apart, and both visible. :func:`suggest_probes` searches a
lattice of candidates over the volume systematically, scores them, and returns the best pair
that passes every rule of :mod:`renderer.probe_rules` (the rules every command applies), with
why the other candidates were rejected.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from renderer.camera import EYES
from renderer.probe_rules import (
    EMBEDDED_SHARE,
    MATERIAL_OPACITY,
    MAX_SEPARATION,
    TIE_THRESHOLD_ARCMIN,
    ProbeMeasures,
    ProbeView,
    arcmin_at_viewing_distance,
    embedded_shares,
    front_opacity,
    measure_probes,
    screen_gap_radii,
)
from thaumatrope.errors import InputError


@dataclass
class ProbePlacement:
    """The best probe pair a search found, how it scored, and why the other candidates failed."""

    red: np.ndarray  # volume coordinates
    green: np.ndarray
    score: float
    measures: ProbeMeasures
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> candidates
    candidates: int = 0
    valid_pairs: int = 0

    def report(self) -> list[str]:
        """Lines that say what was searched, what was chosen and why the rest was not."""
        m = self.measures
        lines = [
            (
                f"searched {self.candidates} probe centres on a lattice over the volume; "
                f"{self.valid_pairs} valid pairs; best score {self.score:.3f}"
            ),
            (
                f"chosen: on-screen disparity difference {m.disparity_difference_px:.2f} px, "
                f"{m.disparity_difference_arcmin:.2f} arcmin; {m.separation:.1%} of the width apart; in material "
                + ", ".join(f"{k} {v:.0%}" for k, v in m.embedded_share.items())
                + "; disc occluded "
                + ", ".join(f"{k} {v:.0%}" for k, v in (m.occluded_share or {}).items())
            ),
        ]
        lines += [f"rejected: {count} {reason}" for reason, count in self.rejected.items() if count]
        return lines


#: The searches, in order, each only where the one before found no pair: candidate first probes
#: per axis of the lattice (over the region of each axis the search covers), and whether hidden
#: candidates are moved towards the viewer (dense material: only its front skin shows a probe).
SEARCHES = ((14, False), (14, True), (28, True))
#: Best first probes whose partners are searched.
FIRST_PROBES = 120
#: Best pairs given the exact check of every rule, in order, until one passes.
EXACT_CHECKS = 200


def suggest_probes(
    view: ProbeView,
    red_nearer: bool,
    seed: int = 0,
    separation: tuple[float, float] = (0.03, 0.048),
    min_visibility: float = 0.5,
    region: tuple[float, float] = (0.1, 0.9),
    probe_radius: float = 0.012,
) -> ProbePlacement:
    """The best red and green centres (volume coordinates) that pass every probe rule
    (:func:`renderer.probe_rules.measure_probes`), ``separation`` (fractions of the volume width,
    under the paper's 5%) apart.

    Systematic, not the first random hit: every centre of a lattice over ``region`` (offset
    within a cell by ``seed``: another seed, another lattice) is tested on its own (embedded in
    material, in both images, transmittance at least ``min_visibility`` from both eyes to its
    centre, the depth of its disc's rim) and scored: its least visibility plus a quarter of its
    volume's share in material. The ``FIRST_PROBES`` best get partners at 26 directions and two
    distances in ``separation``; a pair must be apart on screen and differ in on-screen disparity
    by 1.25 times the tie threshold, and scores the lesser of its probes' scores plus up to 0.5
    for disparity (full at twice the threshold). The best ``EXACT_CHECKS`` pairs get the exact
    check of every rule, in order; the first that passes is returned, with a count of why the
    other candidates failed. Where none passes, the search is repeated as ``SEARCHES`` says:
    with hidden candidates moved towards the viewer through the material they sit in until seen,
    then on a lattice twice as fine. Raises :class:`InputError` (with the last search's counts)
    when none passes.
    """
    rng = np.random.default_rng(seed)
    camera = view.camera
    t2w, w2t = view.texture_to_world, view.world_to_texture
    width = view.width_mm
    radius = probe_radius * width
    rejected: dict[str, int] = {}

    def visibility_of(world: np.ndarray) -> np.ndarray:
        """Least transmittance from the two eyes to these world centres: the depth the rim of the
        sphere's disc lies at, behind all of its front (so that the whole disc is seen as well)."""
        return np.minimum(*(1.0 - front_opacity(view, camera.eye_position(eye), world) for eye in EYES))

    def point_scores(points: np.ndarray, label: str, move: bool) -> np.ndarray:
        """Score of each texture point (-1: rejected, counted under ``label``); with ``move`` a point
        embedded but hidden is moved towards the viewer, through material, where that makes it seen (in place)."""
        world = points @ t2w[:3, :3].T + t2w[:3, 3]
        score = np.full(len(points), -1.0)
        ok = np.all((points > 0.02) & (points < 0.98), axis=1)
        _count(rejected, f"{label} outside the volume", ~ok)
        share = np.zeros(len(points))
        idx = np.flatnonzero(ok)
        if idx.size:
            centre, share[idx] = embedded_shares(view, world[idx], radius)
            ok[idx] &= centre > MATERIAL_OPACITY
        outside = share < EMBEDDED_SHARE
        _count(rejected, f"{label} not embedded in material", ok & outside)
        ok &= ~outside
        visibility = np.ones(len(points))
        for eye in EYES:
            origin = camera.eye_position(eye)
            scale = (origin[2] - camera.screen_z_mm) / (origin[2] - world[:, 2])
            screen = origin[:2] + (world[:, :2] - origin[:2]) * scale[:, None]
            margin = radius * scale[:, None]
            half = np.array([camera.screen_width_mm, camera.screen_height_mm]) / 2
            seen = (scale > 0) & np.all((screen - margin >= -half) & (screen + margin <= half), axis=1)
            _count(rejected, f"{label} outside the {eye} image", ok & ~seen)
            ok &= seen
        idx = np.flatnonzero(ok)
        if idx.size:
            visibility[idx] = visibility_of(world[idx])
        hidden = np.flatnonzero(ok & (visibility < min_visibility))
        if move and hidden.size:  # dense material: towards the viewer through it, until seen, staying embedded
            moved, moved_share, seen = _towards_the_viewer(view, world[hidden], radius, min_visibility, visibility_of)
            world[hidden], share[hidden], visibility[hidden] = moved, moved_share, seen
            points[hidden] = moved @ w2t[:3, :3].T + w2t[:3, 3]
        hidden = visibility < min_visibility
        _count(rejected, f"{label} hidden (transmittance under {min_visibility})", ok & hidden)
        ok &= ~hidden
        idx = np.flatnonzero(ok)
        score[idx] = visibility[idx] + 0.25 * share[idx]
        return score

    for lattice, move in SEARCHES:  # each only where the one before found no pair
        rejected.clear()
        cell = (region[1] - region[0]) / lattice
        axis = region[0] + cell * (np.arange(lattice) + rng.uniform(0.0, 1.0, size=(3, 1)))
        first = np.stack(np.meshgrid(*axis, indexing="ij"), axis=-1).reshape(-1, 3)
        first_score = point_scores(first, "first probe:", move)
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
        second_score = point_scores(second, "partner:", move) if len(second) else np.zeros(0)
        second_world = second @ t2w[:3, :3].T + t2w[:3, 3]  # as moved into view
        disparity = np.abs(
            _centre_disparity(view, first_world[pairs_first]) - _centre_disparity(view, second_world)
        )
        threshold = TIE_THRESHOLD_ARCMIN
        ok = second_score >= 0
        apart = np.linalg.norm(first_world[pairs_first] - second_world, axis=1) > MAX_SEPARATION * width  # once moved
        _count(rejected, f"pair: over {MAX_SEPARATION:.0%} of the width apart once moved into view", ok & apart)
        ok &= ~apart
        tied = disparity < 1.25 * threshold
        _count(rejected, f"pair: tied on screen (disparity difference under 1.25 x {threshold:g} arcmin)", ok & tied)
        ok &= ~tied
        for eye in EYES:
            apart = np.ones(len(second), dtype=bool)
            idx = np.flatnonzero(ok)
            if idx.size:
                gap = screen_gap_radii(camera, eye, first_world[pairs_first[idx]], second_world[idx], radius)
                apart[idx] = gap > 1.5
            _count(rejected, f"pair: overlapping on screen in the {eye} eye", ok & ~apart)
            ok &= apart
        pair_score = np.where(
            ok,
            np.minimum(first_score[pairs_first], second_score) + 0.5 * np.minimum(1.0, disparity / (2 * threshold)),
            -1.0,
        )
        valid = int(ok.sum())
        for index in np.argsort(-pair_score)[: min(valid, EXACT_CHECKS)]:
            a, b = first[pairs_first[index]], second[index]
            a_nearer = first_world[pairs_first[index], 2] > second_world[index, 2]
            red, green = (a, b) if a_nearer == red_nearer else (b, a)
            centres = np.array([t2w[:3, :3] @ c + t2w[:3, 3] for c in (red, green)])
            placed = dataclasses.replace(view, probes=np.column_stack([centres, np.full(2, radius)]))
            measures = measure_probes(placed)
            if failed := measures.problems():
                for line in failed:
                    rule = line.split(": ")[1]
                    _count(rejected, f"pair, exact check: {rule}", np.ones(1, dtype=bool))
                continue
            return ProbePlacement(red, green, float(pair_score[index]), measures, rejected, len(first), valid)
    reasons = "; ".join(f"{count} {reason}" for reason, count in rejected.items() if count)
    raise InputError(
        f"no probe placement passes the probe rules among {len(first)} lattice centres and their partners "
        f"({reasons}); lower --min-visibility, or make the transfer function show more material"
    )


#: How far a hidden candidate may move towards the viewer (``_towards_the_viewer``), in radii, in how many steps.
TOWARDS_VIEWER_RADII = 4.0
TOWARDS_VIEWER_STEPS = 16


def _towards_the_viewer(
    view: ProbeView, world: np.ndarray, radius: float, min_visibility: float, visibility_of
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each hidden centre moved towards the cyclopean eye, in ``TOWARDS_VIEWER_STEPS`` steps up to
    ``TOWARDS_VIEWER_RADII`` radii, to the first place where it is seen (``visibility_of`` at least
    ``min_visibility``) and still embedded (its centre in material all the way there, its volume
    share at least ``EMBEDDED_SHARE``); unmoved where there is none. With the share and the
    visibility where each ends (0 and its visibility when unmoved)."""
    origin = view.camera.eye_position("cyclopean")
    towards = (origin - world) / np.linalg.norm(origin - world, axis=1, keepdims=True)
    best, best_share, best_seen = world.copy(), np.zeros(len(world)), np.zeros(len(world))
    searching = np.ones(len(world), dtype=bool)  # not yet seen, centre in material at every step so far
    for k in range(1, TOWARDS_VIEWER_STEPS + 1):
        idx = np.flatnonzero(searching)
        if not idx.size:
            break
        candidate = world[idx] + (k * TOWARDS_VIEWER_RADII / TOWARDS_VIEWER_STEPS * radius) * towards[idx]
        centre, share = embedded_shares(view, candidate, radius)
        searching[idx[centre <= MATERIAL_OPACITY]] = False
        embedded = np.flatnonzero((centre > MATERIAL_OPACITY) & (share >= EMBEDDED_SHARE))
        if embedded.size:
            seen = visibility_of(candidate[embedded])
            found = embedded[seen >= min_visibility]
            best[idx[found]], best_share[idx[found]] = candidate[found], share[found]
            best_seen[idx[found]] = seen[seen >= min_visibility]
            searching[idx[found]] = False
    return best, best_share, best_seen


def _centre_disparity(view: ProbeView, world: np.ndarray) -> np.ndarray:
    """On-screen disparity of the points' projections (right minus left), arc minutes at the viewing distance."""
    camera = view.camera
    positions = []
    for eye in EYES:
        origin = camera.eye_position(eye)
        scale = (origin[2] - camera.screen_z_mm) / (origin[2] - world[:, 2])
        positions.append(origin[0] + (world[:, 0] - origin[0]) * scale)
    return arcmin_at_viewing_distance(camera, positions[1] - positions[0])


def _count(rejected: dict[str, int], reason: str, failed: np.ndarray) -> None:
    rejected[reason] = rejected.get(reason, 0) + int(np.count_nonzero(failed))

