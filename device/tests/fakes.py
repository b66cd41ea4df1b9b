"""Fakes for the firmware's hardware, and small assertion helpers: no pytest under MicroPython."""

from dualpix_device import protocol as P

TICKS_PERIOD = 1 << 30
"""MicroPython's ticks wrap here on the Pico; the fake clock does the same."""


def near(file, name):
    """A path next to ``file`` (a module's ``__file__``), without os.path (MicroPython)."""
    cut = max(file.rfind("/"), file.rfind("\\"))
    return (file[:cut] if cut >= 0 else ".") + "/" + name


def eq(got, want, what=""):
    if got != want:
        raise AssertionError(f"{what} got {got!r}, want {want!r}")


def true(value, what=""):
    if not value:
        raise AssertionError(f"{what} is not true: {value!r}")


def raises(kind, fn, *args):
    try:
        fn(*args)
    except kind:
        return
    raise AssertionError(f"{fn} did not raise {kind.__name__}")


class FakeClock:
    """Time moves only when someone sleeps or an ADC converts: every run is exactly repeatable."""

    def __init__(self, start=0, period=TICKS_PERIOD):
        self.t = start
        self.period = period

    def ticks_us(self):
        return self.t % self.period

    def ticks_diff(self, a, b):
        half = self.period // 2
        return ((a - b + half) % self.period) - half

    def ticks_add(self, t, delta):
        return (t + delta) % self.period

    def sleep_us(self, n):
        if n > 0:
            self.t += n

    def advance(self, n):
        self.t += n


class FakeADC:
    """``read()`` takes ``conversion_us`` of fake time and returns ``source(t)`` at its start."""

    def __init__(self, clock, source=None, bits=12, rate=500000, conversion_us=2):
        self.clock = clock
        self.source = source if source is not None else (lambda t: 1000)
        self.bits = bits
        self.rate = rate
        self.conversion_us = conversion_us
        self.times = []

    def read(self):
        t = self.clock.t
        self.times.append(t)
        self.clock.advance(self.conversion_us)
        return self.source(t)


class FakeLink:
    """Bytes the host sent wait in ``inbox``; what the board wrote collects in ``outbox``."""

    def __init__(self):
        self.inbox = bytearray()
        self.outbox = bytearray()
        self.reads = []
        self._decoder = P.Decoder()

    def read(self, n):
        data = bytes(self.inbox[:n])
        self.inbox = self.inbox[n:]
        self.reads.append(n)
        return data

    def write(self, data):
        self.outbox.extend(data)

    def send(self, mtype, seq, fields=(), text=None):
        self.inbox.extend(P.encode(mtype, seq, fields, text))

    def replies(self):
        """Everything written since the last call, decoded."""
        data = bytes(self.outbox)
        self.outbox = bytearray()
        return self._decoder.feed(data)


class FakeTrigger:
    """Edges happen when the test calls ``fire``, or at the ticks given to ``schedule`` once
    ``clock`` reaches them (polled, each passed its own tick, as a DLP's plane edges); they
    reach the handler only while armed."""

    def __init__(self, clock=None):
        self.handler = None
        self.edge = None
        self.arms = 0
        self.clock = clock
        self.due = []

    def schedule(self, tick):
        self.due.append(tick)

    def poll(self):
        while self.due and self.due[0] <= self.clock.t:
            tick = self.due.pop(0)
            if self.handler is not None:
                self.handler(tick)

    def arm(self, edge, handler):
        self.edge = edge
        self.handler = handler
        self.arms += 1

    def disarm(self):
        self.handler = None

    def fire(self):
        if self.handler is not None:
            self.handler()


class FakePin:
    def __init__(self, level=0):
        self.level = level

    def value(self):
        return self.level


class FakeWatchdog:
    def __init__(self):
        self.feeds = 0

    def feed(self):
        self.feeds += 1


class FakeI2C:
    """Register-level ADS1115 stand-in: remembers writes, serves the conversion register."""

    def __init__(self, address=0x48):
        self.address = address
        self.registers = {0: 0, 1: 0x8583}
        self.writes = []

    def writeto_mem(self, addr, reg, buf):
        if addr != self.address:
            raise OSError(19)  # ENODEV, what machine.I2C raises for a missing device
        self.writes.append((reg, bytes(buf)))
        self.registers[reg] = (buf[0] << 8) | buf[1]

    def readfrom_mem(self, addr, reg, n):
        if addr != self.address:
            raise OSError(19)
        value = self.registers[reg]
        return bytes(((value >> 8) & 0xFF, value & 0xFF))[:n]

    def set_conversion(self, signed):
        self.registers[0] = signed & 0xFFFF
