"""The editor's window (``thaumatrope edit``): Dear ImGui through imgui-bundle, drawn with its
glfw and OpenGL 3 back ends; the renderer's :class:`~renderer.raycast.GpuRayCaster` draws into
the same OpenGL context and its images are shown as textures.

Panels, at fixed places (so that a person, and the tests' xdotool, find them where they were):
the render (drag to turn the view; with a probe tool chosen, a click places that probe), the
transfer function over the value histogram, the view and cut planes, the probes and their
validity, and the three conditions side by side. Ctrl+S saves, Ctrl+Z undoes, Ctrl+Y redoes.

With ``THAUMATROPE_EDITOR_LAYOUT`` set to a file, the window writes there (as JSON, after each
frame that changed it) where its controls are on the screen and what the scene holds: the
automation hook the tests drive it by.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import moderngl
import numpy as np
from imgui_bundle import hello_imgui, imgui, immapp, implot

from renderer.editor.model import SceneEditor
from renderer.editor.pick import PICK_OPACITY, pick, ray_through
from renderer.editor.session import EditorSession
from renderer.stimulus import CONDITIONS

WINDOW = (1280, 860)
PREVIEW = (512, 384)
CONDITION_VIEW = (192, 144)
#: Seconds without an edit after which the render is redone at full resolution, and the probe
#: rules and conditions are evaluated.
STILL_S = 0.4
#: Degrees the view turns per pixel dragged.
DEGREES_PER_PIXEL = 0.4
LAYOUTS = ("mono", "anaglyph", "rows", "side-by-side")
TOOLS = ("turn", "red", "green")


@dataclass
class Panels:
    """What the window shows and where; the layout file is written from it."""

    rects: dict[str, list[float]] = field(default_factory=dict)
    point_pixels: list[list[float]] = field(default_factory=list)
    selected_point: int = 0
    tool: str = "turn"
    pick_opacity: float = PICK_OPACITY
    layout: str = "mono"
    status: str = ""


class EditorWindow:
    """One editor window over a :class:`SceneEditor` and its :class:`EditorSession`."""

    def __init__(self, editor: SceneEditor, save_path: Path) -> None:
        self.editor = editor
        self.session = EditorSession(editor)
        self.save_path = save_path
        self.panels = Panels(status=f"editing {save_path}")
        self.ctx: moderngl.Context | None = None
        self.textures: dict[str, moderngl.Texture] = {}
        self.last_edit = time.monotonic()
        self.full_shown = False
        self.conditions_shown = False
        self.frame = 0
        self.layout_file = os.environ.get("THAUMATROPE_EDITOR_LAYOUT")
        self._written_layout = ""
        self._drag_from: tuple[float, float] | None = None

    # -- GL ------------------------------------------------------------------------------
    def _texture(self, name: str, rgb: np.ndarray) -> int:
        """Upload ``rgb`` (float in [0, 1], rows top first) as texture ``name``; its GL id."""
        pixels = (np.clip(rgb[..., :3], 0, 1) * 255 + 0.5).astype(np.uint8)
        size = (pixels.shape[1], pixels.shape[0])
        texture = self.textures.get(name)
        if texture is None or texture.size != size:
            if texture is not None:
                texture.release()
            texture = self.ctx.texture(size, 3, alignment=1)
            self.textures[name] = texture
        texture.write(np.ascontiguousarray(pixels).tobytes())
        return texture.glo

    def _changed(self) -> None:
        self.last_edit = time.monotonic()
        self.full_shown = False
        self.conditions_shown = False
        self.session.invalidate()

    def _status(self, problem: str | None, done: str = "") -> None:
        if problem:
            self.panels.status = f"refused: {problem}"
        elif done:
            self.panels.status = done

    # -- the frame -----------------------------------------------------------------------
    def gui(self) -> None:
        """One frame: render what changed, draw every panel, handle the keys."""
        if self.ctx is None:
            self.ctx = moderngl.create_context()
            self.session.attach(self.ctx)
        still = time.monotonic() - self.last_edit > STILL_S
        if still and not self.full_shown:
            self.session.render_view(full=True, layout=self.panels.layout)
            self.session.evaluate_probes()
            self.full_shown = True
        elif self.session.view is None:
            self.session.render_view(full=False, layout=self.panels.layout)
        if still and self.full_shown and not self.conditions_shown:
            self.session.render_conditions(CONDITION_VIEW)
            self.conditions_shown = True
        self.ctx.screen.use()  # the caster left its framebuffer bound; ImGui draws to the window
        self._keys()
        self._render_panel()
        self._transfer_panel()
        self._view_panel()
        self._probe_panel()
        self._conditions_panel()
        self._status_bar()
        self.frame += 1
        self._write_layout()

    def _place(self, name: str, x: float, y: float, w: float, h: float, title: bool = True) -> bool:
        imgui.set_next_window_pos((x, y), imgui.Cond_.always)
        imgui.set_next_window_size((w, h), imgui.Cond_.always)
        flags = imgui.WindowFlags_.no_move | imgui.WindowFlags_.no_resize | imgui.WindowFlags_.no_collapse
        if not title:
            flags |= imgui.WindowFlags_.no_title_bar
        return imgui.begin(name, None, flags)[0]

    def _rect(self, name: str) -> None:
        low, high = imgui.get_item_rect_min(), imgui.get_item_rect_max()
        self.panels.rects[name] = [low.x, low.y, high.x, high.y]

    def _button(self, label: str, name: str) -> bool:
        pressed = imgui.button(label)
        self._rect(name)
        return pressed

    def _keys(self) -> None:
        """Ctrl+S, Ctrl+Z and Ctrl+Y from anywhere in the window (ImGui's shortcut routing: the chord
        is matched at the key's press, whatever frame the modifier's own event fell in)."""
        route = imgui.InputFlags_.route_global
        if imgui.shortcut(int(imgui.Key.mod_ctrl | imgui.Key.s), route):
            self.save()
        elif imgui.shortcut(int(imgui.Key.mod_ctrl | imgui.Key.z), route):
            self.undo()
        elif imgui.shortcut(int(imgui.Key.mod_ctrl | imgui.Key.y), route):
            self.redo()

    def undo(self) -> None:
        if self.editor.undo():
            self._changed()
            self.panels.status = "undone"

    def redo(self) -> None:
        if self.editor.redo():
            self._changed()
            self.panels.status = "redone"

    def save(self) -> None:
        self.panels.status = self.session.save(self.save_path)

    # -- panels --------------------------------------------------------------------------
    def _render_panel(self) -> None:
        self._place("Render", 0, 0, 540, 470)
        for index, name in enumerate(LAYOUTS):
            if index:
                imgui.same_line()
            if imgui.radio_button(name, self.panels.layout == name) and self.panels.layout != name:
                self.panels.layout = name
                self._changed()
            self._rect(f"layout {name}")
        view = self.session.view
        if view is not None:
            corner = imgui.get_cursor_pos()
            imgui.image(imgui.ImTextureRef(self._texture("view", view)), PREVIEW)
            imgui.set_cursor_pos(corner)
            imgui.invisible_button("##render", PREVIEW)  # the image takes no clicks; this button over it does
            self._rect("render")
            self._render_mouse()
        imgui.text(self.session.view_note)
        imgui.end()

    def _render_mouse(self) -> None:
        """A drag on the render turns the view (every pixel moved, the release frame's too); a click
        with a probe tool places that probe."""
        mouse = imgui.get_mouse_pos()
        if self.panels.tool != "turn":
            if imgui.is_item_clicked(0):
                low = imgui.get_item_rect_min()
                self.place_probe(self.panels.tool, (mouse.x - low.x) / PREVIEW[0], (mouse.y - low.y) / PREVIEW[1])
            return
        if imgui.is_item_activated():
            self._drag_from = (mouse.x, mouse.y)
        if self._drag_from is not None and (imgui.is_item_active() or imgui.is_item_deactivated()):
            dx, dy = mouse.x - self._drag_from[0], mouse.y - self._drag_from[1]
            self._drag_from = (mouse.x, mouse.y)
            if dx or dy:
                self._apply(self.editor.rotate(dx * DEGREES_PER_PIXEL, -dy * DEGREES_PER_PIXEL))
        if imgui.is_item_deactivated():
            self._drag_from = None
            self.editor.end_gesture()

    def place_probe(self, colour: str, u: float, v: float) -> None:
        """Place ``colour``'s probe where the ray through the render's point ``(u, v)`` (fractions
        of its width and height) meets the material."""
        scene = self.editor.scene()
        camera = scene.camera
        eye = "left" if self.panels.layout == "mono" else "cyclopean"
        column = u * camera.width_px * (2 if self.panels.layout == "side-by-side" else 1) % camera.width_px
        origin, direction = ray_through(camera, eye, column, v * camera.height_px)
        centre = pick(self.session.probe_view(), origin, direction, self.panels.pick_opacity)
        if centre is None:
            self.panels.status = f"{colour} probe: the ray meets no material there; click on the object"
            return
        problem = self.editor.set_probe(colour, centre)
        self._status(problem, f"{colour} probe placed at " + ", ".join(f"{c:.3f}" for c in centre))
        if problem is None:
            self._changed()

    def _transfer_panel(self) -> None:
        self._place("Transfer function", 540, 0, 740, 470)
        scene = self.editor.scene()
        points = self.editor.points()
        counts, edges = self.session.histogram()
        if implot.begin_plot("##tf", (720, 300)):
            implot.setup_axis(implot.ImAxis_.x1, "windowed value")
            implot.setup_axis(implot.ImAxis_.y1, "voxels (log)", implot.AxisFlags_.auto_fit)
            implot.setup_axis_scale(implot.ImAxis_.y1, implot.Scale_.log10)
            implot.setup_axis(implot.ImAxis_.y2, "opacity", implot.AxisFlags_.lock | implot.AxisFlags_.opposite)
            implot.setup_axis_limits(implot.ImAxis_.x1, 0.0, 1.0, imgui.Cond_.always)
            implot.setup_axis_limits(implot.ImAxis_.y2, 0.0, 1.0, imgui.Cond_.always)
            centres = (0.5 * (edges[:-1] + edges[1:])).astype(np.float64)
            implot.plot_shaded("histogram", centres, np.maximum(counts, 1).astype(np.float64), 1.0)
            implot.set_axes(implot.ImAxis_.x1, implot.ImAxis_.y2)
            xs = np.array([p[0] for p in points], dtype=np.float64)
            implot.plot_line("opacity", xs, np.array([p[4] for p in points], dtype=np.float64))
            pixels = []
            released = imgui.is_mouse_released(0)
            for index, p in enumerate(points):
                colour = imgui.ImVec4(p[1], p[2], p[3], 1.0)
                size = 7 if index == self.panels.selected_point else 5
                moved, x, y, clicked, _, held = implot.drag_point(index, p[0], p[4], colour, size)
                if clicked or held:
                    self.panels.selected_point = index
                if moved:
                    problem = self.editor.move_point(index, x, y)
                    self._status(problem)
                    if problem is None:
                        self._changed()
                pixel = implot.plot_to_pixels(p[0], p[4])
                pixels.append([pixel.x, pixel.y])
            if released:
                self.editor.end_gesture()
            self.panels.point_pixels = pixels
            implot.end_plot()
        self._rect("transfer plot")
        selected = min(self.panels.selected_point, len(points) - 1)
        self.panels.selected_point = selected
        imgui.text(f"point {selected + 1} of {len(points)}: value {points[selected][0]:.3f}, "
                   f"opacity {points[selected][4]:.3f} per reference step")
        changed, rgb = imgui.color_edit3("colour", points[selected][1:4])
        self._rect("colour")
        if changed:
            self._apply(self.editor.set_point_colour(selected, rgb))
        if self._button("add point", "add point"):
            following = points[min(selected + 1, len(points) - 1)][0]
            self._apply(self.editor.add_point(0.5 * (points[selected][0] + following)))
        imgui.same_line()
        if self._button("remove point", "remove point"):
            self._apply(self.editor.remove_point(selected))
            self.panels.selected_point = max(selected - 1, 0)
        imgui.same_line()
        changed, on = imgui.checkbox("pre-integrated", scene.preintegrated)
        self._rect("pre-integrated")
        if changed:
            self._apply(self.editor.set_preintegrated(on))
        window = scene.window
        changed, bounds = imgui.drag_float2(f"window ({window['mode']})", [window["low"], window["high"]], 0.05)
        self._rect("window")
        if changed:
            self._apply(self.editor.set_window(*bounds))
        if imgui.is_item_deactivated_after_edit():
            self.editor.end_gesture()
        imgui.end()

    def _apply(self, problem: str | None) -> None:
        self._status(problem)
        if problem is None:
            self._changed()

    def _view_panel(self) -> None:
        self._place("View and cuts", 540, 470, 740, 170)
        scene = self.editor.scene()
        changed, angles = imgui.drag_float2("azimuth, elevation", [scene.azimuth, scene.elevation], 0.5)
        self._rect("angles")
        if changed:
            self._apply(self.editor.rotate(angles[0] - scene.azimuth, angles[1] - scene.elevation))
        for index, cut in enumerate(scene.cuts):
            imgui.push_id(index)
            changed, point = imgui.slider_float3("point", list(cut.point), 0.0, 1.0)
            self._rect(f"cut {index} point")
            if changed:
                self._apply(self.editor.set_cut(index, point, cut.normal))
            imgui.same_line()
            if self._button("remove", f"cut {index} remove"):
                self._apply(self.editor.remove_cut(index))
            changed, normal = imgui.slider_float3("normal", list(cut.normal), -1.0, 1.0)
            if changed and any(normal):
                self._apply(self.editor.set_cut(index, cut.point, normal))
            imgui.pop_id()
        if self._button("add cut plane", "add cut"):
            self._apply(self.editor.add_cut())
        imgui.end()

    def _probe_panel(self) -> None:
        self._place("Probes", 0, 470, 540, 170)
        imgui.text("click the render with:")
        for tool in TOOLS:
            imgui.same_line()
            if imgui.radio_button(tool if tool == "turn" else f"{tool} probe", self.panels.tool == tool):
                self.panels.tool = tool
            self._rect(f"tool {tool}")
        imgui.set_next_item_width(200)
        _, self.panels.pick_opacity = imgui.slider_float(
            "pick depth: opacity in front", self.panels.pick_opacity, 0.05, 0.95, "%.2f"
        )
        self._rect("pick depth")
        scene = self.editor.scene()
        if scene.probes is None:
            imgui.text_wrapped("no probes yet: choose red probe, click the object; then green")
        else:
            for name in ("red", "green"):
                centre = getattr(scene.probes, name)
                imgui.text(f"{name}: " + ", ".join(f"{c:.3f}" for c in centre))
        verdict = self.session.probe_verdict
        if verdict is None:
            imgui.text("checking the probe rules ...")
        elif not verdict:
            imgui.text_colored(imgui.ImVec4(0.4, 1.0, 0.4, 1.0), "every probe rule passes")
        else:
            for line in verdict:
                imgui.text_colored(imgui.ImVec4(1.0, 0.45, 0.4, 1.0), "")
                imgui.same_line()
                imgui.text_wrapped(line)
        imgui.end()

    def _conditions_panel(self) -> None:
        self._place("Conditions", 0, 640, 1280, 190)
        frames = self.session.condition_frames
        imgui.set_next_item_width(160)
        changed, gain = imgui.drag_float("traditional gain", self.editor.scene().pipeline.traditional_gain,
                                         0.005, 0.5, 1.0, "%.3f")
        self._rect("traditional gain")
        if changed:
            self._apply(self.editor.set_traditional_gain(gain))
        if imgui.is_item_deactivated_after_edit():
            self.editor.end_gesture()
        if not frames:
            imgui.text("rendered when the scene is still ...")
        for index, condition in enumerate(CONDITIONS):
            if condition not in frames:
                continue
            if index:
                imgui.same_line()
            imgui.begin_group()
            images = frames[condition]
            shown = images[self.frame % len(images)]  # the thaumatrope alternates its frames, refresh by refresh
            imgui.image(imgui.ImTextureRef(self._texture(f"condition {condition}", shown)), CONDITION_VIEW)
            imgui.end_group()
            imgui.same_line()
            imgui.begin_group()
            imgui.text(condition)
            imgui.push_text_wrap_pos(imgui.get_cursor_pos_x() + 200)
            for line in self.session.condition_notes.get(condition, []):
                imgui.text_wrapped(line)
            imgui.pop_text_wrap_pos()
            imgui.end_group()
        imgui.end()

    def _status_bar(self) -> None:
        self._place("Status", 0, 830, 1280, 30, title=False)
        flag = "*" if self.editor.modified else ""
        imgui.text(f"{flag}{self.save_path.name}: {self.panels.status}   (Ctrl+S save, Ctrl+Z undo, Ctrl+Y redo)")
        imgui.end()

    def _write_layout(self) -> None:
        if not self.layout_file:
            return
        scene = self.editor.scene()
        document = {
            "rects": self.panels.rects,
            "points": self.panels.point_pixels,
            "status": self.panels.status,
            "modified": self.editor.modified,
            "azimuth": scene.azimuth,
            "elevation": scene.elevation,
            "probes": None if scene.probes is None else {"red": scene.probes.red, "green": scene.probes.green},
            "probe_verdict": self.session.probe_verdict,
            "conditions": sorted(self.session.condition_frames),
            "full_resolution": self.full_shown,
            "frame": self.frame,
            "pick_opacity": self.panels.pick_opacity,
        }
        text = json.dumps(document)
        if text != self._written_layout:
            partial = Path(f"{self.layout_file}.partial")
            partial.write_text(text)
            partial.replace(self.layout_file)
            self._written_layout = text


def run_window(editor: SceneEditor, save_path: Path) -> None:
    """Open the editor's window until it is closed."""
    window = EditorWindow(editor, save_path)
    params = hello_imgui.RunnerParams()
    params.app_window_params.window_title = f"thaumatrope edit {save_path.name}"
    params.app_window_params.window_geometry.size = WINDOW
    params.imgui_window_params.show_menu_bar = False
    params.ini_disable = True
    params.fps_idling.enable_idling = False
    params.callbacks.show_gui = window.gui
    addons = immapp.AddOnsParams(with_implot=True)
    immapp.run(params, addons)
    if editor.modified:
        print(f"thaumatrope: warning: edit: {save_path}: closed with unsaved changes (not written)", file=sys.stderr)


