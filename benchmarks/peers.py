"""The peer renderers a benchmark can run beside ours, whichever of them are installed.

Each peer is built as ``factory(scene, inputs)`` and offers ``render() -> uint8 RGB (H, W, 3)``
(blocking until the image is done) and ``close()``. VTK (both mappers) and vispy are the
``bench`` extra; a peer that is not installed is left out, and :func:`missing` says so.
:func:`open_displays` must run before our own OpenGL context exists (VTK owns Mesa's EGL
display, see ``benchmarks.vtk_peer``).
"""

from __future__ import annotations

from collections.abc import Callable

from renderer.march import MarchInputs
from renderer.scene import Scene

try:
    from benchmarks import vtk_peer
except ImportError:
    vtk_peer = None
try:
    from benchmarks import vispy_peer
except ImportError:
    vispy_peer = None

#: Peer name -> label in tables and charts.
LABELS = {"vtk_fixedpoint": "VTK FP", "vtk_gpu": "VTK GPU", "vispy": "vispy"}

Factory = Callable[[Scene, MarchInputs], object]


def factories() -> dict[str, Factory]:
    """Installed peers by name."""
    out: dict[str, Factory] = {}
    if vtk_peer is not None:
        for name in vtk_peer.MAPPERS:
            out[name] = lambda scene, inputs, name=name: vtk_peer.VtkPeer(name, scene, inputs)
    if vispy_peer is not None:
        out["vispy"] = lambda scene, inputs: vispy_peer.VispyPeer("vispy", scene, inputs)
    return out


def missing() -> list[str]:
    """What is not installed, as lines to print."""
    lines = []
    if vtk_peer is None:
        lines.append("VTK is not installed (pip install -e '.[bench]'): no VTK peers")
    if vispy_peer is None:
        lines.append(
            "vispy is not installed, or its EGL backend cannot start (pip install -e '.[bench]'): no vispy peer"
        )
    return lines


def our_caster():
    """Say which peers are missing, let the installed ones claim the shared EGL display, then
    make our caster: in that order, since VTK must own Mesa's display before our context exists."""
    from renderer.raycast import GpuRayCaster

    for line in missing():
        print(line, flush=True)
    open_displays()
    return GpuRayCaster()


def open_displays() -> None:
    """Let the peers that need it claim the shared EGL display before our context exists."""
    if vtk_peer is not None:
        vtk_peer.open_display()
