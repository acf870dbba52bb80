"""GLSL ray caster driving ``raycast.vert.glsl`` / ``raycast.frag.glsl`` through moderngl.

One march for every purpose (content, additional cue, probes): what differs is the
classification table and the ``#define`` switches (``PREINTEGRATED``, ``SHADING``). Render
targets are float32; the result is read back as arrays with row 0 at the top.
"""

from __future__ import annotations

from collections import OrderedDict

import moderngl
import numpy as np

from renderer.camera import StereoCamera
from renderer.gl import shader_source, standalone_context
from renderer.march import BRICK_SIZE, END_TOLERANCE, PROBE_COLOURS, MarchInputs, check_inputs, empty_space_distance

#: Large 3D textures (volume values, light volumes) kept uploaded, most recent first.
TEXTURE_CACHE_SIZE = 4


class GpuRayCaster:
    """Uploads volumes once and renders eye images from :class:`MarchInputs`."""

    def __init__(self, ctx: moderngl.Context | None = None) -> None:
        self.ctx = ctx or standalone_context()
        self._programs: dict[tuple[bool, bool], moderngl.Program] = {}
        self._textures: OrderedDict[int, tuple[np.ndarray, moderngl.Texture3D]] = OrderedDict()

    def _program(self, preintegrated: bool, shading: bool) -> moderngl.Program:
        key = (preintegrated, shading)
        if key not in self._programs:
            defines = tuple(name for name, on in (("PREINTEGRATED", preintegrated), ("SHADING", shading)) if on)
            self._programs[key] = self.ctx.program(
                vertex_shader=shader_source("raycast.vert.glsl"),
                fragment_shader=shader_source("raycast.frag.glsl", defines),
            )
        return self._programs[key]

    def _texture3d(self, values: np.ndarray, dtype: str, filtered: bool) -> moderngl.Texture3D:
        """A (nz, ny, nx) array as a 3D texture, clamped to edge."""
        nz, ny, nx = values.shape
        data = np.ascontiguousarray(values, dtype=np.float32 if dtype == "f4" else np.uint8)
        texture = self.ctx.texture3d((nx, ny, nz), 1, data.tobytes(), dtype=dtype)
        texture.repeat_x = texture.repeat_y = texture.repeat_z = False
        texture.filter = (moderngl.LINEAR, moderngl.LINEAR) if filtered else (moderngl.NEAREST, moderngl.NEAREST)
        return texture

    def _cached_texture(self, values: np.ndarray) -> moderngl.Texture3D:
        """A float volume uploaded once while the same array object is in use (small LRU)."""
        key = id(values)
        cached = self._textures.get(key)
        if cached is not None and cached[0] is values:
            self._textures.move_to_end(key)
            return cached[1]
        texture = self._texture3d(values, "f4", True)
        self._textures[key] = (values, texture)
        while len(self._textures) > TEXTURE_CACHE_SIZE:
            self._textures.popitem(last=False)[1][1].release()
        return texture

    def forget(self) -> None:
        """Release every cached volume texture."""
        for _, texture in self._textures.values():
            texture.release()
        self._textures.clear()

    def render(self, inputs: MarchInputs, camera: StereoCamera, eye: str) -> tuple[np.ndarray, np.ndarray]:
        """RGBA (H, W, 4) associated colour and opacity, and probe mask (H, W, 2)."""
        check_inputs(inputs)
        ctx = self.ctx
        shading = inputs.light_occlusion is not None
        program = self._program(inputs.preintegrated, shading)
        table = np.ascontiguousarray(inputs.classification, dtype=np.float32)
        size = (table.shape[0], 1) if table.ndim == 2 else (table.shape[1], table.shape[0])
        classification = ctx.texture(size, 4, table.tobytes(), dtype="f4")
        classification.repeat_x = classification.repeat_y = False
        classification.filter = (moderngl.LINEAR, moderngl.LINEAR)

        self._cached_texture(inputs.values).use(0)
        classification.use(1)
        distance = self._texture3d(empty_space_distance(inputs.occupancy), "u1", False)
        distance.use(2)
        if shading:
            self._cached_texture(inputs.light_occlusion).use(3)
        nz, ny, nx = inputs.values.shape
        uniforms = {
            "volume_values": 0,
            "classification": 1,
            "empty_distance": 2,
            "light_occlusion": 3,
            "world_to_texture": tuple(inputs.world_to_texture.T.ravel()),
            "eye_world": tuple(camera.eye_position(eye)),
            "screen_size_mm": (camera.screen_width_mm, camera.screen_height_mm),
            "image_size_px": (camera.width_px, camera.height_px),
            "screen_z_mm": camera.screen_z_mm,
            "step_mm": inputs.step_mm,
            "max_steps": inputs.max_steps,
            "termination_opacity": inputs.termination_opacity,
            "volume_dims": (nx, ny, nz),
            "brick_size": BRICK_SIZE,
            "jitter_seed": -1 if inputs.jitter_seed is None else int(inputs.jitter_seed),
            "grid_offset": inputs.grid_offset,
            "end_tolerance": END_TOLERANCE * inputs.step_mm,
            "ambient": inputs.ambient,
            "diffuse": inputs.diffuse,
            "cut_count": len(inputs.cut_planes),
            "probe_count": len(inputs.probes),
        }
        for name, value in uniforms.items():
            if name in program:
                program[name].value = value
        program["cut_planes"].write(_padded(inputs.cut_planes, 4, 4))
        program["probe_spheres"].write(_padded(inputs.probes, 2, 4))
        program["probe_colours"].write(_padded(PROBE_COLOURS, 2, 3))

        width, height = camera.width_px, camera.height_px
        colour_target = ctx.texture((width, height), 4, dtype="f4")
        probe_target = ctx.texture((width, height), 2, dtype="f4")
        fbo = ctx.framebuffer(color_attachments=[colour_target, probe_target])
        try:
            fbo.use()
            ctx.viewport = (0, 0, width, height)
            vao = ctx.vertex_array(program, [])
            vao.render(moderngl.TRIANGLES, vertices=3)
            rgba = np.frombuffer(fbo.read(components=4, attachment=0, dtype="f4"), np.float32)
            probe = np.frombuffer(fbo.read(components=2, attachment=1, dtype="f4"), np.float32)
            vao.release()
        finally:
            fbo.release()
            colour_target.release()
            probe_target.release()
            classification.release()
            distance.release()
        rgba = rgba.reshape(height, width, 4)[::-1].copy()
        probe = probe.reshape(height, width, 2)[::-1].copy()
        return rgba, probe


def _padded(rows: np.ndarray, count: int, width: int) -> bytes:
    """A uniform array's bytes: ``rows`` padded with zeros to ``count`` entries."""
    if len(rows) > count:
        raise ValueError(f"at most {count} entries, got {len(rows)}")
    out = np.zeros((count, width), dtype=np.float32)
    out[: len(rows)] = rows
    return out.tobytes()
