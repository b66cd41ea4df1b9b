"""A dualpix board as a single-pixel sensor: ``serial://PORT`` or ``hid://VID:PID`` with the
board's settings as URL options, a reading per frame asked for or triggered by the frame sync,
and, for the simulator's virtual board, the shared virtual screen it watches."""

from dualpix.errors import DualpixError
from dualpix.hardware.board import (
    Board,
    BoardSettings,
    BoardState,
    LinkStats,
    Reading,
)
from dualpix.hardware.links import HidLink, SerialLink
from dualpix_device import protocol as P

DEFAULT_VIDEO_RATE = 60.0
"""video frames per second of a bit-plane projector whose rate is not known (HDMI's usual)"""

BOARD_OPTIONS = (
    "integration_us",
    "settle_us",
    "samples",
    "timeout_ms",
    "retries",
    "reconnect_s",
    "trigger",
    "plane_us",
)
"""the URL options a board takes: the fields of BoardSettings"""


def parse_board_name(text: str | None) -> dict[str, str]:
    """INFO's text as ``{"board": first word, key: value, ...}`` for ``key=value`` words."""
    words = (text or "").split()
    out = {"board": words[0] if words else ""}
    for word in words[1:]:
        key, eq, value = word.partition("=")
        if eq:
            out[key] = value
    return out


class BoardSensor:
    """A dualpix board as a single-pixel sensor: ``measure`` returns the mean ADC code times
    ``scale`` (1 for a real board; a virtual board's INFO gives the scale to its photodiode
    units).

    With a virtual board (INFO names ``screen=...``) the sensor publishes the host projector's
    frames to that screen, so the board measures what the projector shows. ``record`` keeps
    (pattern, half, sequence) of every accepted measurement in ``accepted``.

    With ``trigger=rising|falling`` every frame the projector shows is one edge of its frame
    sync, and the board measures at that edge: a reading is the stream point of the edge of the
    frame on the screen now (the frames shown since the stream started), so it cannot belong to
    another frame.

    On a bit-plane projector (``bitplanes=N``) with ``trigger=``, the board streams a reading
    per plane edge in batches of N (:meth:`measure_planes`): frame k after the stream started
    owns edges k·N … k·N + N − 1, and a frame whose readings cannot be proved to be its own is
    measured again.
    """

    kind = "dualpix-board"

    def __init__(
        self, link, screen=None, settings: BoardSettings | None = None, record: bool = False
    ):
        planes = getattr(screen, "bitplanes", 0) or 0
        triggered = settings is not None and settings.trigger != "host"
        self.board = Board(
            link, settings, on_connect=self._on_connect, planes=planes if triggered else 0
        )
        self.port = link.name
        self.record = record
        self.accepted: list[tuple[int, str, int]] = []
        self.scale = 1.0
        self._screen = screen
        self._screen_name: str | None = None
        self._publisher = None
        self._measured_frame: int | None = None
        self._stream: int | None = None
        """the plane stream the frames are counted in, and the frame shown before it began"""
        self._stream_frame = 0
        self._dropped = 0
        if self.board.planes:
            self._check_plane_timing()
        if self.board.settings.trigger != "host" and not hasattr(screen, "frames_shown"):
            raise DualpixError(
                f"{self.port}: trigger= counts the projector's frames; open it with the scan's "
                "projector (--projector)"
            )
        try:
            self.board.connect()
            self._first_frame = getattr(screen, "frames_shown", 0)
            """the frames shown before the stream started: edge 0 is the next one"""
            self._attach_virtual_screen()
        except BaseException:
            self.close()
            raise
        self.channels = int(self.board.info["channels"])
        self._real_clock = parse_board_name(self.board.info["name"]).get("clock") != "emulated"
        """False for an emulated chip, whose clock runs at the emulator's pace, not the
        host's: its edge times cannot be held to the frames' showing"""

    @property
    def stats(self) -> LinkStats:
        return self.board.stats

    @property
    def state(self) -> BoardState:
        return self.board.state

    def _on_connect(self, info: dict) -> None:
        if self._screen_name is None:
            return
        screen = parse_board_name(info["name"]).get("screen")
        if screen != self._screen_name:
            raise DualpixError(
                f"{self.port}: after reconnecting, a different board answered "
                f"({info['name']!r}); reconnect the board the scan started with"
            )

    def _attach_virtual_screen(self) -> None:
        words = parse_board_name(self.board.info["name"])
        name = words.get("screen")
        if name is not None and self._screen is not None:
            if getattr(self._screen, "placement", None) is None or not hasattr(
                self._screen, "publish"
            ):
                raise DualpixError(
                    f"{self.port} is a virtual board, which measures what the host's projector "
                    "shows; use --projector offscreen"
                )
            import numpy as np

            from dualpix_sim.screen import ScreenPublisher

            self._publisher = ScreenPublisher(
                name,
                self._screen.placement,
                getattr(self._screen, "bitplanes", 0),
                getattr(self._screen.settings, "clock", 0.0),
            )
            if getattr(self._screen, "frames_shown", 0):
                self._publisher.publish(self._screen)
            else:
                self._publisher.write(np.zeros(self._screen.placement.frame_shape, np.float32), 0)
            self._screen.publish = self._publisher.publish
            self._screen_name = name
            words = parse_board_name(self.board.hello()["name"])
            if "scale" not in words:
                raise DualpixError(
                    f"{self.port}: the virtual board cannot see screen {name}; run it on this "
                    "machine (it reads the projector's frames from shared memory)"
                )
        if "scale" in words:
            try:
                self.scale = float(words["scale"])
            except ValueError:
                raise DualpixError(
                    f"{self.port}: INFO has a bad scale {words['scale']!r}"
                ) from None

    def measure(self, pattern_index: int, half: str) -> float:
        try:
            code = P.half_code(half)
        except ValueError:
            raise DualpixError(f"unknown half {half!r}; use one of {', '.join(P.HALVES)}") from None
        if self.board.settings.trigger == "host":
            reading = self.board.measure(pattern_index, code)
        else:
            reading = self._triggered()
        if self.record:
            self.accepted.append((pattern_index, half, reading.seq))
        return reading.value / reading.samples * self.scale

    def _check_plane_timing(self) -> None:
        """A plane reading (settle, then the integration window) must end before the next plane's
        edge, or the board falls behind the DLP."""
        s = self.board.settings
        period = self.plane_period_us
        if s.settle_us + s.integration_us >= period:
            raise DualpixError(
                f"{self.port}: settle_us={s.settle_us} + integration_us={s.integration_us} do not "
                f"fit a DLP plane of {period:.0f} us ({self.board.planes} planes per frame); set "
                f"integration_us to at most {int(period * 0.8) - s.settle_us} (docs/scanning.md)"
            )

    @property
    def plane_period_us(self) -> float:
        """Microseconds between plane edges: ``plane_us=``, else the frame period / planes."""
        if self.board.settings.plane_us:
            return float(self.board.settings.plane_us)
        frame_s = self._screen.timer.period or 1.0 / DEFAULT_VIDEO_RATE
        return 1e6 * frame_s / self.board.planes

    def measure_planes(self, tags):
        """Call right after a packed frame is shown: a function that gives the readings of its
        first ``len(tags)`` planes (mean code × scale) once its planes are over, or None when
        they cannot be proved to be this frame's (then show it again). A refresh the projector
        missed showed the frame before twice, a whole frame of extra edges: the stream starts
        again."""
        if not self.board.planes:
            raise DualpixError(
                f"{self.port}: bit planes are read at the DLP's trigger edges; add "
                "trigger=rising (or falling) to the board's URL (docs/hardware.md)"
            )
        planes, frame = self.board.planes, self._screen.frames_shown
        dropped = self._screen.timer.dropped
        if self._stream != self.board.streams:
            self._stream, self._stream_frame = self.board.streams, frame - 1
        repeated, self._dropped = dropped != self._dropped, dropped
        first = (frame - self._stream_frame - 1) * planes
        stream = self._stream
        shown_at = getattr(self._screen, "shown_at", None) if self._real_clock else None

        def readings():
            if repeated:
                self.board.restart_stream()
                return None
            limit = (self._screen.frames_shown - self._stream_frame) * planes
            period = self.plane_period_us
            got = self.board.plane_readings(first, len(tags), limit, period, shown_at)
            if got is None or self.board.streams != stream:
                return None
            if self.record:
                self.accepted.extend((*tag, r.seq) for tag, r in zip(tags, got, strict=True))
            return [r.value / r.samples * self.scale for r in got]

        return readings

    def _triggered(self) -> Reading:
        """The board's measurement at the edge of the frame the projector shows now."""
        frame = self._screen.frames_shown
        if frame == self._measured_frame:
            raise DualpixError(
                f"{self.port}: a triggered board measures each frame once, at its edge; scan "
                "with --repeats 1 (samples= averages on the board)"
            )
        self._measured_frame = frame
        return self.board.triggered(frame - self._first_frame - 1)

    def describe(self) -> dict:
        info = self.board.info or {}
        settings = self.board.settings
        return {
            "kind": self.kind,
            "port": self.port,
            "board": str(info.get("name", "")),
            "firmware": "{fw_major}.{fw_minor}.{fw_patch}".format(**info) if info else "",
            "adc_bits": int(info.get("adc_bits", 0)),
            "scale": self.scale,
            "integration_us": settings.integration_us,
            "settle_us": settings.settle_us,
            "samples": settings.samples,
            "trigger": settings.trigger,
        }

    def close(self) -> None:
        if self._publisher is not None:
            if getattr(self._screen, "publish", None) == self._publisher.publish:
                self._screen.publish = None
            self._publisher.close()
            self._publisher = None
        self.board.close()


# -- URLs ------------------------------------------------------------------------------------


def split_options(url: str, where: str) -> tuple[str, BoardSettings]:
    """Take the board options out of a URL's query; the rest of the query stays (pyserial's)."""
    base, _, query = url.partition("?")
    keep, mine = [], {}
    for item in filter(None, query.split("&")):
        key, _, value = item.partition("=")
        if key in BOARD_OPTIONS:
            mine[key] = value
        else:
            keep.append(item)
    values = {}
    for key, text in mine.items():
        if key == "trigger":
            values[key] = text
            continue
        try:
            number = float(text) if key in ("timeout_ms", "reconnect_s") else int(text)
        except ValueError:
            raise DualpixError(f"{where}: {key}={text!r} is not a number") from None
        if key == "timeout_ms":
            values["timeout"] = number / 1000
        else:
            values[key] = number
    rest = base + ("?" + "&".join(keep) if keep else "")
    return rest, BoardSettings(**values)


def open_board_sensor(url: str, screen=None) -> BoardSensor:
    """A board by ``serial://PORT`` (a pyserial URL or device path; a bare path works too)
    or ``hid://VID:PID``; board options (BOARD_OPTIONS) in the query."""
    if url.startswith("hid://"):
        target, settings = split_options(url[len("hid://") :], url)
        vid, pid, serial = parse_vid_pid(target, url)
        return BoardSensor(HidLink(vid, pid, serial), screen, settings)
    target = url[len("serial://") :] if url.startswith("serial://") else url
    target, settings = split_options(target, url)
    if not target:
        raise DualpixError(
            f"sensor URL {url!r} names no port; e.g. serial:///dev/ttyACM0 or serial://COM3"
        )
    return BoardSensor(SerialLink(target, name=f"serial://{target}"), screen, settings)


def parse_vid_pid(text: str, url: str) -> tuple[int, int, str | None]:
    """``VID:PID`` in hex (and ``serial=`` from the rest of the query)."""
    base, _, query = text.partition("?")
    serial = None
    for item in filter(None, query.split("&")):
        key, _, value = item.partition("=")
        if key == "serial":
            serial = value
        else:
            raise DualpixError(f"{url}: unknown option {key!r}")
    vid, colon, pid = base.partition(":")
    try:
        ids = int(vid, 16), int(pid, 16)
    except ValueError:
        ids = None
    if not colon or ids is None or not all(0 <= i <= 0xFFFF for i in ids):
        raise DualpixError(f"{url}: write hid://VID:PID in hex, e.g. hid://2e8a:000a")
    return ids[0], ids[1], serial
