"""Conversations with the command loop over a fake link, with a fake ADC, clock and trigger."""

from fakes import (
    FakeADC,
    FakeClock,
    FakeLink,
    FakePin,
    FakeTrigger,
    FakeWatchdog,
    eq,
    true,
)

from dualpix_device import protocol as P
from dualpix_device.firmware import FIRMWARE_VERSION, Firmware
from dualpix_device.links import PolledTrigger


class Board:
    """A firmware with fakes around it, and a way to talk to it."""

    def __init__(self, source=None, trigger=True, start=0, conversion_us=2, bits=12):
        self.clock = FakeClock(start)
        self.adc = FakeADC(self.clock, source, bits=bits, conversion_us=conversion_us)
        self.trigger = FakeTrigger(self.clock) if trigger is True else trigger or None
        self.link = FakeLink()
        self.watchdog = FakeWatchdog()
        self.reboots = 0
        self.fw = Firmware(
            self.adc,
            self.clock,
            self.trigger,
            self.link,
            self.watchdog,
            name="test board",
            reboot=self._reboot,
        )

    def _reboot(self):
        self.reboots += 1

    def ask(self, mtype, seq, fields=(), steps=5):
        """Send one request and step until it is answered; return the replies."""
        self.link.send(mtype, seq, fields)
        replies = []
        for _ in range(steps):
            self.fw.step()
            replies.extend(self.link.replies())
            if replies:
                break
        return replies

    def one(self, mtype, seq, fields=()):
        replies = self.ask(mtype, seq, fields)
        eq(len(replies), 1, "one reply")
        true(isinstance(replies[0], P.Message), "a good reply")
        return replies[0]

    def configure(self, integration_us=1000, settle_us=0, samples=10, trigger=0, edge=1, seq=1):
        return self.one(P.CONFIGURE, seq, (integration_us, settle_us, samples, trigger, edge))

    def start_stream(self, seq, interval_us, count):
        """STREAM_START; returns its ACK and any data sent in the same step."""
        replies = self.ask(P.STREAM_START, seq, (interval_us, count))
        eq((replies[0].type, replies[0].seq), (P.ACK, seq), "STREAM_START acknowledged")
        return replies[1:]


def _error_of(reply):
    eq(reply.type, P.ERROR, "an ERROR reply")
    return reply.fields


def test_hello_answers_info_with_same_seq():
    board = Board()
    info = board.one(P.HELLO, 41)
    eq(info.type, P.INFO)
    eq(info.seq, 41)
    caps = P.CAP_STREAM | P.CAP_TRIGGER | P.CAP_WATCHDOG
    eq(info.fields, tuple(FIRMWARE_VERSION) + (12, 1, caps, 500000))
    eq(info.text, "test board")


def test_info_without_trigger_or_watchdog_says_so():
    clock = FakeClock()
    link = FakeLink()
    fw = Firmware(FakeADC(clock), clock, None, link)
    link.send(P.HELLO, 1)
    fw.step()
    eq(link.replies()[0].value("capabilities"), P.CAP_STREAM)


def test_start_announces_info_as_event_zero():
    board = Board()
    board.fw.start()
    replies = board.link.replies()
    eq([(m.type, m.seq) for m in replies], [(P.INFO, 0)])


def test_measure_unconfigured_uses_defaults_and_says_so():
    board = Board(source=lambda t: 100)
    result = board.one(P.MEASURE, 9, (1234, P.HALF_NEGATIVE))
    eq(result.type, P.RESULT)
    eq(result.seq, 9)
    values = result.as_dict()
    eq((values["pattern"], values["half"]), (1234, P.HALF_NEGATIVE))
    eq(values["samples"], 16)
    eq(values["value"], 1600)
    eq(values["flags"], P.FLAG_UNCONFIGURED)


def test_configure_echoes_the_applied_settings():
    board = Board()
    config = board.configure(2000, 300, 20, P.TRIGGER_HOST, P.EDGE_FALLING, seq=77)
    eq((config.type, config.seq), (P.CONFIG, 77))
    eq(config.fields, (2000, 300, 20, P.TRIGGER_HOST, P.EDGE_FALLING))


def test_measure_integrates_samples_over_the_window_after_settling():
    board = Board(source=lambda t: t % 1000)
    board.configure(integration_us=1000, settle_us=500, samples=10)
    board.adc.times = []
    board.link.send(P.MEASURE, 5, (3, P.HALF_POSITIVE))
    received = board.clock.t
    board.fw.step()
    result = board.link.replies()[0]
    times = board.adc.times
    eq(len(times), 10, "samples read")
    true(times[0] - received >= 500, "first sample after the settle time")
    true(times[0] - received < 510, "and not much later")
    gaps = [b - a for a, b in zip(times, times[1:])]
    eq(gaps, [100] * 9, "samples spread evenly over the window")
    values = result.as_dict()
    eq(values["value"], sum(t % 1000 for t in times))
    eq(values["samples"], 10)
    eq(values["t_end_us"] - values["t_start_us"], 1000, "window length")
    eq(values["flags"], 0, "configured, not saturated")


def test_back_to_back_samples_when_window_is_zero():
    board = Board(conversion_us=3)
    board.configure(integration_us=0, samples=5)
    board.adc.times = []
    result = board.one(P.MEASURE, 2, (0, 0))
    gaps = [b - a for a, b in zip(board.adc.times, board.adc.times[1:])]
    eq(gaps, [3, 3, 3, 3])
    eq(result.value("t_end_us") - result.value("t_start_us"), 15)


def test_saturation_is_flagged_and_clamped():
    readings = iter([5, 4095, 7, 9999])
    board = Board(source=lambda t: next(readings))
    board.configure(integration_us=0, samples=4)
    result = board.one(P.MEASURE, 3, (1, 0))
    eq(result.value("flags") & P.FLAG_SATURATED, P.FLAG_SATURATED)
    eq(result.value("value"), 5 + 4095 + 7 + 4095)


def test_saturation_threshold_below_full_scale():
    board = Board(source=lambda t: 4050)
    board.adc.saturation = 4032
    board.fw = Firmware(board.adc, board.clock, None, board.link)
    board.configure(integration_us=0, samples=2)
    result = board.one(P.MEASURE, 3, (1, 0))
    eq(result.value("flags") & P.FLAG_SATURATED, P.FLAG_SATURATED)
    eq(result.value("value"), 8100, "not clamped below full scale")


def test_no_saturation_just_below_full_scale():
    board = Board(source=lambda t: 4094)
    board.configure(integration_us=0, samples=3)
    eq(board.one(P.MEASURE, 3, (1, 0)).value("flags"), 0)


def test_sixteen_bit_sums_fit_the_field():
    board = Board(source=lambda t: 65535, bits=16)
    board.configure(integration_us=0, samples=65535)
    result = board.one(P.MEASURE, 4, (1, 0))
    eq(result.value("value"), 65535 * 65535)
    eq(result.value("samples"), 65535)


def test_bad_configure_is_refused_and_keeps_the_old_settings():
    board = Board()
    board.configure(integration_us=800, samples=8)
    cases = (
        (800, 0, 0, 0, 1),
        (2000000, 0, 8, 0, 1),
        (800, 2000000, 8, 0, 1),
        (800, 0, 8, 7, 1),
        (800, 0, 8, 0, 0),
    )
    for seq, fields in enumerate(cases):
        reply = board.ask(P.CONFIGURE, 10 + seq, fields)[0]
        eq(_error_of(reply)[:2], (P.E_VALUE, P.CONFIGURE), str(fields))
        eq(reply.seq, 10 + seq, "error echoes the request's seq")
    eq(board.fw.config.fields(), (800, 0, 8, 0, 1))


def test_edge_mode_needs_a_trigger_input():
    board = Board(trigger=None)
    reply = board.ask(P.CONFIGURE, 1, (100, 0, 1, P.TRIGGER_EDGE, P.EDGE_RISING))[0]
    eq(_error_of(reply)[0], P.E_UNSUPPORTED)


def test_trigger_edges_give_tagged_stream_data():
    board = Board(source=lambda t: 50)
    board.configure(integration_us=100, settle_us=40, samples=2, trigger=P.TRIGGER_EDGE, edge=3)
    ack = board.one(P.STREAM_START, 20, (0, 0))
    eq((ack.type, ack.seq, ack.fields), (P.ACK, 20, (P.STREAM_START,)), "no data before an edge")
    eq(board.trigger.edge, P.EDGE_BOTH, "armed with the configured edge")
    true(not board.fw.step(), "no edge, no work")
    eq(board.link.replies(), [])
    data = []
    for _ in range(3):
        board.clock.advance(1000)
        edge_at = board.clock.t
        board.trigger.fire()
        board.adc.times = []
        board.fw.step()
        true(board.adc.times[0] - edge_at >= 40, "settled after the edge")
        data.extend(board.link.replies())
    eq([m.type for m in data], [P.STREAM_DATA] * 3)
    eq([m.value("index") for m in data], [0, 1, 2], "running frame counter")
    eq([m.value("flags") for m in data], [P.FLAG_TRIGGERED] * 3)
    eq([m.value("value") for m in data], [100] * 3)
    eq([m.seq for m in data], [0, 1, 2], "event numbers count the unsolicited frames")


def test_missed_edges_are_flagged_and_skip_the_index():
    board = Board()
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_EDGE)
    board.start_stream(2, 0, 0)
    board.trigger.fire()
    board.trigger.fire()
    board.trigger.fire()
    board.fw.step()
    board.trigger.fire()
    board.fw.step()
    data = board.link.replies()
    eq([m.value("index") for m in data], [2, 3])
    eq([m.value("flags") & P.FLAG_OVERRUN for m in data], [P.FLAG_OVERRUN, 0])


def test_stream_stop_disarms_the_trigger():
    board = Board()
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_EDGE)
    board.start_stream(2, 0, 0)
    ack = board.one(P.STREAM_STOP, 3)
    eq((ack.type, ack.fields), (P.ACK, (P.STREAM_STOP,)))
    board.trigger.fire()
    board.fw.step()
    eq(board.link.replies(), [])
    eq(board.trigger.handler, None)


def test_edge_stream_stops_after_count():
    board = Board()
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_EDGE)
    board.start_stream(2, 0, 2)
    for _ in range(4):
        board.trigger.fire()
        board.fw.step()
    eq(len(board.link.replies()), 2)
    true(not board.fw.streaming, "stopped")


def test_polled_trigger_drives_edge_mode():
    pin = FakePin(0)
    board = Board(trigger=PolledTrigger(pin))
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_EDGE, edge=P.EDGE_RISING)
    board.start_stream(2, 0, 0)
    for level in (1, 0, 1, 1, 0, 1):
        pin.level = level
        board.fw.step()
    eq([m.value("index") for m in board.link.replies()], [0, 1, 2])


def test_timer_stream_runs_on_schedule_and_stops_after_count():
    board = Board(source=lambda t: 7)
    board.configure(integration_us=100, samples=4, trigger=P.TRIGGER_STREAM)
    data = board.start_stream(4, 1000, 3)
    eq(len(data), 1, "the first point comes at once")
    for _ in range(4000):
        board.fw.step()
        data.extend(board.link.replies())
        board.clock.advance(1)
    eq(len(data), 3)
    starts = [m.value("t_start_us") for m in data]
    eq([b - a for a, b in zip(starts, starts[1:])], [1000, 1000], "one point per interval")
    eq([m.value("index") for m in data], [0, 1, 2])
    eq([m.value("value") for m in data], [28] * 3)
    eq([m.value("flags") for m in data], [0] * 3)
    true(not board.fw.streaming, "stopped after count")


def test_timer_stream_that_falls_behind_flags_overrun():
    board = Board()
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_STREAM)
    data = board.start_stream(4, 1000, 0)
    board.fw.step()
    board.clock.advance(5500)
    board.fw.step()
    board.fw.step()
    data.extend(board.link.replies())
    eq([m.value("index") for m in data], [0, 5], "ticks 1..4 missed; this is tick 5")
    eq([m.value("flags") & P.FLAG_OVERRUN for m in data], [0, P.FLAG_OVERRUN])


def test_requests_refused_while_streaming():
    board = Board()
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_STREAM)
    board.start_stream(4, 100000, 0)
    for mtype, fields in (
        (P.MEASURE, (1, 0)),
        (P.CONFIGURE, (10, 0, 1, 0, 1)),
        (P.STREAM_START, (10, 0)),
    ):
        reply = board.ask(mtype, 30, fields)[0]
        eq(_error_of(reply)[:2], (P.E_BUSY, mtype), P.schema(mtype).name)
    pong = board.one(P.PING, 31, (5,))
    eq(pong.type, P.PONG, "PING still answered")


def test_stream_start_in_host_mode_is_refused():
    board = Board()
    reply = board.ask(P.STREAM_START, 8, (100, 0))[0]
    eq(_error_of(reply)[:2], (P.E_MODE, P.STREAM_START))


def test_ping_echoes_token_with_device_time():
    board = Board(start=123)
    board.clock.advance(4000)
    pong = board.one(P.PING, 6, (0xCAFEF00D,))
    eq((pong.type, pong.seq, pong.value("token")), (P.PONG, 6, 0xCAFEF00D))
    eq(pong.value("time_us"), 4000)


def test_reset_acks_then_returns_to_defaults():
    board = Board()
    board.configure(integration_us=10, samples=1, trigger=P.TRIGGER_STREAM)
    board.start_stream(4, 100000, 0)
    ack = board.one(P.RESET, 50)
    eq((ack.type, ack.seq, ack.fields), (P.ACK, 50, (P.RESET,)))
    eq(board.reboots, 1, "board reboot hook called")
    true(not board.fw.streaming, "stream stopped")
    eq(board.fw.config.fields(), (1000, 0, 16, P.TRIGGER_HOST, P.EDGE_RISING))
    result = board.one(P.MEASURE, 51, (0, 0))
    eq(result.value("flags"), P.FLAG_UNCONFIGURED)


def test_corrupt_frame_gets_an_unsolicited_error():
    board = Board()
    wire = bytearray(P.encode(P.MEASURE, 3, (1, 0)))
    wire[2] ^= 0x40
    board.link.inbox.extend(wire)
    board.fw.step()
    reply = board.link.replies()[0]
    eq(_error_of(reply)[:2], (P.E_CRC, 0))
    eq(reply.seq, 0, "event number: the request's seq is unknown")
    true(reply.text.startswith("crc"), "text names the failure")
    eq(board.fw.bad_frames, 1)


def _raw(body):
    crc = P.crc16(body)
    return P.cobs_encode(body + bytes((crc >> 8, crc & 0xFF))) + b"\x00"


def test_unknown_type_and_wrong_length_echo_the_seq():
    board = Board()
    board.link.inbox.extend(_raw(bytes((1, 0x60, 0x34, 0x12))))
    board.link.inbox.extend(_raw(bytes((1, P.MEASURE, 0x35, 0x12, 1, 2))))
    board.fw.step()
    board.fw.step()
    replies = board.link.replies()
    eq(
        [(r.seq, r.fields) for r in replies],
        [(0x1234, (P.E_TYPE, 0x60)), (0x1235, (P.E_LENGTH, 5))],
    )


def test_a_device_message_sent_to_the_device_is_unexpected():
    board = Board()
    reply = board.ask(P.RESULT, 12, (0, 0, 0, 0, 0, 0, 0))[0]
    eq(_error_of(reply)[:2], (P.E_UNEXPECTED, P.RESULT))
    eq(reply.seq, 12)


def test_garbage_then_a_request_still_answers_it():
    board = Board()
    board.link.inbox.extend(bytes((i * 53 + 7) % 255 + 1 for i in range(500)))
    board.link.inbox.extend(b"\x00")
    board.link.send(P.HELLO, 99)
    for _ in range(20):
        board.fw.step()
    replies = board.link.replies()
    eq((replies[-1].type, replies[-1].seq), (P.INFO, 99))
    true(all(r.type == P.ERROR for r in replies[:-1]), "only errors before it")


def test_each_step_handles_at_most_one_request():
    board = Board()
    for seq in range(3):
        board.link.send(P.PING, seq, (seq,))
    counts = []
    for _ in range(4):
        board.fw.step()
        counts.append(len(board.link.replies()))
    eq(counts, [1, 1, 1, 0])
    true(all(n <= P.MAX_FRAME for n in board.link.reads), "reads are bounded")


def test_idle_step_reports_no_work():
    board = Board()
    true(not board.fw.step(), "idle")
    board.link.send(P.PING, 1, (1,))
    true(board.fw.step(), "busy")


def test_watchdog_is_fed_every_step_and_during_long_work():
    board = Board()
    board.fw.step()
    eq(board.watchdog.feeds, 1)
    board.configure(integration_us=1000000, settle_us=1000000, samples=1000)
    before = board.watchdog.feeds
    board.one(P.MEASURE, 2, (0, 0))
    true(board.watchdog.feeds - before > 20, "fed inside settle and integration")


def test_adc_failure_becomes_an_error_and_the_loop_goes_on():
    state = {"fail": True}

    def source(t):
        if state["fail"]:
            raise OSError(5)
        return 10

    board = Board(source=source)
    reply = board.ask(P.MEASURE, 7, (0, 0))[0]
    eq(_error_of(reply)[:2], (P.E_INTERNAL, P.MEASURE))
    eq(reply.seq, 7)
    true("OSError" in reply.text, "names the exception")
    state["fail"] = False
    eq(board.one(P.MEASURE, 8, (0, 0)).type, P.RESULT)


def test_timestamps_survive_the_tick_wrap():
    board = Board(start=(1 << 30) - 300)
    board.configure(integration_us=1000, samples=10)
    result = board.one(P.MEASURE, 2, (0, 0))
    true(board.clock.ticks_us() < 1000, "the raw ticks wrapped during the window")
    eq(result.value("t_end_us") - result.value("t_start_us"), 1000)
    board.clock.advance(5)
    pong = board.one(P.PING, 3, (0,))
    eq(pong.value("time_us"), result.value("t_end_us") + 5, "device time keeps rising")


def test_sequence_numbers_are_echoed_across_the_whole_range():
    board = Board()
    for seq in (0, 1, 255, 256, 65534, 65535):
        eq(board.one(P.PING, seq, (seq,)).seq, seq)


class _Stop(Exception):
    pass


def test_run_announces_then_serves_until_stopped():
    board = Board()
    board.link.send(P.HELLO, 5)
    idles = []

    def idle():
        idles.append(board.clock.t)
        if len(idles) == 3:
            raise _Stop()

    try:
        board.fw.run(idle=idle)
    except _Stop:
        pass
    replies = board.link.replies()
    eq([(m.type, m.seq) for m in replies], [(P.INFO, 0), (P.INFO, 5)])
    eq(len(idles), 3)


class _BrokenLink(FakeLink):
    """Reads fail once, writes fail while ``broken``: a USB reset in the middle."""

    def __init__(self):
        FakeLink.__init__(self)
        self.broken = True

    def read(self, n):
        if self.broken:
            self.broken = False
            raise OSError(5)
        return FakeLink.read(self, n)


def test_a_failing_link_never_escapes_step():
    clock = FakeClock()
    link = _BrokenLink()
    fw = Firmware(FakeADC(clock), clock, None, link)
    link.send(P.PING, 1, (1,))
    true(not fw.step(), "read failed: no work")
    eq(fw.link_errors, 1)
    fw.step()
    eq([(m.type, m.seq) for m in link.replies()], [(P.PONG, 1)])


class _DeadLink(FakeLink):
    def write(self, data):
        raise OSError(5)


def test_a_dead_link_on_write_never_escapes_step():
    clock = FakeClock()
    link = _DeadLink()
    fw = Firmware(FakeADC(clock), clock, None, link)
    link.send(P.MEASURE, 1, (1, 0))
    link.send(P.HELLO, 2)
    fw.step()
    fw.step()
    eq(fw.internal_errors, 2, "both failed replies counted, nothing raised")


class _TaggedADC(FakeADC):
    """An ADC that is told which frame it measures, as a simulated one is."""

    def __init__(self, clock):
        FakeADC.__init__(self, clock)
        self.tags = []

    def begin(self, tag, half):
        self.tags.append((tag, half, len(self.times)))


def test_adc_is_told_each_measurements_tag_before_reading():
    clock = FakeClock()
    link = FakeLink()
    adc = _TaggedADC(clock)
    fw = Firmware(adc, clock, None, link)
    link.send(P.MEASURE, 1, (42, P.HALF_NEGATIVE))
    link.send(P.CONFIGURE, 2, (10, 0, 2, P.TRIGGER_STREAM, P.EDGE_RISING))
    link.send(P.STREAM_START, 3, (0, 2))
    for _ in range(5):
        fw.step()
    eq(adc.tags, [(42, P.HALF_NEGATIVE, 0), (0, P.HALF_NONE, 16), (1, P.HALF_NONE, 18)])


def _plane_board(per_batch=4, rate=500000, settle_us=0):
    board = Board(source=lambda t: 7)
    board.adc.rate = rate
    board.fw.sample_rate = rate
    board.configure(integration_us=100, settle_us=settle_us, samples=5, trigger=P.TRIGGER_EDGE)
    return board


def _planes(board, edges, period_us=700):
    """``edges`` plane edges ``period_us`` apart from the next multiple of it, and a step: the
    plane loop takes them all, then waits for more and hands back."""
    first = board.clock.t + period_us - board.clock.t % period_us
    for plane in range(edges):
        board.trigger.schedule(first + plane * period_us)
    board.fw.step()
    eq(board.trigger.due, [], "every edge came while the loop ran")
    return board.link.replies()


def test_plane_stream_sends_a_reading_per_edge_in_batches():
    board = _plane_board(settle_us=30)
    ack = board.one(P.BATCH_START, 9, (4, 77))
    eq((ack.type, ack.seq, ack.fields), (P.ACK, 9, (P.BATCH_START,)))
    batches = _planes(board, 8)
    eq([m.type for m in batches], [P.STREAM_BATCH] * 2, "one frame per 4 edges")
    eq([m.value("first") for m in batches], [0, 4], "each batch names its first edge")
    eq([m.value("stream") for m in batches], [77, 77], "and the host's stream number")
    eq([m.values for m in batches], [(35,) * 4] * 2, "5 samples of code 7 per plane")
    eq([m.value("flags") for m in batches], [P.FLAG_TRIGGERED] * 2)
    eq([m.value("t_last_us") - m.value("t_first_us") for m in batches], [2100, 2100])
    eq([m.value("saturated") for m in batches], [0, 0])


def test_a_plane_whose_edge_was_overtaken_is_missed_and_the_batch_cut():
    board = _plane_board()
    board.one(P.BATCH_START, 2, (4, 1))
    _planes(board, 2)
    board.trigger.fire()
    board.trigger.fire()  # two edges before the loop came back: the first plane is over
    board.fw.step()
    batches = board.link.replies() + _planes(board, 3)
    eq([(m.value("first"), len(m.values)) for m in batches], [(0, 2), (3, 4)])
    eq(batches[1].value("flags") & P.FLAG_OVERRUN, P.FLAG_OVERRUN, "the gap is flagged")


def test_a_reading_that_the_next_edge_overlapped_is_missed_not_kept():
    board = _plane_board()
    board.one(P.BATCH_START, 2, (4, 1))
    _planes(board, 2)
    pending = [True]

    def next_plane_mid_reading(t):
        if pending:
            pending.pop()
            board.trigger.fire()  # the window reaches into the next plane: another's light
        return 7

    board.adc.source = next_plane_mid_reading
    board.clock.advance(700 - board.clock.t % 700)
    board.trigger.fire()
    board.fw.step()
    board.adc.source = lambda t: 7
    board.fw.step()  # the overlapping plane is still on: its reading is taken
    batches = board.link.replies() + _planes(board, 3)
    eq([(m.value("first"), len(m.values)) for m in batches], [(0, 2), (3, 4)])
    eq(batches[1].value("flags") & P.FLAG_OVERRUN, P.FLAG_OVERRUN, "the gap is flagged")
    eq(batches[1].values, (35,) * 4)


class _WindowADC(FakeADC):
    """An ADC with its own plane window (as the Pico's machine code): settles from the edge's
    tick, then ``samples`` conversions ``interval`` apart."""

    def window(self, edge_tick, settle_us, samples, interval_us):
        self.clock.t = max(self.clock.t, edge_tick + settle_us)
        start, values = self.clock.t, []
        for i in range(samples):
            self.clock.t = max(self.clock.t, start + i * interval_us)
            values.append(self.read())
        return sum(values), max(values)


def test_plane_readings_go_through_the_adcs_own_window_where_it_has_one():
    board = _plane_board(settle_us=30)
    board.adc = board.fw._adc = _WindowADC(board.clock, lambda t: 4095 if t > 4000 else 9)
    board.fw._window = board.adc.window
    board.one(P.BATCH_START, 2, (3, 5))
    batches = _planes(board, 6)
    eq([m.values for m in batches], [(45,) * 3, (4095 * 5,) * 3], "5 samples a plane")
    eq([m.value("saturated") for m in batches], [0, 0b111], "at the saturation code")
    eq(board.adc.times[:5], [2130, 2150, 2170, 2190, 2210], "settled, then 20 us apart")


def test_a_plane_loop_whose_every_reading_is_overtaken_still_feeds_the_watchdog():
    board = _plane_board()
    board.one(P.BATCH_START, 2, (4, 1))
    left = [40]

    def overtaken(t):
        if left[0]:
            left[0] -= 1
            board.trigger.fire()  # each window runs into the next plane: no reading is kept
        return 7

    board.adc.source = overtaken
    fed = board.watchdog.feeds
    board.trigger.fire()
    board.fw.step()  # one step: the loop takes every edge while they come
    eq(board.link.replies(), [], "no reading kept")
    # 5 samples a reading, each sample another edge: 8 readings overtaken, each fed
    true(board.watchdog.feeds - fed >= 8, "fed at each overtaken reading")


def test_a_partial_batch_goes_out_once_the_edges_stop():
    board = _plane_board()
    board.one(P.BATCH_START, 2, (24, 1))
    eq(_planes(board, 5), [], "held while edges come")
    board.clock.advance(30000)
    board.fw.step()
    (batch,) = board.link.replies()
    eq((batch.value("first"), len(batch.values)), (0, 5))


def test_plane_streaming_is_refused_clearly():
    board = _plane_board()
    eq(_error_of(board.ask(P.BATCH_START, 3, (33, 0))[0])[0], P.E_VALUE, "more than BATCH_MAX")
    host = Board()
    eq(_error_of(host.ask(P.BATCH_START, 4, (4, 0))[0])[0], P.E_MODE, "trigger host")
    slow = _plane_board(rate=860)  # an ADS1115
    reply = slow.ask(P.BATCH_START, 5, (4, 0))[0]
    eq(_error_of(reply)[0], P.E_UNSUPPORTED)
    true("860 S/s too slow" in reply.text, reply.text)
    board.one(P.BATCH_START, 6, (4, 0))
    eq(_error_of(board.ask(P.BATCH_START, 7, (4, 0))[0])[0], P.E_BUSY)
    ack = board.one(P.STREAM_STOP, 8)
    eq(ack.type, P.ACK)
    eq(board.trigger.handler, None, "stopped and disarmed")
