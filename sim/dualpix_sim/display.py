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
