"""GLSL ray caster driving ``raycast.vert.glsl`` / ``raycast.frag.glsl`` through moderngl.

One march for every purpose (content, additional cue, probes): what differs is the
classification table and the mode of each stage of the march (:data:`STAGES`), whose piece
``raycast_<stage>_<mode>.glsl`` :func:`fragment_source` puts into ``raycast.frag.glsl``. Render
targets are float32; the result is read back as arrays with row 0 at the top.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path
from string import Template

import moderngl
import numpy as np

from renderer.camera import StereoCamera
from renderer.march import END_TOLERANCE, PROBE_COLOURS, CuePass, MarchInputs, check_inputs, octant_distances, proxy_box
from thaumatrope.errors import InputError
from thaumatrope.gl import standalone_context

#: Textures kept uploaded (volume, light volumes, tables, empty-space distances), least recent first out.
TEXTURE_CACHE_SIZE = 12

#: The stages of the march that have modes, in the order their pieces are assembled (a piece may
#: call the functions of the pieces before it), and each stage's modes: the piece of ``stage``
#: in ``mode`` is ``raycast_<stage>_<mode>.glsl``, and it defines the functions that the
#: comment at the top of ``raycast.frag.glsl`` lists for its stage. A new mode is a new piece.
STAGES = {
    "classify": ("post", "preintegrated"),
    "light": ("none", "occlusion"),
    "composite": ("content", "with_cue"),
    "count": ("none", "samples"),
}

SHADER_DIR = Path(__file__).resolve().parent


def fragment_source(modes: dict[str, str], cuts: int, probes: int) -> str:
    """The ray caster's fragment shader for one mode per stage and fixed cut and probe counts.

    ``raycast.frag.glsl`` with the stages' pieces, in :data:`STAGES` order, in place of its
    ``$pieces`` line, and ``#define CUT_COUNT`` / ``PROBE_COUNT`` after its ``#version`` line; a
    piece's ``#extension`` lines move up there too, as GLSL wants them before any declaration.
    Modes are fixed here, when the program is assembled: the compiled march has no branch on one.
    """
    if set(modes) != set(STAGES) or any(modes[stage] not in known for stage, known in STAGES.items()):
        raise ValueError(f"one mode per stage of {STAGES}, got {modes}")
    pieces = [(SHADER_DIR / f"raycast_{stage}_{modes[stage]}.glsl").read_text() for stage in STAGES]
    extensions = [line for piece in pieces for line in piece.splitlines() if line.startswith("#extension")]
    code = "\n".join(line for piece in pieces for line in piece.splitlines() if not line.startswith("#extension"))
    version, _, march = (SHADER_DIR / "raycast.frag.glsl").read_text().partition("\n")
    header = [version, *extensions, f"#define CUT_COUNT {cuts}", f"#define PROBE_COUNT {probes}"]
    return "\n".join(header) + "\n" + Template(march).substitute(pieces=code)


class GpuRayCaster:
    """Uploads volumes once and renders eye images from :class:`MarchInputs`."""

    def __init__(self, ctx: moderngl.Context | None = None) -> None:
        self.ctx = ctx or standalone_context()
        self._programs: dict[tuple[tuple[str, ...], int, int], moderngl.Program] = {}
        self._textures: OrderedDict[
            tuple[tuple[int, ...], str], tuple[tuple[np.ndarray, ...], moderngl.Texture | moderngl.Texture3D]
        ] = OrderedDict()

    def _program(self, modes: dict[str, str], cuts: int, probes: int) -> moderngl.Program:
        """The march for one mode per stage and cut and probe counts, compiled on first use."""
        key = (tuple(modes[stage] for stage in STAGES), cuts, probes)
        if key not in self._programs:
            self._programs[key] = self.ctx.program(
                vertex_shader=(SHADER_DIR / "raycast.vert.glsl").read_text(),
                fragment_shader=fragment_source(modes, cuts, probes),
            )
        return self._programs[key]

    def _texture3d(self, values: np.ndarray, dtype: str, filtered: bool) -> moderngl.Texture3D:
        """A (nz, ny, nx) array, or (nz, ny, nx, components), as a 3D texture, clamped to edge."""
        nz, ny, nx = values.shape[:3]
        components = values.shape[3] if values.ndim == 4 else 1
        data = np.ascontiguousarray(values, dtype=np.float32 if dtype == "f4" else np.uint8)
        texture = self.ctx.texture3d((nx, ny, nz), components, data, dtype=dtype)  # the array itself: no host copy
        texture.repeat_x = texture.repeat_y = texture.repeat_z = False
        texture.filter = (moderngl.LINEAR, moderngl.LINEAR) if filtered else (moderngl.NEAREST, moderngl.NEAREST)
        return texture

    def _cached(
        self, arrays: np.ndarray | tuple[np.ndarray, ...], kind: str, build, by_content: bool = False
    ) -> moderngl.Texture | moderngl.Texture3D:
        """The texture ``build(arrays)`` made, kept while the same array objects are in use (small LRU).

        Both eyes of a stereo pair share one ``MarchInputs``, so volume, light volume, tables and
        empty-space distances are uploaded once per pair, not once per eye. ``by_content`` (one
        array): kept for any array with the same bytes, so that a small array costly to turn
        into a texture (the occupancy: its octant maps) is built once for every stimulus of a
        scene and transfer function, not once per ``MarchInputs``.
        """
        if by_content:
            digest = hashlib.blake2b(np.ascontiguousarray(arrays).tobytes(), digest_size=16).digest()
            held, key = (), ((digest, arrays.shape, arrays.dtype.str), kind)
        else:
            held = arrays if isinstance(arrays, tuple) else (arrays,)
            key = (tuple(id(array) for array in held), kind)
        cached = self._textures.get(key)
        if cached is not None and all(mine is theirs for mine, theirs in zip(cached[0], held)):
            self._textures.move_to_end(key)
            return cached[1]
        texture = build(arrays)
        self._textures[key] = (held, texture)
        while len(self._textures) > TEXTURE_CACHE_SIZE:
            self._textures.popitem(last=False)[1][1].release()
        return texture

    def forget(self) -> None:
        """Release every cached texture."""
        for _, texture in self._textures.values():
            texture.release()
        self._textures.clear()

    def _table_texture(self, classification: np.ndarray) -> moderngl.Texture:
        """A classification table as a float texture: N x 1 read at the nearest entry, N x N bilinearly."""
        table = np.ascontiguousarray(classification, dtype=np.float32)
        post = table.ndim == 2
        size = (table.shape[0], 1) if post else (table.shape[1], table.shape[0])
        texture = self.ctx.texture(size, 4, table.tobytes(), dtype="f4")
        texture.repeat_x = texture.repeat_y = False
        texture.filter = (moderngl.NEAREST, moderngl.NEAREST) if post else (moderngl.LINEAR, moderngl.LINEAR)
        return texture

    def render(self, inputs: MarchInputs, camera: StereoCamera, eye: str) -> tuple[np.ndarray, np.ndarray]:
        """RGBA (H, W, 4) associated colour and opacity, and probe mask (H, W, 2)."""
        rgba, probe, _, _ = self._march(inputs, None, camera, eye)
        return rgba, probe

    def sample_counts(self, inputs: MarchInputs, camera: StereoCamera, eye: str) -> np.ndarray:
        """The counting variant of :meth:`render` (benchmarks, tests): per ray (H, W, 4) the
        samples taken, those with non-zero opacity, and this ray's shares of the sample passes
        and of the brick-test passes its SIMD group ran (summed over an image: the lane-passes
        the groups ran, idle lanes included; a lower bound, see ``lane_share`` in
        ``raycast_count_samples.glsl``). The shares need GL_ARB_shader_ballot and
        GL_ARB_gpu_shader_int64 and are 0 without them."""
        return self._march(inputs, None, camera, eye, count_samples=True)[3]

    def render_with_cue(
        self, inputs: MarchInputs, camera: StereoCamera, eye: str
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The content (with probes) and ``inputs.cue`` (its own classification and light volume,
        no probes) in one march: equal to two separate renders, sharing every sample fetch."""
        if inputs.cue is None:
            raise ValueError("these march inputs have no cue pass (march_inputs(..., cue_transfer=...) adds one)")
        return self._march(inputs, inputs.cue, camera, eye)[:3]

    def _march(
        self, inputs: MarchInputs, cue: CuePass | None, camera: StereoCamera, eye: str, count_samples: bool = False
    ):
        """Colour, probe mask, the cue's colour (None without a cue) and the sample counts (None unless counted)."""
        check_inputs(inputs)
        ctx = self.ctx
        shading = inputs.light_occlusion is not None
        modes = {
            "classify": "preintegrated" if inputs.preintegrated else "post",
            "light": "occlusion" if shading else "none",
            "composite": "with_cue" if cue is not None else "content",
            "count": "samples" if count_samples else "none",
        }
        program = self._program(modes, len(inputs.cut_planes), len(inputs.probes))
        volume = lambda array: self._texture3d(array, "f4", True)
        self._cached(inputs.values, "volume", volume).use(0)
        self._cached(inputs.classification, "table", self._table_texture).use(1)
        distance = lambda occupancy: self._texture3d(octant_distances(occupancy), "u1", False)
        self._cached(inputs.occupancy, "distance", distance, by_content=True).use(2)
        if shading and cue is None:
            self._cached(inputs.light_occlusion, "volume", volume).use(3)
        elif shading:  # one two-channel fetch per sample gives both light factors
            pair = lambda lights: self._texture3d(np.stack(lights, axis=-1), "f4", True)
            self._cached((inputs.light_occlusion, cue.light_occlusion), "light pair", pair).use(3)
        if cue is not None:
            self._cached(cue.classification, "table", self._table_texture).use(4)
        nz, ny, nx = inputs.values.shape
        uniforms = {
            "volume_values": 0,
            "classification": 1,
            "empty_distance": 2,
            "light_occlusion": 3,
            "cue_classification": 4,
            "world_to_texture": tuple(inputs.world_to_texture.T.ravel()),
            "eye_world": tuple(camera.eye_position(eye)),
            "screen_size_mm": (camera.screen_width_mm, camera.screen_height_mm),
            "image_size_px": (camera.width_px, camera.height_px),
            "screen_z_mm": camera.screen_z_mm,
            "step_mm": inputs.step_mm,
            "max_steps": inputs.max_steps,
            "termination_opacity": inputs.termination_opacity,
            "volume_dims": (nx, ny, nz),
            "brick_size": inputs.brick_size,
            "jitter_seed": -1 if inputs.jitter_seed is None else int(inputs.jitter_seed),
            "grid_offset": inputs.grid_offset,
            "end_tolerance": END_TOLERANCE * inputs.step_mm,
            "ambient": inputs.ambient,
            "diffuse": inputs.diffuse,
            "light_offset": tuple(inputs.light_offset),
        }
        for name, value in uniforms.items():
            if name in program:
                program[name].value = value
        for name, rows, width in (
            ("cut_planes", inputs.cut_planes, 4),
            ("probe_spheres", inputs.probes, 4),
            ("probe_colours", PROBE_COLOURS, 3),
        ):
            if name in program:  # compiled out when its count is 0, shortened to the entries read
                length = program[name].array_length
                program[name].write(_padded(rows[:length], length, width))

        box = proxy_box(inputs)
        if box is not None:
            program["box_low"].value, program["box_high"].value = tuple(box[0]), tuple(box[1])
            texture_to_clip = camera.world_to_clip(eye) @ inputs.texture_to_world
            program["texture_to_clip"].write(texture_to_clip.T.astype(np.float32).tobytes())

        width, height = camera.width_px, camera.height_px
        # One target per output location up to the last one written: colour 0, probe mask 1, cue 2,
        # sample counts 3. The probe image is all zero without probes: not drawn unless a later
        # location is, not read.
        with_probe_image = len(inputs.probes) > 0 or cue is not None or count_samples
        with_cue_image = cue is not None or count_samples  # without a cue, location 2 is not written
        components = [
            4,
            *([2] if with_probe_image else []),
            *([4] if with_cue_image else []),
            *([4] if count_samples else []),
        ]
        targets = []
        try:
            targets.extend(ctx.texture((width, height), count, dtype="f4") for count in components)
            fbo = ctx.framebuffer(color_attachments=targets)
        except moderngl.Error as error:
            for texture in targets:
                texture.release()
            raise InputError(
                f"image {width}x{height}: this GL cannot make a render target that size ({error})"
            ) from None
        try:
            fbo.use()
            ctx.viewport = (0, 0, width, height)
            fbo.clear(0.0, 0.0, 0.0, 0.0)  # pixels the proxy box leaves out see nothing
            vao = ctx.vertex_array(program, [])
            if box is not None:
                # Back faces only: a mirroring placement (det < 0) turns the winding around.
                ctx.front_face = "ccw" if np.linalg.det(inputs.texture_to_world[:3, :3]) > 0 else "cw"
                ctx.cull_face = "front"
                ctx.enable(moderngl.CULL_FACE)
                try:
                    vao.render(moderngl.TRIANGLES, vertices=36)
                finally:
                    ctx.disable(moderngl.CULL_FACE)
                    ctx.front_face = "ccw"
            images = [
                np.frombuffer(fbo.read(components=texture.components, attachment=i, dtype="f4"), np.float32)
                .reshape(height, width, texture.components)[::-1]
                .copy()
                for i, texture in enumerate(targets)
            ]
            vao.release()
        finally:
            fbo.release()
            for texture in targets:
                texture.release()
        if not with_probe_image:
            images.insert(1, np.zeros((height, width, 2), np.float32))
        return images[0], images[1], images[2] if cue is not None else None, images[3] if count_samples else None


def _padded(rows: np.ndarray, count: int, width: int) -> bytes:
    """A uniform array's bytes: ``rows`` padded with zeros to ``count`` entries."""
    if len(rows) > count:
        raise ValueError(f"at most {count} entries, got {len(rows)}")
    out = np.zeros((count, width), dtype=np.float32)
    out[: len(rows)] = rows
    return out.tobytes()
