"""vispy's ``Volume`` visual set up to render what our caster renders, offscreen.

The peer is ``vispy.scene.visuals.Volume`` with ``method="translucent"``, its
front-to-back compositing, given the same job as our caster and the VTK peer:

- **Values**: our windowed float32 array, uploaded as an ``r32f`` texture (``texture_format``)
  with ``clim = (0, 1)`` and gamma 1, so a sample's value is its own colormap coordinate, as
  in our shader. vispy's data coordinates are voxel indices (centre of voxel ``i`` at ``i``,
  box ``[-0.5, n - 0.5]``, the same box as ours); the visual's transform takes them to our
  world (display millimetres, volume centred at the origin).
- **Transfer function**: vispy applies the colormap's alpha per sample as it is, with no
  step correction: its translucent method composites ``C += (1 - A) c a``, ``A += (1 - A) a``
  (it keeps ``C / A`` and lets the blend ``src_alpha, one_minus_src_alpha`` over the black
  background multiply it out, which is the same). So the peer corrects our opacity for its
  own sample spacing: ``1 - (1 - a) ** (s / d0)``, ``s`` its world step, ``d0`` our reference
  step (``opacity_unit_distance`` voxels). vispy reads its colormap from a 1024-texel LUT with
  texel ``j`` holding the colour at ``j / 1023``; the peer fills texel ``j`` with what our
  4096-entry table gives at that texel's centre ``(j + 0.5) / 1024`` (our colour, our corrected
  opacity, at the nearest entry as our shader reads it) and replaces vispy's LUT texture (8 bits
  per channel: an opacity of 0.0150 would become 4/255 = 0.0157) by an ``rgba32f`` one; on the
  Engine scene that moves the RMSE against ours from 1.02 to 1.00.
- **Sampling**: ``relative_step_size`` is vispy's step in voxel-index units. The default is
  our step ``inputs.step_mm`` expressed in index units along the view axis: 0.5 voxel for the
  benchmark scenes (``scene.step``). With anisotropic voxels the world length of an index step
  depends on the ray's direction; the opacity correction uses the view axis's.
- **Camera**: a ``PerspectiveCamera`` placed at the cyclopean eye ``(0, 0, 600)`` looking
  along ``-z`` with ``y`` up, vertical field of view ``2 atan(screen_height / 2 / 600)``, the
  image's aspect ratio; black background; image size ours.
- **Timing**: :meth:`VispyPeer.render` is ``SceneCanvas.render()``: an offscreen framebuffer,
  the draw, and ``glReadPixels`` of the RGBA8 image, which blocks until the frame is done.

Offscreen without a display: vispy's ``egl`` app backend calls ``eglGetDisplay`` on the default
display, which Mesa cannot initialise without X; with ``EGL_PLATFORM=surfaceless`` (set here
unless already set) it gets Mesa's surfaceless platform and renders into pbuffers on llvmpipe
(OpenGL 4.5 compatibility profile: vispy's shaders are GLSL 1.20). vispy's 3D textures need
PyOpenGL. moderngl (glcontext) makes its EGL context on the device platform
(``eglGetPlatformDisplayEXT``), a different ``EGLDisplay``, and vispy terminates its own display
only at exit, so vispy, VTK's EGL window and our caster live in one process (checked, with
vispy's display opened before or after our context: our image stays the same to the bit while
vispy and VTK peers are created, rendered and closed, twice over). The peer makes
its context current before each render, and our renders must enter ours (``with caster.ctx:``),
as with the VTK peer.

Differences that remain:

- vispy's samples start on the box's front face and end one step before its back face
  (``nsteps = round(L / s)`` steps over the chord ``L``, so its step is ``L / nsteps``, within
  ``s / 2L`` of ``s``); ours lie at the midpoints ``(k + 0.5) s`` of a grid anchored at the
  entry. No jitter on either side.
- vispy stops a ray at opacity 0.99 (hard-coded); ours at ``1 - 1/255`` here.
- vispy clamps the accumulated opacity to at least 0.001 after the first sample, so a ray's
  first transparent sample already counts as opacity 0.001 (a 0.1% darkening, below 8 bits).
- vispy composites into an RGBA8 framebuffer in one pass (rounding once); ours in float32,
  rounded to 8 bits afterwards.
- The LUT's 1024 texels resample our 4096-entry table: exact at vispy's texel centres, linear
  between them, where ours takes the nearest of its 4096 entries (a difference below 1e-3).
- No empty-space skipping in vispy: every sample inside the box is taken.
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import statistics

os.environ.setdefault("EGL_PLATFORM", "surfaceless")  # before vispy's EGL backend gets its display

import numpy as np
import vispy
from PIL import Image
from vispy import scene as vispy_scene
from vispy.color import Colormap
from vispy.gloo import Texture2D, gl
from vispy.scene.cameras.perspective import PerspectiveCamera
from vispy.visuals.transforms import MatrixTransform

from benchmarks.compare import displayed_uint8, error_8bit
from benchmarks.scenes import SCANS, bench_scene
from benchmarks.timing import RESULTS, time_round_robin
from renderer.march import MarchInputs
from renderer.raycast import GpuRayCaster
from renderer.render import march_inputs, prepare_volume
from renderer.scene import Scene
from renderer.transfer import classification_table, nearest_entry

try:
    vispy.use(app="egl", gl="gl2")
except RuntimeError as error:  # installed but no EGL here: no peer, as if vispy were missing (benchmarks.peers)
    raise ImportError(f"vispy's EGL app backend cannot start: {error}") from error

#: Texels in vispy's colormap LUT (``vispy.color.colormap.LUT_len``).
LUT_TEXELS = 1024


def vispy_version() -> str:
    """vispy's version string."""
    return vispy.__version__


def index_to_world(inputs: MarchInputs) -> np.ndarray:
    """4x4 matrix from vispy's data coordinates (voxel index, centre of voxel ``i`` at ``i``) to our world."""
    nz, ny, nx = inputs.values.shape
    dims = np.array([nx, ny, nz], dtype=np.float64)
    index_to_texture = np.eye(4)
    index_to_texture[:3, :3] = np.diag(1.0 / dims)
    index_to_texture[:3, 3] = 0.5 / dims
    return inputs.texture_to_world @ index_to_texture


def default_step_voxels(scene: Scene, inputs: MarchInputs) -> float:
    """Our world step in vispy's index units along the view axis (cyclopean eye to the origin)."""
    eye = scene.camera.eye_position("cyclopean")
    axis = -eye / np.linalg.norm(eye)
    index_per_world = np.linalg.inv(index_to_world(inputs)[:3, :3]) @ axis
    return float(inputs.step_mm * np.linalg.norm(index_per_world))


def colormap_lut(scene: Scene, step_ratio: float) -> np.ndarray:
    """vispy's LUT (1024, 1, 4): texel ``j`` = our table, read as our shader reads it, at ``(j + 0.5) / 1024``.

    ``step_ratio`` is vispy's world step over our reference step ``d0``: the exponent of the
    opacity correction.
    """
    table = classification_table(scene.transfer, step_ratio, scene.classification_size)
    centres = (np.arange(LUT_TEXELS) + 0.5) / LUT_TEXELS
    return table[nearest_entry(centres, table.shape[0])].astype(np.float32).reshape(LUT_TEXELS, 1, 4)


class _EyeCamera(PerspectiveCamera):
    """A perspective camera at a fixed eye, looking along ``-z`` with ``y`` up (vispy's camera frame)."""

    def __init__(self, eye: np.ndarray, fov_deg: float, screen_height_mm: float) -> None:
        # scale_factor only sets the clipping planes here: distance / 1000 to distance * 1000
        super().__init__(fov=fov_deg, scale_factor=screen_height_mm, interactive=False)
        self.transform.translate(tuple(eye))


#: The one canvas of the process, shared by all peers (see :func:`shared_canvas`).
_CANVAS: list[vispy_scene.SceneCanvas] = []


def shared_canvas() -> vispy_scene.SceneCanvas:
    """The process's one offscreen canvas; every peer draws its own view in it.

    vispy's EGL backend gives each canvas its own EGL context and never destroys it (nor can
    canvases share one), and llvmpipe keeps the textures a context last drew with until that
    context draws again: a canvas per peer would leave every closed peer's volume in memory
    (38 MiB per Engine peer, measured). With one canvas, a closed peer's textures are freed
    at the next render of any peer.
    """
    if not _CANVAS:
        _CANVAS.append(vispy_scene.SceneCanvas(size=(1, 1), show=False, bgcolor="black"))
    return _CANVAS[0]


class VispyPeer:
    """The scene's volume as ``Volume(method="translucent")`` in its own view of the shared canvas."""

    def __init__(self, name: str, scene: Scene, inputs: MarchInputs, relative_step_size: float | None = None) -> None:
        """``relative_step_size``: vispy's step in voxels (default: ours, see :func:`default_step_voxels`)."""
        self.name = name
        camera = scene.camera
        self.size = (camera.width_px, camera.height_px)
        ours = default_step_voxels(scene, inputs)
        self.relative_step_size = ours if relative_step_size is None else float(relative_step_size)
        world_step = inputs.step_mm * self.relative_step_size / ours
        reference_step = inputs.step_mm / scene.step * scene.opacity_unit_distance
        lut = colormap_lut(scene, world_step / reference_step)

        self.canvas = shared_canvas()
        self.canvas.set_current()
        self.view = vispy_scene.widgets.ViewBox(parent=self.canvas.scene, border_width=0)
        self.view.size = self.size  # sized once in the canvas: the resize sets the view's clipping bounds
        self.view.visible = False  # shown only while this peer renders
        self.volume = vispy_scene.visuals.Volume(
            np.ascontiguousarray(inputs.values, dtype=np.float32),
            parent=self.view.scene,
            method="translucent",
            clim=(0.0, 1.0),
            gamma=1.0,
            interpolation="linear",
            texture_format="r32f",
            relative_step_size=self.relative_step_size,
            cmap=Colormap(lut[:, 0], controls=np.linspace(0.0, 1.0, LUT_TEXELS)),
        )
        self.volume.shared_program["texture2D_LUT"] = Texture2D(
            lut, interpolation="linear", wrapping="clamp_to_edge", internalformat="rgba32f"
        )
        self.volume.transform = MatrixTransform(index_to_world(inputs).T)  # vispy's matrices act on row vectors
        fov = 2.0 * math.atan(0.5 * camera.screen_height_mm / camera.viewing_distance_mm)
        self.view.camera = _EyeCamera(camera.eye_position("cyclopean"), math.degrees(fov), camera.screen_height_mm)

    def render(self) -> np.ndarray:
        """Render and read back: RGB uint8 (H, W, 3), row 0 at the top. Blocks until done."""
        canvas = self.canvas
        canvas.set_current()
        if tuple(canvas.size) != self.size:
            canvas.size = self.size
        for child in canvas.scene.children:
            child.visible = child is self.view
        try:
            return np.ascontiguousarray(canvas.render(alpha=False))
        finally:
            self.view.visible = False

    def gl_renderer(self) -> str:
        """The OpenGL renderer and version of vispy's context."""
        self.canvas.set_current()
        return f"{gl.glGetParameter(gl.GL_RENDERER)}, {gl.glGetParameter(gl.GL_VERSION)}"

    def close(self) -> None:
        """Take this peer's view out of the canvas; its GL objects go at the canvas's next flush."""
        self.view.parent = None
        del self.view, self.volume
        gc.collect()  # the visuals sit in reference cycles; their GL objects queue their deletion when collected


def check_scan(name: str, size: tuple[int, int], repeats: int, caster: GpuRayCaster) -> str:
    """One scan with ours and with vispy: a line with RMSE, maximum difference and times; the images side by side."""
    scene = bench_scene(name, *size)
    inputs = march_inputs(scene, prepare_volume(scene))
    peer = VispyPeer("vispy", scene, inputs)

    def ours() -> np.ndarray:
        with caster.ctx:
            return displayed_uint8(caster.render(inputs, scene.camera, "left")[0])

    renderers = {"ours": ours, "vispy": peer.render}
    try:
        images, wall, cpu = time_round_robin(renderers, repeats)
    finally:
        peer.close()
        with caster.ctx:
            caster.forget()
    difference = np.abs(images["vispy"].astype(np.int16) - images["ours"])
    path = RESULTS / f"vispy_check_{name}.png"
    RESULTS.mkdir(exist_ok=True)
    strip = np.concatenate([images["ours"], images["vispy"], np.clip(8 * difference, 0, 255).astype(np.uint8)], axis=1)
    Image.fromarray(strip).save(path)
    times = "  ".join(f"{statistics.median(wall[k]):7.0f} ({statistics.median(cpu[k]):5.0f})" for k in renderers)
    return f"{name:7} {error_8bit(images['vispy'], images['ours'])[0]:5.2f}  {difference.max():3d}  {times}  {path}"


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.vispy_peer``: ours and vispy side by side (ours | vispy | 8 x difference)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.vispy_peer", description=main.__doc__)
    parser.add_argument("--scans", nargs="+", choices=list(SCANS), default=["engine"])
    parser.add_argument("--size", nargs=2, type=int, default=(256, 192), metavar=("W", "H"))
    parser.add_argument("--repeats", type=int, default=3, help="timed renders after one warm-up")
    args = parser.parse_args(argv)
    caster = GpuRayCaster()
    print(f"vispy {vispy_version()}, app backend {vispy.app.use_app().backend_name}, {args.size[0]}x{args.size[1]}")
    print(f"ms per image, median of {args.repeats} after 1 warm-up (CPU ms of all threads); RMSE in 8-bit units")
    print("scan     RMSE  max  ours ms (CPU)  vispy ms (CPU)  image")
    for name in args.scans:
        print(check_scan(name, tuple(args.size), args.repeats, caster))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
