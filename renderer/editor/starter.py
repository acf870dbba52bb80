"""A starting scene for a scan nobody has seen (``thaumatrope edit --new SCAN``).

The scan's windowed values are split into three classes by multi-level Otsu thresholds on
their histogram (Otsu 1979; Liao, Chen, Chung 2001): the lowest class is air or background and
stays transparent, the middle one becomes a translucent material and the highest an opaque one,
the paper's "one translucent and one opaque material". The translucent opacity is set so that a
ray crossing a quarter of the volume through it keeps ``TRANSLUCENT_TRANSMITTANCE`` of its
light; the opaque one is ``OPAQUE_ALPHA`` per reference step. The window is the scene default
(percentiles 0.5 and 99.5 of the values), the view the default front view, and the probes the
first pair ``place-probes`` proposes (red nearer), or none when no pair passes.

>>> values = np.r_[np.zeros(500), np.full(300, 0.4), np.ones(200)]
>>> [round(t, 2) for t in otsu_thresholds(values)]
[0.2, 0.7]
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import tomlkit

from renderer.probe_rules import probe_view
from renderer.probes import suggest_probes
from renderer.render import prepare_volume
from renderer.scene import scene_from_dict
from thaumatrope.errors import InputError

#: Histogram bins of the windowed values the thresholds are searched on.
BINS = 256
#: Light left after a ray crossed a quarter of the volume's largest extent in the translucent material.
TRANSLUCENT_TRANSMITTANCE = 0.35
#: Opacity per reference step of the opaque material.
OPAQUE_ALPHA = 0.6
#: Width of each material's opacity ramp, in windowed value.
RAMP = 0.02
TRANSLUCENT_COLOUR = (0.95, 0.75, 0.55)
OPAQUE_COLOUR = (1.0, 1.0, 0.95)


def otsu_thresholds(values: np.ndarray, bins: int = BINS) -> tuple[float, float]:
    """The two thresholds in [0, 1] that maximise the between-class variance of three classes."""
    counts, edges = np.histogram(np.clip(values, 0, 1), bins=bins, range=(0.0, 1.0))
    p = counts / max(counts.sum(), 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    weight = np.concatenate([[0.0], np.cumsum(p)])  # weight[i]: bins below i
    moment = np.concatenate([[0.0], np.cumsum(p * centres)])
    total = moment[-1]
    best, found = -1.0, (bins // 3, 2 * bins // 3)
    for first in range(1, bins - 1):
        second = np.arange(first + 1, bins)
        w0, m0 = weight[first], moment[first]
        w1, m1 = weight[second] - w0, moment[second] - m0
        w2, m2 = 1.0 - weight[second], total - moment[second]
        with np.errstate(divide="ignore", invalid="ignore"):
            score = np.nan_to_num(m1**2 / w1) + np.nan_to_num(m2**2 / w2) + (m0**2 / w0 if w0 > 0 else 0.0)
        k = int(np.argmax(score))
        if score[k] > best:
            best, found = float(score[k]), (first, int(second[k]))
    occupied = centres[counts > 0]
    return tuple(_gap_middle(occupied, float(edges[bin_])) for bin_ in found)


def _gap_middle(occupied: np.ndarray, edge: float) -> float:
    """The middle of the empty stretch of the histogram around ``edge`` (a class boundary)."""
    below, above = occupied[occupied < edge], occupied[occupied >= edge]
    if below.size == 0 or above.size == 0:
        return edge
    return float(0.5 * (below[-1] + above[0]))


def two_materials(values: np.ndarray, largest_extent_voxels: int, step_ratio: float = 1.0) -> list[list[float]]:
    """Transfer-function points ``[value, r, g, b, alpha]``: transparent below the first Otsu
    threshold, translucent between the two, opaque above the second."""
    low, high = otsu_thresholds(values)
    ramp = min(RAMP, (high - low) / 4)
    steps = max(largest_extent_voxels / 4 / step_ratio, 1.0)
    translucent = float(1.0 - TRANSLUCENT_TRANSMITTANCE ** (1.0 / steps))
    points = [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [max(low - ramp, 0.0), *TRANSLUCENT_COLOUR, 0.0],
        [low + ramp, *TRANSLUCENT_COLOUR, translucent],
        [max(high - ramp, low + ramp), *TRANSLUCENT_COLOUR, translucent],
        [min(high + ramp, 1.0), *OPAQUE_COLOUR, OPAQUE_ALPHA],
        [1.0, *OPAQUE_COLOUR, OPAQUE_ALPHA],
    ]
    return [[round(float(x), 4) for x in row] for row in points]


def starting_scene(scan: Path, scene_path: Path) -> tomlkit.TOMLDocument:
    """A commented scene document for ``scan``, its volume path relative to ``scene_path``'s folder."""
    scan = Path(scan)
    try:
        relative = Path(scan.resolve()).relative_to(scene_path.resolve().parent)
    except ValueError:
        relative = scan.resolve()
    document = tomlkit.document()
    document.add(tomlkit.comment(f"Starting scene for {scan.name}, written by `thaumatrope edit --new`."))
    document["name"] = _label(scene_path.stem)
    document["dataset"] = _label(scan.name.split(".")[0])
    document["setting"] = "A"
    volume = tomlkit.table()
    volume["path"] = str(relative)
    document["volume"] = volume
    scene = scene_from_dict(document.unwrap(), source=scene_path)
    prepared = prepare_volume(scene)
    window = tomlkit.table()
    window.add(tomlkit.comment("values to [0, 1] by their percentiles"))
    window.update(scene.window)
    document["window"] = window
    tf = tomlkit.table()
    tf.add(tomlkit.comment("three Otsu classes: transparent, translucent, opaque (renderer/editor/starter.py)"))
    points = tomlkit.array()
    points.multiline(True)
    for row in two_materials(prepared.values, max(prepared.volume.shape_xyz)):
        points.append(row)
    tf["points"] = points
    document["transfer_function"] = tf
    view = tomlkit.table()
    view.update({"azimuth": 0.0, "elevation": 0.0, "volume_width_mm": scene.volume_width_mm})
    document["view"] = view
    scene = scene_from_dict(document.unwrap(), source=scene_path)
    try:
        found = suggest_probes(probe_view(scene, prepared), red_nearer=True)
    except InputError as error:
        document.add(tomlkit.comment(f"no probes: place-probes found none ({str(error)[:160]})"))
        return document
    probes = tomlkit.table()
    probes.add(tomlkit.comment("from place-probes (red nearer)"))
    probes["red"] = [round(float(v), 4) for v in found.red]
    probes["green"] = [round(float(v), 4) for v in found.green]
    document["probes"] = probes
    return document


def _label(text: str) -> str:
    """``text`` as a scene label: letters, digits, spaces, ``_`` or ``-``, 1 to 64 of them."""
    cleaned = "".join(c if c.isascii() and (c.isalnum() or c in " _-") else "_" for c in text)
    cleaned = re.sub(r"^[^A-Za-z0-9]+|[^A-Za-z0-9]+$", "", cleaned)[:64].rstrip(" _-")
    return cleaned or "scan"
