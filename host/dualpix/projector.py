"""Projectors: draw a pattern grid into its region of the projector frame with moderngl.

``offscreen`` renders through EGL with no display (tests and the simulator); frames are drawn
exactly as a window projector would draw them: the grid uploaded as a texture and sampled with
nearest filtering into the region, so each pattern pixel is a whole block of projector pixels.
"""

import re
import time

import numpy as np

from dualpix.errors import DualpixError
from dualpix.patterns import Placement

_VERTEX = """
#version 330
in vec2 corner;
out vec2 uv;
void main() {
    uv = vec2(corner.x, 1.0 - corner.y);  // texture row 0 is the top of the region
    gl_Position = vec4(corner * 2.0 - 1.0, 0.0, 1.0);
}
"""
_FRAGMENT = """
#version 330
uniform sampler2D grid;
in vec2 uv;
out vec4 colour;
void main() {
    colour = vec4(texture(grid, uv).rrr, 1.0);
}
"""
AUTO_CELL = 2


class OffscreenProjector:
    """A projector without a display: an EGL framebuffer that can be read back.

    With no ``frame_shape`` the frame is sized when a grid is placed: ``AUTO_CELL`` projector
    pixels per pattern pixel, the region filling the frame, so simulated scans of any size run
    fast while still exercising the nearest-neighbour upscaling.
    """

    def __init__(self, frame_shape: tuple[int, int] | None = None, publish=None):
        import moderngl

        # optional hook, called with the projector after each frame is drawn (a virtual
        # board's screen publisher reads the frame from there)
        self.publish = publish

        self.frame_shape = tuple(frame_shape) if frame_shape else None
        try:
            self._ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as error:  # moderngl raises plain Exception when EGL is missing
            raise DualpixError(
                f"cannot open an EGL context for the offscreen projector ({error}); "
                "install Mesa's EGL (Debian: libegl1 libgl1-mesa-dri)"
            ) from None
        self._moderngl = moderngl
        self._fbo = None
        program = self._ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        corners = np.array([0, 0, 1, 0, 0, 1, 1, 1], dtype="f4")
        self._quad = self._ctx.vertex_array(
            program, [(self._ctx.buffer(corners.tobytes()), "2f", "corner")]
        )
        self._texture = None
        self.placement: Placement | None = None
        self.frames_shown = 0
        self.shown_at = 0.0
        """``time.perf_counter()`` when the last frame was drawn (a simulated display's latency
        counts from there)"""

    def place(
        self, grid_shape: tuple[int, int], region: tuple[int, int, int, int] | None = None
    ) -> Placement:
        """Fix where pattern grids are drawn: the largest whole-pixel cell that fits ``region``
        (x, y, width, height in projector pixels; default the whole frame), centred in it."""
        gh, gw = grid_shape
        if self.frame_shape is None:
            self.frame_shape = (gh * AUTO_CELL, gw * AUTO_CELL)
        height, width = self.frame_shape
        bounds = region or (0, 0, width, height)
        self.placement = Placement.within(self.frame_shape, grid_shape, bounds)
        if self._fbo is None:
            height, width = self.frame_shape
            self._fbo = self._ctx.simple_framebuffer((width, height), components=1)
            self._fbo.use()
        if self._texture is not None:
            self._texture.release()
        self._texture = self._ctx.texture((gw, gh), 1, dtype="f1")
        self._texture.filter = (self._moderngl.NEAREST, self._moderngl.NEAREST)
        self._texture.repeat_x = self._texture.repeat_y = False
        return self.placement

    def show(self, grid: np.ndarray) -> None:
        """Display a 0/1 grid of the placed shape in the region; black everywhere else."""
        self._require_placement()
        grid = np.asarray(grid)
        if grid.shape != self.placement.grid_shape:
            raise DualpixError(
                f"pattern grid {grid.shape} does not match the placed {self.placement.grid_shape}"
            )
        self._texture.write(np.ascontiguousarray(grid * 255, dtype=np.uint8).tobytes())
        self._texture.use(0)
        self._fbo.clear(0.0, 0.0, 0.0, 1.0)
        x, y, width, height = self.placement.region
        self._fbo.viewport = (x, self.frame_shape[0] - y - height, width, height)
        self._quad.render(self._moderngl.TRIANGLE_STRIP)
        self._shown()

    def _shown(self) -> None:
        """Count the frame, note when it was drawn, and hand it to the publish hook."""
        self._ctx.finish()
        self.frames_shown += 1
        self.shown_at = time.perf_counter()
        if self.publish is not None:
            self.publish(self)

    def blank(self) -> None:
        """All projector pixels off (a dark frame)."""
        self._require_placement()
        self._fbo.clear(0.0, 0.0, 0.0, 1.0)
        self._shown()

    def read_frame(self) -> np.ndarray:
        """The displayed frame as float32 in [0, 1], row 0 at the top."""
        self._require_placement()
        height, width = self.frame_shape
        self._fbo.viewport = (0, 0, width, height)
        raw = np.frombuffer(self._fbo.read(components=1, alignment=1), dtype=np.uint8)
        return np.flipud(raw.reshape(height, width)).astype(np.float32) / 255.0

    def _require_placement(self) -> None:
        if self.placement is None:
            raise DualpixError("projector has no pattern region; call place() first")

    def close(self) -> None:
        self._ctx.release()

    def __enter__(self) -> "OffscreenProjector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_projector(spec: str) -> OffscreenProjector:
    """A projector from its CLI spec: ``offscreen`` (frame fitted to the grid) or
    ``offscreen:WIDTHxHEIGHT`` (a fixed frame, the grid centred in whole pixels)."""
    match = re.fullmatch(r"offscreen(?::(\d+)x(\d+))?", spec)
    if match is None:
        raise DualpixError(
            f"projector {spec!r} is not available; use offscreen or offscreen:WIDTHxHEIGHT"
        )
    if match.group(1) is None:
        return OffscreenProjector()
    width, height = int(match.group(1)), int(match.group(2))
    if not (1 <= width <= 8192 and 1 <= height <= 8192):
        raise DualpixError(f"projector size {width}x{height} must be 1..8192 on each side")
    return OffscreenProjector((height, width))
