"""Shared fixtures. GL tests run for real: a missing GL stack fails the run with the install hint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from renderer.render import march_inputs, prepare_volume
from renderer.scene import scene_from_dict, volumes_root
from thaumatrope.gl import GLUnavailable

SHARED_VOLUMES = volumes_root()  # where the scenes' {volumes} points: THAUMATROPE_VOLUMES honoured
#: Test modules that open glfw (GLX) windows in this process. A thread has one current context
#: across GLX and EGL: a GLX context made current while the session's EGL one is fails (X BadAccess,
#: which exits), so these run first. `thaumatrope run` renders inside thaumatrope.gl.offscreen_rendering,
#: which releases the window's context for the rendering and makes it current again after it.
WINDOW_MODULES = ("test_presenter_gl.py",)


def pytest_collection_modifyitems(items):
    """Run the in-process window tests before anything creates the EGL context."""
    items.sort(key=lambda item: item.path.name not in WINDOW_MODULES)


@pytest.fixture(scope="session")
def caster():
    """The GPU ray caster on the real OpenGL stack (llvmpipe here)."""
    from renderer.raycast import GpuRayCaster

    try:
        return GpuRayCaster()
    except GLUnavailable as error:
        pytest.fail(str(error), pytrace=False)


def build(document: dict, source: Path | None = None):
    """Scene, prepared volume and march inputs from a scene dict."""
    scene = scene_from_dict(document, source=source)
    prepared = prepare_volume(scene)
    return scene, prepared, march_inputs(scene, prepared)


def save_volume(path: Path, data: np.ndarray, spacing=(1.0, 1.0, 1.0)) -> Path:
    """An .npz volume file the loaders read (data as (nz, ny, nx))."""
    np.savez(path, data=data, spacing=np.asarray(spacing, dtype=np.float64))
    return path
