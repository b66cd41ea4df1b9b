"""Projectors: draw a pattern grid into its region of the projector frame with moderngl.

Every projector draws the same way: the 0/1 grid uploaded as a texture and sampled with nearest
filtering into the region, so each pattern pixel is a whole block of projector pixels, mapped
through the black and white levels and the display's gamma into a frame buffer that can be read
back. ``offscreen`` stops there (EGL, no display: tests and the simulator); ``window:MONITOR``
(:mod:`dualpix.display.window`) then puts the frame on a fullscreen window in the chosen colour
channel.

With ``bitplanes=N`` the frame is a packed video frame instead: up to N grids at once, each one
bit of every pixel of the 24-bit RGB frame, drawn by the same nearest-neighbour quad with no
levels or gamma (a bit plane is a bit, not a grey level). A DLP controller in video pattern mode
(TI DLPC350 in the LightCrafter 4500; DLPC3478 in its 1-bit external pattern mode) shows each bit
as its own binary pattern, in TI's pattern-number order: the DLPC350 Programmer's Guide
(DLPU010G, Table 2-70 "Pattern Number Mapping", under the Pattern Display LUT Definition)
numbers the 1-bit patterns 0-7 = G0-G7, 8-15 = R0-R7, 16-23 = B0-B7, bit 0 the least
significant bit of its colour. :data:`PLANE_BITS` is the one definition of that order
(:func:`pack_planes` and :func:`unpack_planes` in numpy, the shader's bit table, the tests); see
docs/projector.md for the sources and what could not be verified.
"""

import time
from dataclasses import dataclass
from urllib.parse import parse_qsl

import numpy as np

from dualpix.display.bitplanes import MAX_PLANES, pack_planes, unpack_planes
from dualpix.display.frame_timing import FrameTimer, SimulatedVsync
from dualpix.display.gl import TexturedQuad
from dualpix.errors import DualpixError
from dualpix.patterns import Placement

_FRAGMENT = """
#version 330
uniform sampler2D grid;
uniform float black;
uniform float white;
uniform float inverse_gamma;
in vec2 uv;
out vec4 colour;
void main() {
    float level = mix(black, white, texture(grid, uv).r);
    colour = vec4(vec3(pow(level, inverse_gamma)), 1.0);
}
"""
PACKED_FRAGMENT = """
#version 330
uniform sampler2D frame;
in vec2 uv;
out vec4 colour;
void main() {
    colour = vec4(texture(frame, uv).rgb, 1.0);
}
"""
"""a packed frame: each cell's RGB bytes, packed by :func:`pack_planes`, copied to its pixels
(a byte read as byte / 255 and written back rounded is the same byte); the window copies the
frame onto the screen with it too, all 24 bits unchanged"""
GREY_OPTIONS = ("black", "white", "gamma", "channel")
"""the options that make a 0/1 frame into light, meaningless for bit planes"""
AUTO_CELL = 2
GREY_CODES = 255
"""a grid is uploaded as 8-bit codes: grey level l is shown as round(255 l) / 255"""
CHANNELS = {
    "white": (1.0, 1.0, 1.0),
    "r": (1.0, 0.0, 0.0),
    "g": (0.0, 1.0, 0.0),
    "b": (0.0, 0.0, 1.0),
}


@dataclass(frozen=True)
class ProjectorSettings:
    """How a 0/1 frame becomes light: levels in linear light, the display's gamma, the colour
    channel lit (the paper scans colour as three channel scans), and an optional simulated
    display clock for displays without vsync (Xvfb, the dummy driver)."""

    black: float = 0.0
    white: float = 1.0
    gamma: float = 1.0
    channel: str = "white"
    clock: float = 0.0
    """Hz of a simulated vsync that paces a window's frames; 0: the display's own"""
    sync: int = 0
    """side in projector pixels of the sync patch in the frame's top left corner, lit on odd
    frames and dark on even ones; 0: none"""
    bitplanes: int = 0
    """binary frames packed into each 24-bit video frame for a DLP's video pattern mode
    (1..24, :meth:`Projector.show_planes`); 0: one frame per video frame, as grey levels"""

    def __post_init__(self) -> None:
        if not (0.0 <= self.black < self.white <= 1.0):
            raise DualpixError(
                f"projector levels black={self.black} white={self.white}: need "
                "0 <= black < white <= 1"
            )
        if not (0.1 <= self.gamma <= 10.0):
            raise DualpixError(f"projector gamma={self.gamma} must be 0.1..10 (a display: ~2.2)")
        if self.channel not in CHANNELS:
            raise DualpixError(
                f"projector channel={self.channel!r} is unknown; use {', '.join(CHANNELS)}"
            )
        if not (0.0 <= self.clock <= 10000.0):
            raise DualpixError(f"projector clock={self.clock} must be 0..10000 Hz")
        if not (0 <= self.sync <= 1024) or self.sync != int(self.sync):
            raise DualpixError(f"projector sync={self.sync} must be a patch side of 0..1024 pixels")
        if not (0 <= self.bitplanes <= MAX_PLANES) or self.bitplanes != int(self.bitplanes):
            raise DualpixError(
                f"projector bitplanes={self.bitplanes} must be a whole number of planes "
                f"1..{MAX_PLANES}"
            )
        defaults = ProjectorSettings.__dataclass_fields__
        changed = [k for k in GREY_OPTIONS if getattr(self, k) != defaults[k].default]
        if self.bitplanes and changed:
            raise DualpixError(_grey_options_refused(self.bitplanes, changed))

    @classmethod
    def from_query(cls, query: str, spec: str) -> "ProjectorSettings":
        """``black=…&white=…&gamma=…&channel=r|g|b|white&clock=HZ&sync=PIXELS`` or
        ``bitplanes=N&clock=HZ&sync=PIXELS`` from a projector spec."""
        given: dict = {}
        for key, value in parse_qsl(query, keep_blank_values=True):
            if key == "channel":
                given[key] = value
            elif key in ("black", "white", "gamma", "clock", "sync", "bitplanes"):
                try:
                    number = float(value)
                except ValueError:
                    raise DualpixError(
                        f"projector {spec!r}: {key}={value!r} is not a number"
                    ) from None
                whole = key in ("sync", "bitplanes") and number.is_integer()
                given[key] = int(number) if whole else number
            else:
                raise DualpixError(
                    f"projector {spec!r}: option {key!r} is unknown; "
                    "use black, white, gamma, channel, clock, sync, bitplanes"
                )
        if "bitplanes" in given:
            if given["bitplanes"] == 0:
                raise DualpixError(
                    f"projector {spec!r}: bitplanes=0 must be a whole number of planes "
                    f"1..{MAX_PLANES} (leave it out for one frame per video frame)"
                )
            grey = [key for key in GREY_OPTIONS if key in given]
            if grey:
                raise DualpixError(
                    f"projector {spec!r}: " + _grey_options_refused(given["bitplanes"], grey)
                )
        return cls(**given)


def _grey_codes(levels: np.ndarray) -> np.ndarray:
    """Grey levels as the texture's 8-bit codes, rounded to the nearest (not truncated)."""
    return np.rint(np.clip(levels, 0.0, 1.0) * GREY_CODES).astype(np.uint8)


def shown_levels(levels: np.ndarray) -> np.ndarray:
    """The grey levels a projector really shows for ``levels``: what T is compared under."""
    return _grey_codes(levels).astype(np.float32) / GREY_CODES


def _grey_options_refused(bitplanes, options: list[str]) -> str:
    named = ", ".join(options)
    return (
        f"bitplanes={bitplanes} packs bits, not grey levels: {named} "
        f"{'does' if len(options) == 1 else 'do'} not apply to a bit-plane frame; leave "
        f"{'it' if len(options) == 1 else 'them'} out (set the projector's LEDs instead)"
    )


class Projector:
    """The drawing shared by every projector; subclasses open a context and present frames.

    With no ``frame_shape`` the frame is sized when a grid is placed: ``AUTO_CELL`` projector
    pixels per pattern pixel, the region filling the frame, so simulated scans of any size run
    fast while still exercising the nearest-neighbour upscaling.
    """

    def __init__(self, ctx, frame_shape, settings: ProjectorSettings, publish=None):
        import moderngl

        # optional hook, called with the projector after each frame is drawn (a virtual
        # board's screen publisher reads the frame from there)
        self.publish = publish
        self.settings = settings
        self.frame_shape = tuple(frame_shape) if frame_shape else None
        self._ctx = ctx
        self._moderngl = moderngl
        self._fbo = None
        self.bitplanes = settings.bitplanes
        """binary frames per packed video frame; 0: frame by frame"""
        if self.bitplanes:
            self._quad = TexturedQuad(ctx, PACKED_FRAGMENT)
        else:
            self._quad = TexturedQuad(ctx, _FRAGMENT)
            self._quad.program["black"].value = settings.black
            self._quad.program["white"].value = settings.white
            self._quad.program["inverse_gamma"].value = 1.0 / settings.gamma
        self._texture = None
        self.placement: Placement | None = None
        self.frames_shown = 0
        self.sync_on = False
        """whether the last frame shown had its sync patch lit"""
        self.shown_at = 0.0
        """``time.perf_counter()`` when the last frame was shown (a simulated display's latency
        counts from there)"""
        self.timer = FrameTimer()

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
        placement = Placement.within(self.frame_shape, grid_shape, bounds)
        x, y, _, _ = placement.region
        if self.settings.sync and x < self.settings.sync and y < self.settings.sync:
            raise DualpixError(
                f"projector sync patch ({self.settings.sync} pixels, top left) overlaps the "
                f"pattern region {placement.region}; place the grid clear of it with --region"
            )
        self.placement = placement
        if self._fbo is None:
            # a packed frame needs all three colour bytes (RGBA8: RGB8 need not be renderable)
            frame = self._ctx.texture((width, height), 4 if self.bitplanes else 1, dtype="f1")
            if self.bitplanes:  # a window copies it texel for pixel, bits untouched
                frame.filter = (self._moderngl.NEAREST, self._moderngl.NEAREST)
            self._fbo = self._ctx.framebuffer(color_attachments=[frame])
        if self._texture is not None:
            self._texture.release()
        # packed: each cell's three bytes, the planes already in their bits
        components = 3 if self.bitplanes else 1
        self._texture = self._ctx.texture((gw, gh), components, dtype="f1", alignment=1)
        self._texture.filter = (self._moderngl.NEAREST, self._moderngl.NEAREST)
        self._texture.repeat_x = self._texture.repeat_y = False
        return self.placement

    def show(self, grid: np.ndarray) -> None:
        """Display a 0/1 grid of the placed shape in the region; black everywhere else. A
        float grid of grey levels in [0, 1] is shown as :func:`shown_levels` of it: linear
        light between the black and white levels, gamma-encoded like 0 and 1."""
        self._require_placement()
        if self.bitplanes:
            raise DualpixError(
                f"a bitplanes={self.bitplanes} projector shows packed frames (show_planes()), "
                "not one grid per frame"
            )
        grid = np.asarray(grid)
        if grid.shape != self.placement.grid_shape:
            raise DualpixError(
                f"pattern grid {grid.shape} does not match the placed {self.placement.grid_shape}"
            )
        self._do_show(grid)

    def show_planes(self, grids) -> None:
        """Display 1..``bitplanes`` 0/1 grids of the placed shape as one packed video frame:
        grid i in bit ``PLANE_BITS[i]`` of each pixel of the region (G0 first), the planes past
        the last grid dark, and black (every bit 0) outside the region."""
        self._require_placement()
        if not self.bitplanes:
            raise DualpixError(
                "show_planes() needs a bit-plane projector: add bitplanes=N to the spec"
            )
        grids = [np.asarray(grid) for grid in grids]
        if not (1 <= len(grids) <= self.bitplanes):
            raise DualpixError(
                f"{len(grids)} bit planes for a bitplanes={self.bitplanes} projector: "
                f"show 1..{self.bitplanes} in one frame"
            )
        for grid in grids:
            if grid.shape != self.placement.grid_shape:
                raise DualpixError(
                    f"bit plane {grid.shape} does not match the placed {self.placement.grid_shape}"
                )
        self._texture.write(np.ascontiguousarray(pack_planes(np.stack(grids))).tobytes())
        self._draw()

    def _do_show(self, grid: np.ndarray) -> None:
        codes = _grey_codes(grid) if grid.dtype.kind == "f" else grid * GREY_CODES
        self._texture.write(np.ascontiguousarray(codes, dtype=np.uint8).tobytes())
        self._draw()

    def _draw(self) -> None:
        """Draw the uploaded grid texture into the region and show the frame."""
        self._texture.use(0)
        self._clear()
        x, y, width, height = self.placement.region
        self._fbo.viewport = (x, self.frame_shape[0] - y - height, width, height)
        self._quad.render()
        self._shown()

    def blank(self) -> None:
        """All projector pixels off (a dark frame: the black level outside the region too)."""
        self._require_placement()
        self._clear()
        self._shown()

    def _clear(self) -> None:
        self._fbo.use()
        self._fbo.clear(0.0, 0.0, 0.0, 1.0)

    @property
    def sync_region(self) -> tuple[int, int, int, int] | None:
        """The sync patch (x, y, width, height in projector pixels), if there is one."""
        side = self.settings.sync
        return (0, 0, side, side) if side else None

    def _shown(self) -> None:
        """Light or darken the sync patch, present the frame, count it, time it, and hand it
        to the publish hook."""
        if self.settings.sync:
            self.sync_on = self.frames_shown % 2 == 0  # frames count from 1: odd ones lit
            side, level = self.settings.sync, float(self.sync_on)
            viewport = (0, self.frame_shape[0] - side, side, side)
            self._fbo.clear(level, level, level, 1.0, viewport=viewport)
        ready = time.perf_counter()
        self.shown_at = self._do_present()
        self.frames_shown += 1
        self.timer.tick(ready, self.shown_at)
        if self.publish is not None:
            self.publish(self)

    def _do_present(self) -> float:
        """Put the frame on the display; returns when it got there (``time.perf_counter()``)."""
        self._ctx.finish()
        return time.perf_counter()

    def read_frame(self) -> np.ndarray:
        """The frame as float32 in [0, 1] (the values sent to the display), row 0 at the top."""
        self._require_placement()
        if self.bitplanes:
            raise DualpixError(
                f"a bitplanes={self.bitplanes} frame is bits, not one grey level per pixel: "
                "read it with read_packed_frame() or read_planes() (a simulated sensor reads "
                "each plane at its trigger edge: measure_planes)"
            )
        height, width = self.frame_shape
        self._fbo.viewport = (0, 0, width, height)
        raw = np.frombuffer(self._fbo.read(components=1, alignment=1), dtype=np.uint8)
        return np.flipud(raw.reshape(height, width)).astype(np.float32) / 255.0

    def read_packed_frame(self) -> np.ndarray:
        """A bit-plane projector's frame as sent to the display: (height, width, 3) uint8 RGB,
        row 0 at the top; :func:`unpack_planes` splits it."""
        self._require_placement()
        if not self.bitplanes:
            raise DualpixError(
                "read_packed_frame() needs a bit-plane projector (bitplanes=N); use read_frame()"
            )
        height, width = self.frame_shape
        self._fbo.viewport = (0, 0, width, height)
        raw = np.frombuffer(self._fbo.read(components=3, alignment=1), dtype=np.uint8)
        return np.flipud(raw.reshape(height, width, 3)).copy()

    def read_planes(self) -> np.ndarray:
        """The ``bitplanes`` planes of the frame shown, (N, height, width) uint8 of 0/1."""
        return unpack_planes(self.read_packed_frame(), self.bitplanes)

    def _require_placement(self) -> None:
        if self.placement is None:
            raise DualpixError("projector has no pattern region; call place() first")

    def close(self) -> None:
        self._ctx.release()

    def __enter__(self) -> "Projector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class OffscreenProjector(Projector):
    """A projector without a display: an EGL framebuffer that can be read back."""

    def __init__(self, frame_shape=None, publish=None, settings: ProjectorSettings | None = None):
        import moderngl

        try:
            ctx = moderngl.create_standalone_context(backend="egl")
        except Exception as error:  # moderngl raises plain Exception when EGL is missing
            raise DualpixError(
                f"cannot open an EGL context for the offscreen projector ({error}); "
                "install Mesa's EGL (Debian: libegl1 libgl1-mesa-dri)"
            ) from None
        super().__init__(ctx, frame_shape, settings or ProjectorSettings(), publish)
        clock = self.settings.clock
        self._vsync = SimulatedVsync(clock) if clock else None
        """``clock=HZ``: a simulated video clock with no display (a DLP's 60 Hz input)"""
        self.timer = FrameTimer(clock)

    def _do_present(self) -> float:
        """Finish drawing; with ``clock=HZ`` the frame is shown at the next tick of the clock."""
        self._ctx.finish()
        return self._vsync.wait() if self._vsync is not None else time.perf_counter()
