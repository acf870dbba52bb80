"""The OpenGL context: moderngl on EGL, headless (Mesa llvmpipe here, any GPU elsewhere)."""

from __future__ import annotations

import ctypes
from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache

import moderngl

#: Largest image side: llvmpipe's largest render target (the scene schema's render.width maximum).
MAX_IMAGE_SIDE = 16384
INSTALL_HINT = (
    "install the EGL/OpenGL stack: apt-get install -y --no-install-recommends "
    "libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri"
)


class GLUnavailable(RuntimeError):
    """No OpenGL 4.3 context could be created; the message says how to install one."""


@lru_cache(maxsize=1)
def standalone_context() -> moderngl.Context:
    """A new headless OpenGL 4.3+ core context through EGL (share one per process where possible)."""
    try:
        return moderngl.create_standalone_context(backend="egl", require=430)
    except Exception as error:  # moderngl raises plain Exceptions from the loader
        raise GLUnavailable(f"no OpenGL 4.3 context through EGL ({error}); {INSTALL_HINT}") from None


@contextmanager
def offscreen_rendering() -> Iterator[moderngl.Context]:
    """:func:`standalone_context`, the only context current on this thread for the block.

    For a process that also shows a window (a GLX context, through glfw): with glvnd a thread has
    one current context across GLX and EGL, and a make-current across the two fails with nothing
    that moderngl raises. An EGL context made while the window's is current draws into the
    window's context instead (its framebuffers and viewport: the window then shows a stale frame
    and a stimulus-sized corner of the new ones), and the window's cannot be made current while
    the EGL one is. So a GLX context current at the start is released for the block and made
    current again after it, the EGL one released; without one, the EGL context stays current.
    """
    window = _release_glx()
    context = standalone_context()  # made current when it is made
    context.__enter__()  # current where it was made before (a context from an earlier block)
    try:
        yield context
    finally:
        if window is not None:
            _release_egl()
            window[0].glXMakeCurrent(*window[1:])


def _release_glx() -> tuple | None:
    """No GLX context current on this thread; ``(libGL, display, drawable, context)`` of the one that was, else None."""
    try:
        glx = ctypes.CDLL("libGL.so.1")
    except OSError:
        return None
    glx.glXGetCurrentContext.restype = glx.glXGetCurrentDisplay.restype = ctypes.c_void_p
    glx.glXGetCurrentDrawable.restype = ctypes.c_ulong
    glx.glXMakeCurrent.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p]
    if not (current := glx.glXGetCurrentContext()):
        return None
    window = (glx, glx.glXGetCurrentDisplay(), glx.glXGetCurrentDrawable(), current)
    glx.glXMakeCurrent(window[1], 0, None)
    return window


def _release_egl() -> None:
    """No EGL context current on this thread."""
    egl = ctypes.CDLL("libEGL.so.1")
    egl.eglGetCurrentDisplay.restype = ctypes.c_void_p
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    if display := egl.eglGetCurrentDisplay():
        egl.eglMakeCurrent(display, None, None, None)


def renderer_name() -> str:
    """The GL renderer string, for logs and benchmark records."""
    return standalone_context().info["GL_RENDERER"]
