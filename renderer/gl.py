"""The OpenGL context: moderngl on EGL, headless (Mesa llvmpipe here, any GPU elsewhere)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import moderngl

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


def shader_source(name: str, defines: tuple[str, ...] = ()) -> str:
    """Text of a ``.glsl`` file beside this module, with ``#define`` lines after ``#version``."""
    text = (Path(__file__).parent / name).read_text()
    first, _, rest = text.partition("\n")
    return "\n".join([first, *(f"#define {d}" for d in defines), rest])


def renderer_name() -> str:
    """The GL renderer string, for logs and benchmark records."""
    return standalone_context().info["GL_RENDERER"]
