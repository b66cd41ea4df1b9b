"""The host's side of the conversation with a dualpix board, over any link (serial, HID).

``Board`` speaks the protocol: HELLO/INFO, CONFIGURE/CONFIG, MEASURE/RESULT, with a timeout on
every answer, retries where they are safe, sequence and pattern checks, and reconnection when
the port goes away. ``BoardSensor`` (:mod:`dualpix.hardware.board_sensor`) puts it behind the
single-pixel sensor interface.

Rules (docs/links.md has the full story):

- every request gets a new sequence number, a retry too; an answer is accepted only when its
  sequence number is one the host sent for this very request and, for RESULT, its pattern and
  half echo the MEASURE. MEASURE is idempotent given the pattern index (the board measures
  what the projector shows, and the host does not move on until it has the answer), so the
  first valid answer to any attempt wins; a second answer (a duplicated frame) is dropped, and
  an answer to a request the host gave up on (a late one) is recognised by its sequence number
  and dropped;
- a damaged frame from the board, or an ERROR saying the board saw a damaged one, means the
  exchange failed: the request is sent again at once, after a 0x00 that ends any partial frame;
- no answer within the timeout: sent again, up to ``retries`` more times, then a DualpixError;
- a boot INFO or a RESULT flagged unconfigured after the host configured the board means it
  rebooted: configure again, then repeat the request;
- the port failing (unplugged, vanished): reopen it until ``reconnect_s`` has passed, say HELLO
  and CONFIGURE again, and repeat the request.
"""

import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

from dualpix.errors import DualpixError
from dualpix.hardware.links import LinkError
from dualpix_device import protocol as P

SEQ_WINDOW = 1024
"""Sequence numbers remembered, to tell late and duplicated answers from stray frames."""
RECONNECT_BACKOFF_S = (0.02, 0.05, 0.1, 0.2)
EDGE_SLACK_S = 0.0005
"""How far before a frame's showing its first edge may seem to come, beyond the clock
mapping's own uncertainty (half a PING round trip): the time stamp's rounding and the frame
that reaches the display a little before the host's present returns."""
CLOCK_DRIFT = 2e-4
"""The board's crystal against the host's clock, at most (a Pico's is 30 ppm): how much
further off the mapping may be per second since the PING."""
CLOCK_MAP_S = 10.0
"""A plane stream older than this starts again (with a new PING) at its next frame, so the
drift allowance stays a fraction of a frame (2 ms after 10 s)."""
HEADER_ERRORS = (P.E_CRC, P.E_FRAMING, P.E_OVERSIZE, P.E_VERSION)
"""ERROR codes the board sends as events: it saw a damaged frame, whose sequence it cannot
know."""
RETRYABLE_ERRORS = (P.E_TYPE, P.E_LENGTH, P.E_PAYLOAD, P.E_INTERNAL)
TRIGGERS = {
    "host": (P.TRIGGER_HOST, P.EDGE_RISING),
    "rising": (P.TRIGGER_EDGE, P.EDGE_RISING),
    "falling": (P.TRIGGER_EDGE, P.EDGE_FALLING),
}
"""``trigger=``: a MEASURE per reading, or one stream point per edge of the frame sync"""


class BoardState(StrEnum):
    DISCONNECTED = "disconnected"
    READY = "ready"
    MEASURING = "measuring"
    FAILED = "failed"


@dataclass(frozen=True)
class BoardSettings:
    """How the host measures with a board and how patient it is."""

    integration_us: int = 1000
    settle_us: int = 0
    samples: int = 16
    timeout: float = 0.25
    """seconds an answer may take beyond settle_us + integration_us"""
    retries: int = 5
    """further attempts per request after the first"""
    reconnect_s: float = 5.0
    """how long a port that went away may stay away"""
    plane_us: int = 0
    """microseconds between a DLP's plane trigger edges; 0: the video frame period / planes"""
    trigger: str = "host"
    """what starts a measurement: a MEASURE (host), or each rising or falling edge of the
    projector's frame sync on the board's trigger input"""

    def __post_init__(self) -> None:
        if self.trigger not in TRIGGERS:
            raise DualpixError(
                f"trigger={self.trigger!r} is unknown; use {', '.join(TRIGGERS)} "
                "(rising or falling: the edge of the projector's frame sync)"
            )
        if not (0 <= self.integration_us <= 1_000_000 and 0 <= self.settle_us <= 1_000_000):
            raise DualpixError("integration_us and settle_us must be 0..1000000")
        if not (1 <= self.samples <= 65535):
            raise DualpixError(f"samples={self.samples} must be 1..65535")
        if not 0 <= self.plane_us <= 1_000_000:
            raise DualpixError(f"plane_us={self.plane_us} must be 0..1000000")
        if not (self.timeout > 0 and self.retries >= 0 and self.reconnect_s >= 0):
            raise DualpixError("timeout_ms must be > 0, retries and reconnect_s >= 0")


@dataclass
class LinkStats:
    """What happened on the link; the fault tests read these."""

    requests: int = 0
    sent: int = 0
    """frames sent, retries included"""
    retries: int = 0
    timeouts: int = 0
    bad_frames: int = 0
    """frames from the board that did not decode (CRC, framing, ...)"""
    device_errors: int = 0
    """ERROR frames from the board"""
    mismatched: int = 0
    """answers with the right sequence number that did not echo the request"""
    late: int = 0
    """answers to attempts the host had given up on, dropped"""
    duplicates: int = 0
    """second answers to an answered request, dropped"""
    stray: int = 0
    """frames that answer nothing the host sent recently"""
    reboots: int = 0
    reconnects: int = 0
    missed_edges: int = 0
    """plane batches that said trigger edges were missed (FLAG_OVERRUN)"""
    extra_edges: int = 0
    """plane batches with more edges than the frames shown, or edges off the plane period"""
    early_edges: int = 0
    """plane batches whose first edge came before the host showed the frame they count as"""


class Reading(NamedTuple):
    """One RESULT, checked: the pattern and half it measured, the sum of raw codes and more.
    A named tuple: made once per measurement, it costs a fraction of a frozen dataclass."""

    pattern: int
    half: int
    flags: int
    value: int
    samples: int
    t_start_us: int
    t_end_us: int
    seq: int

    @property
    def mean(self) -> float:
        return self.value / self.samples

    @property
    def saturated(self) -> bool:
        return bool(self.flags & P.FLAG_SATURATED)


class _Lost(Exception):
    """The link failed; reconnect."""


class _Rebooted(Exception):
    """The board rebooted after the host configured it; configure again."""


class Board:
    """A dualpix board on ``link``; see the module docstring for the rules.

    ``on_connect(info)`` runs after the HELLO of each (re)connection, before CONFIGURE; it may
    raise DualpixError to refuse the board (e.g. a different one answered after a reconnect).
    """

    def __init__(
        self,
        link,
        settings: BoardSettings | None = None,
        on_connect: Callable[[dict], None] | None = None,
        planes: int = 0,
    ):
        self.link = link
        self.port = link.name
        self.settings = settings or BoardSettings()
        self.on_connect = on_connect
        self.state = BoardState.DISCONNECTED
        self.info: dict | None = None
        self.config: dict | None = None
        self.stats = LinkStats()
        self._decoder = P.Decoder()
        self._inbox: deque = deque()
        self._seq = 0
        self._sent: OrderedDict[int, bool] = OrderedDict()
        self._configured = False
        self._connected_once = False
        self._resync = True
        self._failure: str | None = None
        self.streams = 0
        """stream starts (trigger edge mode); a second one would restart the edge count"""
        self.planes = planes
        """readings per batch of plane streaming (BATCH_START): a DLP's planes per frame; 0:
        one stream point per edge"""
        self._held: dict[int, Reading] = {}
        """plane readings that arrived, by edge, until asked for"""
        self._clock_map: tuple[int, float, float] | None = None
        """(board µs, host perf_counter s, half the round trip) of the PING before the plane
        stream began: maps the board's edge times to the host's clock"""

    # -- public ----------------------------------------------------------------------------

    def connect(self) -> dict:
        """Open the link, HELLO, CONFIGURE; the board's INFO as a dict."""
        self._run(lambda: None)
        return self.info

    def hello(self) -> dict:
        """Ask for INFO again (the text of a virtual board changes once it sees the screen)."""

        def action():
            message = self._exchange(P.HELLO, (), P.INFO)
            self.info = message.as_dict()
            return self.info

        return self._run(action)

    def measure(self, pattern: int, half: int) -> Reading:
        """One measurement of ``pattern`` (the host's index) and ``half`` (a MEASURE.half)."""
        settle = (self.settings.settle_us + self.settings.integration_us) / 1e6

        def action():
            self.state = BoardState.MEASURING
            message = self._exchange(
                P.MEASURE,
                (pattern, half),
                P.RESULT,
                accept=lambda m: m.fields[0] == pattern and m.fields[1] == half,
                extra_s=settle,
            )
            self.state = BoardState.READY
            return Reading(*message.fields, message.seq)

        return self._run(action)

    def triggered(self, edge: int) -> Reading:
        """The stream point of trigger edge number ``edge`` (counted from 0 since the stream
        started), as pattern ``edge`` with HALF_NONE; earlier points, never asked for, are
        dropped. Nothing is retried: the edge has passed."""
        s = self.settings
        timeout = s.timeout + (s.settle_us + s.integration_us) / 1e6

        def action():
            deadline = time.monotonic() + timeout
            while True:
                while self._inbox:
                    reading = self._stream_item(self._inbox.popleft(), edge)
                    if reading is not None:
                        return reading
                left = deadline - time.monotonic()
                if left <= 0:
                    self.stats.timeouts += 1
                    raise self._fail(
                        f"{self.port}: no triggered measurement of edge {edge} within "
                        f"{timeout:g} s; check that the projector's frame sync drives the "
                        "board's trigger input and the trigger= edge (docs/hardware.md)"
                    )
                self._receive(left)

        return self._run(action)

    def plane_readings(
        self, first: int, count: int, limit: int, period_us: float, shown_at: float | None = None
    ):
        """The plane readings of edges ``first`` .. ``first + count - 1`` of the current plane
        stream (Readings with the edge as ``pattern``), or None when they cannot all be proved
        to be those edges': a batch lost or damaged, edges missed (FLAG_OVERRUN), the board
        restarted, or extra edges (an edge at or past ``limit``, the edges the host's frames
        account for, or a batch whose edges are not ``period_us`` apart), or, with
        ``shown_at`` (``time.perf_counter()`` when the frame reached the display), an edge
        asked for that came before it (its time read off its batch's stamps, as batches need
        not begin at a frame's first edge): a count a whole frame ahead passes every other
        check. On extra or early edges the stream is started again (its count from 0 at the
        next frame). Nothing is retried: the caller shows the frame again."""
        s = self.settings
        timeout = s.timeout + count * (period_us or 0) / 1e6
        streams = self.streams

        def action():
            deadline = time.monotonic() + timeout
            while True:
                if self.streams != streams:
                    return None  # restarted: the edge count began again
                if all(first + j in self._held for j in range(count)):
                    return [self._held.pop(first + j) for j in range(count)]
                while self._inbox:
                    item = self._inbox.popleft()
                    if not self._plane_item(item, first, limit, period_us, shown_at):
                        return None
                if all(first + j in self._held for j in range(count)):
                    continue
                left = deadline - time.monotonic()
                if left <= 0:
                    self.stats.timeouts += 1
                    return None
                self._receive(left)

        try:
            got = self._run(action)
        finally:
            for edge in [e for e in self._held if e < first + count]:
                del self._held[edge]
        if got is None and not self._configured:
            self._run(lambda: None)  # the stream starts again before the next frame is shown
        return got

    def restart_stream(self) -> None:
        """Start the plane stream again (its edge count from 0 at the next frame)."""
        self._configured = False
        self._run(lambda: None)

    def _plane_item(self, item, first, limit, period_us, shown_at) -> bool:
        """Take one frame of a plane stream; False when the readings asked for are lost."""
        if isinstance(item, P.BadFrame):
            self.stats.bad_frames += 1
            return False  # perhaps a batch: its readings are gone
        if item.type == P.INFO and self._configured:
            self.stats.reboots += 1
            raise _Rebooted()
        if item.type == P.ERROR:
            self.stats.device_errors += 1
            if item.fields[0] == P.E_INTERNAL:  # the board stopped streaming
                self._configured = False
                return False
            return True
        if item.type != P.STREAM_BATCH or item.fields[1] != self.streams % 256:
            self.stats.stray += 1  # no batch, or one of an earlier stream
            return True
        start, _, flags, samples, t_first, t_last, saturated = item.fields
        values = item.values
        last = start + len(values) - 1
        span = (t_last - t_first) & 0xFFFFFFFF
        if last >= limit or (
            period_us
            and len(values) > 1
            and abs(span - (len(values) - 1) * period_us) > period_us / 2
        ):
            self.stats.extra_edges += 1
            self._configured = False  # start the stream again, its count from 0
            return False
        kept = max(start, first)  # the batch's first edge asked for, wherever the batch begins
        if kept <= last and shown_at is not None:
            step = span / (len(values) - 1) if len(values) > 1 else 0
            if self._before((t_first + round((kept - start) * step)) & 0xFFFFFFFF, shown_at):
                self.stats.early_edges += 1
                self._configured = False  # the count is off: start the stream again
                return False
        if flags & P.FLAG_OVERRUN and start > first:
            self.stats.missed_edges += 1
            return False
        for j, value in enumerate(values):
            if start + j >= first:
                plane_flags = flags & ~P.FLAG_SATURATED
                if saturated >> j & 1:
                    plane_flags |= P.FLAG_SATURATED
                self._held[start + j] = Reading(
                    start + j, P.HALF_NONE, plane_flags, value, samples, t_first, t_last, item.seq
                )
        return True

    def _before(self, board_us: int, host_s: float) -> bool:
        """True when board time ``board_us`` was surely before host time ``host_s``; a
        mapping too old to tell a frame's edges apart starts the stream again."""
        if self._clock_map is None:
            return False
        pinged_us, pinged_s, half_rtt = self._clock_map
        since = (((board_us - pinged_us + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)) / 1e6
        if since > CLOCK_MAP_S:
            self._configured = False
        slack = half_rtt + EDGE_SLACK_S + CLOCK_DRIFT * abs(since)
        return pinged_s + since + slack < host_s

    def _map_clock(self) -> None:
        """One PING round trip: the board's clock against the host's, to half its length."""
        token = self._next_seq()
        sent = time.perf_counter()
        pong = self._exchange(P.PING, (token,), P.PONG, accept=lambda m: m.fields[0] == token)
        back = time.perf_counter()
        self._clock_map = (pong.fields[1], (sent + back) / 2, (back - sent) / 2)

    def ping(self, token: int = 0) -> int:
        """PING/PONG; the board's clock in µs."""

        def action():
            message = self._exchange(
                P.PING, (token,), P.PONG, accept=lambda m: m.fields[0] == token
            )
            return message.fields[1]

        return self._run(action)

    def close(self) -> None:
        if self.streams and self.state is BoardState.READY:
            self._send_quietly(P.STREAM_STOP, ())  # back to host mode for the next host
        self.link.close()
        if self.state is not BoardState.FAILED:
            self.state = BoardState.DISCONNECTED

    # -- connection ------------------------------------------------------------------------

    def _run(self, action):
        """``action()`` on a ready board: connect, configure, reconnect, all as needed."""
        lost_since = None
        tries = 0
        reboots = 0
        while True:
            if self.state is BoardState.FAILED:
                raise DualpixError(self._failure)
            try:
                if self.state is BoardState.DISCONNECTED:
                    self._connect_once()
                    if lost_since is not None:
                        self.stats.reconnects += 1
                    lost_since = None
                if not self._configured:
                    self._configure()
                return action()
            except _Lost as lost:
                self.link.close()
                self.state = BoardState.DISCONNECTED
                if not self._connected_once:
                    raise self._fail(
                        f"{lost}; check that the board is plugged in and that the URL names "
                        "its port"
                    ) from None
                now = time.monotonic()
                lost_since = lost_since or now
                if now - lost_since > self.settings.reconnect_s:
                    raise self._fail(
                        f"{self.port} went away ({lost}) and did not come back within "
                        f"{self.settings.reconnect_s:g} s; reconnect the board and run again "
                        "(a scan file keeps the patterns measured so far)"
                    ) from None
                time.sleep(RECONNECT_BACKOFF_S[min(tries, len(RECONNECT_BACKOFF_S) - 1)])
                tries += 1
            except _Rebooted:
                self._configured = False
                reboots += 1
                if reboots > self.settings.retries:
                    raise self._fail(
                        f"{self.port}: the board rebooted {reboots} times during one request; "
                        "check its power supply and cable"
                    ) from None

    def _connect_once(self) -> None:
        try:
            self.link.open()
        except LinkError as error:
            raise _Lost(str(error)) from None
        self._decoder.reset()
        self._inbox.clear()
        self._resync = True
        self._configured = False
        message = self._exchange(P.HELLO, (), P.INFO)
        self.info = message.as_dict()
        self._connected_once = True
        if self.on_connect is not None:
            try:
                self.on_connect(self.info)
            except DualpixError as error:
                raise self._fail(str(error)) from None
        self.state = BoardState.READY

    def _configure(self) -> None:
        s = self.settings
        mode, edge = TRIGGERS[s.trigger]
        if mode == P.TRIGGER_EDGE and self.streams and not self.planes:
            raise self._fail(
                f"{self.port}: the board restarted (rebooted or reconnected) during a triggered "
                "scan, so its edge count began again; resume the scan"
            )
        wanted = (s.integration_us, s.settle_us, s.samples, mode, edge)
        message = self._exchange(
            P.CONFIGURE, wanted, P.CONFIG, accept=lambda m: tuple(m.fields) == wanted
        )
        self.config = message.as_dict()
        if mode == P.TRIGGER_EDGE and self.planes:
            self.streams += 1
            self._held.clear()
            self._map_clock()
            self._exchange(
                P.BATCH_START,
                (self.planes, self.streams % 256),
                P.ACK,
                accept=lambda m: m.fields[0] == P.BATCH_START,
            )
        elif mode == P.TRIGGER_EDGE:
            self._exchange(
                P.STREAM_START, (0, 0), P.ACK, accept=lambda m: m.fields[0] == P.STREAM_START
            )
            self.streams += 1
        self._configured = True

    def _fail(self, message: str) -> DualpixError:
        self.state = BoardState.FAILED
        self._failure = message
        self.link.close()
        return DualpixError(message)

    # -- one request -----------------------------------------------------------------------

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq = (seq + 1) % P.SEQ_MODULO
        self._sent.pop(seq, None)
        self._sent[seq] = False
        while len(self._sent) > SEQ_WINDOW:
            self._sent.popitem(last=False)
        return seq

    def _exchange(self, mtype, fields, answer, accept=None, extra_s=0.0) -> P.Message:
        """Send until a valid answer comes; raises _Lost, _Rebooted or DualpixError."""
        attempts: list[int] = []
        reason = "no answer"
        timeout = self.settings.timeout + extra_s
        self.stats.requests += 1
        for attempt in range(self.settings.retries + 1):
            seq = self._next_seq()
            attempts.append(seq)
            frame = P.encode(mtype, seq, fields)
            if attempt or self._resync:
                frame = b"\x00" + frame
                self._resync = False
            try:
                self.link.write(frame)
            except LinkError as error:
                raise _Lost(str(error)) from None
            self.stats.sent += 1
            if attempt:
                self.stats.retries += 1
            got = self._await(attempts, mtype, answer, accept, timeout)
            if isinstance(got, P.Message):
                return got
            reason = got
        if mtype == P.HELLO:
            hint = "is a dualpix board with its firmware on this port? (docs/hardware.md)"
        else:
            hint = (
                "check the board's power and cable and run again "
                "(a scan file keeps the patterns measured so far)"
            )
        if mtype == P.MEASURE:
            what = f"MEASURE of pattern {fields[0]} {P.half_name(fields[1]) or fields[1]}"
        else:
            what = P.schema(mtype).name
        raise self._fail(
            f"{self.port}: no valid answer to {what} after {len(attempts)} tries "
            f"(last: {reason}); {hint}"
        )

    def _await(self, attempts, mtype, answer, accept, timeout):
        """The accepted answer, or why this attempt failed (a str)."""
        deadline = time.monotonic() + timeout
        while True:
            while self._inbox:
                verdict = self._classify(self._inbox.popleft(), attempts, mtype, answer, accept)
                if verdict is not None:
                    return verdict
            left = deadline - time.monotonic()
            if left <= 0:
                self.stats.timeouts += 1
                self._decoder.reset()  # a partial frame after a whole timeout is stale
                return f"timeout after {timeout:g} s"
            self._receive(left)

    def _receive(self, seconds: float) -> None:
        """Decode what the link delivers within ``seconds`` into the inbox."""
        try:
            data = self.link.read(seconds)
        except LinkError as error:
            raise _Lost(str(error)) from None
        if data:
            self._inbox.extend(self._decoder.feed(data))

    def _classify(self, item, attempts, mtype, answer, accept):
        """None to keep waiting, a str to retry now, the Message to accept; may raise."""
        if isinstance(item, P.BadFrame):
            self.stats.bad_frames += 1
            return f"damaged frame from the board ({item.kind})"
        seq = item.seq
        if item.type == P.ERROR:
            code = item.fields[0]
            self.stats.device_errors += 1
            if code in HEADER_ERRORS:
                return f"the board saw a damaged frame ({P.ERROR_NAMES[code]})"
            if seq not in attempts:
                self._note_old(seq)
                return None
            if code in RETRYABLE_ERRORS:
                return f"board error {P.ERROR_NAMES.get(code, code)}: {item.text}"
            if code == P.E_BUSY:
                self._send_quietly(P.STREAM_STOP, ())
                return "the board was streaming"
            raise self._fail(
                f"{self.port}: the board refused {P.schema(mtype).name} "
                f"({P.ERROR_NAMES.get(code, code)}: {item.text}); check the URL's settings"
            )
        if item.type == P.INFO and not (answer == P.INFO and seq in attempts):
            if seq != 0:
                # a board's boot INFO is always its event 0: this one answers a HELLO the host
                # gave up on (a board that was slow to boot answers every HELLO it was sent)
                self._note_old(seq)
                return None
            # a boot INFO (or a second answer to a HELLO, as the boot INFO's event number 0
            # can be taken for the answer to a HELLO numbered 0)
            if self._configured:
                self.stats.reboots += 1
                raise _Rebooted()
            if self._sent.get(seq):
                self.stats.duplicates += 1
            else:
                self.stats.reboots += 1
            return None  # nothing configured to lose: the request is answered or times out
        if seq in attempts and item.type == answer:
            if accept is not None and not accept(item):
                self.stats.mismatched += 1
                return "an answer that does not echo the request"
            if answer == P.RESULT and item.fields[2] & P.FLAG_UNCONFIGURED:
                self.stats.reboots += 1
                raise _Rebooted()
            self._sent[seq] = True
            return item
        if seq in attempts:  # our sequence number on a frame of the wrong type (an echo)
            self.stats.stray += 1
            return None
        self._note_old(seq)
        return None

    def _stream_item(self, item, edge: int) -> Reading | None:
        """The Reading if ``item`` is edge ``edge``'s stream point; None to keep waiting."""
        if isinstance(item, P.BadFrame):
            self.stats.bad_frames += 1
            return None
        if item.type == P.INFO and self._configured:
            self.stats.reboots += 1
            raise _Rebooted()
        if item.type == P.ERROR:
            self.stats.device_errors += 1
            return None
        if item.type != P.STREAM_DATA or item.fields[0] < edge:
            self.stats.stray += 1  # a point of a frame no reading asked for, or no point
            return None
        if item.fields[0] > edge:
            raise self._fail(
                f"{self.port}: the board counted trigger edge {item.fields[0]} while the host "
                f"had shown frames up to edge {edge}: extra edges on the trigger input; check "
                "its wiring and the trigger= edge (docs/hardware.md)"
            )
        return Reading(edge, P.HALF_NONE, *item.fields[1:], item.seq)

    def _note_old(self, seq: int) -> None:
        answered = self._sent.get(seq)
        if answered is None:
            self.stats.stray += 1
        elif answered:
            self.stats.duplicates += 1
        else:
            self.stats.late += 1
            self._sent[seq] = True

    def _send_quietly(self, mtype, fields) -> None:
        try:
            self.link.write(P.encode(mtype, self._next_seq(), fields))
        except LinkError:
            pass
