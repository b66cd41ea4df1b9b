"""The acquisition loop: each pattern's halves shown, waited for, measured, checked, stored.

It starts wherever the file stands (a resumed scan), stops at a pattern boundary on Ctrl-C,
and reports what a person watching an hour-long scan needs: rate, time left, dropped frames,
saturated readings, and warnings from the flood check as they happen.
"""

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from dualpix.acquisition.flood_monitor import FloodMonitor
from dualpix.acquisition.interrupts import stop_on_signals
from dualpix.acquisition.sync_monitor import SyncMonitor, watches_sync
from dualpix.errors import DualpixError
from dualpix.hardware.interfaces import saturation_level_of
from dualpix.patterns import halves, unpack_signs


@dataclass
class LoopReport:
    interrupted: bool = False
    saturated: int = 0
    """readings (after averaging repeats) at the sensor's saturation level"""
    suspect: int = 0
    remeasured: int = 0
    """bit-plane video frames shown and measured again (the sensor missed or gained a trigger)"""
    sync_mismatches: int | None = None
    """patterns read while another frame's sync patch was up; None: no sync patch checked"""
    warnings: list[str] = field(default_factory=list)


FRAME_ATTEMPTS = 8
"""tries at one bit-plane video frame before the scan stops"""
FRAMES_IN_FLIGHT = 2
"""bit-plane frames shown after one before its readings are taken"""
LOST_PLANES = (
    f"{FRAME_ATTEMPTS} tries in a row at one video frame lost plane readings (missed or extra "
    "trigger edges); check the DLP's trigger output and its wiring to the sensor "
    "(docs/hardware.md); the file keeps the patterns measured so far"
)


class ScanLoop:
    """One run of the loop over a writer's remaining patterns."""

    def __init__(self, writer, grid_shape, projector, sensor, options, preview=None):
        self.writer = writer
        self.grid_shape = grid_shape
        self.projector = projector
        self.sensor = sensor
        self.options = options
        self.preview = preview
        # float32 readings round the top code down a hair: compare with a little room
        self.saturation = saturation_level_of(sensor) * (1 - 1e-6)
        self.flood_monitor = FloodMonitor(writer.read_dataset("dark"), writer.read_dataset("flood"))
        self.sync_monitor = SyncMonitor() if watches_sync(projector, sensor) else None
        self.report = LoopReport()

    def run(self, bar) -> LoopReport:
        writer = self.writer
        work = [
            (writer.append, 0, writer.completed, writer.packed_patterns()),
            (
                writer.append_validation,
                writer.count,
                writer.validation_completed,
                writer.packed_patterns(validation=True),
            ),
        ]
        structured_first = writer.count + writer.validation_count
        total = structured_first + writer.structured_count
        started = time.perf_counter()
        first_index = writer.completed + writer.validation_completed + writer.structured_completed

        def done(index: int) -> None:
            rate = (index + 1 - first_index) / (time.perf_counter() - started)
            bar(index + 1, total, self._status(rate))

        scan = self._planes if self.projector.bitplanes else self._frames
        with stop_on_signals() as stop:
            try:
                for record, first, start, packed in work:
                    patterns = enumerate(_rows(packed, start, self.pixels), start=first + start)
                    scan(record, patterns, stop, bar, done)
                # structured validation patterns last: one frame of grey levels each, read as
                # pattern k+V+i's positive half (which keys a simulator's noise and names a
                # folder camera's file)
                for offset in range(writer.structured_completed, writer.structured_count):
                    if stop.requested:
                        break
                    index = structured_first + offset
                    levels = writer.structured_levels(offset)
                    writer.append_structured(self._measure(levels, index, "positive"))
                    done(index)
            except KeyboardInterrupt:
                stop.requested = True
        self.report.interrupted = stop.requested
        self.flood_monitor.report_suspects()
        self.report.suspect = len(self.flood_monitor.suspect)
        self.report.warnings = self.flood_monitor.warnings
        if self.sync_monitor is not None:
            self.sync_monitor.report()
            self.report.sync_mismatches = len(self.sync_monitor.mismatched)
            self.report.warnings += self.sync_monitor.warnings
        return self.report

    @property
    def pixels(self) -> int:
        return self.grid_shape[0] * self.grid_shape[1]

    def _frames(self, record, patterns, stop, bar, done) -> None:
        """Frame by frame: each half shown, waited for and read on its own."""
        for index, row in patterns:
            if stop.requested:
                return
            positive, negative = halves(row, self.grid_shape)
            up = self._measure(positive, index, "positive")
            down = self._measure(negative, index, "negative")
            self._store(record, index, up, down, bar)
            done(index)

    def _planes(self, record, patterns, stop, bar, done) -> None:
        """Bit planes: the halves in order, ``bitplanes`` of them per packed video frame, each
        read at its plane's trigger edge. A frame's readings are taken once FRAMES_IN_FLIGHT
        frames after it are up, so neither the display nor a late sensor waits for the
        other (a frame's last plane ends when the next begins; its readings come some
        milliseconds later over a link). A frame not proved to be read is shown again with
        every frame after it, in order. A pattern is stored once both its halves are read
        (with an odd plane count they may be in two frames); a stop comes between frames."""
        per_frame = self.projector.bitplanes
        queue: deque[tuple[np.ndarray, tuple[int, str]]] = deque()
        ups: dict[int, object] = {}
        patterns = iter(patterns)
        in_flight: deque[tuple[list, object]] = deque()
        """the frames shown whose readings are to come, each with the function that gives them"""
        failures = 0
        while True:
            while len(queue) < per_frame and (item := next(patterns, None)) is not None:
                index, row = item
                positive, negative = halves(row, self.grid_shape)
                queue += [(positive, (index, "positive")), (negative, (index, "negative"))]
            shown_one = False
            if queue and not stop.requested:
                frame = [queue.popleft() for _ in range(min(per_frame, len(queue)))]
                self.projector.show_planes([grid for grid, _ in frame])
                in_flight.append((frame, self.sensor.measure_planes([tag for _, tag in frame])))
                shown_one = True
            if not in_flight:
                return
            if shown_one and len(in_flight) <= FRAMES_IN_FLIGHT:
                continue
            frame, readings = in_flight.popleft()
            values = readings()
            if values is None:  # not provably its planes': it and all after it again, in order
                failures += 1
                self.report.remeasured += 1
                if failures >= FRAME_ATTEMPTS:
                    raise DualpixError(LOST_PLANES)
                again = frame + [half for later, _ in in_flight for half in later]
                in_flight.clear()
                queue.extendleft(reversed(again))
                continue
            failures = 0
            for (_, (pattern, half)), value in zip(frame, values, strict=True):
                self._check_saturation(value)
                if half == "positive":
                    ups[pattern] = value
                else:
                    self._store(record, pattern, ups.pop(pattern), value, bar)
                    done(pattern)

    def _store(self, record, index: int, up, down, bar) -> None:
        record(up, down)
        warned = len(self.flood_monitor.warnings)
        self.flood_monitor.add(index, up, down)
        for text in self.flood_monitor.warnings[warned:]:
            bar.note(text)
        if self.preview is not None:
            self.preview.add(index, up, down)

    def _measure(self, grid: np.ndarray, index: int, half: str):
        """Show the half, wait the synchronisation delay, read it ``repeats`` times (averaged)."""
        self.projector.show(grid)
        if self.options.wait > 0:
            time.sleep(self.options.wait)
        readings = [self._read(index, half) for _ in range(self.options.repeats)]
        value = readings[0] if len(readings) == 1 else np.mean(readings, axis=0)
        self._check_saturation(value)
        return value

    def _check_saturation(self, value) -> None:
        if self.saturation and np.max(value) >= self.saturation:
            self.report.saturated += 1

    def _read(self, index: int, half: str):
        """One reading, and the sync detector's with it where there is one."""
        value = self.sensor.measure(index, half)
        if self.sync_monitor is not None:
            self.sync_monitor.add(index, self.projector.sync_on, self.sensor.sync_level)
        return value

    def _status(self, rate: float) -> str:
        dropped = self.projector.timer.dropped
        return (
            f"{rate:.1f} patterns/s  dropped {dropped}  saturated {self.report.saturated}"
            f"  suspect {len(self.flood_monitor.suspect)}"
        )


def _rows(packed: np.ndarray, start: int, pixels: int, block: int = 256):
    """The ±1 patterns from row ``start`` on, unpacked a block at a time (not all at once:
    a large scan's signs would take k·n bytes)."""
    for first in range(start, len(packed), block):
        yield from unpack_signs(packed[first : first + block], pixels, np.int8)
