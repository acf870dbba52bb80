"""The shared pytest fixtures (the plain helpers are in ``helpers.py``). GL tests run for real: a missing GL
stack fails the run with the install hint."""

from __future__ import annotations

import pytest
from helpers import private_x_server

from thaumatrope.gl import GLUnavailable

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


@pytest.fixture(scope="session")
def xvfb():
    """A private X server (``Xvfb :N -screen 0 1280x1024x24``); DISPLAY set to it for the session."""
    yield from private_x_server((1280, 1024), 90)


@pytest.fixture
def config(tmp_path, monkeypatch):
    """A private display-check record and stimulus cache."""
    monkeypatch.setenv("THAUMATROPE_CONFIG", str(tmp_path / "config"))
    return tmp_path
