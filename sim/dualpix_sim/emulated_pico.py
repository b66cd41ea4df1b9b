"""The emulated Pico: a real MicroPython image and the real firmware files on an RP2040 that
rp2040js emulates under Node, its USB CDC on a pty that the host opens like ``/dev/ttyACM0``.

The Node harness (``rp2040/harness.mjs``) runs the chip; this module runs beside it and gives it
a world, as the virtual board (``dualpix_sim.board``) does for the firmware under CPython:

- the pty appears when the chip's USB enumerates and goes when the chip resets, as a Pico's
  ``/dev/ttyACM0`` does (``link`` keeps a symlink to the current one);
- the photodiode amplifier's output voltage: the simulated photodiode's reading of the frame
  on the virtual screen, full scale at ADC_VREF (3.3 V), resolved to 2**-32 of it. The chip's
  ADC0 and the emulated ADS1115 on I2C0 convert it, each with its own range and bits. A new
  frame is converted before any host byte that follows it reaches the chip, so a MEASURE sent
  after ``show`` sees that frame. Noise is keyed by (seed, frame number), a plane's by (seed,
  its edge since launch);
- each frame the host publishes is one pulse on GP22 (the frame sync), after its voltage. On a
  bit-plane screen GP22 is a DLP's per-pattern trigger instead: each packed frame's planes play
  in the chip's own time, one plane period apart after those already playing, each plane's
  voltage (the photodiode's reading of that plane) set just before its pulse, as the virtual
  board's ``ScreenTrigger`` does in the board's time. Frames replaced before they were seen
  still pulse, all their edges at once with no voltage of their own (the firmware reports
  them missed);
- GP14 is held high, or low for safe mode (``safe``);
- a fault: ``hang_adc=N`` makes the N-th ADC conversion never finish, so the firmware hangs
  and its watchdog resets the chip.

Messages on the harness's stdin and stdout: one type byte, a uint32 length (little-endian) and
the payload. To the chip: ``U`` bytes from the host, ``V`` the voltage (float64), ``T`` a pulse
count (uint32), ``P`` a packed frame's planes (float64 plane period in µs, uint32 edges of
unseen frames, then one float64 voltage per plane). From it: ``E`` USB enumerated, ``U`` bytes
to the host, ``R`` a watchdog reset (a fresh chip boots from the same flash).
"""

import collections
import contextlib
import json
import os
import select
import shutil
import struct
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from dualpix_device import protocol as P
from dualpix_sim.board import (
    ServesFromThread,
    VirtualADC,
    announce_port,
    check_link_folder,
    close_pty,
    make_model,
    open_raw_pty,
    point_link,
    read_master,
    serve_until_stopped,
    write_master,
)
from dualpix_sim.photodiode import PhotodiodeModel, SimUrlError
from dualpix_sim.scenes import load_scene
from dualpix_sim.screen import ScreenReader, new_screen_name

HARNESS = Path(__file__).with_name("rp2040")
BOOTROM = HARNESS / "rp2040-bootrom-b1.bin"
ADC_VREF = 3.3
AMPLIFIER_BITS = 32
"""The voltage's resolution: far finer than either ADC's, so only theirs shows."""
POLL_S = 0.0005
"""How often the frame sync is looked at while a screen is attached (as the virtual board)."""
IDLE_S = 0.05
ENUMERATE_TIMEOUT_S = 60.0
"""Generous: the emulator runs at a fraction of real time, slower still on a loaded machine."""
LOG_LINES = 50
QUIET_LOG = "Unimplemented peripheral"
"""rp2040js's notes on registers it does not model, dozens at every boot: not kept."""
PARENT_CHECK_S = 0.5
_MESSAGE = struct.Struct("<cI")


def board_label(screen: str) -> str:
    """The ``label.txt`` of an emulated Pico's image: the virtual screen its photodiode sees,
    scale 1 (the host's mean code is the reading), and that its clock is the emulator's, a
    fraction of real time, so the host does not hold its edge times to its own clock."""
    return f"screen={screen} scale=1 clock=emulated"


def missing_reason() -> str | None:
    """Why the emulated Pico cannot run here (no Node, no rp2040js), or None when it can."""
    if shutil.which("node") is None:
        return "Node.js is not installed (apt-get install nodejs npm)"
    if not (HARNESS / "node_modules" / "rp2040js" / "package.json").is_file():
        return f"rp2040js is not installed (run npm ci in {HARNESS})"
    return None


class EmulatedPico(ServesFromThread):
    """An RP2040 running ``uf2`` (bytes or a path) behind a pty, fed by the virtual screen.

    ``start()`` serves from a thread and returns the pty once USB enumerated (tests);
    ``serve()`` runs in the calling thread (``dualpix sim serve --board rp2040``). ``boots``
    counts enumerations, ``resets`` watchdog resets; ``log`` keeps the harness's last lines.
    """

    join_s = 10.0

    def __init__(
        self,
        uf2,
        scene: str | np.ndarray = "camera",
        model: PhotodiodeModel | None = None,
        seed: int = 0,
        screen: str | None = None,
        link: str | os.PathLike | None = None,
        safe: bool = False,
        hang_adc: int | None = None,
    ):
        self.uf2 = Path(uf2) if isinstance(uf2, str | os.PathLike) else None
        self._uf2_bytes = None if self.uf2 is not None else bytes(uf2)
        array = load_scene(scene) if isinstance(scene, str) else np.asarray(scene, np.float64)
        self.screen = screen or new_screen_name()
        self.reader = ScreenReader(self.screen)
        model = model or PhotodiodeModel()
        self.amplifier = VirtualADC(array, replace(model, bits=AMPLIFIER_BITS), seed, self.reader)
        self.link_path = os.fspath(link) if link is not None else None
        self.safe = safe
        self.hang_adc = hang_adc
        self.path: str | None = None
        self.boots = 0
        self.resets = 0
        self.log: collections.deque[str] = collections.deque(maxlen=LOG_LINES)
        self.enumerated = threading.Event()
        self.exit_status: int | None = None
        """the harness's exit status once it exited by itself"""
        self.first_output_s: float | None = None
        """seconds from launch to the chip's first bytes over USB (the firmware's boot INFO)"""
        self._launched = 0.0
        self._process: subprocess.Popen | None = None
        self._scratch = None
        self._master = self._slave = None
        self._inbox = bytearray()
        self._out = bytearray()
        self._frame: int | None = None
        self._planes_played = 0
        """plane edges sent to the chip: the noise of each plane is keyed by its edge"""
        self.frames_unseen = 0
        """packed frames replaced on the screen before this side saw them (a late poll): their
        edges reach the chip at once, and the firmware reports them missed"""
        self._init_serving()
        self._log_thread: threading.Thread | None = None

    # -- life cycle ------------------------------------------------------------------------

    def launch(self) -> None:
        """Start Node with the harness; the chip boots at once."""
        reason = missing_reason()
        if reason is not None:
            raise RuntimeError(f"the emulated Pico cannot run: {reason}")
        uf2 = self.uf2
        if uf2 is None:
            import tempfile

            self._scratch = tempfile.TemporaryDirectory(prefix="dualpix-pico-")
            uf2 = Path(self._scratch.name) / "flash.uf2"
            uf2.write_bytes(self._uf2_bytes)
        options = {"bootrom": str(BOOTROM), "uf2": str(uf2), "safe": self.safe}
        if self.hang_adc is not None:
            options["hang_adc"] = self.hang_adc
        self._process = subprocess.Popen(
            ["node", str(HARNESS / "harness.mjs"), json.dumps(options)],
            cwd=HARNESS,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            bufsize=0,
        )
        self._launched = time.monotonic()
        os.set_blocking(self._process.stdout.fileno(), False)
        self._log_thread = threading.Thread(target=self._keep_log, daemon=True)
        self._log_thread.start()

    def start(self, timeout: float = ENUMERATE_TIMEOUT_S) -> str:
        """Boot the chip and serve from a thread; the pty once USB enumerated (an error with
        the harness's last words if it does not, or exits first)."""
        self.launch()
        self._thread = threading.Thread(target=self.serve, name="emulated-pico", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self.enumerated.wait(0.1):
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"the emulated Pico's USB did not enumerate: {self.last_log()}")
        return self.path

    def close(self) -> None:
        process, self._process = self._process, None
        if process is not None:
            with contextlib.suppress(OSError):
                process.stdin.close()
            try:
                process.wait(2.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self._log_thread is not None:
            self._log_thread.join(2.0)
            self._log_thread = None
        self._close_pty()
        self.reader.close()
        if self._scratch is not None:
            self._scratch.cleanup()
            self._scratch = None
        self._close_wake()
        self._wake_r = self._wake_w = -1

    def last_log(self) -> str:
        return " | ".join(self.log) or "no output from the harness"

    def _keep_log(self) -> None:
        for line in self._process.stderr:
            text = line.decode(errors="replace").rstrip()
            if QUIET_LOG not in text:
                self.log.append(text)

    # -- the pty: there while USB is enumerated ---------------------------------------------

    def _open_pty(self) -> None:
        self._master, self._slave, self.path = open_raw_pty()
        point_link(self.link_path, self.path)

    def _close_pty(self) -> None:
        close_pty(self.link_path, self.path, self._master, self._slave)
        self._master = self._slave = None
        self._out.clear()

    # -- the loop --------------------------------------------------------------------------

    def serve(self, parent: int | None = None, on_enumerated=None) -> None:
        """Relay until ``request_stop``, the harness's exit or (with ``parent``) that process's;
        ``on_enumerated(path)`` runs at the first enumeration."""
        if self._process is None:
            self.launch()
        chip = self._process.stdout.fileno()
        checked = time.monotonic()
        while not self._stop.is_set():
            if parent is not None and time.monotonic() - checked > PARENT_CHECK_S:
                checked = time.monotonic()
                if os.getppid() != parent:
                    return
            if on_enumerated is not None and self.enumerated.is_set():
                on_enumerated(self.path)
                on_enumerated = None
            readable = [self._wake_r, chip]
            writable = []
            if self._master is not None:
                readable.append(self._master)
                if self._out:
                    writable.append(self._master)
            timeout = POLL_S if self.reader.frame_number() is not None else IDLE_S
            r, _, _ = select.select(readable, writable, [], timeout)
            if self._wake_r in r:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
            if chip in r and not self._from_chip():
                return
            if self._master is not None and self._master in r:
                self._from_host()
            self._watch_screen()
            self._flush()

    def _from_chip(self) -> bool:
        """Take the harness's messages; False when it exited."""
        try:
            data = os.read(self._process.stdout.fileno(), 65536)
        except BlockingIOError:
            return True
        if not data:
            self.exit_status = self._process.wait()
            self.log.append(f"the harness exited with status {self.exit_status}")
            return False
        self._inbox += data
        while len(self._inbox) >= _MESSAGE.size:
            kind, size = _MESSAGE.unpack_from(self._inbox)
            if len(self._inbox) < _MESSAGE.size + size:
                break
            payload = bytes(self._inbox[_MESSAGE.size : _MESSAGE.size + size])
            del self._inbox[: _MESSAGE.size + size]
            if kind == b"U" and self._master is not None:
                if self.first_output_s is None:
                    self.first_output_s = time.monotonic() - self._launched
                self._out += payload
            elif kind == b"E":
                self._close_pty()
                self._open_pty()
                self.boots += 1
                self.enumerated.set()
            elif kind == b"R":
                self.resets += 1
                self._close_pty()
        return True

    def _from_host(self) -> None:
        data = read_master(self._master)
        if data:
            self._watch_screen()  # the frame shown before these bytes were sent comes first
            self._send(b"U", data)

    def _watch_screen(self) -> None:
        """A newly shown frame: its voltage, then its sync pulses (its planes, on a bit-plane
        screen)."""
        if self.amplifier.refresh():
            self._frame = None
        shown = self.reader.frame_number()
        if shown is None or shown == self._frame:
            return
        if self.amplifier.planes:
            self._play_planes(shown)
            return
        self.amplifier.begin(shown, P.HALF_NONE)
        self._send(b"V", struct.pack("<d", self._volts()))
        if self._frame is not None and shown > self._frame:
            self._send(b"T", struct.pack("<I", shown - self._frame))
        self._frame = shown

    def _play_planes(self, shown: int) -> None:
        """Send a packed frame's plane voltages for the chip to play; the frame on the screen
        when it appeared is no new one (no trigger), and one the host was still writing is
        taken at the next poll."""
        if self._frame is None:
            self._frame = shown
            return
        planes = self.amplifier.planes
        unseen = max(shown - self._frame - 1, 0) * planes
        first = self._planes_played + unseen
        if self.amplifier.latch_planes(first) != shown:
            return
        self.frames_unseen += unseen // planes
        volts = []
        for edge in range(first, first + planes):
            self.amplifier.begin(edge, P.HALF_NONE)
            volts.append(self._volts())
        period_us = 1e6 / (self.reader.geometry.rate * planes)
        self._send(b"P", struct.pack(f"<dI{planes}d", period_us, unseen, *volts))
        self._planes_played = first + planes
        self._frame = shown

    def _volts(self) -> float:
        """The amplifier's output for the reading ``begin`` took."""
        return self.amplifier.read() / (1 << AMPLIFIER_BITS) * ADC_VREF

    def _send(self, kind: bytes, payload: bytes) -> None:
        message = _MESSAGE.pack(kind, len(payload)) + payload
        with contextlib.suppress(BrokenPipeError):
            self._process.stdin.write(message)

    def _flush(self) -> None:
        if self._master is not None and self._out:
            write_master(self._master, self._out)


def serve_main(
    uf2,
    scene="camera",
    link=None,
    seed=0,
    noise="off",
    screen=None,
    safe=False,
    hang_adc=None,
    out=None,
) -> int:
    """``dualpix sim serve --board rp2040``: run an emulated Pico until SIGTERM/SIGINT or the
    parent's exit; the first line on ``out`` (stdout) is the pty, once USB enumerated."""
    model, seed = make_model(noise, seed)
    check_link_folder(link)
    reason = missing_reason()
    if reason is not None:
        raise SimUrlError(f"dualpix sim serve --board rp2040: {reason}")
    pico = EmulatedPico(
        uf2, scene, model, seed, screen=screen, link=link, safe=safe, hang_adc=hang_adc
    )
    out = out or sys.stdout
    status = serve_until_stopped(
        pico,
        lambda parent: pico.serve(
            parent, lambda path: announce_port("emulated Pico", path, link, out)
        ),
    )
    if pico.exit_status is not None:
        raise SimUrlError(f"the emulated Pico stopped: {pico.last_log()}")
    return status
