"""``dualpix calibrate``: the display's latency and settle time, for software synchronisation.

The region is flashed from black to full white while the sensor is read as fast as it
answers; the reading's rise is timed from the moment the frame was shown. Latency is the time
to 10 % of the step, settle the time from there to 90 %; the wait to give ``scan --wait`` is
the worst flash's latency plus settle, with a margin. Readings come as fast as the sensor and
the machine allow, so each crossing is known only to lie between two readings; both figures
are read off on the late side (latency at the first reading past 10 %, settle from the last
reading below 10 % to the first past 90 %), so sparse readings on a busy machine can lengthen
them, never shorten them.
"""

import math
import time
from dataclasses import dataclass

import numpy as np

from dualpix.display.spec import open_projector
from dualpix.errors import DualpixError
from dualpix.hardware.sensors import open_sensor

MARGIN = 1.25
"""the suggested wait over the worst latency + settle measured"""
REST_SECONDS = 0.2
"""black shown before each flash, so the flash starts from a settled dark"""


@dataclass(frozen=True)
class Calibration:
    latency_ms: float
    settle_ms: float
    wait_ms: float
    flashes: int
    step: float
    """the rise of the reading from dark to flood"""

    def as_dict(self) -> dict:
        return {k: round(v, 3) if isinstance(v, float) else v for k, v in self.__dict__.items()}


def calibrate(
    sensor_url: str,
    projector_spec: str,
    grid_shape: tuple[int, int],
    region: tuple[int, int, int, int] | None = None,
    flashes: int = 5,
    window_ms: float = 500.0,
) -> Calibration:
    """Flash ``flashes`` times, each timed over ``window_ms``; the worst flash sets the wait."""
    if not (1 <= flashes <= 100):
        raise DualpixError(f"--flashes {flashes} must be 1..100")
    if not (10.0 <= window_ms <= 10000.0):
        raise DualpixError(f"--window {window_ms} ms must be 10..10000 ms")
    with open_projector(projector_spec) as projector:
        if projector.bitplanes:
            raise DualpixError(
                f"calibrate times whole frames; {projector_spec!r} shows bit planes, which a scan "
                "times itself: calibrate with the projector spec without bitplanes= and check the "
                "planes with docs/hardware.md's first bit-plane scan checklist"
            )
        projector.place(grid_shape, region)
        sensor = open_sensor(sensor_url, projector)
        try:
            rises = [
                _flash(projector, sensor, grid_shape, i, window_ms / 1e3) for i in range(flashes)
            ]
        finally:
            sensor.close()
    latency = max(r[0] for r in rises)
    settle = max(r[1] for r in rises)
    wait = math.ceil(MARGIN * (latency + settle))
    return Calibration(
        latency, settle, float(wait), flashes, float(np.median([r[2] for r in rises]))
    )


def _flash(projector, sensor, grid_shape, flash: int, window: float) -> tuple[float, float, float]:
    """One black-to-white flash: (latency ms, settle ms, step) from timed readings."""
    projector.blank()
    time.sleep(REST_SECONDS)
    low = float(np.sum(sensor.measure(2 * flash, "dark")))
    projector.show(np.ones(grid_shape, dtype=np.uint8))
    shown = projector.shown_at
    times, values = [], []
    while time.perf_counter() - shown < window:
        values.append(float(np.sum(sensor.measure(2 * flash + 1, "flood"))))
        times.append(time.perf_counter() - shown)
    times, values = np.array(times), np.array(values)
    high = float(np.median(values[-max(1, len(values) // 5) :]))
    step = high - low
    if step <= 0 or len(values) < 3:
        raise DualpixError(
            f"the sensor did not brighten when the projector flashed (dark {low:g}, lit "
            f"{high:g}); point it at the lit region, or lengthen --window"
        )
    first = int(np.argmax(values >= low + 0.1 * step))
    rise = times[first]
    before = times[first - 1] if first else 0.0  # the last reading below 10 %, or the showing
    top = times[np.argmax(values >= low + 0.9 * step)]
    return 1e3 * rise, 1e3 * max(top - before, 0.0), step
