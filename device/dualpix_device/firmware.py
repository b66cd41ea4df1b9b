"""The firmware's command loop, with all hardware passed in so tests and a virtual board run it.

``Firmware(adc, clock, trigger, link, watchdog)`` needs only these shapes:

- adc: ``read() -> int`` (a raw code, 0..2**bits - 1) and optional attributes ``bits``
  (resolution), ``rate`` (samples per second) and ``saturation`` (the code from which a reading
  counts as saturated: full scale, or lower where the amplifier clips first), an optional
  ``begin(tag, half)`` called before each measurement's first reading with the MEASURE's pattern
  index and half (or the stream index and HALF_NONE), so a simulated ADC can key its noise to
  the frame exactly as the host's simulator does, and an optional ``window(edge_tick,
  settle_us, samples, interval_us) -> (sum, peak)``: the settle wait and the sampling loop in
  machine code (the Pico's, for plane readings that must fit a DLP plane);
- clock: ``ticks_us()``, ``ticks_diff(a, b)``, ``ticks_add(t, d)``, ``sleep_us(n)`` (on the
  board: the ``time`` module itself);
- trigger: ``arm(edge, handler)`` and ``disarm()``, calling ``handler()`` on each edge (from an
  IRQ; a simulated trigger may pass the edge's tick, ``handler(tick)``), an optional ``poll()``
  that the loop calls each step (a polled pin) and an optional ``idle_us()``: how long no edge
  can come (a simulated trigger that knows, so the plane loop sleeps rather than spins); or
  None;
- link: ``read(n) -> bytes`` (at most n bytes that are already there, b"" when none; never
  blocks) and ``write(data)``;
- watchdog: ``feed()``; or None.

``step()`` does one bounded unit of work (at most one request and one stream point), so a host
test drives the board deterministically and a virtual board interleaves it with its own I/O.
Plane streaming is the exception: its stream point is a loop that keeps taking readings while
edges come (a return to ``step`` costs about a plane on a Pico), ending when the host sends
bytes or no edge came for PLANE_WAIT_US; a link that needs servicing does it in ``read``.
"""

from dualpix_device import protocol as P

FIRMWARE_VERSION = (0, 1, 0)
READ_CHUNK = P.MAX_FRAME
MAX_INTEGRATION_US = 1000000
MAX_SETTLE_US = 1000000
"""Both bounded so a step always ends well inside the watchdog timeout."""
FEED_EVERY = 64
"""Samples between watchdog feeds inside one integration."""
SLEEP_CHUNK_US = 50000
"""Longest single sleep while waiting, so the watchdog is fed during long settle times."""
IDLE_US = 100
ERROR_TEXT_MAX = 48
TICK_MASK = 0xFFFFFFFF

MIN_PLANE_RATE = 100000
"""ADC samples per second that plane readings need: a DLP plane lasts 1/1440 s at 24 planes and
60 Hz, so the Pico's 500 kS/s gives hundreds of samples in one; an ADS1115 (860/s) gives none."""
BATCH_FLUSH_US = 20000
"""A partial batch goes out once no edge came for this long (the projector stopped)."""
PLANE_WAIT_US = 2000
"""How long the plane loop waits for the next edge before handing back to ``step``."""
PLANE_POLL_US = 20
"""Sleep between looks for the next edge inside the plane loop."""
LINK_EVERY_US = 500
"""How often the plane loop looks for the host's bytes between edges (a look costs ~40 us
on a Pico, more than the rest of the wait)."""

DEFAULT_INTEGRATION_US = 1000
DEFAULT_SETTLE_US = 0
DEFAULT_SAMPLES = 16


class Config:
    """How a measurement is taken: window, settle time, sample count, what starts it."""

    def __init__(
        self,
        integration_us=DEFAULT_INTEGRATION_US,
        settle_us=DEFAULT_SETTLE_US,
        samples=DEFAULT_SAMPLES,
        trigger=P.TRIGGER_HOST,
        edge=P.EDGE_RISING,
    ):
        self.integration_us = integration_us
        self.settle_us = settle_us
        self.samples = samples
        self.trigger = trigger
        self.edge = edge

    def fields(self):
        return (self.integration_us, self.settle_us, self.samples, self.trigger, self.edge)


class Firmware:
    """The board's command loop: answers requests, measures, streams; never raises out of step."""

    def __init__(
        self,
        adc,
        clock,
        trigger,
        link,
        watchdog=None,
        name="dualpix",
        channels=1,
        reboot=None,
    ):
        self._adc = adc
        self._clock = clock
        self._trigger = trigger
        self._link = link
        self._watchdog = watchdog
        self._reboot = reboot
        self.name = name
        self.channels = channels
        self.adc_bits = getattr(adc, "bits", 12)
        self.adc_max = (1 << self.adc_bits) - 1
        self.saturation = getattr(adc, "saturation", self.adc_max)
        self.sample_rate = getattr(adc, "rate", 0)
        self._poll_trigger = getattr(trigger, "poll", None)
        self._trigger_idle = getattr(trigger, "idle_us", None)
        self._begin = getattr(adc, "begin", None)
        self._window = getattr(adc, "window", None)
        self._batches = (P.BatchFrame(), P.BatchFrame())
        self._handlers = {
            P.HELLO: self._on_hello,
            P.CONFIGURE: self._on_configure,
            P.MEASURE: self._on_measure,
            P.STREAM_START: self._on_stream_start,
            P.STREAM_STOP: self._on_stream_stop,
            P.PING: self._on_ping,
            P.RESET: self._on_reset,
            P.BATCH_START: self._on_batch_start,
        }
        self._ticks_us = clock.ticks_us
        self._last_tick = clock.ticks_us()
        self._time_us = 0
        self.sent = 0
        self.bad_frames = 0
        self.measurements = 0
        self.internal_errors = 0
        self.link_errors = 0
        self._reset_state()

    def _reset_state(self):
        """Power-on state: defaults, not streaming, nothing pending, event counter at 0."""
        self.config = Config()
        self.configured = False
        self.streaming = False
        self._stream_left = 0
        self._stream_index = 0
        self._stream_interval = 0
        self._stream_due = 0
        self._edges = 0
        self._edges_seen = 0
        self._edge_tick = 0
        self._per_batch = 0
        self._stream_id = 0
        self._batch = self._batches[0]
        self._sealing = None
        self._clear_batch()
        self._event_seq = 0
        self._decoder = P.Decoder()
        self._pending = []
        if self._trigger is not None:
            self._trigger.disarm()

    # -- time ------------------------------------------------------------------------------

    def now_us(self):
        """Microseconds since start as a uint32 that wraps at 2**32 (MicroPython ticks wrap
        sooner, at 2**30 on the Pico); right as long as a step runs every few minutes."""
        return self._stamp(self._clock.ticks_us())

    def _stamp(self, tick):
        delta = self._clock.ticks_diff(tick, self._last_tick)
        if delta < 0:  # an earlier tick (a trigger edge): do not move the clock back
            return (self._time_us + delta) & TICK_MASK
        self._time_us = (self._time_us + delta) & TICK_MASK
        self._last_tick = tick
        return self._time_us

    def _wait_until(self, tick, after_us):
        """Sleep until ``after_us`` past ``tick``, feeding the watchdog on long waits."""
        if after_us <= 0:  # no settle time: not even a clock read
            return
        clock = self._clock
        while True:
            left = after_us - clock.ticks_diff(clock.ticks_us(), tick)
            if left <= 0:
                return
            if left > SLEEP_CHUNK_US:
                left = SLEEP_CHUNK_US
                self._feed()
            clock.sleep_us(left)

    def _feed(self):
        if self._watchdog is not None:
            self._watchdog.feed()

    # -- the loop --------------------------------------------------------------------------

    def start(self):
        """Announce the board: an unsolicited INFO, so a listening host sees a (re)boot."""
        self._send(P.INFO, self._next_event(), self._info_fields(), self.name)

    def run(self, idle=None):
        """Step forever; ``idle()`` (default: a short sleep) runs when a step found no work."""
        try:
            self.start()
        except Exception:  # no host listening yet; it will ask with HELLO
            self.link_errors += 1
        while True:
            if not self.step():
                if idle is None:
                    self._clock.sleep_us(IDLE_US)
                else:
                    idle()

    def step(self):
        """One bounded unit of work: read the link, handle one request, take one stream point.

        Returns True when it did anything, so a driver knows when it may sleep.
        """
        self._feed()
        busy = False
        self.now_us()
        if not self._pending and self._read_link():
            busy = True
        if self._pending:
            busy = True
            item = self._pending.pop(0)
            try:
                self._handle(item)
            except Exception as error:  # the loop must survive anything a request does
                self._report(getattr(item, "seq", None), getattr(item, "type", 0), error)
        if self.streaming and self._stream_safely():
            busy = True
        return busy

    def _read_link(self):
        """Take what the host sent into the pending requests; True when there was any."""
        try:
            data = self._link.read(READ_CHUNK)
        except Exception:  # a link that failed (USB reset): nothing to read this time
            self.link_errors += 1
            return False
        if not data:
            return False
        self._pending = self._decoder.feed(data)
        return True

    def _stream_safely(self):
        """One stream point; an exception stops the stream with ERROR(internal)."""
        try:
            return self._stream_step()
        except Exception as error:
            self._report(None, P.STREAM_DATA, error)
            try:
                self._stop_stream()
            except Exception:
                self.streaming = False
        return False

    def _report(self, seq, about, error):
        """ERROR(internal) for an exception; if even that fails (a dead link), drop it."""
        self.internal_errors += 1
        try:
            self._error(seq, P.E_INTERNAL, about or 0, _describe(error))
        except Exception:
            pass

    def on_edge(self, tick=None):
        """Trigger IRQ handler: count the edge and note when it came (``tick``, when the trigger
        knows it better than the clock now); no allocation."""
        if tick is None:
            tick = self._ticks_us()
        self._edge_tick = tick
        self._edges += 1

    # -- replies ---------------------------------------------------------------------------

    def _next_event(self):
        seq = self._event_seq
        self._event_seq = (seq + 1) % P.SEQ_MODULO
        return seq

    def _send(self, mtype, seq, fields=(), text=None, values=None):
        self._link.write(P.encode(mtype, seq, fields, text, values))
        self.sent += 1

    def _error(self, seq, code, about, text):
        """Answer with ERROR; a request's seq when known, else the next event number."""
        if seq is None:
            seq = self._next_event()
        self._send(P.ERROR, seq, (code, about), _clip(text, ERROR_TEXT_MAX))

    def _info_fields(self):
        caps = P.CAP_STREAM
        if self._trigger is not None:
            caps |= P.CAP_TRIGGER
        if self._watchdog is not None:
            caps |= P.CAP_WATCHDOG
        major, minor, patch = FIRMWARE_VERSION
        return (major, minor, patch, self.adc_bits, self.channels, caps, self.sample_rate)

    # -- requests --------------------------------------------------------------------------

    def _handle(self, item):
        if isinstance(item, P.BadFrame):
            self.bad_frames += 1
            self._error(item.seq, item.code, item.type or 0, item.kind + ": " + item.detail)
            return
        handler = self._handlers.get(item.type)
        if handler is None:
            self._error(item.seq, P.E_UNEXPECTED, item.type, item.name + " is not a request")
            return
        handler(item)

    def _on_hello(self, msg):
        self._send(P.INFO, msg.seq, self._info_fields(), self.name)

    def _on_ping(self, msg):
        self._send(P.PONG, msg.seq, (msg.fields[0], self.now_us()))

    def _on_configure(self, msg):
        if self.streaming:
            self._error(msg.seq, P.E_BUSY, msg.type, "streaming")
            return
        integration_us, settle_us, samples, trigger, edge = msg.fields
        problem = None
        if samples < 1:
            problem = "samples must be at least 1"
        elif integration_us > MAX_INTEGRATION_US:
            problem = "integration_us above " + str(MAX_INTEGRATION_US)
        elif settle_us > MAX_SETTLE_US:
            problem = "settle_us above " + str(MAX_SETTLE_US)
        elif trigger not in P.TRIGGERS:
            problem = "unknown trigger " + str(trigger)
        elif edge not in P.EDGES:
            problem = "unknown edge " + str(edge)
        if problem is not None:
            self._error(msg.seq, P.E_VALUE, msg.type, problem)
            return
        if trigger == P.TRIGGER_EDGE and self._trigger is None:
            self._error(msg.seq, P.E_UNSUPPORTED, msg.type, "no trigger input")
            return
        self.config = Config(integration_us, settle_us, samples, trigger, edge)
        self.configured = True
        self._send(P.CONFIG, msg.seq, self.config.fields())

    def _on_measure(self, msg):
        if self.streaming:
            self._error(msg.seq, P.E_BUSY, msg.type, "streaming")
            return
        pattern, half = msg.fields
        tick = self._clock.ticks_us()
        self._wait_until(tick, self.config.settle_us)
        flags, value, count, t_start, t_end = self._integrate(pattern, half)
        self._send(P.RESULT, msg.seq, (pattern, half, flags, value, count, t_start, t_end))

    def _on_stream_start(self, msg):
        if self.streaming:
            self._error(msg.seq, P.E_BUSY, msg.type, "already streaming")
            return
        mode = self.config.trigger
        if mode == P.TRIGGER_HOST:
            self._error(msg.seq, P.E_MODE, msg.type, "CONFIGURE trigger edge or stream first")
            return
        interval_us, count = msg.fields
        self.streaming = True
        self._stream_left = count
        self._stream_index = 0
        self._stream_interval = interval_us
        if mode == P.TRIGGER_EDGE:
            self._arm()
        else:
            self._stream_due = self._clock.ticks_us()
        self._send(P.ACK, msg.seq, (msg.type,))

    def _on_batch_start(self, msg):
        """Plane streaming: a reading at each trigger edge, sent ``per_batch`` at a time, each
        batch carrying the host's ``stream`` number so it can tell them from an earlier
        stream's."""
        per_batch, stream = msg.fields
        problem = None
        code = P.E_VALUE
        if self.streaming:
            code, problem = P.E_BUSY, "already streaming"
        elif self._trigger is None:
            code, problem = P.E_UNSUPPORTED, "no trigger input"
        elif self.config.trigger != P.TRIGGER_EDGE:
            code, problem = P.E_MODE, "CONFIGURE trigger edge first"
        elif self.sample_rate < MIN_PLANE_RATE:
            code = P.E_UNSUPPORTED
            problem = "ADC " + str(self.sample_rate) + " S/s too slow for planes"
        elif not 1 <= per_batch <= P.BATCH_MAX:
            problem = "per_batch must be 1.." + str(P.BATCH_MAX)
        if problem is not None:
            self._error(msg.seq, code, msg.type, problem)
            return
        self.streaming = True
        self._stream_left = 0
        self._per_batch = per_batch
        self._stream_id = stream
        self._clear_batch()
        self._arm()
        self._send(P.ACK, msg.seq, (msg.type,))

    def _arm(self):
        """Count edges from 0; armed (and a polled input looked at once) before the ACK, as the
        host shows the frames to measure once it has the ACK."""
        self._edges = 0
        self._edges_seen = 0
        self._trigger.arm(self.config.edge, self.on_edge)
        if self._poll_trigger is not None:
            self._poll_trigger()

    def _on_stream_stop(self, msg):
        self._stop_stream()
        self._send(P.ACK, msg.seq, (msg.type,))

    def _on_reset(self, msg):
        self._send(P.ACK, msg.seq, (msg.type,))
        self._reset_state()
        if self._reboot is not None:
            self._reboot()

    # -- measuring -------------------------------------------------------------------------

    def _integrate(self, tag, half):
        """Sum ``samples`` ADC readings spread evenly over the integration window.

        Returns (flags, sum, samples, t_start_us, t_end_us); saturated when any reading reaches
        the ADC's saturation code.
        """
        flags, total, start, end = self._sample(tag, half)
        t_start = self._stamp(start)
        return flags, total, self.config.samples, t_start, self._stamp(end)

    def _sample(self, tag, half, whole=True):
        """The integration itself: (flags, sum, first tick, last tick), no time stamps (each
        costs ~60 us on a Pico, where ticks past 2**30 are long integers). ``whole`` waits out
        the window after the last sample; a plane reading does not, as the next edge paces it."""
        cfg = self.config
        clock = self._clock
        ticks_us = clock.ticks_us
        read = self._adc.read
        top = self.adc_max
        saturation = self.saturation
        samples = cfg.samples
        interval = cfg.integration_us // samples
        total = 0
        flags = 0 if self.configured else P.FLAG_UNCONFIGURED
        if self._begin is not None:
            self._begin(tag, half)
        start = ticks_us()
        for i in range(samples):
            if interval and i:
                left = i * interval - clock.ticks_diff(ticks_us(), start)
                if left > 0:
                    clock.sleep_us(left)
            value = read()
            if value >= saturation:
                flags |= P.FLAG_SATURATED
                if value > top:
                    value = top
            elif value < 0:
                value = 0
            total += value
            if i % FEED_EVERY == FEED_EVERY - 1:
                self._feed()
        if interval and whole:  # the window is the whole integration time, not the last sample
            left = cfg.integration_us - clock.ticks_diff(ticks_us(), start)
            if left > 0:
                clock.sleep_us(left)
        self.measurements += 1
        return flags, total, start, ticks_us()

    def _stop_stream(self):
        """Stop streaming and disarm; a partial batch is dropped (the host has stopped
        listening for it), one being sealed goes out first."""
        if self.streaming and self.config.trigger == P.TRIGGER_EDGE:
            self._trigger.disarm()
        self.streaming = False
        self._per_batch = 0
        self._finish_seal()
        self._clear_batch()

    def _clear_batch(self):
        self._batch.count = 0
        self._batch_first = 0
        self._batch_flags = 0
        self._batch_saturated = 0
        self._batch_first_tick = 0
        self._batch_tick = 0

    def _plane_loop(self):
        """Plane readings, one at each trigger edge, until the host sends bytes (``step``
        handles them) or no edge came for PLANE_WAIT_US. Between edges the batch before is
        sealed and sent in short steps, while the other buffer fills."""
        clock = self._clock
        poll = self._poll_trigger
        busy = False
        waiting_since = looked = clock.ticks_us()
        while self.streaming:
            if poll is not None:
                poll()
            edges = self._edges
            if edges != self._edges_seen:
                self._plane_reading(edges)
                busy = True
                waiting_since = clock.ticks_us()
                continue
            if self._sealing is not None:
                self._seal_step()
                busy = True
                continue
            now = clock.ticks_us()
            if clock.ticks_diff(now, looked) >= LINK_EVERY_US:
                looked = now
                if self._pending or self._read_link():
                    return True
            if self._batch.count and clock.ticks_diff(now, self._batch_tick) > BATCH_FLUSH_US:
                self._hand_off()  # the projector stopped: the partial batch goes out
                continue
            if clock.ticks_diff(now, waiting_since) > PLANE_WAIT_US:
                return self._read_link() or busy
            idle = self._trigger_idle
            clock.sleep_us(PLANE_POLL_US if idle is None else max(idle(), PLANE_POLL_US))
        return busy

    def _plane_reading(self, edges):
        """The reading of the newest edge's plane. An edge whose plane was already over when
        the loop came to it (a later edge had come), or came while its reading ran (the window
        reached into the next plane), is missed: the held readings go out first, so a batch
        holds consecutive edges, and the next one says FLAG_OVERRUN with its ``first`` showing
        how many were missed."""
        tick = self._edge_tick
        flags = P.FLAG_TRIGGERED
        if edges - self._edges_seen > 1:
            flags |= P.FLAG_OVERRUN
            self._hand_off()
        self._edges_seen = edges
        index = edges - 1  # a small int for days of planes: masked once a batch, at its head
        more, value = self._plane_sample(index, tick)
        if self._edges != edges:  # the next plane began before the last sample: not this one's
            self._edges_seen = edges - 1  # as if never reached: the next batch says OVERRUN
            self._hand_off()
            return
        batch = self._batch
        if not batch.count:
            self._batch_first = index
            self._batch_flags = flags
            self._batch_first_tick = tick
        self._batch_flags |= more
        if more & P.FLAG_SATURATED:
            self._batch_saturated |= 1 << batch.count
        batch.add(value)
        self._batch_tick = tick
        if batch.count >= self._per_batch:
            self._hand_off()

    def _plane_sample(self, index, tick):
        """(flags, sum) of one plane's samples after settling from its edge at ``tick``:
        through the ADC's machine-code ``window`` where it has one, else the general loop; no
        wait after the last sample (the next edge paces the next reading)."""
        window = self._window
        cfg = self.config
        if window is None:  # the general loop
            self._wait_until(tick, cfg.settle_us)
            flags, total, _, _ = self._sample(index & TICK_MASK, P.HALF_NONE, False)
            return flags, total
        if self._begin is not None:
            self._begin(index & TICK_MASK, P.HALF_NONE)
        samples = cfg.samples
        total, peak = window(tick, cfg.settle_us, samples, cfg.integration_us // samples)
        self.measurements += 1
        return (P.FLAG_SATURATED if peak >= self.saturation else 0), total

    def _hand_off(self):
        """The filling batch, if it holds readings, is to be sealed and sent (after the one
        still being sealed); the other buffer fills next. Feeds the watchdog: every edge the
        plane loop takes comes here within a batch, so a loop that never returns to ``step``
        (edges keep coming, each reading overtaken) is fed too."""
        self._feed()
        batch = self._batch
        if not batch.count:
            return
        self._finish_seal()
        self._seal_fields = (
            self._batch_first,
            self._batch_flags,
            self._batch_first_tick,
            self._batch_tick,
            self._batch_saturated,
        )
        self._sealing = batch
        self._seal_stage = 0
        self._batch = self._batches[1] if batch is self._batches[0] else self._batches[0]
        self._clear_batch()

    def _seal_step(self):
        """One of the short steps that finish and send the batch being sealed: stamps, header,
        two halves of the CRC, COBS, the write."""
        batch = self._sealing
        stage = self._seal_stage
        self._seal_stage = stage + 1
        if stage == 0:  # each stage ~0.1 ms on a Pico
            self._stamps = (self._stamp(self._seal_fields[2]), self._stamp(self._seal_fields[3]))
        elif stage == 1:
            first, flags, _, _, saturated = self._seal_fields
            t_first, t_last = self._stamps
            seq = self._next_event()
            samples = self.config.samples
            first &= TICK_MASK
            batch.head(seq, first, self._stream_id, flags, samples, t_first, t_last, saturated)
        elif stage < 4:
            batch.checksum(stage - 2)
        elif stage == 4:
            self._wire = batch.stuffed()
        else:
            self._sealing = None
            self._link.write(self._wire)
            self._wire = None
            self.sent += 1

    def _finish_seal(self):
        while self._sealing is not None:
            self._seal_step()

    def _stream_step(self):
        """Take at most one stream point: after a trigger edge, or when the timer is due."""
        if self._per_batch:
            return self._plane_loop()
        if self.config.trigger == P.TRIGGER_EDGE:
            if self._poll_trigger is not None:
                self._poll_trigger()
            edges = self._edges
            if edges == self._edges_seen:
                return False
            tick = self._edge_tick
            flags = P.FLAG_TRIGGERED
            if edges - self._edges_seen > 1:
                flags |= P.FLAG_OVERRUN
            self._edges_seen = edges
            index = (edges - 1) & TICK_MASK
            self._wait_until(tick, self.config.settle_us)
        else:
            clock = self._clock
            now = clock.ticks_us()
            late = clock.ticks_diff(now, self._stream_due)
            if late < 0:
                return False
            flags = 0
            interval = self._stream_interval
            skipped = late // interval if interval else 0
            if skipped:  # whole ticks went by unmeasured: skip their indices, say so
                flags = P.FLAG_OVERRUN
                self._stream_index += skipped
            if interval:
                self._stream_due = clock.ticks_add(self._stream_due, (skipped + 1) * interval)
            else:  # back to back; keep the due time fresh so ticks_diff never wraps
                self._stream_due = now
            index = self._stream_index & TICK_MASK
            self._stream_index += 1
        more, value, count, t_start, t_end = self._integrate(index, P.HALF_NONE)
        seq = self._next_event()
        self._send(P.STREAM_DATA, seq, (index, flags | more, value, count, t_start, t_end))
        if self._stream_left:
            self._stream_left -= 1
            if not self._stream_left:
                self._stop_stream()
        return True


def _clip(text, limit):
    """At most ``limit`` bytes of UTF-8, cut on a character boundary."""
    raw = text.encode("utf-8")
    if len(raw) <= limit:
        return text
    raw = raw[:limit]
    while raw:
        try:
            return raw.decode("utf-8")
        except UnicodeError:
            raw = raw[:-1]
    return ""


def _describe(error):
    return type(error).__name__ + ": " + str(error)
