"""A virtual display clock: when each frame the host shows becomes light a sensor can see.

Real projectors present frames at their refresh rate, some milliseconds after they were drawn,
and their light takes time to rise; a sensor read too early sees the frame before. The
simulated sensors run their readings through this model, so frame pacing, software
synchronisation and latency calibration are tested without hardware. Everything off (the
default) passes the light through unchanged and keeps simulated scans exact.
"""

import time
from dataclasses import dataclass, fields

import numpy as np

DISPLAY_FIELDS = ("fps", "latency", "jitter", "settle")
PLANE_FIELDS = ("exposure_us", "dark_us")
"""a simulated DLP's plane timing, as URL parameters of the sensor that watches it"""
REFERENCE_EXPOSURE_S = 1 / 60
"""the exposure ``photons=`` is counted over: one frame of a 60 Hz projector"""
DEFAULT_VIDEO_RATE = 60.0
"""video frames per second of a bit-plane projector without ``clock=`` (HDMI's usual rate)"""


@dataclass(frozen=True)
class DisplayModel:
    """Timing of the virtual projector; times in milliseconds, 0 turns each part off."""

    fps: float = 0.0
    """frames per second: each reading takes one frame period, so a scan runs no faster"""
    latency: float = 0.0
    """from the host drawing a frame to its light starting to appear"""
    jitter: float = 0.0
    """extra latency per frame, uniform in [0, jitter], fixed by (seed, frame number)"""
    settle: float = 0.0
    """how long the light takes to ramp from the previous frame's to the new frame's"""

    @property
    def timed(self) -> bool:
        return self.latency > 0 or self.jitter > 0 or self.settle > 0

    @property
    def paced(self) -> bool:
        """Whether any of the model is on: a frame-by-frame display's, not a DLP's planes'."""
        return self.timed or self.fps > 0


class VirtualDisplay:
    """Paces readings and returns the light visible at the moment of each reading.

    ``observe(number, shown_at, light)`` is called per reading with the projector's frame
    number, its ``time.perf_counter()`` draw time and the light of that frame when fully shown.
    """

    def __init__(self, model: DisplayModel, seed: int = 0, clock=time.perf_counter):
        self.model = model
        self.seed = seed
        self._clock = clock
        self._next_reading = 0.0
        self._number = None
        self._appears = 0.0
        self._light = None
        self._before = None

    def observe(self, number: int, shown_at: float, light):
        if self.model.fps > 0:
            self._pace(1.0 / self.model.fps)
        if not self.model.timed:
            return light
        now = self._clock()
        if number != self._number:
            self._before = light * 0 if self._light is None else self._visible(now)
            self._number, self._light = number, light
            self._appears = shown_at + self._delay(number)
        return self._visible(now)

    def _pace(self, period: float) -> None:
        wait = self._next_reading - self._clock()
        if wait > 0:
            time.sleep(wait)
        self._next_reading = max(self._clock(), self._next_reading) + period

    def _delay(self, number: int) -> float:
        jitter = self.model.jitter
        if jitter > 0:
            jitter *= np.random.default_rng([self.seed, number, 4]).random()
        return (self.model.latency + jitter) / 1000.0

    def _visible(self, now: float):
        """The frame's light once settled; before it appears, the previous frame's; a linear
        ramp between them while it settles."""
        rise = self.model.settle / 1000.0
        progress = (now - self._appears) / rise if rise > 0 else float(now >= self._appears)
        progress = min(max(progress, 0.0), 1.0)
        if progress >= 1.0:
            return self._light
        return self._before + (self._light - self._before) * progress


def take_display(params: dict[str, str], where: str, parse_number, seed: int) -> VirtualDisplay:
    """Remove the display's timing parameters from a URL's ``params``; build the display."""
    given = {
        f.name: parse_number(params.pop(f.name), f.name, float, where)
        for f in fields(DisplayModel)
        if f.name in params
    }
    return VirtualDisplay(DisplayModel(**given), seed)


@dataclass(frozen=True)
class PlaneTiming:
    """A DLP in video pattern mode: each video frame's ``planes`` bit planes shown one after
    another, each for 1/(rate · planes) of the frame, with a trigger edge at each plane's start.

    Within its period a plane is lit for ``exposure_us`` and dark for ``dark_us`` (the mirrors'
    reset and the LED's switching, as TI's pattern sequences allow); 0 exposure means the whole
    period less the dark time. A reading triggered by a plane's edge integrates that plane: its
    level is the plane's light (an amplifier's output follows intensity), its photons scale
    with the exposure.
    """

    rate: float
    planes: int
    exposure_us: float = 0.0
    dark_us: float = 0.0

    def __post_init__(self) -> None:
        if not (self.rate > 0 and self.planes >= 1):
            raise ValueError(f"a DLP needs a frame rate > 0 and planes >= 1, not {self}")
        period_us = 1e6 * self.period
        if self.exposure_us + self.dark_us > period_us * (1 + 1e-9) or self.dark_us >= period_us:
            raise ValueError(
                f"plane exposure_us={self.exposure_us:g} plus dark_us={self.dark_us:g} do not "
                f"fit the plane period of {period_us:.1f} us ({self.planes} planes at "
                f"{self.rate:g} Hz); shorten them"
            )

    @property
    def period(self) -> float:
        """Seconds from one plane's trigger edge to the next."""
        return 1.0 / (self.rate * self.planes)

    @property
    def exposure(self) -> float:
        """Seconds each plane is lit."""
        return self.exposure_us / 1e6 if self.exposure_us else self.period - self.dark_us / 1e6

    @property
    def photon_share(self) -> float:
        """A plane's photons as a share of a 1/60 s frame's (1/24 for 24 planes at 60 Hz)."""
        return self.exposure / REFERENCE_EXPOSURE_S

    def edges(self, shown_at: float) -> list[float]:
        """The trigger edge of each plane of a frame that reached the display at ``shown_at``."""
        return [shown_at + i * self.period for i in range(self.planes)]


DLP_ORDER = tuple((channel, bit) for channel in (1, 0, 2) for bit in range(8))
"""the simulated controller's display order of the 24 bits of an RGB video frame, as (RGB
channel, bit): G0..G7, R0..R7, B0..B7, bit 0 the least significant (a DLPC350's 1-bit pattern
numbers, TI DLPU010 Table 2-70). It belongs to the simulated hardware, as the real order belongs
to the controller: a host that packs the bits otherwise is caught by the simulator's scans."""


def dlp_planes(frame: np.ndarray, count: int) -> list[np.ndarray]:
    """The first ``count`` planes a DLP shows of an (h, w, 3) uint8 RGB video frame, in
    :data:`DLP_ORDER`: (h, w) uint8 arrays of 0/1, each cut from its channel's contiguous bytes
    (ten times faster than from the interleaved frame)."""
    channels = np.ascontiguousarray(np.moveaxis(frame, 2, 0))
    return [(channels[c] >> np.uint8(bit)) & np.uint8(1) for c, bit in DLP_ORDER[:count]]


def take_planes(params: dict[str, str], where: str, parse_number, screen) -> PlaneTiming | None:
    """Remove the plane timing from a URL's ``params``; the DLP the sensor watches, or None
    when the screen shows one frame per video frame (then the timing must not be given)."""
    given = {
        name: parse_number(params.pop(name), name, float, where)
        for name in PLANE_FIELDS
        if name in params
    }
    planes = int(getattr(screen, "bitplanes", 0) or 0)
    if not planes:
        if given:
            raise ValueError(
                f"{where} {', '.join(given)}: plane timing needs a bit-plane projector "
                "(bitplanes=N in --projector)"
            )
        return None
    settings = getattr(screen, "settings", None)
    rate = float(getattr(settings, "clock", 0.0) or DEFAULT_VIDEO_RATE)
    return PlaneTiming(rate, planes, **given)
