"""board_pico wired to a fake ``machine`` module: pins, ADC scaling, IRQs, watchdog, safe mode."""

import sys

from fakes import FakeClock, FakeI2C, FakeLink, eq, true

from dualpix_device import protocol as P


class _FakeADC:
    def __init__(self, pin):
        self.pin = pin
        self.u16 = 0x8008

    def read_u16(self):
        return self.u16


class _FakeMachinePin:
    IN = 0
    OUT = 1
    PULL_UP = 1
    PULL_DOWN = 2
    IRQ_FALLING = 4
    IRQ_RISING = 8
    made = []
    level = 1

    def __init__(self, number, mode=-1, pull=-1, value=None):
        self.number = number
        self.mode = mode
        self.pull = pull
        self.initial = value
        self.handler = None
        self.trigger = None
        _FakeMachinePin.made.append(self)

    def value(self):
        return _FakeMachinePin.level

    def irq(self, handler=None, trigger=0, hard=False):
        self.handler = handler
        self.trigger = trigger
        self.hard = hard


class _FakeWDT:
    made = []

    def __init__(self, timeout=0):
        self.timeout = timeout
        self.feeds = 0
        _FakeWDT.made.append(self)

    def feed(self):
        self.feeds += 1


class _FakeI2CBus(FakeI2C):
    def __init__(self, bus_id, sda=None, scl=None, freq=0):
        FakeI2C.__init__(self)
        self.bus_id = bus_id
        self.freq = freq


class _FakeMachine:
    ADC = _FakeADC
    Pin = _FakeMachinePin
    WDT = _FakeWDT
    I2C = _FakeI2CBus


def _board():
    """Import board_pico afresh against the fake machine module."""
    sys.modules["machine"] = _FakeMachine
    for name in ("dualpix_device.board_pico",):
        if name in sys.modules:
            del sys.modules[name]
    _FakeMachinePin.made = []
    _FakeMachinePin.level = 1
    _FakeWDT.made = []
    import dualpix_device.board_pico as board

    board.time = FakeClock()  # CPython's time has no ticks_us
    return board


def _done():
    del sys.modules["machine"]
    if "dualpix_device.board_pico" in sys.modules:
        del sys.modules["dualpix_device.board_pico"]


def test_pico_adc_reads_twelve_bits_from_gp26():
    board = _board()
    try:
        adc = board.PicoADC()
        eq(adc._adc.pin, 26)
        eq(adc.read(), 0x800)
        eq((adc.bits, adc.rate), (12, 500000))
        true(adc.saturation < 4064, "flags an op-amp clipped at the 3.3 V rail")
    finally:
        _done()


def test_pin_trigger_irq_calls_the_handler_on_chosen_edges():
    board = _board()
    try:
        trigger = board.PinTrigger(22)
        pin = _FakeMachinePin.made[-1]
        eq((pin.number, pin.mode, pin.pull), (22, _FakeMachinePin.IN, _FakeMachinePin.PULL_DOWN))
        hits = []
        trigger.arm(P.EDGE_BOTH, lambda: hits.append(1))
        eq(pin.trigger, _FakeMachinePin.IRQ_RISING | _FakeMachinePin.IRQ_FALLING)
        pin.handler(pin)
        eq(hits, [1])
        trigger.arm(P.EDGE_FALLING, lambda: None)
        eq(pin.trigger, _FakeMachinePin.IRQ_FALLING)
        trigger.disarm()
        eq(pin.handler, None)
    finally:
        _done()


def test_build_wires_firmware_with_watchdog_and_trigger():
    board = _board()
    try:
        link = FakeLink()
        fw = board.build(link=link)
        eq(_FakeWDT.made[-1].timeout, board.WATCHDOG_MS)
        smps = [p for p in _FakeMachinePin.made if p.number == board.SMPS_MODE_PIN]
        eq([(p.mode, p.initial) for p in smps], [(_FakeMachinePin.OUT, 1)], "SMPS in PWM mode")
        link.send(P.HELLO, 3)
        fw.step()
        info = link.replies()[0]
        eq(info.value("adc_bits"), 12)
        caps = P.CAP_TRIGGER | P.CAP_STREAM | P.CAP_WATCHDOG
        eq(info.value("capabilities"), caps)
        true(info.text.startswith("dualpix"), "board name")
        true(_FakeWDT.made[-1].feeds >= 1, "watchdog fed")
    finally:
        _done()


def test_build_with_the_ads1115_and_no_watchdog():
    board = _board()
    try:
        link = FakeLink()
        fw = board.build(
            link=link, sensor="ads1115", watchdog_ms=0, trigger_pin=None, smps_pwm=False
        )
        eq(_FakeWDT.made, [])
        eq([p for p in _FakeMachinePin.made if p.number == board.SMPS_MODE_PIN], [])
        link.send(P.HELLO, 3)
        fw.step()
        info = link.replies()[0]
        eq((info.value("adc_bits"), info.value("capabilities")), (15, P.CAP_STREAM))
    finally:
        _done()


def test_hid_link_is_none_without_usbdevice():
    board = _board()
    try:
        eq(board.hid_link(), None)
    finally:
        _done()


def test_safe_mode_pin_keeps_the_firmware_from_starting():
    board = _board()
    try:
        _FakeMachinePin.level = 0
        said = []
        board.print = said.append  # module global shadows the builtin, on both interpreters
        eq(board.main(), None)
        true("safe mode" in said[0], "says why it did not start")
        pin = _FakeMachinePin.made[-1]
        eq((pin.number, pin.pull), (board.SAFE_PIN, _FakeMachinePin.PULL_UP))
        eq(_FakeWDT.made, [], "no watchdog started in safe mode")
    finally:
        _done()


def test_cdc_link_polls_stdin_and_writes_stdout():
    board = _board()
    try:

        class Poll:
            def __init__(self):
                self.registered = []

            def register(self, stream, mask):
                self.registered.append((stream, mask))

            def poll(self, timeout):
                return [1] if rx.data else []

        class Select:
            POLLIN = 1
            poller = Poll()

            def poll(self):
                return self.poller

        class Stream:
            def __init__(self, data=b""):
                self.data = bytearray(data)
                self.written = bytearray()

            def read(self, n):
                out = bytes(self.data[:n])
                self.data = self.data[n:]
                return out

            def write(self, data):
                self.written.extend(data)

        rx = Stream(b"\x01\x02")
        tx = Stream()
        board.select = Select()
        link = board.cdc_link(rx, tx, raw=False)
        eq(Select.poller.registered, [(rx, 1)])
        eq(link.read(10), b"\x01\x02")
        link.write(b"ok")
        eq(bytes(tx.written), b"ok")
    finally:
        _done()
