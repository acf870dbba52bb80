"""The participant's window: glfw + moderngl, vsync, the stereo composer, flips, keys, refresh checks.

:class:`Window` opens one window (fullscreen on a chosen monitor, or a plain one) with an
OpenGL 3.3 core context and swap interval 1, compiles ``compose.*.glsl`` (the GLSL twin of
:func:`study.presentation.compose.compose`) and flips: :meth:`Window.flip` swaps, waits for the GPU
(``glFinish``) and returns ``glfw.get_time()``: the time the frame went on screen. ``quad``
asks the driver for a quad-buffered stereo context and stops with :class:`InputError` when it
is refused: never a silent mono fallback. Keys come from Psychtoolbox's keyboard queue where it
loads, else from glfw's key callback (:mod:`study.presentation.keys`), stamped on the flips' clock.

The display check and its record: :mod:`study.presentation.display_check`.
"""

from __future__ import annotations

import ctypes
import math
import signal
import socket
import threading
from dataclasses import dataclass
from pathlib import Path

import glfw
import moderngl
import numpy as np

from study.presentation.compose import FRAME_SEQUENTIAL, MODE_CODES, Layout, image_offset, view_size
from study.presentation.keys import GLFW_BACKEND, KEY_CLOCK, Key, open_key_queue
from study.presentation.text import text_screen
from thaumatrope.errors import InputError, one_line
from thaumatrope.gl import standalone_context

HERE = Path(__file__).resolve().parent
GL_BACK_LEFT, GL_BACK_RIGHT, GL_BACK = 0x0402, 0x0403, 0x0405
#: Per-eye rate below which the thaumatrope condition is refused (100 Hz frame-sequential).
MIN_EYE_HZ = 50.0
KEY_NAMES = {glfw.KEY_ESCAPE: "escape", glfw.KEY_SPACE: "space", glfw.KEY_ENTER: "return", glfw.KEY_KP_ENTER: "return"}
@dataclass(frozen=True)
class Refresh:
    """The refresh rate measured from flips, the monitor's nominal one (0: unknown), and whether vsync holds."""

    measured_hz: float
    nominal_hz: float
    vsync: bool
    paced_hz: float | None = None  # flips paced by the software clock (vsync not in effect, overridden)

    def as_dict(self) -> dict:
        """JSON-ready."""
        return dict(self.__dict__)

    @classmethod
    def from_rate(cls, measured_hz: float, nominal_hz: float, paced_hz: float | None = None) -> Refresh:
        """A measured rate judged against the monitor's: vsync holds where they agree within 10%.

        A monitor that reports no rate (Xvfb, some VMs) cannot confirm that flips follow its refresh.
        """
        vsync = paced_hz is None and bool(nominal_hz) and abs(measured_hz - nominal_hz) <= 0.1 * nominal_hz
        return cls(measured_hz, nominal_hz, vsync, paced_hz)


def refresh_problem(layout: Layout, refresh: Refresh) -> str | None:
    """Why this display cannot show the thaumatrope alternation as the paper did (None: it can)."""
    if not refresh.vsync and refresh.paced_hz is None:
        nominal = (
            f"the monitor reports {refresh.nominal_hz:g} Hz" if refresh.nominal_hz else "the monitor reports no rate"
        )
        return (
            f"vsync is not in effect (flips at {refresh.measured_hz:.0f} Hz, {nominal}): "
            "frames cannot alternate on every refresh"
        )
    if not refresh.vsync:
        return "vsync is not in effect: flips are paced by a software clock, not by the display"
    per_eye = refresh.measured_hz / (2 if layout.mode in FRAME_SEQUENTIAL else 1)
    if per_eye < MIN_EYE_HZ:
        return (
            f"{refresh.measured_hz:.1f} Hz {'frame-sequential ' if layout.mode in FRAME_SEQUENTIAL else ''}"
            f"gives {per_eye:.1f} Hz per eye, under {MIN_EYE_HZ:g} Hz (the paper: "
            "60 Hz per eye, 120 Hz frame-sequential)"
        )
    return None


def eye_view(mode: str, framebuffer: tuple[int, int]) -> tuple[int, int]:
    """``(rows, columns)`` of one eye's view on a framebuffer (the ``-half`` modes: the whole virtual screen)."""
    return framebuffer if mode.endswith("-half") else view_size(mode, framebuffer)


def interleave_problem(layout: Layout, fullscreen: bool) -> str | None:
    """Why ``rows`` / ``columns`` cannot run in a window (None: they can, or another mode).

    A passive line-interleaved display (a polarised 3D monitor) sends the screen's even and odd
    lines to different eyes; in a window, which of the window's lines is even depends on where
    the window lands (and a move by one pixel swaps the eyes). Fullscreen, line 0 of the window
    is line 0 of the monitor, so ``--first-eye`` says which eye sees it.
    """
    if layout.mode in ("rows", "columns") and not fullscreen:
        return (
            f"--display {layout.mode} needs --fullscreen: in a window, which eye sees a "
            f"{'line' if layout.mode == 'rows' else 'column'} depends on where the window lands on the screen"
        )
    return None


def _init_glfw() -> bool:
    """``glfw.init()``, glfw's errors read with ``glfw.get_error()`` and reported in one line
    rather than raised or warned by pyGLFW (its process-wide setting, made when glfw is first used)."""
    glfw.ERROR_REPORTING = "ignore"
    return glfw.init()


def planned_framebuffer(screen: int, fullscreen: bool, size: tuple[int, int]) -> tuple[int, int] | None:
    """``(rows, columns)`` the window will have, asked of the monitor without opening it (None: no
    such screen or no display).

    Fullscreen: the monitor's mode; else ``size`` (width, height). A HiDPI desktop may give the
    window a larger framebuffer; :class:`Window` has the real one.
    """
    if not fullscreen:
        return size[1], size[0]
    if not _init_glfw():
        return None
    try:
        monitors = glfw.get_monitors()
        if not 0 <= screen < len(monitors):
            return None
        mode = glfw.get_video_mode(monitors[screen])
        return mode.size.height, mode.size.width
    finally:
        glfw.terminate()


class Window:
    """A vsynced window showing stereo pairs in one layout."""

    #: The flips' clock (s): glfw's timer, on Linux ``CLOCK_MONOTONIC`` less the time glfw started.
    clock = staticmethod(glfw.get_time)

    def __init__(
        self,
        layout: Layout,
        title: str = "thaumatrope",
        screen: int = 0,
        fullscreen: bool = False,
        size: tuple[int, int] = (1024, 768),
        first_text: str | None = None,
        key_backend: str = "glfw",
    ) -> None:
        """``first_text``: a windowed window stays hidden until it shows this text, so it is never seen black.
        ``key_backend``: :data:`study.presentation.keys.KEY_BACKENDS` (``auto``: Psychtoolbox's queue where it
        loads, else glfw's callback; ``psychtoolbox`` where it does not load: InputError). The commands ask for
        ``auto`` (``--keys``); here the default is the callback, since PsychHID, once loaded, holds a connection
        to the X server until the process exits, and ends the process with an X I/O error (exit 1) when that
        server went first (a test's private Xvfb)."""
        if not _init_glfw():
            raise InputError(
                "cannot open a window: "
                f"no display ({(glfw.get_error()[1] or b'glfw.init failed').decode(errors='replace')}); is DISPLAY set?"
            )
        monitors = glfw.get_monitors()
        if not 0 <= screen < len(monitors):
            glfw.terminate()
            raise InputError(f"--screen {screen}: this machine has {len(monitors)} screen(s), numbered from 0")
        self.monitor = monitors[screen]
        mode = glfw.get_video_mode(self.monitor)
        glfw.default_window_hints()
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.RESIZABLE, False)
        glfw.window_hint(glfw.STEREO, layout.mode == "quad")
        glfw.window_hint(glfw.VISIBLE, first_text is None)  # ignored fullscreen (glfw maps it at once)
        width, height = (mode.size.width, mode.size.height) if fullscreen else size
        self.window = glfw.create_window(width, height, title, self.monitor if fullscreen else None, None)
        if not self.window:
            reason = one_line((glfw.get_error()[1] or b"unknown").decode(errors="replace"))
            glfw.terminate()
            if layout.mode == "quad":
                raise InputError(
                    f"--display quad: the OpenGL driver refuses a quad-buffered stereo context ({reason}); "
                    "this machine cannot show quad-buffered stereo (it needs a driver with stereo enabled, e.g. NVIDIA "
                    "Quadro with 3D Vision); choose another --display mode"
                )
            raise InputError(f"cannot open a {width}x{height} window ({reason})")

        if standalone_context.cache_info().currsize:
            # Mesa (through libglvnd) answers a GLX MakeCurrent after an EGL context in the same
            # process with an X BadAccess error, which ends the process: refuse clearly instead.
            glfw.destroy_window(self.window)
            raise RuntimeError("open the presenter window before any offscreen (EGL) rendering in this process")
        glfw.make_context_current(self.window)
        glfw.swap_interval(1)
        self.layout = layout
        self.fullscreen = fullscreen
        self.nominal_hz = float(mode.refresh_rate or 0)
        self.monitor_name = glfw.get_monitor_name(self.monitor).decode(errors="replace")
        self.keys: list[Key] = []
        glfw.set_key_callback(self.window, self._on_key)  # keys of the fallback (the queue's: read and dropped)
        try:
            self.key_queue, self.key_fallback = open_key_queue(key_backend)
        except RuntimeError as error:
            glfw.destroy_window(self.window)
            glfw.terminate()
            raise InputError(f"--keys psychtoolbox: {error}") from None
        self.key_backend = GLFW_BACKEND if self.key_queue is None else self.key_queue.backend
        self.key_clock = KEY_CLOCK
        self._in_events = self._interrupted = False
        self._default_interrupt = None
        main_thread = threading.current_thread() is threading.main_thread()  # the only one that may set a handler
        if main_thread and signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not where Ctrl-C is ignored
            self._default_interrupt = signal.signal(signal.SIGINT, self._on_interrupt)
        self.ctx = moderngl.create_context()
        self.framebuffer = glfw.get_framebuffer_size(self.window)[::-1]  # (rows, columns)
        self.view = eye_view(layout.mode, self.framebuffer)
        self.program = self.ctx.program(
            vertex_shader=(HERE / "compose.vert.glsl").read_text(),
            fragment_shader=(HERE / "compose.frag.glsl").read_text(),
        )
        self.vao = self.ctx.vertex_array(self.program, [])
        self.empty = self.texture(np.zeros((1, 1, 4), np.uint8))
        for name, unit in (("left_image", 0), ("right_image", 1), ("overlay", 2)):
            self.program[name].value = unit
        self._set("mode", MODE_CODES["mono" if layout.mode == "quad" else layout.mode])
        self._set("first_eye", 0 if layout.first_eye == "left" else 1)
        self._set("shown_eye", 1 if layout.mode == "mono" and layout.mono_eye == "right" else 0)
        self._set("framebuffer", (self.framebuffer[1], self.framebuffer[0]))
        self._set("red_gain", layout.red_gain)
        self._set("cyan_gain", layout.cyan_gain)
        self._draw_buffer = None
        self.pace_s: float | None = None
        self._tick = 0.0  # the software clock's last tick (pace)
        if layout.mode == "quad":
            address = glfw.get_proc_address("glDrawBuffer")
            self._draw_buffer = ctypes.CFUNCTYPE(None, ctypes.c_uint)(address)
        if first_text is not None:
            self.show_text(first_text)
            glfw.show_window(self.window)
            self.show_text(first_text)

    def _set(self, name: str, value) -> None:
        if name in self.program:  # the GLSL compiler drops uniforms it does not need
            self.program[name].value = value

    def _on_key(self, _window, key: int, scancode: int, action: int, _mods: int) -> None:
        if action == glfw.RELEASE:
            return
        name = KEY_NAMES.get(key) or glfw.get_key_name(key, scancode)
        name = name.decode() if isinstance(name, bytes) else name
        self.keys.append(Key((name or f"key{key}").lower(), action == glfw.REPEAT, glfw.get_time()))

    def texture(self, image: np.ndarray) -> moderngl.Texture:
        """An RGB(A) uint8 image (row 0 = top) as a texture, sampled by ``texelFetch``."""
        image = np.ascontiguousarray(image, dtype=np.uint8)
        texture = self.ctx.texture((image.shape[1], image.shape[0]), image.shape[2], image.tobytes(), alignment=1)
        texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return texture

    def draw(
        self,
        pair: tuple[moderngl.Texture, moderngl.Texture] | None,
        overlay: moderngl.Texture | None = None,
    ) -> None:
        """Compose one frame into the back buffer(s): a stereo pair (or none) and an overlay (or none)."""
        self._set("has_image", pair is not None)
        self._set("has_overlay", overlay is not None)
        left, right = pair if pair is not None else (self.empty, self.empty)
        if pair is not None:
            top, side = image_offset(self.layout, self.framebuffer, (left.size[1], left.size[0]))
            self._set("image_offset", (side, top))
        left.use(0)
        right.use(1)
        (overlay or self.empty).use(2)
        if self._draw_buffer is None:
            self.vao.render(moderngl.TRIANGLES, vertices=3)
            return
        for buffer, eye in ((GL_BACK_LEFT, 0), (GL_BACK_RIGHT, 1)):
            self._draw_buffer(buffer)
            self._set("shown_eye", eye)
            self.vao.render(moderngl.TRIANGLES, vertices=3)
        self._draw_buffer(GL_BACK)

    def flip(self) -> float:
        """Poll the keys, swap at the next vertical blank, wait until done, poll again; the flip's
        time (glfw clock, s)."""
        self._events(glfw.poll_events)  # keys pressed before this swap are stamped before it
        if self.pace_s is not None:  # the next tick of a fixed clock, as a vertical blank: a late frame waits for it
            ticks = max(1, math.ceil((glfw.get_time() - self._tick) / self.pace_s))
            self._tick += ticks * self.pace_s
            while (wait := self._tick - glfw.get_time()) > 0:
                self._events(glfw.wait_events_timeout, wait)  # returns at each event: its key stamped as it arrives
        glfw.swap_buffers(self.window)
        self.ctx.finish()
        now = glfw.get_time()
        self._events(glfw.poll_events)
        return now

    def _events(self, process, *args) -> None:
        """glfw's ``process`` of the queued events (it calls the key callback), Ctrl-C kept.

        A KeyboardInterrupt raised inside a callback that glfw calls through ctypes is printed and
        dropped by ctypes, so a Ctrl-C whose handler runs there would be lost and the session would
        go on. While glfw processes events, the window's SIGINT handler only notes the Ctrl-C; it is
        raised here once glfw has returned.
        """
        self._in_events = True
        try:
            process(*args)
        finally:
            self._in_events = False
        if self._interrupted:
            self._interrupted = False
            raise KeyboardInterrupt

    def _on_interrupt(self, signum, frame) -> None:
        """SIGINT: KeyboardInterrupt at once, as Python's own handler, but noted for later while glfw calls back."""
        if self._in_events:
            self._interrupted = True
        else:
            raise KeyboardInterrupt

    def take_keys(self) -> list[Key]:
        """The key events since the last call (:attr:`key_backend`'s; stamps on the flips' clock)."""
        keys, self.keys = self.keys, []
        return keys if self.key_queue is None else self.key_queue.take()

    def show_text(self, text: str) -> None:
        """Show ``text`` centred on a black screen now (progress while nothing else can be shown). Keys pressed
        meanwhile stay queued: the next screen that takes keys drops those before its onset and counts them."""
        glfw.make_context_current(self.window)  # offscreen rendering in between may have made another context current
        overlay = self.texture(text_screen(text, self.view))
        self.draw(None, overlay)
        self.flip()
        overlay.release()

    def read_back(self) -> np.ndarray:
        """The back buffer as ``(rows, columns, 3)`` uint8, row 0 at the top (call after :meth:`draw`)."""
        rows, columns = self.framebuffer
        data = self.ctx.screen.read(components=3, alignment=1)
        return np.frombuffer(data, np.uint8).reshape(rows, columns, 3)[::-1]

    def measure_refresh(self, frames: int = 60, warm_up: int = 10, overlay: moderngl.Texture | None = None) -> Refresh:
        """Flip ``warm_up`` then ``frames`` frames (blank, or ``overlay``); the median interval of
        the latter gives the rate.

        Where vsync cannot hold, fewer frames give the rate (a software-rendered Xvfb window draws
        at 15-70 Hz, and every frame there is felt at the start of a session): flips paced by a
        software clock, 5 + 20; a monitor that reports no rate, 3 + 10 (the rate a refusal names).
        """
        if self.pace_s is not None:
            frames, warm_up = min(frames, 20), min(warm_up, 5)
        elif not self.nominal_hz:
            frames, warm_up = min(frames, 10), min(warm_up, 3)
        for _ in range(warm_up):
            self.draw(None, overlay)
            self.flip()
        flips = []
        for _ in range(frames + 1):
            self.draw(None, overlay)
            flips.append(self.flip())
        measured = 1.0 / max(float(np.median(np.diff(flips))), 1e-6)
        return Refresh.from_rate(measured, self.nominal_hz, None if self.pace_s is None else 1.0 / self.pace_s)

    def pace(self, hz: float, overlay: moderngl.Texture | None = None) -> Refresh:
        """Pace the flips by a software clock at ``hz`` (where vsync is not in effect: Xvfb, some VMs); re-measure."""
        self.pace_s = 1.0 / hz
        self._tick = glfw.get_time()
        return self.measure_refresh(overlay=overlay)

    def renderer(self) -> str:
        """The GL renderer string."""
        return self.ctx.info["GL_RENDERER"]

    def machine(self) -> str:
        """What a display check is valid for: host, monitor and GL renderer."""
        return f"{socket.gethostname()} / {self.monitor_name} / {self.renderer()}"

    def close(self) -> None:
        """Destroy the window and end glfw; Ctrl-C is Python's again."""
        if self._default_interrupt is not None:
            signal.signal(signal.SIGINT, self._default_interrupt)
            self._default_interrupt = None
        if self.key_queue is not None:
            self.key_queue.close()
        self.ctx.release()
        glfw.destroy_window(self.window)
        glfw.terminate()
