"""Contour rings (wood-grain banding) in a displayed image: a count of small luminance ripples.

A coarse ray step, or a light volume coarser than the surface it lights, draws contour lines
of depth across smooth material: rings on a round surface, stripes on a flat one. Across the
rings the luminance rises and falls every few pixels, where the object itself changes slowly.
:func:`ring_density` counts those ripples: along every row and every column of the object's
interior (``region`` eroded by :data:`EDGE_PIXELS`, so that the silhouette's own edge does not
count), the local extrema of the luminance (display values, Rec. 709) with a prominence of at
least :data:`RING_PROMINENCE`, per 100 pixels of line. A smooth surface has few (its shading
rises and falls once or twice across it); each ring adds two. Validated on synthetic images
with known rings (stripes of a known period: ``200 / period`` extrema per 100 pixels across
them, none along them) and none (tests/test_rings.py).

The count includes the image's own structure: the static stimulus adds the selected
feature's bright outlines inside the object, each crossed line two extrema more than the
traditional shows, whatever the sampling. What sampling adds is :func:`ring_excess`: the
density at the scene's sampling less the density of the same condition at a converged one
(tests/test_rings.py: ``tune``'s reference sampling, pre-integrated at 1/8 voxel; a
post-classified cue still shows wood grain at 1/4 voxel and speckle at 1/16). The static and
thaumatrope stimuli show no more rings than the traditional when their excess is at most the
traditional's plus :data:`RING_MARGIN`. The thaumatrope is judged on its fused image (the two frames' time
average in linear light, what the eye sees at 120 Hz): each frame alone interleaves rows of
content and feature, which a count along a column would take for ripples.
"""

from __future__ import annotations

import numpy as np

from renderer.thaumatrope import luminance

#: The least rise or fall that counts as a ripple: 1% of the display range, 2.55 codes.
RING_PROMINENCE = 0.01
#: Pixels of the region's border left out (the silhouette's edge and the mask's blur around it).
EDGE_PIXELS = 3
#: Lines shorter than this (pixels) are left out: too short to hold a ripple and its surroundings.
MIN_RUN = 10
#: The static and thaumatrope stimuli's ring excess may exceed the traditional's by this many
#: ripples per 100 pixels: one extremum more per 100 pixels of line, half a ring (less than
#: the density moves between the two eyes of one stimulus on the shaded phantoms, 0.2-0.8).
RING_MARGIN = 1.0


def ring_density(image: np.ndarray, region: np.ndarray) -> float:
    """Luminance extrema of prominence >= ``RING_PROMINENCE`` per 100 pixels of the rows and
    columns of ``region``'s interior (unbroken runs of at least ``MIN_RUN`` pixels), for an
    image of display values (H, W, 3) in [0, 1]. 0 when no line qualifies."""
    from scipy.ndimage import binary_erosion
    from scipy.signal import find_peaks

    light = luminance(np.asarray(image, dtype=np.float64))
    inside = binary_erosion(np.asarray(region, dtype=bool), iterations=EDGE_PIXELS) if EDGE_PIXELS else region
    extrema = length = 0
    for lines, masks in ((light, inside), (light.T, inside.T)):
        for line, mask in zip(lines, masks):
            for run in _runs(mask):
                if run.stop - run.start < MIN_RUN:
                    continue
                values = line[run]
                extrema += find_peaks(values, prominence=RING_PROMINENCE)[0].size
                extrema += find_peaks(-values, prominence=RING_PROMINENCE)[0].size
                length += run.stop - run.start
    return 100.0 * extrema / length if length else 0.0


def ring_excess(image: np.ndarray, converged: np.ndarray, region: np.ndarray) -> float:
    """The ripples sampling adds: :func:`ring_density` of ``image`` less that of the same
    condition's ``converged`` image, over one ``region``."""
    return ring_density(image, region) - ring_density(converged, region)


def _runs(mask: np.ndarray) -> list[slice]:
    """The unbroken runs of True in a 1-D boolean array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return [slice(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]
