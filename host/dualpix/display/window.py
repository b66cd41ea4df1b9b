"""The window projector: a glfw fullscreen window on a chosen monitor, vsync on.

Frames are drawn exactly as offscreen (:class:`dualpix.display.projector.Projector`) into a frame
buffer, then put on the window in the chosen colour channel (a packed bit-plane frame byte for
byte, all three channels) and swapped at the display's refresh. Window managers move and resize
windows: the monitor, position and size are checked after opening, and a window that is not
where it was asked for stops the scan before it starts.
"""

import ctypes
import time

import numpy as np

from dualpix.display.frame_timing import FrameTimer, SimulatedVsync
from dualpix.display.gl import (
    TexturedQuad,
    choose_monitor,
    create_gl_window,
    glfw_module,
    monitor_label,
    release_gl_window,
)
from dualpix.display.projector import CHANNELS, PACKED_FRAGMENT, Projector, ProjectorSettings
from dualpix.errors import DualpixError

_BLIT_FRAGMENT = """
#version 330
uniform sampler2D frame;
uniform vec3 channel;
in vec2 uv;
out vec4 colour;
void main() {
    colour = vec4(texture(frame, uv).r * channel, 1.0);
}
"""
SETTLE_POLLS = 3
"""event polls after opening, so the window manager has placed the window before it is checked"""


class WindowProjector(Projector):
    """Fullscreen on one monitor at its current mode; the frame is the monitor's size."""

    def __init__(self, monitor: str, settings: ProjectorSettings | None = None, publish=None):
        import moderngl

        settings = settings or ProjectorSettings()
        glfw = glfw_module()
        self._glfw = glfw
        self._window = None
        try:
            chosen = choose_monitor(glfw, monitor)
            mode = glfw.get_video_mode(chosen)
            width, height = mode.size.width, mode.size.height
            self._window = self._open(chosen, width, height, bool(settings.clock))
            ctx = moderngl.create_context()
            super().__init__(ctx, (height, width), settings, publish)
            self._check(monitor, chosen, width, height)
        except BaseException:
            self._release()
            raise
        self.monitor = monitor_label(glfw, chosen)
        self.timer = FrameTimer(settings.clock or mode.refresh_rate)
        self._vsync = SimulatedVsync(settings.clock) if settings.clock else None
        if settings.bitplanes:
            self._blit = TexturedQuad(ctx, PACKED_FRAGMENT, rows_up=True)
        else:
            self._blit = TexturedQuad(ctx, _BLIT_FRAGMENT, rows_up=True)
            self._blit.program["channel"].value = CHANNELS[settings.channel]

    def _open(self, monitor, width: int, height: int, simulated_clock: bool):
        glfw = self._glfw
        hints = ((glfw.AUTO_ICONIFY, False), (glfw.REFRESH_RATE, glfw.DONT_CARE))
        window = create_gl_window(glfw, (width, height), "dualpix", monitor, hints)
        glfw.swap_interval(0 if simulated_clock else 1)  # vsync, unless a simulated clock paces
        glfw.set_input_mode(window, glfw.CURSOR, glfw.CURSOR_HIDDEN)
        return window

    def _check(self, wanted: str, monitor, width: int, height: int) -> None:
        """Stop if the window is not fullscreen on the monitor it was opened for."""
        glfw = self._glfw
        for _ in range(SETTLE_POLLS):
            glfw.poll_events()
        on = glfw.get_window_monitor(self._window)
        same = bool(on) and ctypes.addressof(on.contents) == ctypes.addressof(monitor.contents)
        size = tuple(glfw.get_framebuffer_size(self._window))
        position = tuple(glfw.get_window_pos(self._window))
        if not same or size != (width, height) or position != tuple(glfw.get_monitor_pos(monitor)):
            where = monitor_label(glfw, on) if on else "no monitor (not fullscreen)"
            raise DualpixError(
                f"window:{wanted} is {size[0]}x{size[1]}+{position[0]}+{position[1]} on {where}, "
                f"not fullscreen on {monitor_label(glfw, monitor)}: the window manager moved or "
                "resized it; turn off its placement rules for 'dualpix' or choose another monitor"
            )

    def _do_present(self) -> float:
        """Put the frame on the window in the chosen channel and swap at the next refresh.

        With a simulated clock the frame is on the display at the tick, not when this thread
        wakes from its sleep: a host that wakes late has not made the display miss a refresh.
        """
        screen = self._ctx.screen
        screen.use()
        screen.viewport = (0, 0, self.frame_shape[1], self.frame_shape[0])
        self._fbo.color_attachments[0].use(0)
        self._blit.render()
        self._glfw.swap_buffers(self._window)
        shown = self._vsync.wait() if self._vsync is not None else time.perf_counter()
        self._glfw.poll_events()
        return shown

    def read_window(self) -> np.ndarray:
        """What the window shows, (height, width, 3) float32, row 0 at the top."""
        height, width = self.frame_shape
        raw = np.frombuffer(self._ctx.screen.read(components=3, alignment=1), dtype=np.uint8)
        return np.flipud(raw.reshape(height, width, 3)).astype(np.float32) / 255.0

    def close(self) -> None:
        self._release()

    def _release(self) -> None:
        release_gl_window(self)
