"""The virtual board: the real dualpix_device firmware on the master side of a pty.

The host opens the slave end (``/dev/pts/N``) with pyserial exactly as it opens a Pico's
``/dev/ttyACM0``, so the whole chain, tty and protocol included, runs in CI. The firmware's ADC
is a simulated photodiode (``dualpix_sim.photodiode``) looking at a virtual screen
(``dualpix_sim.screen``) that the host's offscreen projector publishes its frames to; the board
names that screen in its INFO text, so nothing has to be configured on either side.

Units: the ADC has ``model.bits`` bits (16 when the model has none) and holds one code per
measurement, the simulated photodiode's reading of the frame shown when the MEASURE began
(``begin``), with noise keyed by (seed, pattern, half) as in a ``sim://`` scan. INFO's text
carries ``scale=`` (output units per code: full scale / 2**bits), so the host's mean code times
the scale is exactly the reading a ``sim://`` sensor with that model gives.
"""

import argparse
import contextlib
import errno
import os
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import replace

import numpy as np

from dualpix_device import protocol as P
from dualpix_device.firmware import Firmware
from dualpix_sim.display import PlaneTiming
from dualpix_sim.faults import (
    ANSWER_FAULTS,
    REQUEST_FAULTS,
    FaultPlan,
    drop_byte,
    flip_bit,
)
from dualpix_sim.photodiode import PhotodiodeModel, SimPhotodiode, SimUrlError, take_model
from dualpix_sim.scenes import load_scene
from dualpix_sim.screen import ScreenReader, new_screen_name, word_rgb

BOARD_NAME = "dualpix-sim"
DEFAULT_BITS = 16
"""ADC resolution when the photodiode model has no quantisation of its own (bits=0)."""
MAX_BITS = 16
ADC_RATE = 500000
TICKS_PERIOD = 1 << 30
"""The clock wraps like MicroPython's ticks on the Pico."""
IDLE_S = 0.05
TRIGGER_POLL_S = 0.0005
"""How often a streaming board polls its trigger input (a frame's edge waits at most this)."""
STEPS_PER_WAKE = 64
MAX_OUTPUT = 1 << 16
"""Bytes held for a host that does not read; beyond this the oldest are dropped (as USB would)."""
MAX_PARTIAL = 4 * P.MAX_FRAME
PARENT_CHECK_S = 0.5


class HostClock:
    """The firmware's ``time`` module on the host: microsecond ticks that wrap at 2**30."""

    def ticks_us(self) -> int:
        return (time.monotonic_ns() // 1000) % TICKS_PERIOD

    def ticks_diff(self, a: int, b: int) -> int:
        half = TICKS_PERIOD // 2
        return ((a - b + half) % TICKS_PERIOD) - half

    def ticks_add(self, t: int, delta: int) -> int:
        return (t + delta) % TICKS_PERIOD

    def sleep_us(self, n: int) -> None:
        if n > 0:
            time.sleep(n / 1e6)


class _ScreenView:
    """What the simulated photodiode looks at: the screen's geometry and the frame read for
    the current measurement (a packed frame's planes, on a bit-plane screen)."""

    def __init__(self, geometry):
        self.placement = geometry
        self.frame = None

    def read_frame(self):
        return self.frame

    def read_packed_frame(self):
        return word_rgb(self.frame)


class VirtualADC:
    """The firmware's ADC: ``begin(pattern, half)`` takes the photodiode's reading of the frame
    on the virtual screen, and every ``read()`` of that window returns its code (sample and
    hold), so the sum over ``samples`` readings is exactly ``samples`` x code.

    With no screen published yet the code is 0. ``log`` (when ``record``) holds
    (pattern, half, frame number, code) per measurement; ``stale`` counts measurements of a new
    (pattern, half) that came with no newly shown frame.

    On a bit-plane screen the trigger latches each packed frame as it appears
    (:meth:`latch_planes`): every plane's code, keyed by the trigger edge that starts it, so a
    plane reading measures its own plane even after the host has moved on to the next frame.
    """

    rate = ADC_RATE

    def __init__(
        self,
        scene: np.ndarray,
        model: PhotodiodeModel,
        seed: int,
        reader: ScreenReader,
        record: bool = False,
        exposure_us: float = 0.0,
        dark_us: float = 0.0,
    ):
        self.bits = model.bits or DEFAULT_BITS
        self.exposure_us, self.dark_us = exposure_us, dark_us
        """each plane's light and dark time on a bit-plane screen (0 exposure: the period less
        the dark time), as ``sim://?exposure_us=&dark_us=``"""
        self.problem: str | None = None
        """why the screen cannot be followed (plane times that do not fit its planes)"""
        self.saturation = (1 << self.bits) - 1
        self.model = replace(model, bits=self.bits)
        self.seed = seed
        self.scene = scene
        self.reader = reader
        self.record = record
        self.log: list[tuple[int, int, int | None, int]] = []
        self.stale = 0
        self.scale: float | None = None
        self._photodiode = None
        self._view = None
        self._code = 0
        self._last_key = None
        self._last_frame = None
        self._plane_codes: dict[int, int] = {}

    @property
    def planes(self) -> int:
        """Bit planes per video frame on the screen now; 0: grey frames."""
        geometry = self.reader.geometry
        return geometry.planes if geometry is not None else 0

    def latch_planes(self, first_edge: int) -> int | None:
        """Read the packed frame on the screen and keep each plane's code for its trigger
        edge (``first_edge`` + plane); the frame's number, or None with no screen (or one the
        host was writing all the while)."""
        snapshot = self.reader.read() if self._photodiode is not None else None
        if snapshot is None:
            return None
        frame_no, self._view.frame = snapshot
        count = self.planes
        # the noise of stream points: (seed, edge, positive), as frame-by-frame edge streams
        tags = [(first_edge + plane, "positive") for plane in range(count)]
        for tag, value in zip(tags, self._photodiode.measure_planes(tags)(), strict=True):
            self._plane_codes[tag[0]] = min(max(round(value / self.scale), 0), self.saturation)
        return frame_no

    def forget_planes(self) -> None:
        self._plane_codes.clear()

    def refresh(self) -> bool:
        """Follow the screen (attach, re-attach); True when the scale changed."""
        if not self.reader.refresh():
            return False
        geometry = self.reader.geometry
        if geometry is None:
            self._photodiode = self._view = self.scale = None
        else:
            self._view = _ScreenView(geometry)
            planes = None
            if geometry.planes:
                try:
                    planes = PlaneTiming(
                        geometry.rate, geometry.planes, self.exposure_us, self.dark_us
                    )
                except ValueError as error:  # the host's plane rate leaves no room for them
                    self.problem = f"the virtual board cannot follow the screen: {error}"
                    self._photodiode = self._view = self.scale = None
                    self._last_key = self._last_frame = None
                    return True
            self.problem = None
            self._photodiode = SimPhotodiode(
                self.scene, self._view, self.model, self.seed, planes=planes
            )
            self.scale = self._photodiode.full_scale / (1 << self.bits)
        self._last_key = self._last_frame = None
        return True

    def begin(self, tag: int, half: int) -> None:
        if self.planes and half == P.HALF_NONE:  # a plane reading: its latched code (0: lost)
            self._code = self._plane_codes.pop(tag, 0)
            for old in [edge for edge in self._plane_codes if edge < tag]:
                del self._plane_codes[old]  # planes whose edges were missed
            if self.record:
                self.log.append((tag, half, None, self._code))
            return
        snapshot = self.reader.read() if self._photodiode is not None else None
        if snapshot is None:
            self._code, frame_no = 0, None
        else:
            frame_no, self._view.frame = snapshot
            # stream points (HALF_NONE) draw the positive half's noise for their index
            name = P.half_name(half) or "positive"
            value = self._photodiode.measure(tag, name)
            self._code = min(max(round(value / self.scale), 0), self.saturation)
            key = (tag, half)
            if key != self._last_key and frame_no == self._last_frame:
                self.stale += 1
            self._last_key, self._last_frame = key, frame_no
        if self.record:
            self.log.append((tag, half, frame_no, self._code))

    def read(self) -> int:
        return self._code

    def window(self, edge_tick: int, settle_us: int, samples: int, interval_us: int):
        """A plane reading's samples (the firmware's fast path, as the Pico's machine code):
        the plane's light is held for the whole plane, so every sample of the window is its
        code, known at once rather than slept through (on a loaded host a 50 us sleep lasts
        several times that, longer than a 333 us plane)."""
        return samples * self._code, self._code


class ScreenTrigger:
    """The board's trigger input wired to the projector's frame sync: each frame the host
    publishes to the virtual screen is one pulse, a rising and then a falling edge (as a DMD's
    per-pattern trigger output), seen when the firmware polls it.

    On a bit-plane screen it is a DLP's per-pattern trigger output instead: each packed frame
    plays its planes one plane period apart from the moment the board sees it, a pulse at each
    plane's start, handed to the firmware one per poll once its time has come, with its own
    tick. A frame the board never saw (two shown between polls) still pulses, all its edges at
    once with no reading to take, so the firmware reports its planes as missed (FLAG_OVERRUN).
    """

    def __init__(self, reader: ScreenReader, adc=None, clock=None, faults=None):
        self.reader = reader
        self.adc = adc
        self.clock = clock
        self.faults = faults
        self.frames_seen = 0
        """packed frames latched since power-on: what ``extra-edge@N`` counts"""
        self.armed_on_planes = 0
        """plane streams armed with a packed frame on the screen: what ``replay@N`` and
        ``burst@N`` count"""
        self._burst = False
        """the first two edges of this stream reach the firmware at one poll (``burst@N``)"""
        self._handler = None
        self._edge = P.EDGE_RISING
        self._seen: int | None = None
        self._due: list[tuple[int, int]] = []
        """(tick, pulses) of the plane edges still to come, in order"""
        self._edges = 0

    def arm(self, edge: int, handler) -> None:
        self._edge, self._handler = edge, handler
        self._seen = self.reader.frame_number()
        self._due.clear()
        self._edges = 0
        self._burst = False
        if self.adc is not None:
            self.adc.forget_planes()
            if self.adc.planes and self._seen is not None:
                armed, self.armed_on_planes = self.armed_on_planes, self.armed_on_planes + 1
                if self.faults and self.faults.take(("replay",), armed):
                    self._replay()
                self._burst = bool(self.faults and self.faults.take(("burst",), armed))

    def _replay(self) -> None:
        """``replay@N``: the frame on the screen plays again from its first plane now."""
        if self.adc.latch_planes(0) is None:
            return
        clock, planes = self.clock, self.adc.planes
        period_us = 1e6 / (self.reader.geometry.rate * planes)
        now = clock.ticks_us()
        self._due = [(clock.ticks_add(now, round(i * period_us)), 1) for i in range(planes)]

    def disarm(self) -> None:
        self._handler = None

    def poll(self) -> None:
        shown = self.reader.frame_number()
        if self._handler is None or shown is None:
            return
        if self.adc is not None and self.adc.planes:
            self._plane_poll(shown)
            return
        pulses = shown - (self._seen if self._seen is not None else shown)
        self._seen = shown
        edges = bool(self._edge & P.EDGE_RISING) + bool(self._edge & P.EDGE_FALLING)
        for _ in range(max(pulses, 0) * edges):
            self._handler()

    def idle_us(self) -> int:
        """How long the firmware may sleep with no edge to miss: to the next queued plane edge,
        or one poll period while none is queued (a frame may appear at any time)."""
        if not self._due:
            return round(TRIGGER_POLL_S * 1e6)
        return max(0, self.clock.ticks_diff(self._due[0][0], self.clock.ticks_us()))

    def _plane_poll(self, shown: int) -> None:
        """Queue the planes of a newly shown frame (once its planes are latched; a frame the
        host was still writing is taken at the next poll), then hand out one due edge."""
        clock, planes = self.clock, self.adc.planes
        now = clock.ticks_us()
        if self._seen is None:  # armed before the screen was up: its frame now is no new one
            self._seen = shown
        if shown != self._seen:
            missed = max(shown - self._seen - 1, 0)
            queued = self._edges + sum(count for _, count in self._due)
            if self.adc.latch_planes(queued + missed * planes) == shown:
                period_us = 1e6 / (self.reader.geometry.rate * planes)
                if missed:  # frames replaced before the board saw them: their edges at once
                    self._due.append((now, missed * planes))
                start = clock.ticks_add(self._due[-1][0], round(period_us)) if self._due else now
                due = [(clock.ticks_add(start, round(i * period_us)), 1) for i in range(planes)]
                if self.faults and self.faults.take(("extra-edge",), self.frames_seen):
                    due.insert(min(7, planes), (clock.ticks_add(start, round(6.5 * period_us)), 1))
                self.frames_seen += 1
                self._due += due
                self._seen = shown
        if self._due and clock.ticks_diff(now, self._due[0][0]) >= 0:
            if self._burst and len(self._due) > 1:  # ``burst@N``: one poll for two edges
                if clock.ticks_diff(now, self._due[1][0]) < 0:
                    return
                self._burst = False
                (_, missed), (tick, count) = self._due.pop(0), self._due[0]
                self._due[0] = (tick, missed + count)
            tick, count = self._due.pop(0)
            for _ in range(count):  # a burst: the firmware takes the last, flagged as overrun
                self._edges += 1
                self._handler(tick)


class _FirmwareLink:
    """The firmware's link: bytes from the pty (after the fault relay) in, frames out. It moves
    them itself, as a Pico's USB does in the background, so a firmware that works in a loop
    (the plane loop) is heard at once; the link of a firmware that was reset is dead."""

    def __init__(self, board: "VirtualBoard"):
        self._board = board

    def read(self, n: int) -> bytes:
        board = self._board
        if board.link is not self:
            return b""
        rx = board._rx
        if not rx:
            board._pull()
        data = bytes(rx[:n])
        del rx[:n]
        return data

    def write(self, data: bytes) -> None:
        board = self._board
        if board.link is self:
            board._outbound(bytes(data))
            board._flush()


class ServesFromThread:
    """The life cycle both simulated boards share: ``serve`` loops until ``request_stop`` (it
    waits on ``_wake_r`` too, so a stop wakes it at once), ``start`` runs it in ``_thread``,
    ``stop`` ends it and calls ``close``, and ``with`` starts and stops."""

    join_s = 5.0

    def _init_serving(self) -> None:
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)
        self._thread: threading.Thread | None = None

    def request_stop(self) -> None:
        """Ask ``serve`` to return (safe from a signal handler or another thread)."""
        self._stop.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None:
            self._thread.join(self.join_s)
            self._thread = None
        self.close()

    def _close_wake(self) -> None:
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class VirtualBoard(ServesFromThread):
    """The firmware command loop on a pty, fed by a simulated photodiode; optional faults.

    ``start()`` serves from a thread (tests), ``serve()`` in the calling thread (``dualpix sim
    serve``). ``link`` keeps a symlink to the current pty, replaced atomically when the port
    comes back after a ``vanish`` fault.
    """

    def __init__(
        self,
        scene: str | np.ndarray = "camera",
        model: PhotodiodeModel | None = None,
        seed: int = 0,
        link: str | os.PathLike | None = None,
        faults: FaultPlan | str | None = None,
        screen: str | None = None,
        record: bool = False,
        exposure_us: float = 0.0,
        dark_us: float = 0.0,
    ):
        array = load_scene(scene) if isinstance(scene, str) else np.asarray(scene, np.float64)
        self.screen = screen or new_screen_name()
        self.reader = ScreenReader(self.screen)
        model = model or PhotodiodeModel()
        self.adc = VirtualADC(array, model, seed, self.reader, record, exposure_us, dark_us)
        self.clock = HostClock()
        self.faults = faults if isinstance(faults, FaultPlan) else FaultPlan.parse(faults)
        self.trigger = ScreenTrigger(self.reader, self.adc, self.clock, self.faults)
        self.link_path = os.fspath(link) if link is not None else None
        self.path: str | None = None
        self.firmware: Firmware | None = None
        self.link: _FirmwareLink | None = None
        self.boots = 0
        # MEASUREs in and RESULTs out: what fault indices count, while the plan has faults left
        self.measures_in = 0
        self.results_out = 0
        self.batches_out = 0
        self.dropped_output = 0
        self._master = self._slave = None
        self._rx = bytearray()
        self._partial = bytearray()
        self._held = bytearray()
        self._out = bytearray()
        self._late: list[tuple[float, bytes]] = []
        self._stall_until = 0.0
        self._hold_output_until = 0.0
        self._back_at: float | None = None
        self._init_serving()
        self._closed = False

    # -- life cycle ------------------------------------------------------------------------

    def open(self) -> str:
        """Open the pty and boot the firmware; returns the slave path the host opens."""
        self._power_on()
        return self.path

    def start(self) -> str:
        path = self.open()
        self._thread = threading.Thread(target=self.serve, name="virtual-board", daemon=True)
        self._thread.start()
        return path

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._close_pty()
        self.reader.close()
        self._close_wake()

    def info_name(self) -> str:
        """The INFO text: the board, its virtual screen and, once a host published the screen,
        the scale from codes to the photodiode's output units."""
        name = f"{BOARD_NAME} screen={self.screen}"
        if self.adc.scale is not None:
            name += f" scale={self.adc.scale!r}"
        elif self.adc.problem is not None:
            print(f"dualpix sim serve: {self.adc.problem}", file=sys.stderr, flush=True)
        return name

    def _power_on(self) -> None:
        """A new pty, the firmware booted on it, and only then the symlink: the boot INFO is
        already in the tty when a host can find the port, so its open flushes it away."""
        self._open_pty()
        self._boot()
        self._flush()
        self._relink()

    def _boot(self) -> None:
        """Power on: a fresh firmware (default settings, unconfigured), which sends INFO."""
        self.adc.refresh()
        self.link = _FirmwareLink(self)
        self.firmware = Firmware(
            self.adc, self.clock, self.trigger, self.link, name=self.info_name()
        )
        self._rx.clear()
        self.boots += 1
        self.firmware.start()

    def _open_pty(self) -> None:
        # holding the slave: no EIO between hosts
        self._master, self._slave, self.path = open_raw_pty()

    def _relink(self) -> None:
        point_link(self.link_path, self.path)

    def _close_pty(self) -> None:
        close_pty(self.link_path, self.path, self._master, self._slave)
        self._master = self._slave = None
        self._rx.clear()
        self._partial.clear()
        self._held.clear()
        self._out.clear()
        self._late.clear()

    # -- the loop --------------------------------------------------------------------------

    def serve(self, parent: int | None = None) -> None:
        """Serve until ``request_stop`` (or, with ``parent``, until that process is gone)."""
        checked = time.monotonic()
        busy = False
        while not self._stop.is_set():
            now = time.monotonic()
            self._timers(now)
            if parent is not None and now - checked > PARENT_CHECK_S:
                checked = now
                if os.getppid() != parent:
                    return
            readable = [self._wake_r]
            writable = []
            if self._master is not None:
                if now >= self._stall_until:
                    readable.append(self._master)
                if self._out and now >= self._hold_output_until:
                    writable.append(self._master)
            timeout = 0.0 if busy else self._timeout(now)
            r, _, _ = select.select(readable, writable, [], timeout)
            if self._wake_r in r:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
            if self._master is not None and self._master in r:
                self._read_master()
            busy = self._run_firmware()
            self._flush()

    def _timeout(self, now: float) -> float:
        streaming = self.firmware is not None and self.firmware.streaming
        due = [now + (TRIGGER_POLL_S if streaming else IDLE_S)]
        if self._late:
            due.append(min(t for t, _ in self._late))
        if self._held or self._stall_until > now:
            due.append(self._stall_until)
        if self._back_at is not None:
            due.append(self._back_at)
        if self._out and self._hold_output_until > now:
            due.append(self._hold_output_until)
        return max(0.0, min(due) - now)

    def _timers(self, now: float) -> None:
        if self._late:
            keep = []
            for due, frame in self._late:
                if due <= now:
                    self._out += frame
                else:
                    keep.append((due, frame))
            self._late = keep
        if self._held and now >= self._stall_until:
            self._rx += self._held
            self._held.clear()
        if self._back_at is not None and now >= self._back_at:
            self._back_at = None
            self._power_on()

    def _read_master(self) -> None:
        data = read_master(self._master)
        if data:
            self._inbound(data)

    def _pull(self) -> None:
        """What the host sent since the serve loop last looked (unless a stall holds it)."""
        if self._master is not None and time.monotonic() >= self._stall_until:
            self._read_master()
            self._follow_screen()

    def _follow_screen(self) -> None:
        """Before the firmware reads a request: INFO names the screen's scale as it is now, and
        an armed trigger takes the frame on a newly attached screen as no new one before the
        answer lets the host show the next."""
        if self._rx and self.adc.refresh():
            self.firmware.name = self.info_name()
            self.trigger.poll()

    def _run_firmware(self) -> bool:
        """Step the firmware while it has work (bounded); True if it may have more. What a step
        sends leaves at once, not after the next step has found nothing to do."""
        if self._master is None or self.firmware is None:
            return False
        self._follow_screen()
        for _ in range(STEPS_PER_WAKE):
            busy = self.firmware.step()
            self._flush()
            if not busy:
                return False
        return True

    def _flush(self) -> None:
        if self._master is None or not self._out or time.monotonic() < self._hold_output_until:
            return
        write_master(self._master, self._out)
        if len(self._out) > MAX_OUTPUT:
            self.dropped_output += len(self._out) - MAX_OUTPUT
            del self._out[: len(self._out) - MAX_OUTPUT]

    # -- the fault relay -------------------------------------------------------------------

    def _inbound(self, data: bytes) -> None:
        """Cut what the host sent into frames; apply request faults to MEASUREs. With no
        fault left to inject, the bytes go to the firmware as they came."""
        if not self.faults and not self._partial:
            self._deliver(data)
            return
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._partial += data[start:]
                if len(self._partial) > MAX_PARTIAL:  # no delimiter: the firmware reports it
                    self._deliver(bytes(self._partial))
                    self._partial.clear()
                return
            self._partial += data[start : end + 1]
            frame = bytes(self._partial)
            self._partial.clear()
            self._on_request(frame)
            if self._master is None:  # vanished: the rest is lost with the port
                return
            start = end + 1

    def _on_request(self, frame: bytes) -> None:
        body = frame[:-1]
        if body and self.faults:
            message = P.decode_frame(body)
            if isinstance(message, P.Message) and message.type == P.MEASURE:
                index = self.measures_in
                self.measures_in += 1
                for fault in self.faults.take(REQUEST_FAULTS, index):
                    if fault.kind == "flip-in":
                        frame = flip_bit(body) + b"\x00"
                    elif fault.kind == "drop-in":
                        frame = drop_byte(body) + b"\x00"
                    elif fault.kind == "lose-in":
                        return
                    elif fault.kind == "stall":
                        self._stall_until = time.monotonic() + fault.seconds
                    elif fault.kind == "reset":
                        self._boot()
                        return
                    elif fault.kind == "vanish":
                        self._close_pty()
                        self._back_at = time.monotonic() + fault.seconds
                        return
        self._deliver(frame)

    def _deliver(self, data: bytes) -> None:
        if self._held or time.monotonic() < self._stall_until:
            self._held += data
        else:
            self._rx += data

    def _outbound(self, data: bytes) -> None:
        """What the firmware sends (whole frames), frame by frame; answer faults hit RESULTs.
        With none left to inject and none held back, it goes out as it came."""
        if not self.faults and not self._late:
            self._out += data
            return
        for piece in data.split(b"\x00"):
            if not piece:
                continue
            frame = piece + b"\x00"
            if peek_type(piece) == P.STREAM_BATCH and self.faults:
                frame = self._batch_faults(piece, frame)
                if frame is not None:
                    self._out += frame
                continue
            if peek_type(piece) == P.RESULT:
                index = self.results_out
                self.results_out += 1
                held, self._late = self._late, []
                if self.faults:
                    frame = self._answer_faults(index, piece, frame)
                if frame is not None:
                    self._out += frame
                for _, late in held:  # a late answer follows the next one
                    self._out += late
                continue
            self._out += frame

    def _batch_faults(self, piece: bytes, frame: bytes) -> bytes | None:
        """A plane stream has no MEASURE or RESULT: faults count its batches instead. The
        answer faults hit the batch; ``stall`` holds the board's output for its seconds, and
        ``reset`` and ``vanish`` drop the batch and reboot the board or close its port."""
        index = self.batches_out
        self.batches_out += 1
        for fault in self.faults.take(("stall", "reset", "vanish"), index):
            if fault.kind == "stall":  # the link stops: this batch and all after it wait
                self._hold_output_until = time.monotonic() + fault.seconds
                return frame
            if fault.kind == "reset":
                self._boot()
            else:
                self._close_pty()
                self._back_at = time.monotonic() + fault.seconds
            return None
        return self._answer_faults(index, piece, frame)

    def _answer_faults(self, index: int, piece: bytes, frame: bytes) -> bytes | None:
        for fault in self.faults.take(ANSWER_FAULTS, index):
            if fault.kind == "flip":
                frame = flip_bit(piece) + b"\x00"
            elif fault.kind == "drop":
                frame = drop_byte(piece) + b"\x00"
            elif fault.kind == "lose":
                return None
            elif fault.kind == "dup":
                self._out += frame
            elif fault.kind == "late":
                self._late.append((time.monotonic() + fault.seconds, frame))
                return None
        return frame


# -- the pty, shared with the emulated Pico ------------------------------------------------


def open_raw_pty() -> tuple[int, int, str]:
    """A new pty: (master, non-blocking; slave, raw: no echo, no line editing; its path)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def point_link(link: str | None, path: str) -> None:
    """Make ``link`` (when given) a symlink to ``path``, replaced atomically."""
    if link:
        temporary = f"{link}.{os.getpid()}.tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        os.symlink(path, temporary)
        os.replace(temporary, link)


def close_pty(link: str | None, path: str | None, *fds) -> None:
    """Close the pty's descriptors and remove ``link`` if it still points at ``path``."""
    if link:
        with contextlib.suppress(FileNotFoundError):
            if os.path.islink(link) and os.readlink(link) == path:
                os.unlink(link)
    for fd in fds:
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)


def read_master(master: int) -> bytes:
    """What the host wrote, or b"" when nothing (or no host) is there."""
    try:
        return os.read(master, 4096)
    except OSError as error:
        if error.errno in (errno.EAGAIN, errno.EIO):
            return b""
        raise


def write_master(master: int, out: bytearray) -> None:
    """Write what the tty takes of ``out`` now, and remove it from ``out``."""
    try:
        written = os.write(master, out)
    except OSError as error:
        if error.errno not in (errno.EAGAIN, errno.EIO):
            raise
        written = 0
    del out[:written]


def peek_type(encoded: bytes) -> int | None:
    """The type byte of an encoded frame (no delimiter) without decoding it: version and type
    are never zero, so COBS leaves both in the first block. Damaged frames may lie; faults
    use it only to count frames."""
    if len(encoded) < 3 or encoded[0] < 3:
        return None
    return encoded[2]


# -- dualpix sim serve ---------------------------------------------------------------------


def die_with_parent() -> None:
    """Ask Linux to send SIGTERM when the parent exits (prctl PR_SET_PDEATHSIG); ``serve``
    also watches the parent pid, which covers other systems."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)


def make_model(noise: str = "off", seed: int = 0, bits: int | None = None):
    """The photodiode model and seed exactly as ``sim://?noise=...&seed=...&bits=...`` builds
    them, so a virtual board and a sim:// sensor given the same settings agree."""
    params = {"noise": noise, "seed": str(seed)}
    if bits is not None:
        params["bits"] = str(bits)
    model, seed = take_model(params, "dualpix sim serve", PhotodiodeModel.realistic())
    if not 0 <= model.bits <= MAX_BITS:
        raise SimUrlError(
            f"dualpix sim serve bits={model.bits}: the virtual ADC has 1..{MAX_BITS} bits "
            "(a RESULT sums up to 65535 codes in 32 bits)"
        )
    return model, seed


def check_link_folder(link: str | None) -> None:
    """``--link``'s folder must exist and be writable before anything starts."""
    if link is not None and not os.access(os.path.dirname(os.path.abspath(link)), os.W_OK):
        raise SimUrlError(
            f"dualpix sim serve --link {link}: no such folder, or not writable; "
            "choose a path in an existing, writable folder"
        )


def announce_port(what: str, path: str, link: str | None, out) -> None:
    """The port as the first line on ``out`` (flushed: a parent waits for it), and on stderr
    the sensor URL to scan with."""
    print(path, file=out, flush=True)
    print(
        f"{what} ready: scan with --sensor serial://{path}"
        + (f" (or serial://{os.path.abspath(link)}, which follows it)" if link else "")
        + "; Ctrl-C stops it",
        file=sys.stderr,
        flush=True,
    )


def serve_main(
    scene: str = "camera",
    link: str | None = None,
    seed: int = 0,
    noise: str = "off",
    bits: int | None = None,
    faults: str | None = None,
    out=None,
    exposure_us: float = 0.0,
    dark_us: float = 0.0,
) -> int:
    """Run a virtual board until SIGTERM/SIGINT or the parent's exit; the first line on
    ``out`` (stdout) is the slave path, flushed. ``exposure_us`` and ``dark_us`` are each bit
    plane's light and dark time, as ``sim://``'s."""
    model, seed = make_model(noise, seed, bits)
    check_link_folder(link)
    if exposure_us < 0 or dark_us < 0:
        raise SimUrlError(
            f"--exposure-us {exposure_us:g} and --dark-us {dark_us:g} must be 0 or more"
        )
    board = VirtualBoard(
        scene, model, seed, link=link, faults=faults, exposure_us=exposure_us, dark_us=dark_us
    )

    def run(parent: int) -> None:
        announce_port("virtual board", board.open(), link, out or sys.stdout)
        board.serve(parent=parent)

    return serve_until_stopped(board, run)


def serve_until_stopped(device, run) -> int:
    """The life-cycle of a served device (the virtual board, the emulated Pico): it dies with
    the process that started it, stops on SIGTERM or SIGINT (``device.request_stop()``) and is
    closed however ``run(parent_pid)`` ends; 1 if the parent was gone before it began."""
    parent = os.getppid()
    die_with_parent()
    try:
        if os.getppid() != parent:  # the parent was already gone before prctl took effect
            return 1
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: device.request_stop())
        run(parent)
    finally:
        device.close()
    return 0


def spawn_command(
    scene: str = "camera", link=None, seed=0, noise="off", bits=None, faults=None
) -> list[str]:
    """The command line of ``dualpix sim serve`` with these settings (for subprocesses)."""
    command = [sys.executable, "-m", "dualpix", "sim", "serve", "--scene", str(scene)]
    command += ["--seed", str(seed), "--noise", noise]
    if link is not None:
        command += ["--link", os.fspath(link)]
    if bits is not None:
        command += ["--bits", str(bits)]
    if faults:
        command += ["--faults", faults]
    return command


def read_first_line(stream, timeout: float) -> str:
    """The first line of a child's stdout within ``timeout`` seconds, or TimeoutError."""
    deadline = time.monotonic() + timeout
    line = b""
    fd = stream.fileno()
    while not line.endswith(b"\n"):
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("no first line from the virtual board")
        ready, _, _ = select.select([fd], [], [], left)
        if ready:
            byte = os.read(fd, 1)
            if not byte:
                raise EOFError("the virtual board exited before printing its port")
            line += byte
    return line.decode().strip()


def main(argv: list[str] | None = None) -> int:
    """``python -m dualpix_sim.board``: the same as ``dualpix sim serve``."""
    parser = argparse.ArgumentParser(prog="python -m dualpix_sim.board", description=__doc__)
    parser.add_argument("--scene", default="camera")
    parser.add_argument("--link")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", choices=("off", "realistic"), default="off")
    parser.add_argument("--bits", type=int)
    parser.add_argument("--faults")
    parser.add_argument("--exposure-us", type=float, default=0.0)
    parser.add_argument("--dark-us", type=float, default=0.0)
    return serve_with(parser.parse_args(argv))


def serve_with(args) -> int:
    """``serve_main`` with the options of ``dualpix sim serve`` (an argparse namespace)."""
    given = (getattr(args, name) for name in ("scene", "link", "seed", "noise", "bits", "faults"))
    return serve_main(*given, exposure_us=args.exposure_us, dark_us=args.dark_us)


if __name__ == "__main__":
    sys.exit(main())
