"""The host's conversation with a board, byte for byte, in the style of pymeasure's
``expected_protocol``: each test lists exactly what the host must write and what the device
answers, over a real pty (the device end is a scripted thread on the master side), with every
frame built by the real protocol encoder.
"""

import contextlib
import os
import select
import threading
import time
import tty

import pytest

from dualpix.errors import DualpixError
from dualpix.hardware.board import Board, BoardSettings, BoardState
from dualpix.hardware.board_sensor import BoardSensor
from dualpix.hardware.links import LinkError, SerialLink
from dualpix_device import protocol as P

INFO_FIELDS = (0, 1, 0, 12, 1, P.CAP_STREAM, 500000)
CONFIG_FIELDS = (1000, 0, 16, P.TRIGGER_HOST, P.EDGE_RISING)
FAST = BoardSettings(timeout=0.2, retries=3, reconnect_s=0.5)
"""Long enough for a loaded machine where an answer is due; each scripted silence costs it."""
SILENCE = b""
STEP_TIMEOUT_S = 3.0


def hello(seq, lead=True):
    return (b"\x00" if lead else b"") + P.encode(P.HELLO, seq)


def info(seq, name="dualpix pico"):
    return P.encode(P.INFO, seq, INFO_FIELDS, name)


def configure(seq, lead=False):
    return (b"\x00" if lead else b"") + P.encode(P.CONFIGURE, seq, CONFIG_FIELDS)


def config(seq):
    return P.encode(P.CONFIG, seq, CONFIG_FIELDS)


def measure(seq, pattern, half=P.HALF_POSITIVE, lead=False):
    return (b"\x00" if lead else b"") + P.encode(P.MEASURE, seq, (pattern, half))


def result(seq, pattern, half=P.HALF_POSITIVE, mean=100, flags=0, samples=16):
    fields = (pattern, half, flags, mean * samples, samples, 10, 1010)
    return P.encode(P.RESULT, seq, fields)


def handshake(first=0):
    return [(hello(first), info(first)), (configure(first + 1), config(first + 1))]


class ScriptedDevice:
    """The device end of a pty: reads exactly the expected bytes, then writes the answer."""

    def __init__(self, script):
        self.script = list(script)
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave
        self.problem = None
        self.done = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _read_exactly(self, n):
        data = b""
        deadline = time.monotonic() + STEP_TIMEOUT_S
        while len(data) < n:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self.master], [], [], left)[0]:
                return data
            data += os.read(self.master, n - len(data))
        return data

    def _run(self):
        for expect, answer in self.script:
            got = self._read_exactly(len(expect))
            if got != expect:
                self.problem = f"step {self.done}: host wrote {got.hex()}, expected {expect.hex()}"
                return
            if answer:
                os.write(self.master, answer)
            self.done += 1

    def finish(self):
        self._thread.join(STEP_TIMEOUT_S)
        extra = b""
        if not self.problem and select.select([self.master], [], [], 0.02)[0]:
            extra = os.read(self.master, 4096)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        assert self.problem is None, self.problem
        assert self.done == len(self.script), f"only {self.done}/{len(self.script)} steps ran"
        assert extra == b"", f"host wrote more than the script: {extra.hex()}"


@contextlib.contextmanager
def expected_protocol(script):
    """A SerialLink to a scripted device; on exit the whole script must have run, no more."""
    device = ScriptedDevice(script)
    link = SerialLink(device.path)
    try:
        yield link
    finally:
        link.close()
        device.finish()


def test_handshake_then_measure_exact_bytes():
    script = [*handshake(), (measure(2, 5), result(2, 5, mean=100))]
    with expected_protocol(script) as link:
        sensor = BoardSensor(link, None, BoardSettings())
        assert sensor.state is BoardState.READY and sensor.channels == 1
        assert sensor.measure(5, "positive") == 100.0
        assert sensor.describe()["firmware"] == "0.1.0"
        sensor.close()


def test_damaged_answer_is_retried_at_once_with_a_new_sequence_number():
    damaged = bytearray(result(2, 5))
    damaged[4] ^= 0x10
    script = [
        *handshake(),
        (measure(2, 5), bytes(damaged)),
        (measure(3, 5, lead=True), result(3, 5, mean=7)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        reading = board.measure(5, P.HALF_POSITIVE)
        assert (reading.seq, reading.mean) == (3, 7.0)
        assert board.stats.bad_frames == 1 and board.stats.retries == 1
        board.close()


def test_error_for_a_damaged_request_resends_at_once():
    crc_event = P.encode(P.ERROR, 0, (P.E_CRC, 0), "crc: got 1234, want 4321")
    script = [*handshake(), (measure(2, 1), crc_event), (measure(3, 1, lead=True), result(3, 1))]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(1, P.HALF_POSITIVE).seq == 3
        assert board.stats.device_errors == 1 and board.stats.timeouts == 0
        board.close()


def test_late_answer_to_an_earlier_request_is_recognised_by_its_seq_and_dropped():
    script = [
        *handshake(),
        (measure(2, 5), SILENCE),  # no answer in time
        (measure(3, 5, lead=True), result(3, 5, mean=50)),
        # the answer to seq 2 turns up late, just before the answer to the next request
        (measure(4, 6), result(2, 5, mean=50) + result(4, 6, mean=60)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).mean == 50.0
        reading = board.measure(6, P.HALF_POSITIVE)
        assert (reading.pattern, reading.seq, reading.mean) == (6, 4, 60.0)
        assert board.stats.late == 1 and board.stats.timeouts == 1
        board.close()


def test_the_first_answer_to_any_attempt_of_the_request_wins():
    """MEASURE is idempotent: the answer to the first attempt, arriving after the retry went
    out, is as good as the retry's; the retry's answer is then late."""
    script = [
        *handshake(),
        (measure(2, 5), SILENCE),
        (measure(3, 5, lead=True), result(2, 5, mean=9)),
        (measure(4, 6), result(3, 5, mean=9) + result(4, 6, mean=8)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).seq == 2
        assert board.measure(6, P.HALF_POSITIVE).seq == 4
        assert board.stats.late == 1
        board.close()


def test_duplicated_answer_is_dropped():
    script = [
        *handshake(),
        (measure(2, 0), result(2, 0, mean=1) * 2),
        (measure(3, 1), result(3, 1, mean=2)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(0, P.HALF_POSITIVE).mean == 1.0
        assert board.measure(1, P.HALF_POSITIVE).mean == 2.0
        assert board.stats.duplicates == 1
        board.close()


def test_answer_for_another_pattern_or_half_is_rejected():
    script = [
        *handshake(),
        (measure(2, 5), result(2, 9)),
        (measure(3, 5, lead=True), result(3, 5, half=P.HALF_NEGATIVE)),
        (measure(4, 5, lead=True), result(4, 5)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).seq == 4
        assert board.stats.mismatched == 2
        board.close()


def test_unconfigured_result_means_the_board_rebooted_so_configure_and_repeat():
    script = [
        *handshake(),
        (measure(2, 5), result(2, 5, flags=P.FLAG_UNCONFIGURED)),
        (configure(3), config(3)),
        (measure(4, 5), result(4, 5, mean=11)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).mean == 11.0
        assert board.stats.reboots == 1
        board.close()


def test_boot_info_mid_request_reconfigures_and_repeats():
    script = [
        *handshake(),
        (measure(2, 5), info(0)),  # the board's boot announcement instead of the answer
        (configure(3), config(3)),
        (measure(4, 5), result(4, 5)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).seq == 4
        assert board.stats.reboots == 1
        board.close()


def test_boot_info_during_the_handshake_costs_no_retry():
    """A board that booted as the port opened: its boot INFO (event 0) and the answer to
    HELLO 0 look alike; either is the board's INFO, and the other is not a reboot."""
    script = [
        (hello(0), info(0, "dualpix boot") + info(0)),
        (configure(1), config(1)),
        (measure(2, 5), result(2, 5)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).seq == 2
        assert board.stats.retries == 0 and board.stats.duplicates == 1
        board.close()


def test_a_board_slow_to_boot_answers_every_hello_late_and_that_is_no_reboot():
    """Opened while still booting (as at USB enumeration), a board answers every HELLO it was
    sent once it runs: only event 0 is a boot INFO, the others are late answers."""
    script = [
        (hello(0), SILENCE),
        (hello(1), SILENCE),
        (hello(2), info(0, "dualpix boot") + info(0) + info(1)),
        (configure(3), config(3) + info(2)),  # the last answer comes once configured
        (measure(4, 5), result(4, 5)),
    ]
    with expected_protocol(script) as link:
        board = Board(link, FAST)
        board.connect()
        assert board.measure(5, P.HALF_POSITIVE).seq == 4
        assert (board.stats.reboots, board.stats.late, board.stats.duplicates) == (0, 2, 1)
        board.close()


def test_no_answer_fails_with_one_line_naming_the_port_and_stays_failed():
    settings = BoardSettings(timeout=0.03, retries=2)
    script = [
        *handshake(),
        (measure(2, 5), SILENCE),
        (measure(3, 5, lead=True), SILENCE),
        (measure(4, 5, lead=True), SILENCE),
    ]
    with expected_protocol(script) as link:
        board = Board(link, settings)
        board.connect()
        with pytest.raises(DualpixError) as error:
            board.measure(5, P.HALF_POSITIVE)
        message = str(error.value)
        assert message.startswith(f"{link.name}: no valid answer to MEASURE of pattern 5 positive")
        assert "after 3 tries (last: timeout" in message and "\n" not in message
        assert board.state is BoardState.FAILED
        with pytest.raises(DualpixError, match="no valid answer"):
            board.measure(6, P.HALF_POSITIVE)


def test_refused_configuration_is_not_retried():
    refusal = P.encode(P.ERROR, 1, (P.E_VALUE, P.CONFIGURE), "samples must be at least 1")
    script = [(hello(0), info(0)), (configure(1), refusal)]
    with expected_protocol(script) as link:
        with pytest.raises(DualpixError, match=r"refused CONFIGURE \(value: samples must"):
            Board(link, FAST).connect()


def test_a_silent_port_is_not_a_board():
    settings = BoardSettings(timeout=0.02, retries=1)
    script = [(hello(0), SILENCE), (hello(1), SILENCE)]
    with expected_protocol(script) as link:
        with pytest.raises(DualpixError, match=r"no valid answer to HELLO after 2 tries"):
            Board(link, settings).connect()


def test_every_answer_of_a_session_is_accounted_for():
    """Each accepted RESULT carries the pattern it was asked for; seqs strictly increase."""
    script = [*handshake()]
    for i in range(20):
        script.append((measure(2 + i, i, P.HALF_NEGATIVE), result(2 + i, i, P.HALF_NEGATIVE, i)))
    with expected_protocol(script) as link:
        sensor = BoardSensor(link, None, FAST, record=True)
        values = [sensor.measure(i, "negative") for i in range(20)]
        sensor.close()
    assert values == [float(i) for i in range(20)]
    assert sensor.accepted == [(i, "negative", 2 + i) for i in range(20)]


# -- reconnecting, with a scripted link ------------------------------------------------------


class ScriptedLink:
    """A link whose every event is scripted: ("open", ok), ("write", bytes, answer) and
    ("lose",): the next read fails as an unplugged port does."""

    def __init__(self, script, name="serial:///dev/ttyACM0"):
        self.script = list(script)
        self.name = name
        self.inbox = b""
        self.is_open = False
        self.fail_read = False

    def _next(self, kind):
        assert self.script, f"host did {kind} after the script ended"
        step = self.script.pop(0)
        assert step[0] == kind, f"host did {kind}, script expects {step}"
        return step

    def open(self):
        _, ok = self._next("open")
        if not ok:
            raise LinkError(f"cannot open {self.name}: no such file or directory")
        self.is_open = True
        self.fail_read = False

    def close(self):
        self.is_open = False

    def write(self, data):
        _, expect, answer = self._next("write")
        assert data == expect, f"host wrote {data.hex()}, expected {expect.hex()}"
        if answer == "lose":
            self.fail_read = True
        else:
            self.inbox += answer

    def read(self, timeout):
        if self.fail_read:
            raise LinkError(f"{self.name}: input/output error")
        data, self.inbox = self.inbox, b""
        if not data:
            time.sleep(min(timeout, 0.005))
        return data


def test_port_that_goes_away_is_reopened_and_the_request_repeated():
    script = [
        ("open", True),
        ("write", hello(0), info(0)),
        ("write", configure(1), config(1)),
        ("write", measure(2, 5), "lose"),
        ("open", False),
        ("open", True),
        ("write", hello(3), info(3)),
        ("write", configure(4), config(4)),
        ("write", measure(5, 5), result(5, 5, mean=42)),
    ]
    link = ScriptedLink(script)
    board = Board(link, FAST)
    board.connect()
    assert board.measure(5, P.HALF_POSITIVE).mean == 42.0
    assert board.stats.reconnects == 1 and not link.script


def test_port_that_stays_away_fails_after_the_reconnect_window():
    script = [
        ("open", True),
        ("write", hello(0), info(0)),
        ("write", configure(1), config(1)),
        ("write", measure(2, 5), "lose"),
    ] + [("open", False)] * 100
    board = Board(ScriptedLink(script), BoardSettings(timeout=0.05, reconnect_s=0.1))
    board.connect()
    started = time.monotonic()
    with pytest.raises(DualpixError, match=r"went away .* did not come back within 0.1 s"):
        board.measure(5, P.HALF_POSITIVE)
    assert time.monotonic() - started < 1.0
    assert board.state is BoardState.FAILED


def test_first_open_fails_at_once_with_the_fix():
    board = Board(ScriptedLink([("open", False)]), FAST)
    with pytest.raises(DualpixError, match="no such file or directory; check that the board is"):
        board.connect()


def test_a_different_board_after_reconnecting_is_refused():
    seen = []

    def only_the_first(found):
        if seen and found["name"] != seen[0]:
            raise DualpixError("a different board answered")
        seen.append(found["name"])

    script = [
        ("open", True),
        ("write", hello(0), info(0, "dualpix A")),
        ("write", configure(1), config(1)),
        ("write", measure(2, 5), "lose"),
        ("open", True),
        ("write", hello(3), info(3, "dualpix B")),
    ]
    board = Board(ScriptedLink(script), FAST, on_connect=only_the_first)
    board.connect()
    with pytest.raises(DualpixError, match="a different board answered"):
        board.measure(5, P.HALF_POSITIVE)
    assert board.state is BoardState.FAILED
